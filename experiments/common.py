"""Shared machinery of the experiment runners: resumable training runs and their summaries.

Each run is one ``python -m decap_diff.train`` subprocess in its own directory under the experiment's
``runs/`` (``decap_diff.sweep``: ``--pack K`` runs K at once); a run whose ``summary.json`` records its finished
last stage is skipped, so an experiment can be spread over several separate GPU sessions. ``--tiny`` shrinks
every run to a CPU smoke test.
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the repository, for a run from anywhere

TINY = ["sim.world_count=2", "train.iterations=2", "train.collect.steps=10", "train.eval_steps=5",
        "train.ppo.num_steps_per_env=4", "train.learnable.worlds=2", "train.learnable.interval=1",
        "train.quality=false", "train.exports=[]"]  # the runners read neither the quality cards nor the exports


def parser(description: str, several: bool = True) -> argparse.ArgumentParser:
    """The runners' shared options; ``several=False`` for a runner that trains one run (no seeds, sharing, packing)."""
    p = argparse.ArgumentParser(description=description)
    p.add_argument("--out", default="", help="experiment directory (default: next to run.py)")
    p.add_argument("--robot", default="go1")
    p.add_argument("--tiny", action="store_true", help="CPU smoke test: 2 worlds, 2 iterations per stage")
    if several:
        p.add_argument("--seeds", type=int, default=3)
        p.add_argument("--shared", default="", help="start every torque stage from this finished run's position "
                       "stage and imitation data (default: train one under runs/)")
        p.add_argument("--pack", type=int, default=1, help="training runs at once on the one machine "
                       "(decap_diff.sweep)")
    p.add_argument("extra", nargs="*", help="extra Hydra overrides for every run")
    return p


def train_all(runs: list[tuple[Path, list[str]]], tiny: bool, pack: int = 1) -> list[dict]:
    """Run (or resume, or skip) training runs, ``pack`` at once (``decap_diff.sweep``); their summaries in order.

    Each run is given as its folder and its overrides; its log is ``<run_dir>/train.log``.
    """
    from decap_diff.sweep import Job, run

    jobs = [Job(run_dir, [*overrides, *(TINY if tiny else [])]) for run_dir, overrides in runs]
    run(jobs, pack)
    return [job.summary() for job in jobs]


def train(run_dir: Path, overrides: list[str], tiny: bool) -> dict:
    """Run (or resume, or skip) one training run; returns its summary."""
    return train_all([(run_dir, overrides)], tiny)[0]


def shared_stage(args: argparse.Namespace, out: Path, name: str, common: list[str]) -> list[str]:
    """Overrides that start a torque stage from the shared position stage and imitation data set.

    The shared run is ``--shared`` (any finished pipeline run, e.g. another experiment's) or one trained (or
    resumed) here in ``out/runs/<name>``.
    """
    if args.shared:
        shared = Path(args.shared)
        missing = [f for f in ("imitation.npz", "position/checkpoint.pt") if not (shared / f).exists()]
        if missing:
            raise SystemExit(f"error: --shared {shared}: missing {', '.join(missing)} (a finished pipeline run)")
    else:
        shared = out / "runs" / name
        train(shared, [*common, "prior=exponential"], args.tiny)
    return [f"imitation={shared / 'imitation.npz'}", f"position_policy={shared / 'position' / 'checkpoint.pt'}"]


def torque_row(summary: dict) -> dict:
    """The torque-stage figures every experiment tabulates."""
    torque = summary["stages"]["torque"]
    stats = torque.get("final_stats", {})
    evaluation = torque.get("eval_without_prior", {})
    return {
        "mean_reward": torque.get("mean_reward"),
        "imitation_joint_reward": stats.get("Episode_Reward/imitation_joint_pos_exp"),
        "joint_rmse": torque.get("imitation_joint_rmse"),
        "final_prior_weight": torque.get("final_prior_weight"),
        "eval_falls_per_world": evaluation.get("falls_per_world"),
        "eval_joint_rmse": evaluation.get("joint_rmse"),
        "torque_wall_s": torque.get("wall_s"),
        "device": summary.get("device"),
    }


def card(device: str) -> str:
    """A short folder name for a device: ``"NVIDIA H100 80GB HBM3"`` -> ``"h100"``, ``"cpu"`` -> ``"cpu"``."""
    import re

    text = device.lower()
    match = re.search(r"\b(h100|h200|a100|a6000|l40s?|rtx ?\d{4}|\d{4})\b", text)
    return (match.group(1) if match else re.sub(r"[^a-z0-9]+", "_", text).strip("_") or "unknown").replace(" ", "")


def paper_row(summary: dict, run_dir: Path) -> dict:
    """One run as the claims' ``results.json`` lists it (the torque stage; its settings from the run's config)."""
    import yaml

    config = yaml.safe_load((run_dir / "config.yaml").read_text())
    row = torque_row(summary)
    torque = summary["stages"]["torque"]
    return {"prior": config["prior"]["name"], "learned_gains": bool(config["train"]["learnable"].get("gains", False)),
            "seed": config["train"]["seed"],
            "imitation_scale": config["env"]["imitation_scale"], "world_count": summary.get("world_count"),
            "iterations": torque.get("iterations"), "imitation_joint_reward_final": row["imitation_joint_reward"],
            "joint_rmse_final": row["joint_rmse"], "prior_free_falls_per_world": row["eval_falls_per_world"],
            "prior_free_at": torque.get("eval_without_prior_at", {}),  # train.eval_at's evaluations
            "wall_s": row["torque_wall_s"], "run": str(run_dir)}


def write_results(out: Path, runs: list[tuple[dict, Path]]) -> Path:
    """``out/results/<card>/results.json``: the device, the commit and one :func:`paper_row` per (summary, run)."""
    summaries = [summary for summary, _ in runs]
    devices = sorted({s.get("device", "unknown") for s in summaries})
    commits = sorted({s.get("git_commit", "unknown") for s in summaries})
    path = out / "results" / card(devices[0]) / "results.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    result = {"device": devices[0] if len(devices) == 1 else devices,
              "commit": commits[0] if len(commits) == 1 else commits,
              "runs": [paper_row(summary, run_dir) for summary, run_dir in runs]}
    path.write_text(json.dumps(result, indent=2) + "\n")
    return path


def write_csv(path: Path, rows: list[dict]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    keys = list(dict.fromkeys(k for row in rows for k in row))
    with open(path, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=keys)
        writer.writeheader()
        writer.writerows(rows)
