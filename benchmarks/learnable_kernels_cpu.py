"""Where a learnable-schedule update's time goes, kernel by kernel, on the CPU (go1, 8 twin worlds, 100 steps).

On the CPU a Warp launch returns when its kernel has run, so timing each launch times its kernel. A kernel launched
with one thread per world (``dim`` 8) runs those threads one after another here and side by side on a GPU, so
``s_per_thread`` (seconds per call / dim) is the serial work that a GPU thread has to do alone; where it is large,
a GPU with a few worlds waits on it, and graph replay cannot help (``bench learnable``, benchmarks/README.md).

    python benchmarks/learnable_kernels_cpu.py --json benchmarks/learnable_kernels_cpu.json
"""

from __future__ import annotations

import argparse
import json
import time
from collections import defaultdict
from dataclasses import replace

import numpy as np


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--worlds", type=int, default=8, help="worlds of the differentiable rollout")
    parser.add_argument("--top", type=int, default=12)
    parser.add_argument("--json", default="")
    args = parser.parse_args()

    import torch
    import warp as wp
    import warp._src.context as warp_context

    torch.set_num_threads(1)
    wp.config.log_level = wp.LOG_WARNING
    from decap_diff.conf.schema import LearnableUpdateCfg, PPOCfg
    from decap_diff.imitation import standing_reference
    from decap_diff.learnable import ScheduleUpdater
    from decap_diff.policies.ppo import build_ppo
    from decap_diff.priors import LearnableSchedule
    from decap_diff.robots import get_spec
    from decap_diff.sim.env import EnvCfg, LeggedEnv
    from decap_diff.sim.model import SimCfg

    sim = SimCfg(device="cpu", world_count=args.worlds)
    reference = standing_reference(get_spec("go1"), 1000, sim.control_dt)
    env = LeggedEnv(replace(EnvCfg(robot="go1"), action_mode="decap_torque"), sim, reference=reference,
                    schedule=LearnableSchedule())
    actor = build_ppo(env, PPOCfg(), seed=0).actor
    updater = ScheduleUpdater(env, LearnableUpdateCfg(worlds=args.worlds), seed=0)
    schedule = LearnableSchedule()
    updater.update(actor, schedule)  # compiles and loads every kernel

    launch = warp_context.launch
    per_kernel: dict[tuple, list] = defaultdict(lambda: [0, 0.0])

    def timed(kernel, dim=None, *rest, **options):
        start = time.perf_counter()
        out = launch(kernel, dim, *rest, **options)
        threads = int(np.prod(dim)) if dim is not None else 1
        entry = per_kernel[(getattr(kernel, "key", str(kernel)), threads, bool(options.get("adjoint", False)))]
        entry[0] += 1
        entry[1] += time.perf_counter() - start
        return out

    warp_context.launch = wp.launch = timed
    try:
        start = time.perf_counter()
        updater.update(actor, schedule)
        update_s = time.perf_counter() - start
    finally:
        warp_context.launch = wp.launch = launch
    rows = sorted(([name, threads, "adjoint" if adjoint else "forward", calls, seconds]
                   for (name, threads, adjoint), (calls, seconds) in per_kernel.items()), key=lambda r: -r[4])
    top = [{"kernel": name, "dim": threads, "pass": kind, "calls": calls, "s": seconds,
            "s_per_thread": seconds / calls / threads} for name, threads, kind, calls, seconds in rows[:args.top]]
    out = {"device": "cpu", "robot": "go1", "worlds": args.worlds, "physics_steps": updater.rollout.cfg.steps,
           "update_s": update_s, "launch_s": sum(r[4] for r in rows), "launches": sum(r[3] for r in rows),
           "top": top}
    text = json.dumps(out, indent=2)
    if args.json:
        with open(args.json, "w") as file:
            file.write(text + "\n")
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
