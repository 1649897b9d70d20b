"""Turn the TensorBoard logs of training runs into CSV learning curves and a PNG.

    python experiments/tb_curves.py OUT_DIR LABEL=RUN_DIR [LABEL=RUN_DIR ...]

Per run, ``OUT_DIR/<label>_<stage>.csv`` holds one row per PPO iteration and one column per scalar; the PNG
overlays the torque stages: mean episode reward, imitation joint-angle reward, joint RMSE and the prior weight.
"""

from __future__ import annotations

import argparse
import csv
import glob
from collections import defaultdict
from pathlib import Path


def read_scalars(run_dir: Path) -> dict[str, dict[int, dict[str, float]]]:
    """stage -> iteration -> tag -> value, merged over every event file of the run."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    out: dict[str, dict[int, dict[str, float]]] = defaultdict(lambda: defaultdict(dict))
    # tb/<stage>/events.* (one run per stage), or the older tb/events.* with the stage as the tags' first part
    files = [(Path(p).parent.name, p) for p in sorted(glob.glob(str(run_dir / "tb" / "*" / "events.*")))]
    files += [(None, p) for p in sorted(glob.glob(str(run_dir / "tb" / "events.*")))]
    for folder_stage, path in files:
        acc = EventAccumulator(path, size_guidance={"scalars": 0})
        acc.Reload()
        for tag in acc.Tags()["scalars"]:
            stage, name = (folder_stage, tag) if folder_stage else tag.split("/", 1)
            for event in acc.Scalars(tag):
                out[stage][event.step][name] = event.value
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("out_dir", type=Path, help="where the CSVs and torque_stage.png go")
    parser.add_argument("runs", nargs="+", metavar="LABEL=RUN_DIR", help="a run directory (its tb/) and its label")
    args = parser.parse_args(argv)
    runs = {}
    for arg in args.runs:
        label, sep, run_dir = arg.partition("=")
        if not sep or not label or not (Path(run_dir) / "tb").is_dir():
            parser.error(f"{arg!r}: expected LABEL=RUN_DIR with a tb/ folder in RUN_DIR")
        runs[label] = run_dir
    out_dir = args.out_dir
    out_dir.mkdir(parents=True, exist_ok=True)
    curves = {}
    for label, run_dir in runs.items():
        for stage, rows in read_scalars(Path(run_dir)).items():
            keys = sorted({k for row in rows.values() for k in row})
            with open(out_dir / f"{label}_{stage}.csv", "w", newline="") as f:
                writer = csv.writer(f)
                writer.writerow(["iteration", *keys])
                for it in sorted(rows):
                    writer.writerow([it, *[rows[it].get(k, "") for k in keys]])
            curves[(label, stage)] = rows
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = [("Train/mean_reward", "mean episode reward (last 100 episodes)"),
              ("Episode_Reward/imitation_joint_pos_exp", "imitation joint-angle reward / episode"),
              ("Imitation/joint_rmse", "joint RMSE to reference [rad]"), ("Prior/weight", "prior weight w(t)")]
    fig, axes = plt.subplots(1, len(panels), figsize=(5 * len(panels), 3.6))
    for ax, (key, title) in zip(axes, panels, strict=True):
        for (label, stage), rows in curves.items():
            if stage != "torque":
                continue
            # episode figures exist only for iterations in which some episode finished
            episodic = key.startswith("Episode")
            its = [it for it in sorted(rows) if key in rows[it]
                   and (not episodic or rows[it].get("Episode/finished", 1) > 0)]
            ax.plot(its, [rows[it][key] for it in its], label=label)
        ax.set_title(title)
        ax.set_xlabel("PPO iteration")
        if key == "Train/mean_reward":
            ax.set_ylim(-50, 150)  # blown-up worlds (before the guard) produced rewards of -1e16
        if key == "Imitation/joint_rmse":
            ax.set_ylim(0, 0.5)  # blown-up worlds spike it to 1e4
        ax.legend()
    fig.tight_layout()
    fig.savefig(out_dir / "torque_stage.png", dpi=110)
    print(f"wrote {out_dir}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
