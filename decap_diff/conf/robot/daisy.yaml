# @package _global_
# HEBI Daisy hexapod, HEBI's figures (decap_diff/robots/daisy.py). Gains, feet and pose live in the spec.
# - randomization: the torque stage (the policy to deploy) trains on the DecAP authors' hexapod set (friction, base
#   mass, pushes; legged_gym/envs/yuna/yuna_config.py), as Go1's does on the authors' Go1 set; the position stage,
#   the collection and the prior-free evaluation use the nominal robot. randomization=none is the pure setting.
defaults:
  - override /randomization: decap_yuna
env:
  robot: daisy
  position_action_scale: 0.5   # DecAP hexapod
  torque_action_scale: 8.0     # DecAP (torque policies); 40 % of the X8-9's 20 N·m peak per unit action
  commands:
    # Own choice for a slow hexapod: the X8-16 shoulder turns at most 1.571 rad/s (0.51 m/s at the 0.325 m femur);
    # the authors' Yuna (60 N·m, 2.209 rad/s joints) uses ±0.4 / ±0.4 / ±0.5
    lin_vel_x: [-0.3, 0.3]
    lin_vel_y: [-0.2, 0.2]
    ang_vel_z: [-0.3, 0.3]
    resample_s: 10.0
  shaping:
    # Foot-centre swing apex [m]: near the authors' Yuna reference (about 0.075 m with 0.03 m feet)
    swing_height: 0.08
  imitation_rewards:
    imitation_base_height_l2: -10.0  # the authors' Yuna imitation_height_penalty (and the paper's Table II: 10)
  randomization:
    stages: [torque]
train:
  collect:
    # Imitation commands inside the ranges above (the default grid's ±0.5 m/s is beyond what this policy trained on)
    lin_vel_x: [-0.3, -0.15, 0.0, 0.15, 0.3]
    lin_vel_y: [-0.2, 0.0, 0.2]
    ang_vel_z: [-0.3, 0.0, 0.3]
