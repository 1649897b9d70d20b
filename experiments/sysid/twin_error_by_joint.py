"""Where the calibrated twin parts from MuJoCo-Warp: joint RMSE and mean error per joint, sysid's held-out states.

    python experiments/sysid/twin_error_by_joint.py robot=go1 [--json FILE]

The robot's calibrated twin (``train.learnable.twin``) and the training simulator from the held-out states of
``decap_diff.sim.sysid`` (16 worlds, seed 1, 0.1 s) at w = 1, 0.1, 0.02: per actuated joint the RMSE and the mean of
twin - MuJoCo [rad] over the horizon and the worlds, beside how far MuJoCo's joints move over the horizon.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

WEIGHTS = (1.0, 0.1, 0.02)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("overrides", nargs="*", help="Hydra overrides, e.g. robot=go1")
    parser.add_argument("--json", default="", help="also write the report here")
    args = parser.parse_args(argv)

    from decap_diff.sim.diff import DiffRollout
    from decap_diff.sim.model import FREE_COORDS
    from decap_diff.sim.sysid import Comparison, calibrated_twin_cfg, cpu_training_sim, emit_report, training_states

    spec, sim = cpu_training_sim(args.overrides)
    twin = DiffRollout(spec, calibrated_twin_cfg(spec.name, 0.1, world_count=16))
    comparison = Comparison(twin, sim, training_states(sim, 1, 0.1))
    start = comparison.scenario.joint_q[:, FREE_COORDS:]
    rows = []
    for weight in WEIGHTS:
        comparison.joint_rmse(weight)  # rolls the twin
        error = twin.joint_angle_trajectory(twin.cfg.loss_every)[1:] - comparison.sim_angles(weight)
        moved = np.sqrt(np.mean((comparison.sim_angles(weight)[-1] - start) ** 2, axis=0))
        joints = [{"joint": joint.name, "rmse_rad": round(float(np.sqrt(np.mean(error[..., j] ** 2))), 5),
                   "mean_error_rad": round(float(np.mean(error[..., j])), 5),
                   "mujoco_moved_rad": round(float(moved[j]), 4)} for j, joint in enumerate(spec.actuated_joints)]
        total = round(float(np.sqrt(np.mean(error ** 2))), 5)
        rows.append({"weight": weight, "joint_rmse_rad": total, "joints": joints})
        print(f"w {weight:g}: joint RMSE {rows[-1]['joint_rmse_rad']:.4f} rad", file=sys.stderr)
        for row in joints:
            print(f"  {row['joint']:20s} RMSE {row['rmse_rad']:.4f}  mean {row['mean_error_rad']:+.4f}  "
                  f"MuJoCo moved {row['mujoco_moved_rad']:.3f}", file=sys.stderr)
    emit_report({"robot": spec.name, "device": "cpu", "rows": rows}, args.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
