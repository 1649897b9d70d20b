"""The position-stage A/B of a lease (gpu_lease.sh POSITION_AB=...): each variant's quality card against the gait
issue's thresholds, and the variant to carry on with.

    python experiments/gait_acceptance/pick_variant.py ROOT [--json ROOT/position_ab.json]

Reads ROOT/position_variants.txt (``N OVERRIDES`` per line) and ROOT/pos_N/summary.json (``quality.position``:
the card that ``stage=position`` ends with). A variant passes when its position policy meets every threshold of
:data:`THRESHOLDS`; among those that pass the one whose lowest foot lifts highest is picked. Writes the table
(each variant's overrides, card, failed thresholds) to ``--json`` and prints the picked N, or nothing when none
passes or a card is missing.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

THRESHOLDS = {
    "base_height_m": 0.24,  # the gait issue: base at least 0.24 m (Go1 stands at 0.28 m)
    "foot_clearance_m": 0.04,  # mean swing apex over the feet, at least 4 cm
    "lowest_foot_clearance_m": 0.03,  # no dragging foot (2026-12-24: the front-right foot lifted 3-13 mm)
    "vx_error_mps": 0.1,  # |v_x - command| at most 0.1 m/s
    "falls_per_world": 0.0,
}
"""Thresholds of a position policy's quality card for Go1 (issue "A Go1 gait worth deploying"): minima, except
the velocity error and the falls (maxima)."""
MAXIMA = ("vx_error_mps", "falls_per_world")


def failed_thresholds(card: dict | None) -> list[str]:
    """The thresholds a card misses (all of them for a missing card or one without a gait)."""
    if not card:
        return list(THRESHOLDS)
    figures = {**card, "vx_error_mps": abs(card["vx_mps"] - card["cmd_vx_mps"])}
    failed = []
    for name, bound in THRESHOLDS.items():
        value = figures.get(name)
        if value is None or (value > bound if name in MAXIMA else value < bound):
            failed.append(name)
    return failed


def table(root: Path) -> list[dict]:
    """One row per variant of ROOT/position_variants.txt: its number, overrides, card and failed thresholds."""
    rows = []
    for line in (root / "position_variants.txt").read_text().splitlines():
        number, _, overrides = line.partition(" ")
        summary = root / f"pos_{number}" / "summary.json"
        card = (json.loads(summary.read_text()).get("quality") or {}).get("position") if summary.exists() else None
        rows.append({"variant": int(number), "overrides": overrides, "card": card,
                     "failed": failed_thresholds(card)})
    return rows


def pick(rows: list[dict]) -> int | None:
    """The passing variant whose lowest foot lifts highest, or None."""
    passing = [row for row in rows if not row["failed"]]
    if not passing:
        return None
    return max(passing, key=lambda row: row["card"]["lowest_foot_clearance_m"])["variant"]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("root", type=Path, help="the lease folder (holds position_variants.txt and pos_N/)")
    parser.add_argument("--json", type=Path, help="where to write the table (default ROOT/position_ab.json)")
    args = parser.parse_args(argv)
    rows = table(args.root)
    picked = pick(rows)
    (args.json or args.root / "position_ab.json").write_text(
        json.dumps({"thresholds": THRESHOLDS, "variants": rows, "picked": picked}, indent=2) + "\n")
    for row in rows:
        verdict = "passes" if not row["failed"] else "misses " + ", ".join(row["failed"])
        print(f"pick_variant: {row['variant']} ({row['overrides']}) {verdict}", file=sys.stderr)
    if picked is not None:
        print(picked)
    return 0


if __name__ == "__main__":
    sys.exit(main())
