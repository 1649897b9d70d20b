# @package _global_
# DecAP's Yuna hexapod (HEBI Daisy type), its URDF's figures, 60 N·m everywhere (decap_diff/robots/daisy.py).
# Gains, feet and pose live in the spec. "the authors' Yuna" below: marmotlab/decaying_action_priors
# legged_gym/envs/yuna/{yuna_config.py,yuna.py}; the side-by-side comparison is experiments/results/ROBOTS_PREP.md.
# - randomization: the torque stage (the policy to deploy) trains on the authors' Yuna set (friction, base mass,
#   pushes), as Go1's does on the authors' Go1 set; randomization=none is the paper's pure setting.
# - rewards: rewards=shaped as for Go1; its feet air time (1.0, 0.5 s) is what the authors' Yuna inherits from
#   legged_gym in every stage.
defaults:
  - override /randomization: decap_yuna
env:
  robot: daisy_decap
  position_action_scale: 0.5   # DecAP hexapod (param_config.yaml: "0.5 for hexapod")
  torque_action_scale: 8.0     # DecAP (torque policies)
  commands:
    # The authors' Yuna ranges and resampling time (their commands follow the imitation file, 0.2 m/s forward)
    lin_vel_x: [-0.4, 0.4]
    lin_vel_y: [-0.4, 0.4]
    ang_vel_z: [-0.5, 0.5]
    resample_s: 8.0
  shaping:
    # Foot-centre swing apex [m]: the authors' Yuna reference (imitation_data_yuna_torques.csv) lifts its feet about
    # 0.045 m above stance with 0.03 m feet, an apex near 0.075 m; its base height 0.255-0.264 m once settled
    # agrees with this spec's standing height 0.254 m (the nominal base-height target).
    swing_height: 0.08
  imitation_rewards:
    imitation_base_height_l2: -10.0  # the authors' Yuna imitation_height_penalty (and the paper's Table II: 10)
  randomization:
    stages: [torque]
train:
  collect:
    # Imitation commands inside the ranges above (the authors' reference is one command, 0.2 m/s forward)
    lin_vel_x: [-0.3, -0.15, 0.0, 0.15, 0.3]
    lin_vel_y: [-0.2, 0.0, 0.2]
    ang_vel_z: [-0.3, 0.0, 0.3]
sim:
  # Numerical floor, not a robot figure: the URDF (like legged_gym) has no armature; the team's go1_decap measurement
  # found MuJoCo (dt 0.005) stable with 0.005 kg·m² and not with 0 (decap_diff/conf/robot/go1_decap.yaml).
  min_armature: 0.005
