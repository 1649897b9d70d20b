"""What every deployment report shares: strict JSON and the plain-text table of the aggregates.

The records are :class:`decap_diff.deploy.loop.RolloutRecord` and the aggregates
:func:`decap_diff.metrics.aggregate`, in Newton's ``play`` JSON, Drake's ``report.json`` and ``sim2sim.json`` alike.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from decap_diff.atomic import atomic_write
from decap_diff.metrics import format_outcomes


def json_safe(value: Any) -> Any:
    """NaN/inf -> None and numpy scalars -> Python, so the document is strict JSON."""
    if isinstance(value, Mapping):
        return {str(k): json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [json_safe(v) for v in value]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def write_json(path: str | Path, document: Mapping[str, Any]) -> Path:
    """Write ``document`` as strict JSON (NaN/inf as null), atomically; parent folders are created."""
    path = Path(path)
    with atomic_write(path) as file:
        file.write((json.dumps(json_safe(document), indent=1, allow_nan=False) + "\n").encode())
    return path


def summary_table(aggregates: Sequence[Mapping[str, Any]]) -> str:
    """A plain-text table of :func:`decap_diff.metrics.aggregate` rows, one per controller and level."""
    def fmt(value: Any, digits: int = 3) -> str:
        return "-" if value is None else f"{value:.{digits}f}"

    lines = [f"{'controller':<10} {'level':>5} {'falls':>7} {'survived[s]':>11} {'v err[m/s]':>10} "
             f"{'w err[rad/s]':>12} {'roll RMS':>8} {'pitch RMS':>9} {'|tau|[Nm]':>9} {'max tau':>7}  outcomes"]
    for row in aggregates:
        lines.append(f"{row['controller']:<10} {row['level']:>5} {row['falls']:>3}/{row['rollouts']:<3} "
                     f"{fmt(row['survival_time_mean'], 2):>11} {fmt(row['lin_vel_error_rms_mean']):>10} "
                     f"{fmt(row['yaw_rate_error_rms_mean']):>12} {fmt(row['roll_rms_mean']):>8} "
                     f"{fmt(row['pitch_rms_mean']):>9} {fmt(row['torque_abs_mean_mean'], 2):>9} "
                     f"{fmt(row['torque_max_max'], 1):>7}  {format_outcomes(row)}")
    return "\n".join(lines)
