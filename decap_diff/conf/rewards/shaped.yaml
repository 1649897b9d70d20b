# @package _global_
# Position-stage shaping on top of the paper's Table I (legged_gym-style; not in the paper): without it the Table I
# position policy walks in a crouched shuffle (experiments/gait_quality). Targets: env.shaping (robot configs).
# `rewards=paper` drops these terms: the paper's pure Table I position stage. The torque stage is unchanged.
env:
  position_rewards:
    base_height_l2: -30.0        # toward the spec's nominal base height (Go1 0.28 m); the authors' height weight
    feet_air_time: 1.0           # legged_gym: (air time - 0.5 s) per touch-down while commanded to move
    feet_air_time_variance: 0.0  # Isaac Lab Spot: each foot's swings and stances as long as the others' (against a
                                 # dragging foot); off until a GPU A/B weighs it
    feet_swing_height_l2: -20.0  # unitree_rl_gym feet_swing_height: swing feet toward env.shaping.swing_height
    feet_clearance_l2: 0.0       # after Isaac Lab's Spot foot clearance: a moving foot below the swing height pays,
                                 # contact or not; at -10 the foot still dragged, at -20 and -50 Go1 stood still
                                 # (experiments/results/go1_h200_clearance_ab)
    joint_pos_limits_l1: -10.0   # legged_gym dof_pos_limits, soft limits at 0.9 of the range
    stand_still_l1: -0.5         # own choice: hold the default pose inside the command dead band
