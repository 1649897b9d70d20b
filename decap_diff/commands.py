"""Velocity command schedules of evaluation rollouts, shared by the Newton player and the Drake verification.

A rollout follows one of three schedules (:func:`rollout_schedule`), the same in both simulators
(``decap_diff.play`` and ``verify/drake_rollout.py``, option ``--commands``):

- by default the seeded forward, lateral, turn, stop schedule (:func:`command_schedule`): a seed fixes it;
- ``constant:VX,VY,WZ``: one command held for the whole rollout (:func:`constant_schedule`);
- ``FILE``: a YAML or JSON schedule of segments (:func:`load_schedule`)::

      segments:                                   # or the list alone
        - {duration_s: 3.0, vx: 0.4}              # v_x, v_y [m/s], ω_z [rad/s]; an omitted one is 0
        - {duration_s: 2.0, vy: 0.2, name: left}  # name: optional label
        - {duration_s: 3.0, wz: -0.5}

  segments follow one another from t = 0; past the last, its command holds to the end of the rollout.

NumPy only (yaml inside the file reader): Drake-side code imports this without Warp.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

DEFAULT_COMMAND_RANGE: tuple[float, float, float] = (0.5, 0.25, 0.5)
"""Largest |v_x| [m/s], |v_y| [m/s], |ω_z| [rad/s] when a policy does not say what it was trained for: the env's
±0.5 m/s and ±0.5 rad/s, and the imitation grid's ±0.25 m/s lateral."""


@dataclass(frozen=True)
class CommandSegment:
    """A constant velocity command over ``[start, end)`` [s]: ``command`` = (v_x [m/s], v_y [m/s], ω_z [rad/s])."""

    name: str
    start: float
    end: float
    command: tuple[float, float, float]


def command_schedule(seed: int, duration: float, command_range: Sequence[float] = DEFAULT_COMMAND_RANGE,
                     ) -> list[CommandSegment]:
    """A fixed, seeded command schedule: forward, lateral, turn and stop segments of equal length.

    The seed draws each magnitude uniformly in [0.6, 1.0] x its range and the signs of the lateral and turn
    segments; forward is always forward.

    Args:
        seed: Rollout seed.
        duration: Rollout length [s].
        command_range: Largest |v_x| [m/s], |v_y| [m/s], |ω_z| [rad/s].

    Returns:
        Four segments covering ``[0, duration)``.
    """
    rng = np.random.default_rng([seed, 0xC0DE])
    magnitude = rng.uniform(0.6, 1.0, size=3)
    sign = np.where(rng.integers(0, 2, size=2) > 0, 1.0, -1.0)
    commands = [
        ("forward", (float(magnitude[0] * command_range[0]), 0.0, 0.0)),
        ("lateral", (0.0, float(sign[0] * magnitude[1] * command_range[1]), 0.0)),
        ("turn", (0.0, 0.0, float(sign[1] * magnitude[2] * command_range[2]))),
        ("stop", (0.0, 0.0, 0.0)),
    ]
    edges = np.linspace(0.0, duration, len(commands) + 1)
    return [CommandSegment(name, float(edges[i]), float(edges[i + 1]), cmd) for i, (name, cmd) in enumerate(commands)]


def constant_schedule(duration: float, command: Sequence[float]) -> list[CommandSegment]:
    """One command held for the whole rollout (for policies trained at one command, e.g. on a single reference).

    Args:
        duration: Rollout length [s].
        command: (v_x [m/s], v_y [m/s], ω_z [rad/s]).
    """
    vx, vy, wz = (float(v) for v in command)
    return [CommandSegment("constant", 0.0, float(duration), (vx, vy, wz))]


def parse_constant_command(text: str) -> tuple[float, float, float]:
    """``constant:VX,VY,WZ`` -> (v_x, v_y, ω_z); raises ``ValueError`` naming the expected form."""
    prefix = "constant:"
    if not text.startswith(prefix):
        raise ValueError(f"commands must be 'constant:VX,VY,WZ', got {text!r}")
    try:
        values = tuple(float(v) for v in text[len(prefix):].split(","))
    except ValueError:
        raise ValueError(f"commands must be 'constant:VX,VY,WZ' with three numbers, got {text!r}") from None
    if len(values) != 3 or not all(np.isfinite(values)):
        raise ValueError(f"commands must be 'constant:VX,VY,WZ' with three finite numbers, got {text!r}")
    return values  # type: ignore[return-value]


SEGMENT_KEYS = ("duration_s", "vx", "vy", "wz", "name")
"""Keys of one segment of a schedule file (``duration_s`` required)."""


def load_schedule(path: str | Path) -> tuple[CommandSegment, ...]:
    """The command schedule of a YAML or JSON file (see the module docstring), segments from t = 0.

    Raises:
        ValueError: Naming the file and the segment: unreadable, unknown keys, a duration that is not a positive
            finite number, a command that is not finite.
    """
    from decap_diff.documents import read_document

    raw = read_document(path, "command schedule")
    if isinstance(raw, Mapping) and set(raw) == {"segments"}:
        raw = raw["segments"]
    if not isinstance(raw, list) or not raw:
        raise ValueError(f"{path}: expected a non-empty list of segments (or {{segments: [...]}}) with keys "
                         f"{list(SEGMENT_KEYS)}, got {type(raw).__name__}")
    segments, start = [], 0.0
    for i, item in enumerate(raw):
        where = f"{path}: segment {i}"
        if not isinstance(item, Mapping) or "duration_s" not in item or set(item) - set(SEGMENT_KEYS):
            raise ValueError(f"{where} is {item!r:.80}, expected a mapping with duration_s and any of vx, vy, wz, name")
        values = [item.get(key, 0.0) for key in SEGMENT_KEYS[:4]]
        if not all(isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v) for v in values):
            raise ValueError(f"{where}: duration_s, vx, vy and wz must be finite numbers, got {values}")
        if not values[0] > 0:
            raise ValueError(f"{where}: duration_s is {values[0]}, expected > 0 [s]")
        end = start + float(values[0])
        segments.append(CommandSegment(str(item.get("name", f"segment{i}")), start, end,
                                       (float(values[1]), float(values[2]), float(values[3]))))
        start = end
    return tuple(segments)


@dataclass(frozen=True)
class CommandsOption:
    """What ``--commands`` asks for: one command held, a fixed schedule from a file, or neither (the seeded schedule).

    Attributes:
        text: The option as given (passed on to a subprocess), ``None`` when not given.
        constant: (v_x, v_y, ω_z) held for the whole rollout.
        segments: The schedule of a file (:func:`load_schedule`).
    """

    text: str | None = None
    constant: tuple[float, float, float] | None = None
    segments: tuple[CommandSegment, ...] | None = None


def parse_commands(text: str) -> CommandsOption:
    """The ``--commands`` option: ``constant:VX,VY,WZ`` or a schedule file.

    Raises:
        ValueError: Naming the expected forms, or what is wrong in the file.
    """
    if text.startswith("constant:"):
        return CommandsOption(text, constant=parse_constant_command(text))
    if not Path(text).is_file():
        raise ValueError(f"commands must be 'constant:VX,VY,WZ' or a schedule file (YAML/JSON), got {text!r}")
    return CommandsOption(str(Path(text).resolve()), segments=load_schedule(text))


def fixed_schedule(segments: Sequence[CommandSegment], duration: float) -> list[CommandSegment]:
    """A schedule cut to ``[0, duration)``: segments from the end on are dropped, the last one ends at ``duration``
    (held when the schedule is shorter)."""
    kept = [segment for segment in segments if segment.start < duration] or [segments[0]]
    return kept[:-1] + [replace(kept[-1], end=float(duration))]


def rollout_schedule(seed: int, duration: float, command_range: Sequence[float] = DEFAULT_COMMAND_RANGE,
                     constant: Sequence[float] | None = None, segments: Sequence[CommandSegment] | None = None,
                     ) -> list[CommandSegment]:
    """The schedule a rollout follows: ``constant`` held, else ``segments`` (:func:`fixed_schedule`), else the seeded
    :func:`command_schedule` of ``seed`` within ``command_range``."""
    if constant is not None:
        return constant_schedule(duration, constant)
    if segments is not None:
        return fixed_schedule(segments, duration)
    return command_schedule(seed, duration, command_range)


def schedule_distance(schedule: Sequence[CommandSegment]) -> float:
    """The planar distance the schedule's commands cover at full speed [m] (Σ |(v_x, v_y)| x segment length)."""
    return float(sum(math.hypot(*s.command[:2]) * (s.end - s.start) for s in schedule))


def command_at(schedule: Sequence[CommandSegment], t: float) -> np.ndarray:
    """The command active at time ``t`` [s], shape (3,) (the last segment's after the end)."""
    for segment in schedule:
        if t < segment.end:
            return np.array(segment.command)
    return np.array(schedule[-1].command)


def training_command_range(config: Mapping[str, Any], torque: bool) -> tuple[float, float, float] | None:
    """The command range a decap_diff-trained policy saw, from its bundle's resolved training config.

    The env's uniform ranges (``env.commands.{lin_vel_x, lin_vel_y, ang_vel_z}``); a torque network followed the
    imitation references, so with ``torque`` the imitation grid (``train.collect``) narrows them. ``None`` when the
    config holds neither (a foreign policy, a hand-built bundle).
    """
    keys = ("lin_vel_x", "lin_vel_y", "ang_vel_z")
    limits = []
    env = (config.get("env") or {}).get("commands") if isinstance(config.get("env"), Mapping) else None
    collect = (config.get("train") or {}).get("collect") if isinstance(config.get("train"), Mapping) else None
    for source in (env, collect if torque else None):
        if isinstance(source, Mapping) and all(isinstance(source.get(k), list | tuple) and source.get(k)
                                               for k in keys):
            limits.append([max(abs(float(v)) for v in source[k]) for k in keys])
    if not limits:
        return None
    return tuple(float(v) for v in np.min(limits, axis=0))  # type: ignore[return-value]
