"""Why the learnable schedule's gradient is normalised: dL/dw against dL/dw / L(0) over horizons (CPU).

    python experiments/schedules/relative_gradient.py [--out experiments/schedules/results/relative_gradient_cpu.json]

From the same 4 Go1 states (default pose, joints perturbed by U(-0.15, 0.15) rad, seed 0), zero policy torque and the
default pose as the reference, the differentiable rollout (``decap_diff.sim.diff``, Featherstone, dt 0.5 ms) gives the
tracking loss L(w), its gradient dL/dw and the prior-free loss L(0) for horizons 0.05, 0.1 and 0.2 s and weights 1,
0.5 and 0.1. The raw gradient grows tenfold from 0.05 to 0.2 s; the relative one, which the learnable schedule now
receives (``decap_diff.learnable``), stays within a few per cent at w >= 0.5.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", default=str(Path(__file__).parent / "results" / "relative_gradient_cpu.json"))
    args = parser.parse_args()
    import torch
    import warp as wp

    wp.config.log_level = wp.LOG_WARNING
    torch.set_num_threads(1)
    from decap_diff.robots import get_spec
    from decap_diff.sim.diff import DiffCfg, DiffRollout
    from decap_diff.sim.model import initial_joint_q

    spec = get_spec("go1")
    q0 = np.asarray(initial_joint_q(spec), dtype=np.float32)
    worlds = 4
    start = np.tile(q0, (worlds, 1))
    start[:, 7:] += np.random.default_rng(0).uniform(-0.15, 0.15, (worlds, spec.dof_count))
    reference = np.tile(q0[7:], (worlds, 1))
    rows = []
    for horizon in (0.05, 0.1, 0.2):
        rollout = DiffRollout(spec, DiffCfg(device="cpu", world_count=worlds, steps=int(round(horizon / 0.0005))))
        prior_free, _ = rollout.loss_and_grad(start, None, reference, None, 0.0, wrt=())
        for weight in (1.0, 0.5, 0.1):
            loss, grads = rollout.loss_and_grad(start, None, reference, None, weight, wrt=("weight",))
            row = {"horizon_s": horizon, "weight": weight, "loss": loss, "dL_dw": float(grads["weight"][0]),
                   "loss_prior_free": prior_free, "dLrel_dw": float(grads["weight"][0]) / prior_free}
            rows.append(row)
            print(row, flush=True)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"device": "cpu", "robot": "go1", "worlds": worlds, "rows": rows}, indent=2) + "\n")


if __name__ == "__main__":
    main()
