# @package _global_
# Unitree Go1 as DecAP trained it (older figures, 33.5 N·m) (decap_diff/robots/go1.py). Gains, feet and pose live in the spec.
env:
  robot: go1_decap
  position_action_scale: 0.25  # DecAP quadruped
  torque_action_scale: 8.0     # DecAP
  commands:
    lin_vel_x: [-0.5, 0.5]     # DecAP Go1 command ranges
    lin_vel_y: [-0.5, 0.5]
    ang_vel_z: [-0.5, 0.5]
    resample_s: 10.0
  shaping:
    swing_height: 0.08  # foot-centre height of a swing [m] (unitree_rl_gym Go2); base height: the spec's 0.28 m
sim:
  # Numerical floor, not a robot figure: with the description's zero armature MuJoCo (dt 0.005) blew up 165 times in
  # 32 worlds x 300 steps of random torque actions (std 1); 0.005 kg·m² gave none, even at std 3 (CPU, Dec 2026).
  min_armature: 0.005
# --- calibrated twin: written by python -m decap_diff.sim.sysid, do not edit by hand ---
# fitted to MuJoCo-Warp (16 states, 0.1 s; experiments/sysid/results/go1_decap_cpu.json); held-out, w = 1, 0.5, 0.1,
# 0.02: dL/dw twin/MuJoCo 0.99, 1.02, 0.95, 0.99, joint RMSE 0.0029, 0.0046, 0.0069, 0.0096 rad
train:
  learnable:
    twin:
      contact_ke: 11052
      contact_kd: 633.897
      contact_kf: 500
      contact_mu: 1.06108
      armature_scale: 1
      joint_damping: 0
      joint_friction: 0
      friction_velocity: 0.05
      contact_law: pyramid
      contact_impedance: [0.9, 0.95, 0.001, 0.5, 2]
# --- end of calibrated twin ---
