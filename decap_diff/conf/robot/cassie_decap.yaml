# @package _global_
# Agility Cassie as DecAP's 12-DoF open chain, menagerie's bodies (decap_diff/robots/cassie.py). Gains, feet, pose
# and spawn height live in the spec. "authors' Cassie" below: marmotlab/decaying_action_priors
# legged_gym/envs/cassie/{cassie_config.py,cassie.py} and the LeggedRobotCfg defaults it inherits; the side-by-side
# comparison is experiments/results/ROBOTS_PREP.md.
# - rewards: the position stage shapes a biped's gait (shaped_biped: the authors' Cassie feet air time 2, single
#   stance 0.25, termination -200, no stand-still term); rewards=paper is the paper's pure Table I stage.
# - randomization: the torque stage (the policy to deploy) trains on what the authors' Cassie randomized (friction,
#   pushes, observation noise), as Go1's does on the authors' Go1 set (there it took Drake falls on flat ground from
#   3/20 to 0/20); the position stage, the collection and the prior-free evaluation use the nominal robot.
#   randomization=none is the paper's pure setting.
defaults:
  - override /rewards: shaped_biped
  - override /randomization: decap_cassie
env:
  robot: cassie_decap
  position_action_scale: 0.5   # the authors' Cassie: control.action_scale = 0.5 for position
  torque_action_scale: 8.0     # the authors' Cassie: 8.0 for torques
  # The authors' Cassie observes 48 terms: base linear velocity (x2) and angular velocity (x0.25) ahead of Go1's 42.
  # We add the angular velocity, which a biped that cannot stand on its PD needs for balance and which is the same
  # in Newton and Drake (and on the robot's IMU). Not the linear velocity: the env's is the base COM's (Newton's free
  # joint), Drake's observation the base origin's (verify/rollout.py), a mismatch of w x r_com (|r_com| 5.8 cm here).
  policy_obs: [base_ang_vel, projected_gravity, commands, joint_pos_rel, joint_vel, last_action]
  commands:
    # Own choice: the authors' ranges are ±0.5 on all three, but their commands follow the imitation file
    # (use_imitation_commands), so those ranges are never sampled; a narrower lateral range for a biped.
    lin_vel_x: [-0.5, 0.5]
    lin_vel_y: [-0.3, 0.3]
    ang_vel_z: [-0.5, 0.5]
    resample_s: 10.0
  shaping:
    swing_height: 0.15  # foot-centre height of a swing [m]; own choice for a 1 m biped (the authors have no such term)
    soft_joint_limit: 0.95  # the authors' Cassie soft_dof_pos_limit (legged_gym's Cassie); Go1's 0.9 elsewhere
    # base_height: 0 = the spec's nominal height (standing_height of the DecAP pose, 0.9205 m); the authors' Cassie
    # has no base-height term and its imitation file (imitation_cassie.csv) is not public.
  imitation_rewards:
    imitation_base_height_l2: -10.0  # the authors' Cassie imitation_height_penalty (and the paper's Table II: 10)
  randomization:
    stages: [torque]
# train.collect: the default imitation grid (±0.5 m/s, ±0.25 m/s lateral, ±0.5 rad/s) lies inside these ranges.
# sim: the defaults fit (64 contacts, 256 constraint rows per world): its 15 capsules give at most 2 contacts each
# against the ground; no armature floor is needed (every joint has its rotor's reflected inertia, 0.012-0.093 kg·m²).
