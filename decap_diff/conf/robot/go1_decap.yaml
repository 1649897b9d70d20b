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
