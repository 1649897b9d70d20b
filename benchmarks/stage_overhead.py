"""Where a stage's wall-clock goes beyond its PPO iterations, from committed run records (no GPU needed).

    python benchmarks/stage_overhead.py [--json FILE]

For each stage: ``wall_s`` from the run's ``summary.json``, the per-iteration times rsl_rl logs
(``Perf/collect_s`` + ``Perf/learn_s``, or ``Perf/collection_time`` + ``Perf/learning_time``) from the curve CSV,
the first iteration apart (it compiles and captures what a fresh machine has not cached) and the rest outside the
loop (env build, PPO build, the final saves).
"""

from __future__ import annotations

import argparse
import csv
import json
import statistics
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "experiments" / "results"
STAGES = [  # (label, summary.json, stage, curve CSV, the conditions)
    ("position, go1_h200_shaped", RESULTS / "go1_h200_shaped/main/summary.json", "position",
     RESULTS / "go1_h200_shaped/curves/decap_position.csv",
     "NVIDIA H200, fresh machine (first stage of the process), rsl update, alone"),
    ("torque, go1_h200_shaped", RESULTS / "go1_h200_shaped/main/summary.json", "torque",
     RESULTS / "go1_h200_shaped/curves/decap_torque.csv",
     "NVIDIA H200, rsl update, three torque stages side by side, resumed once"),
    ("torque, go1_h100_switch", RESULTS / "go1_h100_switch/switch/summary.json", "torque",
     RESULTS / "go1_h100_switch/curves/switch_torque.csv",
     "NVIDIA H100 80GB HBM3, warm machine (collection ran first), rsl update, alone, resumed once"),
]


def _times(row: dict) -> float | None:
    for collect, learn in (("Perf/collect_s", "Perf/learn_s"), ("Perf/collection_time", "Perf/learning_time")):
        if row.get(collect) not in (None, "") and row.get(learn) not in (None, ""):
            return float(row[collect]) + float(row[learn])
    return None


def overhead(summary_path: Path, stage: str, curve_path: Path) -> dict:
    wall = json.loads(summary_path.read_text())["stages"][stage]["wall_s"]
    with open(curve_path, newline="") as f:
        times = [t for t in (_times(r) for r in csv.DictReader(f)) if t is not None]
    return {"wall_s": wall, "iterations": len(times), "first_iteration_s": times[0],
            "median_iteration_s": statistics.median(times[1:]), "first_100_mean_s": statistics.fmean(times[1:101]),
            "last_900_mean_s": statistics.fmean(times[100:]), "iterations_sum_s": sum(times),
            "outside_iterations_s": wall - sum(times)}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--json", default="", help="write the result here")
    args = parser.parse_args()
    rows = {label: {"conditions": cond, **overhead(s, stage, c)} for label, s, stage, c, cond in STAGES}
    text = json.dumps(rows, indent=2)
    print(text)
    if args.json:
        Path(args.json).write_text(text + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
