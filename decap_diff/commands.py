"""Velocity command schedules of evaluation rollouts, shared by the Newton player and the Drake verification.

A seed fixes the schedule, so a seed means the same commands in both simulators (``decap_diff.play`` and
``verify/drake_rollout.py``). NumPy only: Drake-side code imports this without Warp.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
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
