# @package env.randomization
# What the DecAP authors' hexapod ("Yuna", HEBI Daisy type) trained with (marmotlab/decaying_action_priors,
# legged_gym/envs/yuna/yuna_config.py, class domain_rand): friction U(0.5, 1.25), base mass + U(-1, 3) kg, pushes every
# 15 s of U(-1, 1) m/s. No observation noise (noise.add_noise = False there). Not carried over: Kp/Kd factors and
# motor offsets are configured but yuna.py's _compute_torques never reads them; motor strength and lag are off there.
friction: [0.5, 1.25]
added_base_mass: [-1.0, 3.0]
motor_strength: [1.0, 1.0]
kp_factor: [1.0, 1.0]
kd_factor: [1.0, 1.0]
push_interval_s: 15.0
push_max_vel: 1.0
obs_noise: {}
