# @package _global_
# Unitree Go1, the real robot's figures (decap_diff/robots/go1.py). Gains, feet and pose live in the spec.
# The torque stage trains on the randomized robot by default (the authors' Go1 domain randomization plus
# legged_gym's observation noise): without it the DecAP torque policy fell 3/20 on flat ground in Drake, with it
# 0/20 (experiments/results/go1_h100_switch/). randomization=none is the paper's pure setting.
defaults:
  - override /randomization: robust
env:
  robot: go1
  position_action_scale: 0.25  # DecAP quadruped
  torque_action_scale: 8.0     # DecAP
  commands:
    lin_vel_x: [-0.5, 0.5]     # DecAP Go1 command ranges
    lin_vel_y: [-0.5, 0.5]
    ang_vel_z: [-0.5, 0.5]
    resample_s: 10.0
  shaping:
    swing_height: 0.08  # foot-centre height of a swing [m] (unitree_rl_gym Go2); base height: the spec's 0.28 m
  randomization:
    stages: [torque]    # the position stage (the teacher) trains on the nominal robot
# --- calibrated twin: written by python -m decap_diff.sim.sysid, do not edit by hand ---
# fitted to MuJoCo-Warp (16 states, 0.1 s; experiments/sysid/results/go1_cpu.json); held-out, w = 1, 0.5, 0.1, 0.02:
# dL/dw twin/MuJoCo 1.00, 1.04, 0.97, 1.02, joint RMSE 0.0027, 0.0033, 0.0077, 0.0086 rad
train:
  learnable:
    twin:
      contact_ke: 6141.98
      contact_kd: 676.348
      contact_kf: 500
      contact_mu: 1
      armature_scale: 1
      joint_damping: 0.01
      joint_friction: 0.2
      friction_velocity: 0.18803
      contact_law: pyramid
      contact_impedance: [0.9, 0.95, 0.001, 0.5, 2]
# --- end of calibrated twin ---
