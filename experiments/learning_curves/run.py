"""Learning curves (the paper's Fig. 3 claim): DecAP + imitation vs imitation alone, identical rewards.

    python experiments/learning_curves/run.py [--robot go1] [--pack K] [--seeds 3] [--eval-at 800] [--tiny] [extra]

One shared position stage and imitation data set per robot (``runs/<robot>_shared``), then torque stages with
``prior=exponential`` and ``prior=none`` for every seed. Writes ``results/<robot>_curves.csv`` (per method and
iteration: mean and standard deviation over seeds of the episode reward, the imitation joint-angle reward and the
joint RMSE, plus w(t)), ``results/<robot>_final.csv`` (per run: the final figures, the imitation-angle reward at
the end among them) and ``results/<robot>_curves.png`` (reward vs iteration, w(t) on a second axis). Every torque
stage also runs the prior-free evaluation after iteration ``--eval-at`` (the paper: the prior is negligible by
about 800), beside the one at its end; ``results/<card>/results.json`` lists both per run.
"""

from __future__ import annotations

import statistics
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from common import parser, shared_stage, torque_row, train_all, write_csv, write_results  # noqa: E402
from tb_curves import read_scalars  # noqa: E402

METHODS = {"decap": "exponential", "imitation_only": "none"}
CURVES = ("Train/mean_reward", "Episode_Reward/imitation_joint_pos_exp", "Imitation/joint_rmse")


def main() -> int:
    p = parser(__doc__.split("\n")[0])
    p.add_argument("--eval-at", type=int, default=800, help="torque iteration of the extra prior-free evaluation")
    args = p.parse_args()
    out = Path(args.out) if args.out else Path(__file__).parent
    common = [f"robot={args.robot}", *args.extra]
    start = shared_stage(args, out, f"{args.robot}_shared", common)
    grid = [(method, prior, seed, out / "runs" / f"{args.robot}_{method}_s{seed}")
            for method, prior in METHODS.items() for seed in range(args.seeds)]
    summaries = train_all([(run_dir, [*common, "stage=torque", f"prior={prior}", f"train.seed={seed}",
                                      f"train.eval_at=[{args.eval_at}]", *start])
                           for _, prior, seed, run_dir in grid], args.tiny, args.pack)
    finals = [{"method": method, "seed": seed, **torque_row(summary)}
              for (method, _, seed, _), summary in zip(grid, summaries, strict=True)]
    curves = {(method, seed): read_scalars(run_dir).get("torque", {}) for method, _, seed, run_dir in grid}
    rows = []
    for method in METHODS:
        runs = [curves[(m, s)] for (m, s) in curves if m == method]
        for it in sorted(set().union(*[set(r) for r in runs])):
            row = {"method": method, "iteration": it}
            for key in CURVES:
                # episode figures exist only where an episode finished in that iteration
                values = [r[it][key] for r in runs if it in r and key in r[it]
                          and (not key.startswith("Episode") or r[it].get("Episode/finished", 1) > 0)]
                row[f"{key}_mean"] = statistics.fmean(values) if values else ""
                row[f"{key}_std"] = statistics.pstdev(values) if len(values) > 1 else ""
            row["prior_weight"] = next((r[it]["Prior/weight"] for r in runs if it in r and "Prior/weight" in r[it]),
                                       "")
            rows.append(row)
    print(f"wrote {write_results(out, [(s, g[-1]) for s, g in zip(summaries, grid, strict=True)])}")
    results = out / "results"
    write_csv(results / f"{args.robot}_curves.csv", rows)
    write_csv(results / f"{args.robot}_final.csv", finals)
    plot(rows, results / f"{args.robot}_curves.png", args.robot)
    print(f"wrote {results}")
    return 0


def plot(rows: list[dict], path: Path, robot: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))
    for ax, key, title in ((axes[0], CURVES[0], "mean episode reward"),
                           (axes[1], CURVES[1], "imitation joint-angle reward / episode")):
        for method in METHODS:
            pts = [(r["iteration"], r[f"{key}_mean"], r[f"{key}_std"] or 0.0) for r in rows
                   if r["method"] == method and r[f"{key}_mean"] != ""]
            if not pts:
                continue
            its, mean, std = zip(*pts, strict=True)
            ax.plot(its, mean, label=method)
            ax.fill_between(its, [m - s for m, s in zip(mean, std, strict=True)],
                            [m + s for m, s in zip(mean, std, strict=True)], alpha=0.25)
        ax.set_xlabel("PPO iteration")
        ax.set_title(f"{robot}: {title}")
        ax.legend(loc="lower right")
    w = [(r["iteration"], r["prior_weight"]) for r in rows if r["method"] == "decap" and r["prior_weight"] != ""]
    if w:
        twin = axes[0].twinx()
        twin.plot(*zip(*w, strict=True), color="gray", linestyle="--")
        twin.set_ylabel("prior weight w(t)")
        twin.set_ylim(0, 1.05)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


if __name__ == "__main__":
    raise SystemExit(main())
