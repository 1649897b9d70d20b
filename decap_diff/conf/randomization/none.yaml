# @package env.randomization
# No domain randomization and no observation noise (the paper reproduction's default).
friction: [0.0, 0.0]
added_base_mass: [0.0, 0.0]
motor_strength: [1.0, 1.0]
kp_factor: [1.0, 1.0]
kd_factor: [1.0, 1.0]
push_interval_s: 0.0
push_max_vel: 0.0
obs_noise: {}
