"""Evaluation-rollout metrics with one definition for every simulator: falls, tracking, attitude, torque.

The Drake verification (``verify/rollout.py``) and the Newton player (``decap_diff.play``) both sample a rollout
once per control period (at its end) into :class:`RolloutSamples`, decide falls with :func:`fall_reason`, reduce
the samples with :func:`rollout_metrics` and combine rollouts with :func:`aggregate`, so their figures compare
one to one. NumPy only: Drake-side code imports this without Warp.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np


def collapse_height(spec: Any) -> float:
    """Default fall threshold on the base height above the ground [m]: the height at which the level base's
    collision shapes reach the ground (Go1: the trunk box's half height, 0.057 m).

    Why geometry and not a share of the stance height: the trained env ends an episode on termination-link
    contact and tilt only, never on height, so a policy may learn to walk with its base low; the ``go1_decap`` H100
    position policy walks upright with the base at 0.08-0.12 m, and a threshold of 0.4 x its spawn height
    (0.136 m) called all its rollouts falls in Newton and Drake alike. Below this height the base lies on the
    ground whatever the gait; how low a gait runs is reported (``base_height_mean``, ``base_height_min``).

    Args:
        spec: A :class:`decap_diff.robots.spec.RobotSpec` (its base link's collision shapes).

    Returns:
        The depth of the base's lowest collision point below the base origin, >= 0; 0 (no height test) for a base
        without collision shapes.
    """
    depth = 0.0
    for shape in spec.link(spec.base).shapes:
        z, size = float(shape.pos[2]), [float(v) for v in shape.size]
        if shape.kind == "box":
            half = size[2] / 2.0
        elif shape.kind == "sphere":
            half = size[0]
        elif shape.kind in ("capsule", "cylinder"):
            radius, length = size[0], size[1]
            along = length / 2.0 + (radius if shape.kind == "capsule" else 0.0)
            half = along if shape.axis == "z" else radius
        else:
            raise ValueError(f"{spec.name}: unknown shape kind {shape.kind!r} on base link {spec.base!r}")
        depth = max(depth, half - z)
    return depth


AGGREGATE_FIELDS: dict[str, tuple[str, str]] = {
    "lin_vel_error_rms": ("mean", "m/s"),
    "yaw_rate_error_rms": ("mean", "rad/s"),
    "roll_rms": ("mean", "rad"),
    "pitch_rms": ("mean", "rad"),
    "roll_max": ("max", "rad"),
    "pitch_max": ("max", "rad"),
    "torque_abs_mean": ("mean", "N·m"),
    "torque_rms": ("mean", "N·m"),
    "torque_max": ("max", "N·m"),
    "torque_limit_fraction": ("mean", "share"),
    "power_mean": ("mean", "W"),
    "survival_time": ("mean", "s"),
    "distance": ("mean", "m"),
    "base_height_mean": ("mean", "m"),
    "base_height_min": ("min", "m"),
}
"""Rollout metric -> (how seeds are combined, unit) in the aggregates (``<metric>_<how>``)."""


@dataclass
class RolloutSamples:
    """Per-control-period samples of one rollout, taken at the end of each period, up to a fall.

    Every field is a list (one entry per sample) or an array with the samples along axis 0.

    Attributes:
        time: Simulation time [s].
        rpy: Base roll, pitch, yaw [rad] (R_WB = Rz(yaw) Ry(pitch) Rx(roll)), each (3,).
        lin_vel: Base origin linear velocity in the base frame [m/s], each (3,).
        ang_vel: Base angular velocity in the base frame [rad/s], each (3,).
        command: The command (v_x [m/s], v_y [m/s], ω_z [rad/s]) applied over the period, each (3,).
        torque: Applied joint torques (feed-forward plus PD, clamped) [N·m], each (J,).
        joint_vel: Joint velocities [rad/s], each (J,).
        feet: Whether each foot touches the ground, each (F,).
        height: Base height above the ground under it [m].
        position: Base position in the world [m], each (3,).
    """

    time: list[float] = field(default_factory=list)
    rpy: list[np.ndarray] = field(default_factory=list)
    lin_vel: list[np.ndarray] = field(default_factory=list)
    ang_vel: list[np.ndarray] = field(default_factory=list)
    command: list[np.ndarray] = field(default_factory=list)
    torque: list[np.ndarray] = field(default_factory=list)
    joint_vel: list[np.ndarray] = field(default_factory=list)
    feet: list[np.ndarray] = field(default_factory=list)
    height: list[float] = field(default_factory=list)
    position: list[np.ndarray] = field(default_factory=list)


def roll_pitch_yaw(quat_xyzw: np.ndarray) -> np.ndarray:
    """Roll, pitch, yaw [rad] of unit quaternions (..., 4) stored x, y, z, w, shape (..., 3).

    The same angles as Drake's ``RollPitchYaw`` of the rotation matrix: R = Rz(yaw) Ry(pitch) Rx(roll).
    """
    q = np.asarray(quat_xyzw, dtype=float)
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    roll = np.arctan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2.0 * (w * y - z * x), -1.0, 1.0))
    yaw = np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return np.stack([roll, pitch, yaw], axis=-1)


def fall_reason(finite: bool, touching_links: Iterable[str], roll: float, pitch: float, height: float,
                max_tilt: float, min_height: float) -> str | None:
    """Whether, and why, a robot has fallen at one sample; checked in this order.

    Args:
        finite: Every state figure is finite.
        touching_links: Termination links (the spec's ``termination_links``) touching the ground, in spec order.
        roll: Base roll [rad].
        pitch: Base pitch [rad].
        height: Base height above the ground under it [m].
        max_tilt: |roll| or |pitch| beyond this is a fall [rad].
        min_height: A base height below this is a fall [m].

    Returns:
        ``"diverged"``, ``"contact:<link>"`` (the first touching link), ``"attitude"``, ``"height"`` or ``None``.
    """
    if not finite:
        return "diverged"
    for name in touching_links:
        return f"contact:{name}"
    if abs(roll) > max_tilt or abs(pitch) > max_tilt:
        return "attitude"
    if height < min_height:
        return "height"
    return None


OUTCOMES = ("ok", "fell", "collapsed", "stalled", "policy_nonfinite")
"""What became of a rollout, one per rollout (first that applies, in this order of precedence: ``policy_nonfinite``,
``fell``, ``collapsed``, ``stalled``, else ``ok``):

- ``policy_nonfinite``: the network's output was NaN or inf;
- ``fell``: a termination-link contact, a tilt past the limit, a base on the ground, a diverged state;
- ``collapsed``: the base below :data:`COLLAPSE_FRACTION` of the robot's nominal height for more than
  :data:`COLLAPSE_S` in a row (a crouch that does not fall, e.g. a network fed joints in the wrong order);
- ``stalled``: the base travelled under :data:`STALL_FRACTION` of the distance the commands asked for (a robot
  standing stuck, e.g. on its flat spawn patch or at a board's edge); not judged when the commands ask for less than
  :data:`STALL_MIN_COMMANDED_M`.
"""

COLLAPSE_FRACTION = 0.65
"""Share of the nominal base height under which the base counts as collapsed (Go1: 0.65 x 0.28 = 0.18 m)."""
COLLAPSE_S = 0.5
"""Time the base must stay under the collapse height to count [s]."""
STALL_FRACTION = 0.25
"""Share of the commanded travel under which a rollout stalled."""
STALL_MIN_COMMANDED_M = 0.2
"""Commanded travel [m] under which no stall is judged (standing or turning on the spot)."""
TRAVEL_WINDOW_S = 0.5
"""Travel and commanded travel are summed over windows of this length, so the base's sway within a step is not
counted as travel."""


def rollout_outcome(samples: RolloutSamples, fall_reason: str | None, nominal_height: float | None) -> dict[str, Any]:
    """The rollout's :data:`OUTCOMES` entry and the figures behind it.

    Returns:
        ``outcome``, ``travel`` [m] (base path length over :data:`TRAVEL_WINDOW_S` windows), ``commanded_travel``
        [m] (the commanded planar speed integrated over the same windows), ``collapsed_s`` [s] (longest run under
        the collapse height; None without a nominal height).
    """
    time = np.asarray(samples.time, dtype=float)
    n = len(time)
    travel = commanded = 0.0
    collapsed_s = None
    if n >= 2:
        dt = float(np.median(np.diff(time)))
        stride = max(1, int(round(TRAVEL_WINDOW_S / dt)))
        position = np.asarray(samples.position, dtype=float)[:, :2]
        points = np.concatenate([position[::stride], position[-1:]])
        travel = float(np.sum(np.linalg.norm(np.diff(points, axis=0), axis=1)))
        command = np.asarray(samples.command, dtype=float)
        commanded = float(np.sum(np.linalg.norm(command[1:, :2], axis=1)) * dt)
        if nominal_height is not None:
            low = np.asarray(samples.height, dtype=float) < COLLAPSE_FRACTION * nominal_height
            longest = run = 0
            for flag in low:
                run = run + 1 if flag else 0
                longest = max(longest, run)
            collapsed_s = longest * dt
    if fall_reason == "policy_nonfinite":
        outcome = "policy_nonfinite"
    elif fall_reason is not None:
        outcome = "fell"
    elif collapsed_s is not None and collapsed_s > COLLAPSE_S:
        outcome = "collapsed"
    elif commanded >= STALL_MIN_COMMANDED_M and travel < STALL_FRACTION * commanded:
        outcome = "stalled"
    else:
        outcome = "ok"
    return {"outcome": outcome, "travel": travel, "commanded_travel": commanded, "collapsed_s": collapsed_s}


def rollout_metrics(samples: RolloutSamples, torque_limits: np.ndarray, feet: Sequence[str], fall_reason: str | None,
                    fall_time: float | None, duration: float, nominal_height: float | None = None) -> dict[str, Any]:
    """Metrics of one rollout from its samples (all up to the fall, if any).

    Args:
        samples: The rollout's samples.
        torque_limits: Joint torque limits the controller was clamped to [N·m], shape (J,).
        feet: Foot names in the order of ``samples.feet``.
        fall_reason: Why it fell (:func:`fall_reason`), or ``None``.
        fall_time: When it fell [s], or ``None``.
        duration: Planned rollout length [s].
        nominal_height: The robot's nominal base height [m] (``robots.spec.nominal_base_height``), for the
            ``collapsed`` outcome; None skips that test.

    Returns:
        ``fell``, ``fall_reason`` (``contact:<link>``, ``attitude``, ``height``, ``diverged``, ``policy_nonfinite``
        (the network's output was NaN or inf) or None),
        ``fall_time`` [s] or None, ``survival_time`` [s], ``roll_rms``/``roll_max``/``pitch_rms``/``pitch_max``
        [rad] (max of |angle|), ``lin_vel_error_rms`` [m/s] (base-frame (v_x, v_y) against the command),
        ``yaw_rate_error_rms`` [rad/s], ``torque_abs_mean``/``torque_rms``/``torque_max`` [N·m] over joints and
        time, ``torque_limit_fraction`` (share of samples with any joint at its limit), ``power_mean`` [W]
        (Σ_j |τ_j q̇_j|), ``foot_contact_fraction`` {foot: share}, ``distance`` [m] (base xy travel from the
        start), ``base_height_mean`` and ``base_height_min`` [m] above the ground, ``samples``, and
        :func:`rollout_outcome`'s ``outcome``, ``travel``, ``commanded_travel``, ``collapsed_s``.
    """
    n = len(samples.time)
    if n == 0:
        return {"fell": fall_reason is not None, "fall_reason": fall_reason, "fall_time": fall_time,
                "survival_time": 0.0, "samples": 0, **rollout_outcome(samples, fall_reason, nominal_height)}
    rpy = np.asarray(samples.rpy, dtype=float)
    lin_vel = np.asarray(samples.lin_vel, dtype=float)
    ang_vel = np.asarray(samples.ang_vel, dtype=float)
    command = np.asarray(samples.command, dtype=float)
    torque = np.asarray(samples.torque, dtype=float)
    joint_vel = np.asarray(samples.joint_vel, dtype=float)
    feet_contact = np.asarray(samples.feet, dtype=float)
    position = np.asarray(samples.position, dtype=float)
    at_limit = np.any(np.abs(torque) >= np.asarray(torque_limits, dtype=float) * (1.0 - 1e-6), axis=1)

    def rms(x: np.ndarray) -> float:
        return float(np.sqrt(np.mean(np.square(x))))

    return {
        "fell": fall_reason is not None,
        "fall_reason": fall_reason,
        "fall_time": fall_time,
        "survival_time": float(fall_time if fall_time is not None else duration),
        "roll_rms": rms(rpy[:, 0]),
        "roll_max": float(np.max(np.abs(rpy[:, 0]))),
        "pitch_rms": rms(rpy[:, 1]),
        "pitch_max": float(np.max(np.abs(rpy[:, 1]))),
        "lin_vel_error_rms": float(np.sqrt(np.mean(np.sum(np.square(lin_vel[:, :2] - command[:, :2]), axis=1)))),
        "yaw_rate_error_rms": rms(ang_vel[:, 2] - command[:, 2]),
        "torque_abs_mean": float(np.mean(np.abs(torque))),
        "torque_rms": rms(torque),
        "torque_max": float(np.max(np.abs(torque))),
        "torque_limit_fraction": float(np.mean(at_limit)),
        "power_mean": float(np.mean(np.sum(np.abs(torque * joint_vel), axis=1))),
        "foot_contact_fraction": {foot: float(v) for foot, v in zip(feet, feet_contact.mean(axis=0), strict=True)},
        "distance": float(np.linalg.norm(position[-1, :2] - position[0, :2])),
        "base_height_mean": float(np.mean(np.asarray(samples.height, dtype=float))),
        "base_height_min": float(np.min(np.asarray(samples.height, dtype=float))),
        "samples": n,
        **rollout_outcome(samples, fall_reason, nominal_height),
    }


def format_outcomes(row: Mapping[str, Any]) -> str:
    """``"4 ok, 1 stalled"``: the non-zero outcome counts of an :func:`aggregate` row ("–" for rows without)."""
    counts = row.get("outcomes") or {}
    return ", ".join(f"{n} {name}" for name, n in counts.items() if n) or "–"


def _field(record: Any, name: str) -> Any:
    return record[name] if isinstance(record, Mapping) else getattr(record, name)


def aggregate(records: Sequence[Any]) -> list[dict[str, Any]]:
    """Aggregates per (controller, level), in first-appearance order.

    Args:
        records: Rollouts with ``controller``, ``level`` and ``metrics`` (:func:`rollout_metrics`), as attributes
            (``verify.rollout.RolloutResult``) or keys (plain-data records).

    Returns:
        One row per group: ``controller``, ``level``, ``rollouts``, ``falls``, ``fall_rate``, ``fall_reasons``
        {reason: count}, ``outcomes`` {outcome: count} over :data:`OUTCOMES` (records without one are not counted),
        ``<metric>_mean`` / ``_max`` / ``_min`` for :data:`AGGREGATE_FIELDS` and
        ``foot_contact_fraction_mean`` {foot: share}.
    """
    groups: dict[tuple[str, int], list[Mapping[str, Any]]] = {}
    for record in records:
        key = (str(_field(record, "controller")), int(_field(record, "level")))
        groups.setdefault(key, []).append(_field(record, "metrics"))
    rows = []
    for (controller, level), metrics in groups.items():
        falls = sum(bool(m["fell"]) for m in metrics)
        reasons: dict[str, int] = {}
        for m in metrics:
            if m["fell"]:
                reason = str(m["fall_reason"]).split(":")[0]
                reasons[reason] = reasons.get(reason, 0) + 1
        outcomes = {name: sum(m.get("outcome") == name for m in metrics) for name in OUTCOMES}
        row: dict[str, Any] = {"controller": controller, "level": level, "rollouts": len(metrics), "falls": falls,
                               "fall_rate": falls / len(metrics), "fall_reasons": reasons, "outcomes": outcomes}
        for name, (how, _) in AGGREGATE_FIELDS.items():
            values = [m[name] for m in metrics if m.get(name) is not None]
            if not values:
                row[f"{name}_{how}"] = None
            else:
                row[f"{name}_{how}"] = float({"mean": np.mean, "max": np.max, "min": np.min}[how](values))
        feet = [m["foot_contact_fraction"] for m in metrics if "foot_contact_fraction" in m]
        row["foot_contact_fraction_mean"] = ({foot: float(np.mean([f[foot] for f in feet])) for foot in feet[0]}
                                             if feet else None)
        rows.append(row)
    return rows
