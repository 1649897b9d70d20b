# The paper: w = gamma^(t / k), t in global policy steps (24 per PPO iteration).
name: exponential
gamma: 0.99
k: 100.0
