# @package _global_
# The position-stage shaping of rewards=shaped, set for a biped after the DecAP authors' Cassie rewards
# (marmotlab/decaying_action_priors legged_gym/envs/cassie/cassie_config.py, which are legged_gym's Cassie rewards
# with feet_air_time 5 -> 2): a biped steps one foot at a time, and it cannot stand on its PD gains alone (cassie_decap
# pitches 0.73 rad within 1 s), so falling must cost more than any run of negative per-step rewards.
# `rewards=paper` still drops every shaping term. The torque stage is unchanged.
defaults:
  - shaped
env:
  position_rewards:
    feet_air_time: 2.0         # the authors' Cassie (legged_gym's Cassie: 5.0), 0.5 s threshold as theirs
    feet_half_contact: 0.25    # the authors' Cassie no_fly 0.25: one foot on the ground
    is_terminated: -200.0      # the authors' Cassie termination -200 (x dt: -4 per fall)
    stand_still_l1: 0.0        # the authors' Cassie: 0 (legged_gym's default); standing still is balancing here
