# @package env.randomization
# What the DecAP authors' Cassie trained with (marmotlab/decaying_action_priors): CassieRoughCfg overrides neither
# domain_rand nor noise, so it inherits legged_gym's LeggedRobotCfg defaults, and of those its code applies friction
# (64 buckets of U(0.5, 1.25)), pushes (every 15 s, base xy velocity U(-1, 1) m/s) and observation noise
# (noise_level 1). Not carried over: randomize_base_mass is off there; Kp/Kd factors and motor offsets are configured
# but Cassie's _compute_torques never reads them; lag_timesteps only acts in the base class's P mode, which Cassie
# overrides.
friction: [0.5, 1.25]
added_base_mass: [0.0, 0.0]
motor_strength: [1.0, 1.0]
kp_factor: [1.0, 1.0]
kd_factor: [1.0, 1.0]
push_interval_s: 15.0
push_max_vel: 1.0
obs_noise:
  joint_pos_rel: 0.01
  joint_vel: 1.5
  projected_gravity: 0.05
  base_ang_vel: 0.2
