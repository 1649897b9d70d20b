# Paper hyperparameters (PPO defaults in conf/schema.py); iterations -1 picks the machine's default.
iterations: -1
