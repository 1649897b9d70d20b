"""One deployment rollout loop over a small simulator protocol, for every simulator.

A backend implements :class:`Simulator` (W worlds of one robot, built for one controller's PD gains and torque
limits, standing at the spawn); :func:`run_rollouts` then runs, once per control period ``k`` (time ``t = k·dt``):

1. the command of each world's schedule at ``t`` (:func:`decap_diff.commands.command_at`);
2. the observation terms of the simulator (:meth:`Simulator.observe`) plus the command, through the controller
   (:class:`~decap_diff.deploy.controllers.Controller`), to a joint command; a world whose command is not finite
   ends with ``policy_nonfinite`` at ``t`` (its networks, not the physics, failed);
3. :meth:`Simulator.apply` and :meth:`Simulator.advance` (one control period of physics); a simulator that raises
   there (Drake's SAP solver that fails to converge on a blown-up state) ends every world still running as
   ``diverged`` at ``t``, logged with its message, so that a sweep keeps its other rollouts;
4. one sample per world (:meth:`Simulator.measure`, :meth:`Simulator.contacts`) into
   :class:`decap_diff.metrics.RolloutSamples`, and the fall test of :func:`decap_diff.metrics.fall_reason`: a
   world's rollout ends at its first fall (worlds are never reset), the loop when every world has ended.

Each world's samples reduce to :func:`decap_diff.metrics.rollout_metrics`, so every backend reports the same
figures; :class:`RolloutRecord` is the one record format of the reports (Newton's ``play`` JSON, Drake's
``report.json``, ``sim2sim.json``). NumPy and torch only.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from typing import Any, Protocol

import numpy as np

from decap_diff.commands import CommandSegment, command_at
from decap_diff.deploy.controllers import Controller, JointCommand
from decap_diff.metrics import RolloutSamples, fall_reason, rollout_metrics
from decap_diff.robots.spec import RobotSpec, nominal_base_height

log = logging.getLogger(__name__)

Array = Any
"""A NumPy array or a torch tensor."""


@dataclass
class Measurement:
    """Every world's state at the end of a control period: host NumPy, policy joint order, W worlds.

    Attributes:
        time: Simulation time [s].
        base_position: Base origin in the world [m], shape (W, 3).
        rpy: Base roll, pitch, yaw [rad] (R_WB = Rz(yaw) Ry(pitch) Rx(roll)), shape (W, 3).
        lin_vel: Base origin velocity in the base frame [m/s], shape (W, 3).
        ang_vel: Base angular velocity in the base frame [rad/s], shape (W, 3).
        torque: Applied joint torques (feed-forward plus PD, clamped) [N·m], shape (W, J).
        joint_vel: Joint velocities [rad/s], shape (W, J).
        height: Base height above the ground under it [m], shape (W,).
        finite: Every state figure of the world is finite, shape (W,) bool.
    """

    time: float
    base_position: np.ndarray
    rpy: np.ndarray
    lin_vel: np.ndarray
    ang_vel: np.ndarray
    torque: np.ndarray
    joint_vel: np.ndarray
    height: np.ndarray
    finite: np.ndarray


@dataclass
class Contacts:
    """Ground contacts of every world at the end of a control period.

    Attributes:
        feet: Each foot (spec ``feet`` order) touches the ground, shape (W, F) bool.
        termination: Each termination link (spec ``termination_links`` order) touches it, shape (W, L) bool.
    """

    feet: np.ndarray
    termination: np.ndarray


class Simulator(Protocol):
    """W worlds of one robot under one controller, built with its PD gains and torque limits, at the spawn.

    Attributes:
        spec: The robot.
        world_count: W.
        terrain: The ground every world stands on (``decap_diff.terrain.Terrain``).
        torque_limits: What the applied torques are clamped to [N·m], shape (J,), policy joint order.
    """

    spec: RobotSpec
    world_count: int
    terrain: Any
    torque_limits: np.ndarray

    def observe(self) -> dict[str, Array]:
        """Raw observation terms of the policy's layout but ``commands`` and ``last_action``, each (W, dim), policy
        joint order; NumPy or torch (the controller answers in the same kind)."""

    def apply(self, command: JointCommand) -> None:
        """Hold τ_ff and q* (policy joint order) over the next control period."""

    def advance(self) -> None:
        """Simulate one control period."""

    def measure(self) -> Measurement:
        """The state at the end of the last control period."""

    def contacts(self) -> Contacts:
        """The ground contacts at the end of the last control period."""

    def body_poses(self, world: int) -> tuple[list[str], np.ndarray]:
        """Spec link name and pose (position [m], quaternion x, y, z, w) of every body of ``world``, shape (B, 7)
        (for recordings)."""


@dataclass
class StepSample:
    """One control period of the recorded world (world 0), what a recorder logs.

    Attributes:
        time: Simulation time at the end of the period [s].
        command: (v_x [m/s], v_y [m/s], ω_z [rad/s]), shape (3,).
        base_position: Base origin [m], shape (3,).
        rpy: Roll, pitch, yaw [rad], shape (3,).
        lin_vel: Base velocity in the base frame [m/s], shape (3,).
        ang_vel: Base angular velocity in the base frame [rad/s], shape (3,).
        torque: Applied joint torques [N·m], shape (J,), policy joint order.
        feedforward: The controller's feed-forward torque τ_ff [N·m], shape (J,).
        pd_weight: Weight w of the PD term in the torque law.
    """

    time: float
    command: np.ndarray
    base_position: np.ndarray
    rpy: np.ndarray
    lin_vel: np.ndarray
    ang_vel: np.ndarray
    torque: np.ndarray
    feedforward: np.ndarray
    pd_weight: float


class Recorder(Protocol):
    """What :func:`run_rollouts` feeds with the first world (``decap_diff.deploy.recording.RerunRecorder``)."""

    def begin(self, sim: Simulator, controller: str, schedule: Sequence[CommandSegment], seed: int) -> None:
        """A rollout of ``controller`` starts (world 0 follows ``schedule``, seed ``seed``)."""

    def log_step(self, sim: Simulator, controller: str, step: StepSample) -> None:
        """World 0 after one control period."""

    def end(self, controller: str) -> None:
        """The rollout ended."""


@dataclass
class WorldRollout:
    """One world's rollout: its samples up to the end, why and when it ended early, its metrics."""

    samples: RolloutSamples
    fall_reason: str | None
    fall_time: float | None
    metrics: dict[str, Any]


def run_rollouts(sim: Simulator, controller: Controller, schedules: Sequence[Sequence[CommandSegment]],
                 duration: float, *, max_tilt: float, min_height: float, recorder: Recorder | None = None,
                 seed: int = 0) -> list[WorldRollout]:
    """Roll out ``controller`` in every world of ``sim`` for ``duration`` (see the module docstring).

    Args:
        sim: The simulator, fresh (standing at the spawn).
        controller: The controller (reset here).
        schedules: Each world's command schedule.
        duration: Rollout length [s].
        max_tilt: |roll| or |pitch| beyond this is a fall [rad].
        min_height: A base height below this is a fall [m].
        recorder: Fed world 0 until it ends, if given.
        seed: World 0's seed (for the recorder).

    Returns:
        One :class:`WorldRollout` per world.
    """
    dt = controller.policy.control_dt
    worlds = sim.world_count
    if len(schedules) != worlds:
        raise ValueError(f"{len(schedules)} command schedules for {worlds} worlds")
    spec = sim.spec
    steps = round(duration / dt)
    alive = np.ones(worlds, dtype=bool)
    end = np.full(worlds, steps, dtype=int)  # samples [0, end) belong to a world's rollout
    reasons: list[str | None] = [None] * worlds
    fall_times: list[float | None] = [None] * worlds
    trace: dict[str, list[np.ndarray]] = {key: [] for key in ("time", "rpy", "lin_vel", "ang_vel", "command", "torque",
                                                               "joint_vel", "feet", "height", "position")}
    controller.reset()
    if recorder is not None:
        recorder.begin(sim, controller.kind.value, schedules[0], seed)
    for k in range(steps):
        t = k * dt
        command = np.stack([command_at(schedule, t) for schedule in schedules])
        joint = controller.step({**sim.observe(), "commands": command})
        finite = joint.finite()
        for w in np.flatnonzero(alive & ~finite):
            alive[w], reasons[w], fall_times[w], end[w] = False, "policy_nonfinite", t, k
        if not alive.any():
            break
        if not finite.all():  # the ended worlds' physics is not looked at again; keep it finite for the others
            joint = JointCommand(_nan_to_zero(joint.feedforward), _nan_to_zero(joint.target))
        sim.apply(joint)
        try:
            sim.advance()
        except RuntimeError as err:
            log.warning("the simulator failed at t = %.3f s (%s); every running world ends there as diverged", t, err)
            for w in np.flatnonzero(alive):
                alive[w], reasons[w], fall_times[w], end[w] = False, "diverged", t, k
            break

        m, c = sim.measure(), sim.contacts()
        for key, value in (("time", np.full(worlds, m.time)), ("rpy", m.rpy), ("lin_vel", m.lin_vel),
                           ("ang_vel", m.ang_vel), ("command", command), ("torque", m.torque),
                           ("joint_vel", m.joint_vel), ("feet", c.feet), ("height", m.height),
                           ("position", m.base_position)):
            trace[key].append(value)
        if recorder is not None and alive[0]:
            recorder.log_step(sim, controller.kind.value, StepSample(
                time=m.time, command=command[0], base_position=m.base_position[0], rpy=m.rpy[0], lin_vel=m.lin_vel[0],
                ang_vel=m.ang_vel[0], torque=m.torque[0], feedforward=_host(joint.feedforward[0]),
                pd_weight=controller.pd_weight))
        for w in np.flatnonzero(alive):
            links = [spec.termination_links[i] for i in np.flatnonzero(c.termination[w])]
            reason = fall_reason(bool(m.finite[w]), links, float(m.rpy[w, 0]), float(m.rpy[w, 1]), float(m.height[w]),
                                 max_tilt, min_height)
            if reason is not None:
                alive[w], reasons[w], fall_times[w], end[w] = False, reason, m.time, k + 1
        if not alive.any():
            break
    if recorder is not None:
        recorder.end(controller.kind.value)

    arrays = {key: np.stack(values) if values else None for key, values in trace.items()}  # (T, W, ...)
    out = []
    for w in range(worlds):
        n = min(int(end[w]), len(trace["time"]))
        samples = RolloutSamples(**{key: [] if arrays[key] is None else list(arrays[key][:n, w])
                                    for key in trace})
        metrics = rollout_metrics(samples, sim.torque_limits, spec.feet, reasons[w], fall_times[w], duration,
                                  nominal_base_height(spec))
        out.append(WorldRollout(samples, reasons[w], fall_times[w], metrics))
    return out


def _nan_to_zero(values: Array) -> Array:
    import torch

    if isinstance(values, torch.Tensor):
        return torch.nan_to_num(values, nan=0.0, posinf=0.0, neginf=0.0)
    return np.nan_to_num(values, nan=0.0, posinf=0.0, neginf=0.0)


def _host(values: Array) -> np.ndarray:
    """A host NumPy copy."""
    import torch

    if isinstance(values, torch.Tensor):
        return values.detach().to("cpu", copy=True).numpy()
    return np.array(values)


@dataclass
class RolloutRecord:
    """One rollout as the reports store it.

    Attributes:
        simulator: ``newton`` or ``drake``.
        controller: Controller name.
        level: Roughness level of the ground (0: flat).
        seed: Seed (command schedule; Drake: terrain too).
        metrics: :func:`decap_diff.metrics.rollout_metrics`; deterministic for a seed.
        terrain: The terrain record (``Terrain.to_dict`` and its box count).
        commands: The command schedule, plain data.
        timing: Seconds and steps; not part of the deterministic metrics.
        trace: Per-step traces (:func:`trace_of`), or ``None``.
    """

    simulator: str
    controller: str
    level: int
    seed: int
    metrics: dict[str, Any]
    terrain: dict[str, Any]
    commands: list[dict[str, Any]]
    timing: dict[str, Any] = field(default_factory=dict)
    trace: dict[str, list] | None = None

    def to_dict(self) -> dict[str, Any]:
        """Plain-data form, as the reports store it."""
        return asdict(self)


def terrain_record(terrain: Any) -> dict[str, Any]:
    """A terrain's record in a :class:`RolloutRecord`: ``Terrain.to_dict`` plus its number of boxes."""
    return {**terrain.to_dict(), "boxes": int(len(terrain.boxes(depth=0.01)[0]))}


def schedule_record(schedule: Sequence[CommandSegment]) -> list[dict[str, Any]]:
    """A command schedule as plain data."""
    return [asdict(segment) for segment in schedule]


def trace_of(samples: RolloutSamples) -> dict[str, list]:
    """Plain-data traces of a rollout: time, roll, pitch, height, planar velocity, yaw rate, command."""
    return {"time": [float(t) for t in samples.time], "roll": [float(r[0]) for r in samples.rpy],
            "pitch": [float(r[1]) for r in samples.rpy], "height": [float(h) for h in samples.height],
            "lin_vel": [np.asarray(v[:2]).tolist() for v in samples.lin_vel],
            "yaw_rate": [float(w[2]) for w in samples.ang_vel],
            "command": [np.asarray(c).tolist() for c in samples.command]}
