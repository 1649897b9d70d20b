"""Gait quality in Newton: per-foot gait figures, traced rollouts of a bundle's controllers, and the quality card.

The figures of a world come from a traced rollout (:func:`rollout`) on flat ground from the standing spawn, with
the controller's networks in the loop as :mod:`decap_diff.play` runs them; after a settling transient
(:data:`TRANSIENT_S`), per foot: duty factor, stance and swing durations, touch-downs per second and the foot
clearance (the highest foot-sphere bottom above the ground in each complete swing); per world: base height,
forward velocity, posture. A world falls at its first step with the base below
:func:`decap_diff.metrics.collapse_height`, |roll| or |pitch| above the tilt limit, a termination link of the spec
on the ground (the training env's contact termination) or a non-finite base height.

:func:`quality_card` condenses one controller's gait at the forward command into the few figures that
``python -m decap_diff.train`` writes to ``summary.json["quality"]``; ``experiments/gait_quality/run.py`` reports
the same figures per command and foot.
"""

from __future__ import annotations

import logging
import math
import time
from typing import Any

import numpy as np

log = logging.getLogger(__name__)

TRANSIENT_S = 2.0
"""Seconds after the spawn that the figures leave out (the standing start and its first steps)."""
FORWARD_FRACTION = 0.8
"""The quality card's forward command as a fraction of the bundle's largest training |v_x|."""
CARD_RESET_JOINT_SCALE = (0.95, 1.05)
"""Spawn joint angles of the card's worlds: the default pose times U(0.95, 1.05), so that the worlds differ."""
CARD_RESET_BASE_VEL = 0.1
"""Spawn base velocities of the card's worlds: U(−0.1, 0.1) per axis [m/s, rad/s]."""
CARD_KEYS = ("base_height_m", "foot_clearance_m", "lowest_foot_clearance_m", "duty_factor", "vx_mps", "cmd_vx_mps",
             "falls_per_world")
"""The figures of a quality card (:func:`quality_card`), in print order."""
_GAIT_KEYS = ("duty_factor", "stance_s", "swing_s", "clearance_m", "touchdowns_per_s")


def runs_of(flags: np.ndarray) -> list[tuple[int, int, bool]]:
    """Maximal runs of equal values in a boolean series, shape (T,): (start, end exclusive, value), in order."""
    if flags.size == 0:
        return []
    edges = np.flatnonzero(np.diff(flags.astype(np.int8))) + 1
    starts = np.concatenate([[0], edges])
    ends = np.concatenate([edges, [flags.size]])
    return [(int(s), int(e), bool(flags[s])) for s, e in zip(starts, ends, strict=True)]


def foot_figures(contact: np.ndarray, height: np.ndarray, dt: float, foot_radius: float) -> dict[str, float]:
    """Gait figures of one foot from its contact flags and foot-centre heights.

    Only complete phases (bounded by the other phase on both sides) give durations and clearances.

    Args:
        contact: Foot in contact, shape (T,), bool.
        height: Foot-sphere centre height above the ground [m], shape (T,).
        dt: Sample period [s].
        foot_radius: Foot-sphere radius [m].

    Returns:
        ``duty_factor`` (share of samples in contact), ``stance_s`` and ``swing_s`` (mean complete-phase
        durations [s]), ``clearance_m`` (mean over complete swings of the highest sphere bottom [m]) and
        ``touchdowns_per_s``; NaN where no complete phase exists.
    """
    phases = runs_of(contact)
    inner = phases[1:-1]
    stance = [(e - s) * dt for s, e, on in inner if on]
    swing = [(e - s) * dt for s, e, on in inner if not on]
    clearance = [float(height[s:e].max() - foot_radius) for s, e, on in inner if not on]
    touchdowns = sum(1 for _, _, on in phases[1:] if on)  # every contact run after the first starts with one
    nan = float("nan")
    return {
        "duty_factor": float(contact.mean()),
        "stance_s": float(np.mean(stance)) if stance else nan,
        "swing_s": float(np.mean(swing)) if swing else nan,
        "clearance_m": float(np.mean(clearance)) if clearance else nan,
        "touchdowns_per_s": touchdowns / (contact.size * dt),
    }


def rollout(bundle, controller: str, commands: np.ndarray, seconds: float, device: str, *, seed: int = 0,
            reset_joint_scale: tuple[float, float] = (1.0, 1.0), reset_base_vel: float = 0.0,
            ) -> dict[str, np.ndarray]:
    """One world per command, the controller's networks in the loop, on flat ground from the standing spawn.

    Worlds are never reset; the loop stops early once every world has fallen, checked once per simulated second
    (so the traces may be shorter than ``seconds``). The traces stay on the device until the end.

    Args:
        bundle: A checked :class:`decap_diff.policies.bundle.PolicyBundle` (:func:`decap_diff.play.check_bundle`).
        controller: ``position``, ``torque`` or ``assisted`` (:data:`decap_diff.play.CONTROLLERS`).
        commands: (v_x [m/s], v_y [m/s], ω_z [rad/s]) per world, shape (W, 3).
        seconds: Rollout length [s].
        device: ``cpu``, ``cuda`` or ``cuda:N``; empty selects CUDA when present.
        seed: Seed of the spawn draws.
        reset_joint_scale: Spawn joint angles are the default pose times U(lo, hi) (:class:`decap_diff.play.PlayCfg`).
        reset_base_vel: Spawn base velocities are U(−v, v) per axis [m/s, rad/s].

    Returns:
        Per control step traces, shape (T, W, ...): ``base_height`` [m] (T, W), ``foot_height`` (foot-sphere centre
        [m]) and ``foot_contact`` (bool) (T, W, F), ``joint_pos_rel`` [rad] (T, W, J), ``lin_vel`` (base frame
        [m/s]) and ``rpy`` [rad] (T, W, 3); and ``fall_step`` (W,): the index of each world's first fallen sample,
        T where it never fell.
    """
    import torch

    from decap_diff.metrics import collapse_height, roll_pitch_yaw
    from decap_diff.play import PlayCfg, build_simulator

    cfg = PlayCfg(duration=seconds, worlds=len(commands), seed=seed, device=device,
                  reset_joint_scale=reset_joint_scale, reset_base_vel=reset_base_vel)
    sim, law = build_simulator(bundle, controller, cfg)
    env, policy = sim.env, law.policy
    spec, dev = env.spec, env.torch_device
    command = torch.as_tensor(commands, dtype=torch.float32, device=dev)
    min_height = collapse_height(spec)
    trace = {k: [] for k in ("base_height", "foot_height", "foot_contact", "joint_pos_rel", "lin_vel", "quat",
                             "ended")}
    steps = round(seconds / policy.control_dt)
    check_every = max(1, round(1.0 / policy.control_dt))  # one host read a simulated second for the early stop
    fallen = np.zeros(env.num_envs, dtype=bool)
    with torch.no_grad():
        for step in range(steps):
            sim.apply(law.step({**sim.observe(), "commands": command}))
            sim.advance()
            f = env.frame
            # the traces stay on the device until the end: a copy to the host every step waits for the GPU
            for key, value in (("base_height", f.base_height), ("foot_height", f.foot_height),
                               ("foot_contact", f.foot_contact > 0), ("joint_pos_rel", f.joint_pos_rel),
                               ("lin_vel", f.base_lin_vel_b), ("quat", f.base_quat_w),
                               # A Cassie sitting on its thighs keeps its pelvis level 0.13 m up, above the
                               # pelvis's own collapse height (0.095 m): count what training counts as a fall.
                               ("ended", (env.body_contact[:, env.termination_index] > 0).any(dim=1))):
                trace[key].append(value.detach().clone())
            if (step + 1) % check_every == 0 and step + 1 < steps:
                recent = [torch.stack(trace[k][-check_every:]).cpu().numpy() for k in ("base_height", "quat", "ended")]
                fallen |= _fell(recent[0], roll_pitch_yaw(recent[1]), min_height, cfg.max_tilt,
                                recent[2]).any(axis=0)
                if fallen.all():
                    break  # every world has fallen: nothing left to measure
    out = {k: torch.stack(v).cpu().numpy() for k, v in trace.items()}
    out["rpy"] = roll_pitch_yaw(out.pop("quat"))
    fell = _fell(out["base_height"], out["rpy"], min_height, cfg.max_tilt, out.pop("ended"))
    out["fall_step"] = np.where(fell.any(axis=0), fell.argmax(axis=0), fell.shape[0])
    return out


def _fell(height: np.ndarray, rpy: np.ndarray, min_height: float, max_tilt: float,
          ended: np.ndarray | None = None) -> np.ndarray:
    """Fallen samples: base below ``min_height`` [m], |roll| or |pitch| above ``max_tilt`` [rad], a termination
    link on the ground (``ended``, same shape as ``height``, when given) or non-finite."""
    tilt = np.abs(rpy[..., :2]).max(axis=-1)
    fell = (height < min_height) | (tilt > max_tilt) | ~np.isfinite(height)
    return fell if ended is None else fell | ended


def figures(trace: dict[str, np.ndarray], world: int, dt: float, spec, transient_s: float = TRANSIENT_S,
            min_gait_s: float = 1.0) -> dict[str, Any]:
    """Figures of one world of a :func:`rollout` after the transient.

    Args:
        trace: The rollout's traces.
        world: The world's index.
        dt: Control period [s].
        spec: The robot's :class:`decap_diff.robots.spec.RobotSpec` (feet, foot radius).
        transient_s: Seconds after the spawn left out.
        min_gait_s: Fewer seconds than this between the transient and the fall give no gait figures.

    Returns:
        ``fell`` and ``fall_time_s`` (``""`` when it did not fall); with enough gait also ``base_height_mean`` and
        ``base_height_std`` [m], ``vx_mean`` [m/s], ``posture_rms_rad``, ``roll_abs_mean`` and ``pitch_abs_mean``
        [rad], the per-foot means (NaN-skipping) of :func:`foot_figures` and ``feet`` (per foot).
    """
    start = round(transient_s / dt)
    end = int(trace["fall_step"][world])
    fell = end < trace["base_height"].shape[0]
    row: dict[str, Any] = {"fell": fell, "fall_time_s": (end + 1) * dt if fell else ""}
    if end - start < max(round(min_gait_s / dt), 1):
        return row
    window = slice(start, end)
    feet = {foot: foot_figures(trace["foot_contact"][window, world, i], trace["foot_height"][window, world, i], dt,
                               spec.foot_radius) for i, foot in enumerate(spec.feet)}
    rpy = trace["rpy"][window, world]
    row.update({
        "base_height_mean": float(trace["base_height"][window, world].mean()),
        "base_height_std": float(trace["base_height"][window, world].std()),
        "vx_mean": float(trace["lin_vel"][window, world, 0].mean()),
        "posture_rms_rad": float(np.sqrt((trace["joint_pos_rel"][window, world] ** 2).mean())),
        "roll_abs_mean": float(np.abs(rpy[:, 0]).mean()),
        "pitch_abs_mean": float(np.abs(rpy[:, 1]).mean()),
        **{key: _nanmean([f[key] for f in feet.values()]) for key in _GAIT_KEYS},
        "feet": feet,
    })
    return row


def _nanmean(values: list[float]) -> float:
    """Mean of the finite values; NaN when there is none (without numpy's empty-slice warning)."""
    finite = [v for v in values if math.isfinite(v)]
    return float(np.mean(finite)) if finite else float("nan")


def lowest_foot_clearance(rows: list[dict[str, Any]], feet) -> float | None:
    """The clearance of the foot that lifts least, from :func:`figures` rows of the worlds that stood through.

    Per foot the mean of its worlds' ``clearance_m``; a foot that completed no swing in any world counts 0 (it did
    not step). The lowest over ``feet`` [m]; ``None`` without gait figures. A mean over the feet hides a foot that
    drags: 0.050 m over four feet of which one lifts 5 mm (a Go1 torque policy, 2026-12-24).
    """
    rows = [r for r in rows if "feet" in r]
    if not rows:
        return None
    per_foot = [_nanmean([r["feet"][foot]["clearance_m"] for r in rows]) for foot in feet]
    return float(min(v if math.isfinite(v) else 0.0 for v in per_foot))


def default_card_worlds(device: str) -> int:
    """Worlds of a quality card: 16 on CUDA, 2 on a CPU (``device`` empty: CUDA when present)."""
    from decap_diff.sim.model import resolve_device

    return 16 if resolve_device(device).startswith("cuda") else 2


def quality_card(bundle, controller: str, *, worlds: int | None = None, device: str = "", settle_s: float = TRANSIENT_S,
                 measure_s: float = 8.0, seed: int = 0) -> dict[str, Any]:
    """The gait quality card of one deployment controller: its gait at the forward command, in Newton.

    ``worlds`` worlds on flat ground all get the command v_x = :data:`FORWARD_FRACTION` x the bundle's largest
    training |v_x| (:func:`decap_diff.play.command_range_of`), v_y = ω_z = 0, from the standing spawn with small
    noise (:data:`CARD_RESET_JOINT_SCALE`, :data:`CARD_RESET_BASE_VEL`; without it every world would run the same
    rollout), for ``settle_s + measure_s``. A world that falls at any time (:func:`rollout`) counts in
    ``falls_per_world`` and is left out of the gait figures, which are means over the other worlds of their
    figures over the last ``measure_s`` (:func:`figures`).

    Args:
        bundle: A :class:`decap_diff.policies.bundle.PolicyBundle` (checked here).
        controller: ``position`` (the position policy), ``torque`` (the torque policy alone, prior removed, as
            deployed) or ``assisted``.
        worlds: Parallel worlds; ``None``: :func:`default_card_worlds`.
        device: ``cpu``, ``cuda`` or ``cuda:N``; empty selects CUDA when present.
        settle_s: Seconds after the spawn left out of the figures.
        measure_s: Seconds measured after them.
        seed: Seed of the spawn noise.

    Returns:
        ``base_height_m`` (mean base height [m]), ``foot_clearance_m`` (mean swing apex of the foot-sphere bottom
        above the ground [m]), ``lowest_foot_clearance_m`` (the same for the foot that lifts least:
        :func:`lowest_foot_clearance`), ``duty_factor`` (mean share of time a foot is in contact), ``vx_mps`` (mean
        base forward velocity, base frame [m/s]), ``cmd_vx_mps`` (the command [m/s]), ``falls_per_world`` (share of
        the worlds that fell, in [0, 1]), ``worlds``, ``settle_s`` and ``measure_s``. A gait figure is ``None`` when
        no world stood through (or, for the clearance, no foot completed a swing).

    Raises:
        decap_diff.play.PlayError: The bundle does not fit the Newton env or lacks the controller's networks.
        ValueError: ``worlds < 1``, ``settle_s < 0`` or ``measure_s <= 0``.
    """
    from decap_diff.play import check_bundle, command_range_of, parse_controllers

    if worlds is None:
        worlds = default_card_worlds(device)
    if worlds < 1 or settle_s < 0 or not measure_s > 0:
        raise ValueError(f"quality card needs worlds >= 1, settle_s >= 0 and measure_s > 0; got worlds={worlds}, "
                         f"settle_s={settle_s}, measure_s={measure_s}")
    spec = check_bundle(bundle)
    parse_controllers([controller], bundle)
    command_range, _ = command_range_of(bundle, None)
    cmd_vx = FORWARD_FRACTION * float(command_range[0])
    wall = time.perf_counter()
    trace = rollout(bundle, controller, np.tile([cmd_vx, 0.0, 0.0], (worlds, 1)), settle_s + measure_s, device,
                    seed=seed, reset_joint_scale=CARD_RESET_JOINT_SCALE, reset_base_vel=CARD_RESET_BASE_VEL)
    fell = trace["fall_step"] < trace["base_height"].shape[0]
    rows = [figures(trace, w, bundle.control_dt, spec, transient_s=settle_s, min_gait_s=0.0)
            for w in np.flatnonzero(~fell)]

    def mean(key: str) -> float | None:
        value = _nanmean([r[key] for r in rows if key in r])
        return value if math.isfinite(value) else None

    card = {
        "base_height_m": mean("base_height_mean"),
        "foot_clearance_m": mean("clearance_m"),
        "lowest_foot_clearance_m": lowest_foot_clearance(rows, spec.feet),
        "duty_factor": mean("duty_factor"),
        "vx_mps": mean("vx_mean"),
        "cmd_vx_mps": cmd_vx,
        "falls_per_world": float(fell.mean()),
        "worlds": int(worlds),
        "settle_s": float(settle_s),
        "measure_s": float(measure_s),
    }
    log.info("quality card %s: %s (%d worlds, %.1f s wall)", controller, format_card(card), worlds,
             time.perf_counter() - wall)
    return card


def format_card(card: dict[str, Any]) -> str:
    """A quality card on one line: ``base 0.27 m, clearance 0.052 m (lowest foot 0.031 m), duty 0.61, vx 0.39/0.40
    m/s, falls 0.00/world`` (``-`` for a figure that could not be measured; a card written before the lowest foot's
    figure existed prints without it)."""
    def fmt(value: float | None, digits: int) -> str:
        return "-" if value is None else f"{value:.{digits}f}"

    lowest = (f" (lowest foot {fmt(card['lowest_foot_clearance_m'], 3)} m)" if "lowest_foot_clearance_m" in card
              else "")
    return (f"base {fmt(card['base_height_m'], 2)} m, clearance {fmt(card['foot_clearance_m'], 3)} m{lowest}, "
            f"duty {fmt(card['duty_factor'], 2)}, vx {fmt(card['vx_mps'], 2)}/{fmt(card['cmd_vx_mps'], 2)} m/s, "
            f"falls {fmt(card['falls_per_world'], 2)}/world")
