"""Assemble ``benchmarks/diff_<card>.json`` (the differentiable-physics issue's speed record) from one GPU lease.

    python benchmarks/diff_stages.py --exponential RUN --learnable RUN --bench BENCH.json \
        --json benchmarks/diff_h100.json

``--exponential`` and ``--learnable`` are finished ``decap_diff.train stage=torque`` runs from the same position
policy on the same card (``prior=exponential`` and ``prior=learnable``), ``--bench`` the JSON of ``python -m
decap_diff.bench learnable``. ``update_s`` is the steady seconds per schedule update of the path the learnable run
used: ``tile`` when its ``train.learnable.tile_gemm`` was on (the benchmark times the tile path eagerly), else
graph replay when its ``train.learnable.graph`` was on, else eager; the targets are the issue's.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import yaml

sys.path.insert(0, str(Path(__file__).parent))
from stages import _stage_s, _summary  # noqa: E402  (benchmarks/ is a folder of scripts)

UPDATE_TARGET_S = 0.3  # one 8 x 100 update on an H100/H200
STAGE_RATIO_TARGET = 1.15  # learnable stage / exponential stage


def _torque_stage(run: str) -> tuple[dict, float]:
    summary = _summary(run)
    return summary, _stage_s(summary, "torque", run)


def diff_record(exponential: str, learnable: str, bench: str) -> dict:
    exp_summary, exp_s = _torque_stage(exponential)
    learn_summary, learn_s = _torque_stage(learnable)
    measured = json.loads(Path(bench).read_text())
    devices = {exp_summary.get("device"), learn_summary.get("device"), measured.get("device")}
    if len(devices) != 1:
        raise SystemExit(f"error: the runs and the benchmark ran on different cards: {sorted(map(str, devices))}")
    config = yaml.safe_load((Path(learnable) / "config.yaml").read_text())
    learnable_cfg = config["train"]["learnable"]
    name = ("tile" if learnable_cfg.get("tile_gemm", False) else
            "graph" if learnable_cfg.get("graph", False) else "eager")
    if name not in measured["learnable"]:
        raise SystemExit(f"error: {bench} has no {name!r} timing (a benchmark older than the learnable run's path)")
    path = measured["learnable"][name]
    return {
        "device": devices.pop(), "commit": learn_summary.get("git_commit"),
        "update_s": path["update_s"], "update_path": name,
        "learnable_stage_s": learn_s, "exponential_stage_s": exp_s, "stage_ratio": learn_s / exp_s,
        "targets": {"update_s": UPDATE_TARGET_S, "stage_ratio": STAGE_RATIO_TARGET},
        "met": {"update_s": path["update_s"] <= UPDATE_TARGET_S, "stage_ratio": learn_s / exp_s <= STAGE_RATIO_TARGET},
        "bench": measured["learnable"], "sources": {"exponential": exponential, "learnable": learnable, "bench": bench},
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--exponential", required=True, help="finished prior=exponential torque run")
    parser.add_argument("--learnable", required=True, help="finished prior=learnable torque run, same position policy")
    parser.add_argument("--bench", required=True, help="JSON of python -m decap_diff.bench learnable")
    parser.add_argument("--json", required=True, help="write the record here")
    args = parser.parse_args()
    text = json.dumps(diff_record(args.exponential, args.learnable, args.bench), indent=2)
    Path(args.json).write_text(text + "\n")
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
