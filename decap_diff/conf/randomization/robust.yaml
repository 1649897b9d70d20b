# @package env.randomization
# The authors' set (randomization=decap) plus legged_gym's observation noise (LeggedRobotCfg.noise.noise_scales,
# noise_level 1) on the terms of the paper's policy observation, in each term's physical unit.
defaults:
  - decap
obs_noise:
  joint_pos_rel: 0.01
  joint_vel: 1.5
  projected_gravity: 0.05
