"""Drake rollouts of a deployable policy: one controller, one roughness level, one seed; metrics and sweeps.

A rollout builds its own plant (the robot's SDF twin, point contact, SAP, the controller's PD gains and the
torque limits set before ``Finalize``), spawns the robot standing above the local ground, and runs a plain Python
loop at the control rate: read the state, build the observation, run the networks, fix the actuation and desired
state input ports, ``Simulator.AdvanceTo`` the next control time (Drake's joint PD acts at every physics step).

Joints are mapped by name: the policy's joint order is translated to the plant's position, velocity and actuator
indices once, and every array a controller sees or returns is in the policy's order.

Conventions of the samples (one per control period, taken at its end):
- base velocities are expressed in the base frame; roll/pitch/yaw are Drake's ``RollPitchYaw`` (extrinsic X-Y-Z);
- torques are Drake's net actuation (feed-forward plus PD, clamped), policy joint order;
- a fall ends the rollout: a termination link (the spec's ``termination_links``) touches the ground, |roll| or
  |pitch| exceeds ``max_tilt``, or the base is less than ``min_base_height`` above the ground under it.

Commands and metrics come from :mod:`decap_diff.commands` and :mod:`decap_diff.metrics` (shared with the Newton
player, so both simulators use one definition). Imports pydrake, numpy, torch and
decap_diff.{commands,metrics,policies,robots,terrain} only (never Warp, Newton or decap_diff.sim).
"""

from __future__ import annotations

import dataclasses
import logging
import math
import multiprocessing
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from decap_diff.commands import (  # noqa: F401
    DEFAULT_COMMAND_RANGE,
    CommandSegment,
    command_at,
    command_schedule,
    constant_schedule,
)
from decap_diff.metrics import RolloutSamples as _Samples
from decap_diff.metrics import collapse_height, rollout_metrics
from decap_diff.metrics import fall_reason as _shared_fall_reason
from decap_diff.robots import get_spec
from decap_diff.robots.spec import RobotSpec, nominal_base_height
from decap_diff.terrain import Terrain, TerrainCfg, generate
from verify.controllers import Controller, ControllerKind
from verify.policy import DeployPolicy, PolicyError, PolicySource, joint_permutation, load_policy

log = logging.getLogger(__name__)

GRAVITY_DIRECTION = np.array([0.0, 0.0, -1.0])
"""Unit gravity direction in the world frame."""


@dataclass
class RolloutCfg:
    """Settings shared by every rollout of a sweep.

    Attributes:
        duration: Rollout length [s].
        dt: Drake physics step [s]; the policy's control_dt must be an integer multiple of it.
        terrain_kind: Rough terrain kind for levels >= 1 (``decap_diff.terrain.KINDS``); level 0 is flat.
        terrain_size: Terrain grid side [m]; ``None``: 2 x (1 m + the distance one quarter-length segment at
            full speed covers), rounded up to whole cells.
        terrain_cell: Terrain column width [m].
        command_range: Largest commanded |v_x| [m/s], |v_y| [m/s], |ω_z| [rad/s]: the training ranges (defaults:
            decap_diff's env commands ±0.5 m/s, ±0.5 rad/s and its imitation grid's ±0.25 m/s lateral; see
            :func:`verify.policy.training_command_range`).
        max_tilt: Roll or pitch beyond this is a fall [rad].
        min_base_height: Base height above the ground under it below which the robot has fallen [m]; ``None``:
            where the level base's collision shapes reach the ground (:func:`decap_diff.metrics.collapse_height`).
        keep_trace: Keep the per-step traces (time, attitude, velocities, commands) in the result.
        constant_command: Hold this (v_x, v_y, ω_z) for the whole rollout instead of the seeded forward, lateral,
            turn, stop schedule; None keeps the schedule.
    """

    duration: float = 10.0
    dt: float = 0.002
    terrain_kind: str = "boards"
    terrain_size: float | None = None
    terrain_cell: float = 0.1
    command_range: tuple[float, float, float] = DEFAULT_COMMAND_RANGE
    max_tilt: float = 1.0
    min_base_height: float | None = None
    keep_trace: bool = False
    constant_command: tuple[float, float, float] | None = None

    def base_height_threshold(self, spec: RobotSpec) -> float:
        """Base height above the ground below which the robot has fallen [m] (see ``min_base_height``)."""
        if self.min_base_height is not None:
            return self.min_base_height
        return collapse_height(spec)

    def terrain_side(self) -> float:
        """Side of the square terrain grid [m] (see ``terrain_size``)."""
        if self.terrain_size is not None:
            side = self.terrain_size
        elif self.constant_command is not None:  # the whole rollout at one speed, in any direction from the spawn
            side = 2.0 * (1.0 + math.hypot(*self.constant_command[:2]) * self.duration)
        else:
            side = 2.0 * (1.0 + 0.25 * max(self.command_range[:2]) * self.duration)
        cells = math.ceil(side / (2.0 * self.terrain_cell) - 1e-9) * 2
        return cells * self.terrain_cell


@dataclass(frozen=True)
class RolloutTask:
    """One rollout of a sweep: which controller on which ground with which seed."""

    controller: str
    level: int
    seed: int
    rerun_path: str | None = None
    keep_trace: bool = False


# --------------------------------------------------------------------------------------------------- state


@dataclass
class RobotState:
    """The robot's state as a controller sees it.

    Attributes:
        time: Simulation time [s].
        base_position: Base origin in the world [m], shape (3,).
        base_quaternion: Base orientation (w, x, y, z), shape (4,).
        base_rotation: R_WB, base axes in world coordinates, shape (3, 3).
        base_lin_vel: Base origin velocity in the base frame [m/s], shape (3,).
        base_ang_vel: Base angular velocity in the base frame [rad/s], shape (3,).
        joint_pos: Joint positions [rad], shape (J,), policy order.
        joint_vel: Joint velocities [rad/s], shape (J,), policy order.
    """

    time: float
    base_position: np.ndarray
    base_quaternion: np.ndarray
    base_rotation: np.ndarray
    base_lin_vel: np.ndarray
    base_ang_vel: np.ndarray
    joint_pos: np.ndarray
    joint_vel: np.ndarray

    @property
    def projected_gravity(self) -> np.ndarray:
        """Gravity unit vector in the base frame, shape (3,)."""
        return self.base_rotation.T @ GRAVITY_DIRECTION

    @property
    def roll_pitch_yaw(self) -> np.ndarray:
        """Roll, pitch, yaw [rad] of R_WB = Rz(yaw) Ry(pitch) Rx(roll), shape (3,)."""
        r = self.base_rotation
        return np.array([math.atan2(r[2, 1], r[2, 2]), math.asin(max(-1.0, min(1.0, -r[2, 0]))),
                         math.atan2(r[1, 0], r[0, 0])])

    def finite(self) -> bool:
        """True when every figure is finite."""
        return bool(np.all(np.isfinite(self.base_position)) and np.all(np.isfinite(self.joint_pos))
                    and np.all(np.isfinite(self.joint_vel)) and np.all(np.isfinite(self.base_lin_vel)))


def read_robot_state(plant, plant_context, base_body, q_index: np.ndarray, v_index: np.ndarray) -> RobotState:
    """The robot's state from a plant context, independent of Drake's floating-base coordinate layout.

    Drake's quaternion floating joint stores q = [qw qx qy qz x y z] and v = [ω_W, v_W] (both world-frame); this
    reads the base pose and spatial velocity through the plant instead and rotates the velocities into the base
    frame.

    Args:
        plant: The MultibodyPlant.
        plant_context: Its context.
        base_body: The floating base body.
        q_index: Plant position index of each policy joint, shape (J,).
        v_index: Plant velocity index of each policy joint, shape (J,).
    """
    pose = plant.EvalBodyPoseInWorld(plant_context, base_body)
    velocity = plant.EvalBodySpatialVelocityInWorld(plant_context, base_body)
    rotation = pose.rotation().matrix()
    q = plant.GetPositions(plant_context)
    v = plant.GetVelocities(plant_context)
    return RobotState(
        time=float(plant_context.get_time()),
        base_position=np.array(pose.translation()),
        base_quaternion=np.array(pose.rotation().ToQuaternion().wxyz()),
        base_rotation=rotation,
        base_lin_vel=rotation.T @ velocity.translational(),
        base_ang_vel=rotation.T @ velocity.rotational(),
        joint_pos=q[q_index],
        joint_vel=v[v_index],
    )


def observation_terms(state: RobotState, command: np.ndarray, default_joint_pos: np.ndarray) -> dict[str, np.ndarray]:
    """Raw observation terms (every name of :data:`verify.policy.OBS_TERMS` but ``last_action``)."""
    return {
        "projected_gravity": state.projected_gravity,
        "base_lin_vel": state.base_lin_vel,
        "base_ang_vel": state.base_ang_vel,
        "commands": command,
        "joint_pos_rel": state.joint_pos - default_joint_pos,
        "joint_vel": state.joint_vel,
    }


# --------------------------------------------------------------------------------------------------- plant


def rollout_terrain(level: int, seed: int, cfg: RolloutCfg) -> Terrain:
    """The seeded ground of a rollout: flat for level 0, ``cfg.terrain_kind`` at roughness ``level`` otherwise.

    The terrain seed is the rollout seed, so every level of one seed shares its layout (thicker with the level).
    """
    side = cfg.terrain_side()
    kind = "flat" if level == 0 else cfg.terrain_kind
    return generate(TerrainCfg(kind=kind, roughness=int(level), size=(side, side), cell=cfg.terrain_cell,
                               seed=int(seed), spawn=[[0.0, 0.0]]))


@dataclass
class RolloutPlant:
    """A plant built for one controller and the policy-order handles of its robot.

    Attributes:
        twin: The Drake twin (diagram, plant, model instance).
        spec: The robot spec.
        q_index: Plant position index of each policy joint, shape (J,).
        v_index: Plant velocity index of each policy joint, shape (J,).
        input_index: Index of each policy joint in the model instance's actuation / desired-state vectors.
        torque_limits: Effort limits Drake clamps to [N·m], shape (J,), policy order.
    """

    twin: Any
    spec: RobotSpec
    q_index: np.ndarray
    v_index: np.ndarray
    input_index: np.ndarray
    torque_limits: np.ndarray


class _DropHalfSpaceWarning(logging.Filter):
    """Drops Drake's note that half-spaces take no part in deformable contact (there is none here)."""

    def filter(self, record: logging.LogRecord) -> bool:
        return "deformable contact" not in record.getMessage()


def _quiet_half_space_warning() -> None:
    import pydrake.common  # noqa: F401  (routes Drake's log to the "drake" logger)

    drake_log = logging.getLogger("drake")
    if not any(isinstance(f, _DropHalfSpaceWarning) for f in drake_log.filters):
        drake_log.addFilter(_DropHalfSpaceWarning())


def build_rollout_plant(policy: DeployPolicy, controller: Controller, terrain: Terrain | None, dt: float,
                        ) -> RolloutPlant:
    """The robot's Drake twin with the controller's PD gains, the torque limits and the policy's training armature
    floor (``policy.min_armature``), on ``terrain``.

    Torque limits are the smaller of the policy's and the robot's effort limits (the robot's motors cannot exceed
    theirs; a policy trained with lower limits is held to those).

    Raises:
        PolicyError: If a policy joint is not in the plant.
    """
    from verify.drake_plant import build_twin

    _quiet_half_space_warning()
    spec = get_spec(policy.robot)
    effort = {j.name: j.effort for j in spec.actuated_joints}
    kp, kd = controller.gains
    limits = np.minimum(policy.torque_limits, [effort[n] for n in policy.joint_names])
    gains = {name: (float(kp[i]), float(kd[i])) for i, name in enumerate(policy.joint_names)}
    twin = build_twin(spec, dt=dt, terrain=terrain, pd_gains=gains,
                      effort_limits=dict(zip(policy.joint_names, limits.tolist(), strict=True)),
                      min_armature=policy.min_armature)
    plant = twin.plant
    missing = [n for n in policy.joint_names if not plant.HasJointNamed(n, twin.robot)]
    if missing:
        raise PolicyError(f"{policy.source}: joint(s) {missing} are not in the Drake model of {spec.name}")
    permutation = joint_permutation(policy.joint_names, twin.joint_names)
    instance_actuators = [int(i) for i in plant.GetJointActuatorIndices()
                          if plant.get_joint_actuator(i).model_instance() == twin.robot]
    input_position = {index: k for k, index in enumerate(instance_actuators)}
    input_index = np.array([input_position[int(twin.actuator_index[p])] for p in permutation])
    return RolloutPlant(twin, spec, twin.q_index[permutation], twin.v_index[permutation], input_index, limits)


# --------------------------------------------------------------------------------------------------- rollout


@dataclass
class RolloutResult:
    """One rollout's outcome.

    Attributes:
        controller: Controller name.
        level: Roughness level.
        seed: Seed (terrain and commands).
        metrics: Plain-data metrics (see :func:`rollout_metrics`); deterministic for a seed.
        terrain: The terrain record (``Terrain.to_dict``).
        commands: The command schedule, plain data.
        timing: CPU and wall seconds (build, simulation), steps; not part of the deterministic metrics.
        trace: Per-step traces (with ``RolloutCfg.keep_trace``), plain lists.
    """

    controller: str
    level: int
    seed: int
    metrics: dict[str, Any]
    terrain: dict[str, Any]
    commands: list[dict[str, Any]]
    timing: dict[str, float]
    trace: dict[str, list] | None = None

    def to_dict(self) -> dict[str, Any]:
        """Plain-data form, as report.json stores it."""
        return asdict(self)


def run_rollout(policy: DeployPolicy, controller: ControllerKind | str, level: int, seed: int,
                cfg: RolloutCfg | None = None, recorder: Any = None) -> RolloutResult:
    """Simulate one controller of ``policy`` on the level-``level`` ground of ``seed`` for ``cfg.duration``.

    Args:
        policy: The policy (checked by :func:`verify.policy.load_policy`).
        controller: ``position``, ``torque`` or ``assisted``.
        level: Roughness level (0 = flat).
        seed: Terrain and command seed.
        cfg: Rollout settings.
        recorder: Optional :class:`verify.recording.RerunRecorder` (or anything with ``start`` / ``log_step`` /
            ``finish``) fed every control period.

    Returns:
        The metrics, records and timing.

    Raises:
        PolicyError: If the policy does not fit the plant or the time steps do not divide.
    """
    from pydrake.systems.analysis import Simulator

    cfg = cfg or RolloutCfg()
    cpu_start, wall_start = time.process_time(), time.perf_counter()
    law = Controller(policy, controller)
    decimation = policy.control_dt / cfg.dt
    if abs(decimation - round(decimation)) > 1e-6 or round(decimation) < 1:
        raise PolicyError(f"{policy.source}: control_dt {policy.control_dt} s is not an integer multiple of the "
                          f"Drake step dt {cfg.dt} s")
    terrain = rollout_terrain(level, seed, cfg)
    built = build_rollout_plant(policy, law, terrain, cfg.dt)
    spec, twin = built.spec, built.twin
    plant = twin.plant
    context = twin.diagram.CreateDefaultContext()
    plant_context = plant.GetMyMutableContextFromRoot(context)

    from verify.drake_plant import set_standing_state

    joint_pos = np.zeros(spec.dof_count)
    joint_pos[joint_permutation(policy.joint_names, twin.joint_names)] = policy.default_joint_pos
    ground = float(terrain.spawn_height(0.0, 0.0))
    set_standing_state(twin, spec, context, height=ground + spec.spawn_height, joint_pos=joint_pos)

    count = policy.joint_count
    actuation = np.zeros(count)
    desired = np.zeros(2 * count)
    actuation_value = plant.get_actuation_input_port(twin.robot).FixValue(plant_context, actuation)
    desired_value = plant.get_desired_state_input_port(twin.robot).FixValue(plant_context, desired)
    net_actuation_port = plant.get_net_actuation_output_port(twin.robot)
    contact_port = plant.get_contact_results_output_port()
    simulator = Simulator(twin.diagram, context)
    simulator.Initialize()

    base = plant.GetBodyByName(spec.base, twin.robot)
    foot_bodies = [int(plant.GetBodyByName(name, twin.robot).index()) for name in spec.feet]
    termination = {int(plant.GetBodyByName(name, twin.robot).index()): name for name in spec.termination_links}
    world = int(plant.world_body().index())
    min_height = cfg.base_height_threshold(spec)
    schedule = (constant_schedule(cfg.duration, cfg.constant_command) if cfg.constant_command is not None
                else command_schedule(seed, cfg.duration, cfg.command_range))
    if recorder is not None:
        recorder.start(twin, spec, terrain, policy, law.kind.value, schedule)
    cpu_built = time.process_time()

    samples = _Samples()
    law.reset()
    state = read_robot_state(plant, plant_context, base, built.q_index, built.v_index)
    steps = round(cfg.duration / policy.control_dt)
    fall_reason, fall_time = None, None
    for k in range(steps):
        t = k * policy.control_dt
        command = command_at(schedule, t)
        joint_command = law.step(observation_terms(state, command, policy.default_joint_pos))
        if not (np.all(np.isfinite(joint_command.feedforward)) and np.all(np.isfinite(joint_command.target))):
            # the network's output, not the physics, went non-finite: end this rollout, not the sweep
            fall_reason, fall_time = "policy_nonfinite", t
            break
        actuation[built.input_index] = joint_command.feedforward
        desired[built.input_index] = joint_command.target
        desired[count + built.input_index] = joint_command.target_vel
        actuation_value.GetMutableData().get_mutable_value().SetFromVector(actuation)
        desired_value.GetMutableData().get_mutable_value().SetFromVector(desired)
        simulator.AdvanceTo((k + 1) * policy.control_dt)

        state = read_robot_state(plant, plant_context, base, built.q_index, built.v_index)
        torque = np.asarray(net_actuation_port.Eval(plant_context))[built.input_index]
        touching = _ground_contacts(contact_port.Eval(plant_context), world)
        rpy = state.roll_pitch_yaw
        height = float(state.base_position[2] - terrain.height_at(state.base_position[0], state.base_position[1]))
        samples.time.append(state.time)
        samples.rpy.append(rpy)
        samples.lin_vel.append(state.base_lin_vel)
        samples.ang_vel.append(state.base_ang_vel)
        samples.command.append(command)
        samples.torque.append(torque)
        samples.joint_vel.append(state.joint_vel)
        samples.feet.append(np.array([b in touching for b in foot_bodies]))
        samples.height.append(height)
        samples.position.append(state.base_position)
        if recorder is not None:
            recorder.log_step(state, plant_context, command, torque)

        fall_reason = _fall_reason(state, rpy, height, touching, termination, cfg.max_tilt, min_height)
        if fall_reason is not None:
            fall_time = state.time
            break
    if recorder is not None:
        recorder.finish()
    cpu_end, wall_end = time.process_time(), time.perf_counter()

    metrics = rollout_metrics(samples, built.torque_limits, spec.feet, fall_reason, fall_time, cfg.duration,
                              nominal_base_height(spec))
    timing = {"cpu_s": cpu_end - cpu_start, "build_cpu_s": cpu_built - cpu_start, "sim_cpu_s": cpu_end - cpu_built,
              "wall_s": wall_end - wall_start, "control_steps": len(samples.time),
              "physics_steps": len(samples.time) * round(decimation),
              "sim_time_s": samples.time[-1] if samples.time else 0.0}
    trace = None
    if cfg.keep_trace:
        trace = {"time": samples.time, "roll": [float(r[0]) for r in samples.rpy],
                 "pitch": [float(r[1]) for r in samples.rpy], "height": samples.height,
                 "lin_vel": [v[:2].tolist() for v in samples.lin_vel],
                 "yaw_rate": [float(w[2]) for w in samples.ang_vel],
                 "command": [c.tolist() for c in samples.command]}
    return RolloutResult(
        controller=law.kind.value,
        level=int(level),
        seed=int(seed),
        metrics=metrics,
        terrain={**terrain.to_dict(), "boxes": int(len(terrain.boxes()[0]))},
        commands=[asdict(segment) for segment in schedule],
        timing=timing,
        trace=trace,
    )


def _ground_contacts(results, world: int) -> set[int]:
    """Robot bodies touching the ground (any world-welded geometry) in a ContactResults."""
    touching = set()
    for i in range(results.num_point_pair_contacts()):
        info = results.point_pair_contact_info(i)
        a, b = int(info.bodyA_index()), int(info.bodyB_index())
        if a == world:
            touching.add(b)
        elif b == world:
            touching.add(a)
    return touching


def _fall_reason(state: RobotState, rpy: np.ndarray, height: float, touching: set[int], termination: dict[int, str],
                 max_tilt: float, min_height: float) -> str | None:
    touching_links = [name for body, name in termination.items() if body in touching]
    return _shared_fall_reason(state.finite(), touching_links, float(rpy[0]), float(rpy[1]), height, max_tilt,
                               min_height)


# --------------------------------------------------------------------------------------------------- sweeps

_WORKER: dict[str, Any] = {}


def _init_worker(source: PolicySource, cfg: RolloutCfg) -> None:
    import torch

    torch.set_num_threads(1)  # two threads per rollout cut the real-time factor 4x (DESIGN.md §3)
    _WORKER["policy"] = load_policy(source)
    _WORKER["cfg"] = cfg


def _run_task(task: RolloutTask) -> RolloutResult:
    return _execute(_WORKER["policy"], task, _WORKER["cfg"])


def _execute(policy: DeployPolicy, task: RolloutTask, cfg: RolloutCfg) -> RolloutResult:
    recorder = None
    if task.rerun_path is not None:
        from verify.recording import RerunRecorder

        recorder = RerunRecorder(task.rerun_path)
    cfg = dataclasses.replace(cfg, keep_trace=cfg.keep_trace or task.keep_trace)
    result = run_rollout(policy, task.controller, task.level, task.seed, cfg, recorder=recorder)
    log.info("%s level %d seed %d: %s in %.2f s CPU", task.controller, task.level, task.seed,
             f"fell ({result.metrics['fall_reason']}) at {result.metrics['fall_time']:.2f} s"
             if result.metrics["fell"] else "survived", result.timing["cpu_s"])
    return result


def sweep_tasks(controllers: Sequence[str], levels: Sequence[int], seeds: Sequence[int],
                rerun: tuple[str, int, int, str] | None = None) -> list[RolloutTask]:
    """Every (controller, level, seed) of a sweep, traces kept for the first seed.

    ``rerun = (controller, level, seed, path)`` records that rollout to ``path``.
    """
    tasks = []
    for controller in controllers:
        for level in levels:
            for seed in seeds:
                path = None
                if rerun is not None and (str(controller), level, seed) == tuple(rerun[:3]):
                    path = rerun[3]
                tasks.append(RolloutTask(str(controller), int(level), int(seed), path, keep_trace=seed == seeds[0]))
    return tasks


def run_sweep(source: PolicySource, tasks: Sequence[RolloutTask], cfg: RolloutCfg, jobs: int | None = None,
              policy: DeployPolicy | None = None,
              progress: Callable[[RolloutResult, int, int], None] | None = None) -> list[RolloutResult]:
    """Run rollouts, in ``jobs`` processes (spawned; each loads the policy and builds its own plants).

    Args:
        source: Where the policy comes from (each worker loads it).
        tasks: The rollouts.
        cfg: Settings shared by all rollouts.
        jobs: Worker processes; ``None``: the number of usable cores; 1 runs in this process.
        policy: The already loaded policy, used when running in this process.
        progress: Called with each result, the number done and the total.

    Returns:
        The results in ``tasks`` order (identical whatever ``jobs`` is: each rollout is deterministic).
    """
    jobs = jobs or len(os.sched_getaffinity(0))
    jobs = max(1, min(jobs, len(tasks)))
    results: list[RolloutResult | None] = [None] * len(tasks)
    if jobs == 1:
        import torch

        torch.set_num_threads(1)
        policy = policy or load_policy(source)
        for i, task in enumerate(tasks):
            results[i] = _execute(policy, task, cfg)
            if progress is not None:
                progress(results[i], i + 1, len(tasks))
        return results  # type: ignore[return-value]
    context = multiprocessing.get_context("spawn")
    # Longest first (recorded rollouts, rough ground) keeps both cores busy to the end.
    order = sorted(range(len(tasks)), key=lambda i: (tasks[i].rerun_path is None, -tasks[i].level, i))
    with context.Pool(jobs, initializer=_init_worker, initargs=(source, cfg)) as pool:
        done = 0
        for i, result in zip(order, pool.imap(_run_task, [tasks[i] for i in order], chunksize=1), strict=True):
            results[i] = result
            done += 1
            if progress is not None:
                progress(result, done, len(tasks))
    return results  # type: ignore[return-value]
