stage: all
resume: false
position_policy: ''
imitation: ''
sim:
  device: ''
  world_count: -1
  dt: 0.005
  decimation: 4
  contact_gap: 0.01
  contacts_per_world: 64
  constraints_per_world: 256
  iterations: 10
  ls_iterations: 10
  graph: true
  min_armature: 0.0
env:
  robot: go1
  action_mode: position
  position_action_scale: 0.25
  torque_action_scale: 8.0
  episode_length_s: 20.0
  obs_clip: 100.0
  action_clip: 100.0
  rewards:
    track_lin_vel_xy_exp: 1.0
    track_ang_vel_z_exp: 1.0
    collisions_count: -1.0
    action_rate_l2: -0.01
    flat_orientation_l2: -5.0
    ang_vel_xy_l2: -0.05
    lin_vel_z_l2: -2.0
    joint_torques_l2: -1.0e-05
    joint_motion_l2: -2.5e-07
    feet_slip_l2: -0.04
  position_rewards:
    base_height_l2: -30.0
    feet_air_time: 1.0
    feet_swing_height_l2: -20.0
    joint_pos_limits_l1: -10.0
    stand_still_l1: -0.5
  shaping:
    base_height: 0.0
    swing_height: 0.08
    air_time_s: 0.5
    command_deadband: 0.1
    soft_joint_limit: 0.9
  imitation_rewards:
    imitation_joint_pos_exp: 1.5
    imitation_foot_pos_exp: 1.5
    imitation_foot_height_exp: 1.5
    imitation_base_height_l2: -30.0
  imitation_scale: 1.0
  policy_obs:
  - projected_gravity
  - commands
  - joint_pos_rel
  - joint_vel
  - last_action
  critic_obs:
  - projected_gravity
  - commands
  - joint_pos_rel
  - joint_vel
  - last_action
  - base_lin_vel
  - base_ang_vel
  - base_height
  - foot_contact
  reset_joint_scale:
  - 0.5
  - 1.5
  reset_base_vel: 0.5
  max_tilt: 1.0
  contact_max_dist: 0.0
  blowup_speed: 1000.0
  commands:
    lin_vel_x:
    - -0.5
    - 0.5
    lin_vel_y:
    - -0.5
    - 0.5
    ang_vel_z:
    - -0.5
    - 0.5
    resample_s: 10.0
  terrain:
    kind: flat
    roughness: 0
    size:
    - 20.0
    - 20.0
    cell: 0.1
    seed: 0
    flat_patch: 0.5
    spawn:
    - - 0.0
      - 0.0
  randomization:
    friction:
    - 0.5
    - 1.25
    added_base_mass:
    - -1.0
    - 3.0
    motor_strength:
    - 0.8
    - 1.2
    kp_factor:
    - 0.7
    - 1.3
    kd_factor:
    - 0.5
    - 1.5
    push_interval_s: 5.0
    push_max_vel: 1.2
    obs_noise:
      joint_pos_rel: 0.01
      joint_vel: 1.5
      projected_gravity: 0.05
    stages:
    - torque
prior:
  name: exponential
  gamma: 0.99
  k: 100.0
  start_step: 0
  end_step: 24000
  value: 1.0
  error_threshold: 0.1
  deadline_step: 24000
  final_weight: 0.01
  force_fraction: 0.5
  knot_count: 8
  group_count: 1
  lr: 0.5
  weight_penalty: 0.1
  learnable_init: exponential
train:
  iterations: -1
  seed: 0
  save_interval: -1
  keep_checkpoints: 5
  log_interval: 10
  logger: tensorboard
  wandb_project: decap_diff
  wandb_mode: offline
  eval_steps: 500
  eval_at: []
  quality: true
  exports:
  - onnx
  - torchscript
  - program
  rollout: eager
  ppo:
    num_steps_per_env: 24
    num_learning_epochs: 5
    num_mini_batches: 4
    clip_param: 0.2
    gamma: 0.99
    lam: 0.95
    value_loss_coef: 1.0
    entropy_coef: 0.01
    learning_rate: 0.001
    max_grad_norm: 1.0
    schedule: adaptive
    desired_kl: 0.01
    actor_hidden_dims:
    - 512
    - 256
    - 128
    critic_hidden_dims:
    - 512
    - 256
    - 128
    activation: elu
    init_noise_std: 1.0
    tf32: true
    update: auto
  collect:
    lin_vel_x:
    - -0.5
    - -0.25
    - 0.0
    - 0.25
    - 0.5
    lin_vel_y:
    - -0.25
    - 0.0
    - 0.25
    ang_vel_z:
    - -0.5
    - 0.0
    - 0.5
    steps: 0
    switch_s: 5.0
  learnable:
    interval: 10
    worlds: 8
    horizon_s: 0.05
    dt: 0.0005
    twin:
      contact_ke: 6141.98
      contact_kd: 676.348
      contact_kf: 500.0
      contact_mu: 1.0
      contact_law: pyramid
      contact_impedance:
      - 0.9
      - 0.95
      - 0.001
      - 0.5
      - 2.0
      armature_scale: 1.0
      joint_damping: 0.01
      joint_friction: 0.2
      friction_velocity: 0.18803
      match_training_step: true
    closed_loop: true
    graph: false
    gains: false
    gain_lr: 0.1
    gain_bound: 2.0
    gain_max_step: 0.1
