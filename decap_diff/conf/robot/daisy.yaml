# @package _global_
# HEBI Daisy hexapod, HEBI's figures (decap_diff/robots/daisy.py). Gains, feet and pose live in the spec.
env:
  robot: daisy
  position_action_scale: 0.5   # DecAP hexapod
  torque_action_scale: 8.0     # DecAP (torque policies); 40 % of the X8-9's 20 N·m peak per unit action
  commands:
    # Own choice for a slow hexapod: the X8-16 shoulder turns at most 1.571 rad/s (0.51 m/s at the 0.325 m femur)
    lin_vel_x: [-0.3, 0.3]
    lin_vel_y: [-0.2, 0.2]
    ang_vel_z: [-0.3, 0.3]
    resample_s: 10.0
  shaping:
    swing_height: 0.08  # foot-centre height of a swing [m]; own choice, the quadrupeds' figure (not tuned on a GPU yet)
  # rewards: the paper's Table I weights (EnvCfg defaults); the paper uses one table for all three robots.
train:
  collect:
    # Imitation commands inside the ranges above (the default grid's ±0.5 m/s is beyond what this policy trained on)
    lin_vel_x: [-0.3, -0.15, 0.0, 0.15, 0.3]
    lin_vel_y: [-0.2, 0.0, 0.2]
    ang_vel_z: [-0.3, 0.0, 0.3]
