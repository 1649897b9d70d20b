"""Tabulate full-stage wall-clocks into ``benchmarks/stages_<card>.json`` (the speed issue's record).

    python benchmarks/stages.py --main RUN [--learnable RUN] [--packed PACKED.json] --json benchmarks/stages_h100.json

``RUN`` is a finished ``decap_diff.train`` run directory (4096 worlds x 24 steps x 1000 iterations per stage):
``--main`` gives the position and the exponential torque stage, ``--learnable`` a ``prior=learnable`` torque stage,
``--packed`` the JSON of ``python -m decap_diff.bench packed``. Stage wall-clocks are ``summary.json``'s, which sum
the segments of a resumed stage (its setup included).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def _summary(run: str) -> dict:
    path = Path(run) / "summary.json"
    if not path.exists():
        raise SystemExit(f"error: {path}: no summary (not a finished run)")
    return json.loads(path.read_text())


def _stage_s(summary: dict, stage: str, run: str) -> float:
    record = summary.get("stages", {}).get(stage)
    if record is None or record.get("iterations") != 1000 or summary.get("world_count") != 4096:
        raise SystemExit(f"error: {run}: no full {stage} stage (4096 worlds x 1000 iterations) in its summary")
    return record["wall_s"]


def stages(main: str, learnable: str = "", packed: str = "") -> dict:
    summary = _summary(main)
    result = {"device": summary.get("device"), "commit": summary.get("git_commit"),
              "position_stage_s": _stage_s(summary, "position", main),
              "torque_stage_s": _stage_s(summary, "torque", main), "learnable_stage_s": None,
              "packed_runs": None, "packed_s": None, "single_s": None, "sources": {"main": main}}
    if learnable:
        other = _summary(learnable)
        result["learnable_stage_s"] = _stage_s(other, "torque", learnable)
        result["sources"]["learnable"] = learnable
    if packed:
        bench = json.loads(Path(packed).read_text())
        result.update({k: bench[k] for k in ("packed_runs", "packed_s", "single_s")})
        result["packed_overrides"] = bench.get("overrides")
        result["sources"]["packed"] = packed
        if bench.get("device") != result["device"]:
            raise SystemExit(f"error: {packed} ran on {bench.get('device')}, {main} on {result['device']}")
    return result


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--main", required=True, help="finished run: position + exponential torque stage")
    parser.add_argument("--learnable", default="", help="finished prior=learnable run")
    parser.add_argument("--packed", default="", help="JSON of python -m decap_diff.bench packed")
    parser.add_argument("--json", required=True, help="write the table here")
    args = parser.parse_args()
    result = stages(args.main, args.learnable, args.packed)
    text = json.dumps(result, indent=2)
    print(text)
    Path(args.json).write_text(text + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
