# @package _global_
# Agility Cassie as DecAP's 12-DoF open chain, menagerie's bodies (decap_diff/robots/cassie.py). Gains, feet, pose
# and spawn height live in the spec.
env:
  robot: cassie_decap
  position_action_scale: 0.5   # legged_gym / DecAP cassie_config.py: control.action_scale = 0.5
  torque_action_scale: 8.0     # DecAP (torque policies)
  commands:
    # Own choice: the paper shows Cassie at one command and legged_gym's defaults (±1) are quadruped figures;
    # a slower, narrower lateral range for a biped.
    lin_vel_x: [-0.5, 0.5]
    lin_vel_y: [-0.3, 0.3]
    ang_vel_z: [-0.5, 0.5]
    resample_s: 10.0
  shaping:
    swing_height: 0.15  # foot-centre height of a swing [m]; own choice for a 1 m biped (not tuned on a GPU yet)
  # rewards: the paper's Table I weights (EnvCfg defaults); the paper uses one table for all three robots.
# train.collect: the default imitation grid (±0.5 m/s, ±0.25 m/s lateral, ±0.5 rad/s) lies inside these ranges.
# sim: the defaults fit (64 contacts, 256 constraint rows per world): its 15 capsules give at most 2 contacts each
# against the ground; no armature floor is needed (every joint has its rotor's reflected inertia, 0.012-0.093 kg·m²).
