# @package _global_
# The paper's position stage: Table I task rewards only (env.rewards), no shaping terms (env.position_rewards empty).
