"""Reward-scale study (the paper's Fig. 4): joint RMSE for imitation-reward scales, DecAP vs imitation alone.

    python experiments/reward_scales/run.py [--robot go1] [--pack K] [--seeds 3] [--tiny] [extra overrides]

Scales [0.1, 0.5, 1, 5, 10] x the nominal imitation weights (``env.imitation_scale``), each with
``prior=exponential`` and ``prior=none``, sharing one position stage and imitation data set. Writes
``results/reward_scales.csv`` and ``results/reward_scales.png`` (RMSE vs scale, mean and spread over seeds).
"""

from __future__ import annotations

import csv
import statistics
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from common import parser, shared_stage, torque_row, train_all, write_csv, write_results  # noqa: E402

SCALES = (0.1, 0.5, 1.0, 5.0, 10.0)
PRIORS = ("exponential", "none")


def main() -> int:
    p = parser(__doc__.split("\n")[0])
    p.add_argument("--scales", default=",".join(map(str, SCALES)), help="comma-separated imitation-reward scales")
    args = p.parse_args()
    try:
        scales = [float(s) for s in args.scales.split(",") if s]
    except ValueError:
        p.error(f"--scales: expected numbers separated by commas, got {args.scales!r}")
    if not scales or min(scales) <= 0:
        p.error(f"--scales: expected positive scales, got {args.scales!r}")
    out = Path(args.out) if args.out else Path(__file__).parent
    common = [f"robot={args.robot}", *args.extra]
    start = shared_stage(args, out, "shared", common)
    grid = [(scale, prior, seed, out / "runs" / f"{prior}_x{scale}_s{seed}")
            for scale in scales for prior in PRIORS for seed in range(args.seeds)]
    summaries = train_all([(run_dir, [*common, "stage=torque", f"prior={prior}", f"env.imitation_scale={scale}",
                                      f"train.seed={seed}", *start]) for scale, prior, seed, run_dir in grid],
                          args.tiny, args.pack)
    rows = [{"prior": prior, "imitation_scale": scale, "seed": seed, **torque_row(summary)}
            for (scale, prior, seed, _), summary in zip(grid, summaries, strict=True)]
    print(f"wrote {write_results(out, [(s, g[-1]) for s, g in zip(summaries, grid, strict=True)])}")
    write_csv(out / "results" / "reward_scales.csv", rows)
    plot(out / "results" / "reward_scales.csv", out / "results" / "reward_scales.png")
    print(f"wrote {out / 'results'}")
    return 0


def plot(csv_path: Path, png_path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = list(csv.DictReader(open(csv_path)))
    fig, ax = plt.subplots(figsize=(5, 3.6))
    for prior in PRIORS:
        means, spreads = [], []
        for scale in SCALES:
            values = [float(r["joint_rmse"]) for r in rows if r["prior"] == prior
                      and float(r["imitation_scale"]) == scale and r["joint_rmse"] not in ("", "None")]
            means.append(statistics.fmean(values) if values else float("nan"))
            spreads.append(statistics.pstdev(values) if len(values) > 1 else 0.0)
        ax.errorbar(SCALES, means, yerr=spreads, marker="o", capsize=3, label=prior)
    ax.set_xscale("log")
    ax.set_xlabel("imitation reward scale")
    ax.set_ylabel("joint RMSE to reference [rad]")
    ax.legend()
    fig.tight_layout()
    fig.savefig(png_path, dpi=110)


if __name__ == "__main__":
    raise SystemExit(main())
