"""Speed (the paper's wall-clock claim): each stage and the whole pipeline against the original's times.

    python experiments/speed/run.py [--robot go1] [--tiny] [extra overrides]
    python experiments/speed/run.py --summary RUN/summary.json [--bench BENCH.json] [--tag NAME]

The first form runs (or, when finished, reuses) one full pipeline at the machine's default scale in
``runs/<robot>_speed`` and the env benchmark (``python -m decap_diff.bench env``, full env step vs raw physics
measured in the same run) on the same device. The second tabulates a pipeline that already ran. Writes
``results/<tag>_speed.csv`` (per stage: wall-clock, training steps/s, the original's times, speed-ups),
``results/<tag>_bench.json`` (the benchmark, when there is one) and ``results/<tag>_speed.png``.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from common import parser, train, write_csv  # noqa: E402

# Sood et al. 2024, §V: "Training each of the position and torque policies takes about 25 minutes" (4096 agents,
# 1000 iterations, i7-13700KF + RTX 4090); the data collection between them is not timed there.
PAPER_STAGE_S = 25 * 60
# shared/DESIGN.md (performance targets): the original code's Go1 torque stage measured at 11.7 min on an
# RTX 4090 (142 k policy steps/s).
MEASURED_TORQUE_S = 11.7 * 60
ORIGINAL_CARD = "RTX 4090"


def speed_rows(summary: dict) -> list[dict]:
    """One row per stage and one for the pipeline, with the original's figure where the paper gives one."""
    rows = []
    for stage, figures in summary["stages"].items():
        paper = PAPER_STAGE_S if stage in ("position", "torque") else None
        measured = MEASURED_TORQUE_S if stage == "torque" else None
        wall = figures["wall_s"]
        rows.append({"stage": stage, "wall_s": round(wall, 1), "fps": round(figures["fps"]) if "fps" in figures else "",
                     "paper_s": paper or "", "speedup_vs_paper": round(paper / wall, 2) if paper else "",
                     "original_measured_s": measured or "",
                     "speedup_vs_measured": round(measured / wall, 2) if measured else "",
                     "device": summary.get("device"), "worlds": summary.get("world_count"),
                     "iterations": figures.get("iterations", "")})
    paper_total = PAPER_STAGE_S * sum(r["paper_s"] != "" for r in rows)
    total = summary["wall_s_total"]
    rows.append({"stage": "pipeline", "wall_s": round(total, 1), "fps": "", "paper_s": paper_total,
                 "speedup_vs_paper": round(paper_total / total, 2), "original_measured_s": "",
                 "speedup_vs_measured": "", "device": summary.get("device"), "worlds": summary.get("world_count"),
                 "iterations": summary.get("iterations_per_stage")})
    return rows


def run_bench(robot: str, out: Path, tiny: bool) -> Path:
    cmd = [sys.executable, "-m", "decap_diff.bench", "env", "--robot", robot, "--action-mode", "decap_torque",
           "--json", str(out)]
    if tiny:
        cmd += ["--worlds", "2", "--steps", "5"]
    print("run:", " ".join(cmd[1:]), flush=True)
    subprocess.run(cmd, check=True)
    return out


def plot(rows: list[dict], path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    timed = [r for r in rows if r["paper_s"] != ""]
    fig, ax = plt.subplots(figsize=(7, 3.8))
    x = range(len(timed))
    ax.bar([i - 0.27 for i in x], [r["wall_s"] / 60 for r in timed], width=0.27,
           label=f"this library ({rows[0]['device']})")
    ax.bar(list(x), [r["original_measured_s"] / 60 if r["original_measured_s"] != "" else 0 for r in timed],
           width=0.27, label=f"original code, measured ({ORIGINAL_CARD})")
    ax.bar([i + 0.27 for i in x], [r["paper_s"] / 60 for r in timed], width=0.27, label=f"paper ({ORIGINAL_CARD})")
    ax.set_xticks(list(x), [r["stage"] for r in timed])
    ax.set_ylabel("wall-clock [min]")
    ax.set_title(title)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main() -> int:
    p = parser(__doc__.split("\n")[0], several=False)
    p.add_argument("--summary", help="tabulate this finished run's summary.json instead of training")
    p.add_argument("--bench", help="with --summary: the env benchmark JSON measured on the same card")
    p.add_argument("--tag", help="result file prefix (default: the robot)")
    args = p.parse_args()
    out = Path(args.out) if args.out else Path(__file__).parent
    results = out / "results"
    results.mkdir(parents=True, exist_ok=True)
    tag = args.tag or args.robot
    if args.summary:
        summary = json.loads(Path(args.summary).read_text())
        bench = Path(args.bench) if args.bench else None
    else:
        summary = train(out / "runs" / f"{args.robot}_speed", [f"robot={args.robot}", *args.extra], args.tiny)
        bench = run_bench(args.robot, results / f"{tag}_bench.json", args.tiny)
    rows = speed_rows(summary)
    if bench is not None:
        figures = json.loads(bench.read_text())
        if bench.resolve() != (results / f"{tag}_bench.json").resolve():
            shutil.copyfile(bench, results / f"{tag}_bench.json")
        if figures.get("device") != summary.get("device"):
            print(f"note: benchmark on {figures.get('device')}, training on {summary.get('device')}")
        for row in rows:
            row.update(env_steps_per_s=round(figures["policy_steps_per_s"]),
                       raw_physics_steps_per_s=round(figures["raw_policy_steps_per_s"]),
                       env_to_physics=round(figures["ratio"], 3))
    write_csv(results / f"{tag}_speed.csv", rows)
    plot(rows, results / f"{tag}_speed.png", f"{summary['robot']}: {summary['world_count']} worlds x "
         f"{summary['iterations_per_stage']} iterations per stage")
    for row in rows:
        print(row)
    print(f"wrote {results}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
