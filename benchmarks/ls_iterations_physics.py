"""Same seed, same actions: trajectories with MuJoCo-Warp ls_iterations 10 vs 20 (CPU, go1, torque actions).

    python benchmarks/ls_iterations_physics.py > benchmarks/ls_iterations_physics_cpu.json
"""

import json

import torch
import warp as wp

torch.set_num_threads(1)
wp.config.log_level = wp.LOG_WARNING
from decap_diff.sim.env import EnvCfg, LeggedEnv  # noqa: E402
from decap_diff.sim.model import SimCfg  # noqa: E402

runs = {}
for ls in (10, 20):
    sim = SimCfg(device="cpu", world_count=8, ls_iterations=ls)
    env = LeggedEnv(EnvCfg(robot="go1", action_mode="torque"), sim, seed=0)
    g = torch.Generator().manual_seed(0)
    h, q = [], []
    for _ in range(200):
        env.step(0.5 * torch.randn(8, 12, generator=g))
        h.append(env.frame.base_height.clone())
        q.append(env.frame.joint_pos.clone())
    runs[ls] = (torch.stack(h), torch.stack(q), env.pop_episode_stats())
(h10, q10, s10), (h20, q20, s20) = runs[10], runs[20]
out = {"device": "cpu", "robot": "go1", "worlds": 8, "steps": 200, "actions": "0.5 x N(0,1) torque, same seed",
       "max_abs_base_height_diff_m": float((h10 - h20).abs().max()),
       "max_abs_joint_pos_diff_rad": float((q10 - q20).abs().max()),
       "mean_abs_joint_pos_diff_rad": float((q10 - q20).abs().mean()),
       "ls_overflow_world_steps": {10: s10["Sim/overflow_ls_iterations"], 20: s20["Sim/overflow_ls_iterations"]}}
print(json.dumps(out, indent=2))
