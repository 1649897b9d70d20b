# @package _global_
# DecAP's Yuna hexapod (HEBI Daisy type), its URDF's figures, 60 N·m everywhere (decap_diff/robots/daisy.py).
# Gains, feet and pose live in the spec.
env:
  robot: daisy_decap
  position_action_scale: 0.5   # DecAP hexapod
  torque_action_scale: 8.0     # DecAP (torque policies; decap_method.md gives no hexapod-specific scale)
  commands:
    # Own choice for a slow hexapod (2.209 rad/s joints); DecAP's own hexapod ranges are not in our sources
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
sim:
  # Numerical floor, not a robot figure: the URDF (like legged_gym) has no armature; the team's go1_decap measurement
  # found MuJoCo (dt 0.005) stable with 0.005 kg·m² and not with 0 (decap_diff/conf/robot/go1_decap.yaml).
  min_armature: 0.005
