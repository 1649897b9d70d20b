# @package env.randomization
# The DecAP authors' Go1 domain randomization (marmotlab/decaying_action_priors,
# legged_gym/envs/go1/go1_config.py, class domain_rand). Not carried over: motor_offset_range [-0.03, 0.03] and
# lag_timesteps (off there).
friction: [0.5, 1.25]
added_base_mass: [-1.0, 3.0]
motor_strength: [0.8, 1.2]
kp_factor: [0.7, 1.3]
kd_factor: [0.5, 1.5]
push_interval_s: 5.0
push_max_vel: 1.2
obs_noise: {}
