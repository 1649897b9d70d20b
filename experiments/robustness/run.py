"""Robustness (the paper's hardware claim, tested sim-to-sim): the Drake report for each bundle over rising roughness.

    python experiments/robustness/run.py LABEL=POLICY [LABEL=POLICY ...] [--out DIR] [-- drake_rollout options]

For each bundle, ``verify/drake_rollout.py POLICY --out results/<label>`` (every controller the bundle supports:
position policy, torque policy alone, position-assisted torque policy; seeded boards at levels 0, 1, 2 and 10
seeds unless options after ``--`` say otherwise); a bundle whose ``results/<label>/report.json`` exists is not run
again. Then ``results/robustness.csv`` (per bundle, controller and level: fall rate, survival, distance, tracking
error, base height) and ``results/robustness.png`` (fall rate vs roughness per controller).
"""

from __future__ import annotations

import argparse
import csv
import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
COLUMNS = ("rollouts", "falls", "fall_rate", "survival_time_mean", "distance_mean", "lin_vel_error_rms_mean",
           "yaw_rate_error_rms_mean", "base_height_mean_mean")


def main() -> int:
    argv = sys.argv[1:]
    extra = argv[argv.index("--") + 1:] if "--" in argv else []
    argv = argv[:argv.index("--")] if "--" in argv else argv
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("policies", nargs="+", help="LABEL=POLICY (a policy.pt bundle)")
    p.add_argument("--out", default="", help="experiment directory (default: next to run.py)")
    args = p.parse_args(argv)
    results = (Path(args.out) if args.out else Path(__file__).parent) / "results"
    rows = []
    for item in args.policies:
        label, sep, policy = item.partition("=")
        if not sep or not label or not policy:
            p.error(f"expected LABEL=POLICY, got {item!r}")
        report = results / label / "report.json"
        if report.exists():
            print(f"skip {label} ({report} exists)", flush=True)
        else:
            cmd = [sys.executable, str(ROOT / "verify" / "drake_rollout.py"), policy, "--out", str(report.parent),
                   *extra]
            print("run:", " ".join(cmd[1:]), flush=True)
            subprocess.run(cmd, check=True)
        for aggregate in json.loads(report.read_text())["aggregates"]:
            rows.append({"policy": label, "controller": aggregate["controller"], "level": aggregate["level"],
                         **{key: aggregate.get(key) for key in COLUMNS}})
    with open(results / "robustness.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    plot(rows, results / "robustness.png")
    for row in rows:
        print(row)
    print(f"wrote {results}")
    return 0


def plot(rows: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    for key, ax, title in (("fall_rate", axes[0], "fall rate"), ("distance_mean", axes[1], "distance in 10 s [m]")):
        for label, controller in dict.fromkeys((r["policy"], r["controller"]) for r in rows):
            points = sorted((r["level"], r[key]) for r in rows if (r["policy"], r["controller"]) == (label, controller))
            ax.plot(*zip(*points, strict=True), marker="o", label=f"{label}: {controller}")
        ax.set_xlabel("roughness level (0 = flat)")
        ax.set_title(title)
    axes[0].set_ylim(-0.05, 1.05)
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    raise SystemExit(main())
