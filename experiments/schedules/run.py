"""Schedule ablation: exponential vs linear vs adaptive vs learnable (with or without learned gains) vs none, Go1.

    python experiments/schedules/run.py [--robot go1] [--pack K] [--seeds 3] [--tiny] [extra overrides]

Every (schedule, seed) run shares one position stage and one imitation data set (trained once, in
``runs/shared``), so the torque stages differ only in the prior schedule. Writes ``results/schedules.csv`` (one
row per run: reward, imitation reward, joint RMSE, final w, the first iteration with w < 0.1, and the prior-free
evaluation) and ``results/schedules.png``.
"""

from __future__ import annotations

import csv
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from common import parser, shared_stage, torque_row, train_all, write_csv, write_results  # noqa: E402

SCHEDULES = ("exponential", "linear", "adaptive", "learnable", "learnable_gains", "none")
ARMS = {"learnable_gains": ["prior=learnable", "train.learnable.gains=true"]}
"""Overrides of the arms that are not a plain ``prior=<schedule>``: the learnable schedule that learns the prior's
gains too (``decap_diff.priors.gains``)."""


def first_below(run_dir: Path, threshold: float = 0.1) -> int | None:
    """First torque-stage iteration whose logged prior weight is below ``threshold``."""
    from tb_curves import read_scalars

    rows = read_scalars(run_dir).get("torque", {})
    for it in sorted(rows):
        if rows[it].get("Prior/weight", 1.0) < threshold:
            return it
    return None


def main() -> int:
    p = parser(__doc__.split("\n")[0])
    p.add_argument("--schedules", default=",".join(SCHEDULES), help="comma-separated subset of the schedules")
    args = p.parse_args()
    chosen = [s for s in args.schedules.split(",") if s]
    if not chosen or set(chosen) - set(SCHEDULES):
        p.error(f"--schedules: choose from {', '.join(SCHEDULES)}, got {args.schedules!r}")
    out = Path(args.out) if args.out else Path(__file__).parent
    common = [f"robot={args.robot}", *args.extra]
    start = shared_stage(args, out, "shared", common)
    grid = [(schedule, seed, out / "runs" / f"{schedule}_s{seed}") for schedule in chosen for seed in range(args.seeds)]
    summaries = train_all([(run_dir, [*common, "stage=torque", *ARMS.get(schedule, [f"prior={schedule}"]),
                                       f"train.seed={seed}", *start])
                           for schedule, seed, run_dir in grid], args.tiny, args.pack)
    rows = [{"schedule": schedule, "seed": seed, **torque_row(summary),
             "first_iteration_w_below_0.1": first_below(run_dir)}
            for (schedule, seed, run_dir), summary in zip(grid, summaries, strict=True)]
    print(f"wrote {write_results(out, [(s, g[-1]) for s, g in zip(summaries, grid, strict=True)])}")
    write_csv(out / "results" / "schedules.csv", rows)
    plot(out / "results" / "schedules.csv", out / "results" / "schedules.png")
    print(f"wrote {out / 'results'}")
    return 0


def plot(csv_path: Path, png_path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = list(csv.DictReader(open(csv_path)))
    metrics = ("joint_rmse", "imitation_joint_reward", "eval_joint_rmse", "eval_falls_per_world")
    fig, axes = plt.subplots(1, len(metrics), figsize=(4 * len(metrics), 3.4))
    for ax, metric in zip(axes, metrics, strict=True):
        for i, schedule in enumerate(SCHEDULES):
            values = [float(r[metric]) for r in rows if r["schedule"] == schedule and r[metric] not in ("", "None")]
            ax.scatter([i] * len(values), values)
        ax.set_xticks(range(len(SCHEDULES)), SCHEDULES)
        ax.set_title(metric)
    fig.tight_layout()
    fig.savefig(png_path, dpi=110)


if __name__ == "__main__":
    raise SystemExit(main())
