"""The Drake backend of the deployment loop: a policy's rollouts in a Drake twin of its robot, and sweeps of them.

:class:`DrakeSimulator` implements :class:`decap_diff.deploy.loop.Simulator` for one world: its own plant (the
robot's SDF twin, point contact, SAP, the controller's PD gains and the torque limits set before ``Finalize``), the
robot standing above the local ground, and per control period: fix the actuation (τ_ff) and desired state (q*, 0)
input ports, ``Simulator.AdvanceTo`` the next control time (Drake's joint PD acts at every physics step), read the
state. :func:`run_rollout` runs one controller, roughness level and seed through
:func:`decap_diff.deploy.loop.run_rollouts` (the loop the Newton player runs too); :func:`run_sweep` runs many in
worker processes.

Joints are mapped by name: the policy's joint order is translated to the plant's position, velocity and actuator
indices once, and every array the loop sees or hands over is in the policy's order.

Conventions of the samples (one per control period, taken at its end):
- base velocities are expressed in the base frame; roll/pitch/yaw are Drake's ``RollPitchYaw`` (extrinsic X-Y-Z);
- torques are Drake's net actuation (feed-forward plus PD, clamped), policy joint order;
- a fall ends the rollout: a termination link (the spec's ``termination_links``) touches the ground, |roll| or
  |pitch| exceeds ``max_tilt``, or the base is less than ``min_base_height`` above the ground under it.

Imports pydrake, numpy, torch and decap_diff.{commands,deploy,metrics,policies,robots,terrain} only (never Warp,
Newton or decap_diff.sim).
"""

from __future__ import annotations

import dataclasses
import logging
import math
import multiprocessing
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from decap_diff.commands import (  # noqa: F401  (command_schedule re-exported)
    DEFAULT_COMMAND_RANGE,
    CommandSegment,
    command_schedule,
    rollout_schedule,
    schedule_distance,
)
from decap_diff.deploy.controllers import Controller, ControllerKind, JointCommand
from decap_diff.deploy.loop import (
    Contacts,
    Measurement,
    RolloutRecord,
    run_rollouts,
    schedule_record,
    terrain_record,
    trace_of,
)
from decap_diff.deploy.policy import (
    DeployPolicy,
    PolicyError,
    PolicySource,
    joint_permutation,
    load_policy,
    require_terms,
)
from decap_diff.metrics import collapse_height
from decap_diff.robots import get_spec
from decap_diff.robots.spec import RobotSpec
from decap_diff.terrain import Terrain, TerrainCfg, generate

log = logging.getLogger(__name__)

GRAVITY_DIRECTION = np.array([0.0, 0.0, -1.0])
"""Unit gravity direction in the world frame."""

OBSERVABLE = ("projected_gravity", "base_lin_vel", "base_ang_vel", "commands", "joint_pos_rel", "joint_vel",
              "last_action")
"""Observation terms a Drake rollout builds (``commands`` and ``last_action`` come from the controller)."""

RolloutResult = RolloutRecord
"""One Drake rollout's record (``simulator`` ``"drake"``; ``timing`` holds CPU and wall seconds)."""


@dataclass
class RolloutCfg:
    """Settings shared by every rollout of a sweep.

    Attributes:
        duration: Rollout length [s].
        dt: Drake physics step [s]; the policy's control_dt must be an integer multiple of it.
        terrain_kind: Rough terrain kind for levels >= 1 (``decap_diff.terrain.KINDS``); level 0 is flat.
        terrain_size: Terrain grid side [m]; ``None``: 2 x (1 m + the distance the commands cover: one
            quarter-length segment at full speed for the seeded schedule, the whole fixed schedule otherwise), rounded
            up to whole cells.
        terrain_cell: Terrain column width [m].
        command_range: Largest commanded |v_x| [m/s], |v_y| [m/s], |ω_z| [rad/s] of the seeded schedule: the
            training ranges (defaults: decap_diff's env commands ±0.5 m/s, ±0.5 rad/s and its imitation grid's
            ±0.25 m/s lateral; see :func:`decap_diff.commands.training_command_range`).
        max_tilt: Roll or pitch beyond this is a fall [rad].
        min_base_height: Base height above the ground under it below which the robot has fallen [m]; ``None``:
            where the level base's collision shapes reach the ground (:func:`decap_diff.metrics.collapse_height`).
        keep_trace: Keep the per-step traces (time, attitude, velocities, commands) in the result.
        constant_command: Hold this (v_x, v_y, ω_z) for the whole rollout instead of the seeded forward, lateral,
            turn, stop schedule; None keeps the schedule.
        command_segments: Follow this fixed schedule (``--commands FILE``) instead of the seeded one.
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
    command_segments: tuple[CommandSegment, ...] | None = None

    def base_height_threshold(self, spec: RobotSpec) -> float:
        """Base height above the ground below which the robot has fallen [m] (see ``min_base_height``)."""
        if self.min_base_height is not None:
            return self.min_base_height
        return collapse_height(spec)

    def schedule(self, seed: int) -> list[CommandSegment]:
        """The command schedule of a rollout of ``seed`` (:func:`decap_diff.commands.rollout_schedule`)."""
        return rollout_schedule(seed, self.duration, self.command_range, self.constant_command, self.command_segments)

    def terrain_side(self) -> float:
        """Side of the square terrain grid [m] (see ``terrain_size``)."""
        if self.terrain_size is not None:
            side = self.terrain_size
        elif self.constant_command is not None or self.command_segments is not None:  # in any direction
            side = 2.0 * (1.0 + schedule_distance(self.schedule(0)))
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


def quiet_half_space_warning() -> None:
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

    quiet_half_space_warning()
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


# --------------------------------------------------------------------------------------------------- simulator


class DrakeSimulator:
    """One world of the Drake twin under one controller (:class:`decap_diff.deploy.loop.Simulator`).

    Args:
        policy: The policy (checked by :func:`decap_diff.deploy.policy.load_policy`).
        controller: The controller whose gains the plant gets.
        terrain: The ground.
        dt: Drake physics step [s]; the policy's control_dt is an integer multiple of it.

    Raises:
        PolicyError: If the policy does not fit the plant, observes what Drake does not build, or the time steps do
            not divide.
    """

    world_count = 1

    def __init__(self, policy: DeployPolicy, controller: Controller, terrain: Terrain, dt: float) -> None:
        from pydrake.systems.analysis import Simulator

        from verify.drake_plant import set_standing_state

        decimation = policy.control_dt / dt
        if abs(decimation - round(decimation)) > 1e-6 or round(decimation) < 1:
            raise PolicyError(f"{policy.source}: control_dt {policy.control_dt} s is not an integer multiple of the "
                              f"Drake step dt {dt} s")
        require_terms(policy, OBSERVABLE, "Drake")
        self.policy, self.terrain, self.decimation = policy, terrain, round(decimation)
        self.built = built = build_rollout_plant(policy, controller, terrain, dt)
        self.spec, self.twin = built.spec, built.twin
        self.joint_names = list(policy.joint_names)
        self.torque_limits = built.torque_limits
        plant, twin = self.twin.plant, self.twin
        self.plant = plant
        self.context = twin.diagram.CreateDefaultContext()
        self.plant_context = plant.GetMyMutableContextFromRoot(self.context)
        joint_pos = np.zeros(self.spec.dof_count)
        joint_pos[joint_permutation(policy.joint_names, twin.joint_names)] = policy.default_joint_pos
        ground = float(terrain.spawn_height(0.0, 0.0))
        set_standing_state(twin, self.spec, self.context, height=ground + self.spec.spawn_height, joint_pos=joint_pos)

        count = policy.joint_count
        self.actuation, self.desired = np.zeros(count), np.zeros(2 * count)
        self.actuation_value = plant.get_actuation_input_port(twin.robot).FixValue(self.plant_context, self.actuation)
        self.desired_value = plant.get_desired_state_input_port(twin.robot).FixValue(self.plant_context, self.desired)
        self.net_actuation_port = plant.get_net_actuation_output_port(twin.robot)
        self.contact_port = plant.get_contact_results_output_port()
        self.simulator = Simulator(twin.diagram, self.context)
        self.simulator.Initialize()
        self.base = plant.GetBodyByName(self.spec.base, twin.robot)
        self.bodies = [(link.name, plant.GetBodyByName(link.name, twin.robot)) for link in self.spec.links]
        self.feet = [int(plant.GetBodyByName(name, twin.robot).index()) for name in self.spec.feet]
        self.termination = [int(plant.GetBodyByName(name, twin.robot).index()) for name in self.spec.termination_links]
        self.world = int(plant.world_body().index())
        self.steps = 0
        self.state = self._read()

    def _read(self) -> RobotState:
        return read_robot_state(self.plant, self.plant_context, self.base, self.built.q_index, self.built.v_index)

    def observe(self) -> dict[str, np.ndarray]:
        """The raw terms of :data:`OBSERVABLE` but the controller's, shape (1, dim)."""
        state = self.state
        return {
            "projected_gravity": state.projected_gravity[None],
            "base_lin_vel": state.base_lin_vel[None],
            "base_ang_vel": state.base_ang_vel[None],
            "joint_pos_rel": (state.joint_pos - self.policy.default_joint_pos)[None],
            "joint_vel": state.joint_vel[None],
        }

    def apply(self, command: JointCommand) -> None:
        """Fix τ_ff and the desired state (q*, 0) on the robot's input ports."""
        count = self.policy.joint_count
        index = self.built.input_index
        self.actuation[index] = command.feedforward[0]
        self.desired[index] = command.target[0]
        self.desired[count + index] = 0.0
        self.actuation_value.GetMutableData().get_mutable_value().SetFromVector(self.actuation)
        self.desired_value.GetMutableData().get_mutable_value().SetFromVector(self.desired)

    def advance(self) -> None:
        """``AdvanceTo`` the next control time."""
        self.steps += 1
        self.simulator.AdvanceTo(self.steps * self.policy.control_dt)
        self.state = self._read()

    def measure(self) -> Measurement:
        """The state at the end of the last control period (Drake's net actuation as the torques)."""
        state = self.state
        torque = np.asarray(self.net_actuation_port.Eval(self.plant_context))[self.built.input_index]
        x, y = state.base_position[0], state.base_position[1]
        height = float(state.base_position[2] - self.terrain.height_at(x, y))
        return Measurement(time=state.time, base_position=state.base_position[None], rpy=state.roll_pitch_yaw[None],
                           lin_vel=state.base_lin_vel[None], ang_vel=state.base_ang_vel[None], torque=torque[None],
                           joint_vel=state.joint_vel[None], height=np.array([height]),
                           finite=np.array([state.finite()]))

    def contacts(self) -> Contacts:
        """Feet and termination links touching the ground (any world-welded geometry)."""
        touching = _ground_contacts(self.contact_port.Eval(self.plant_context), self.world)
        return Contacts(feet=np.array([[b in touching for b in self.feet]]),
                        termination=np.array([[b in touching for b in self.termination]], dtype=bool))

    def body_poses(self, world: int) -> tuple[list[str], np.ndarray]:
        """Spec link names and poses (position, quaternion x, y, z, w), shape (B, 7)."""
        poses = []
        for _, body in self.bodies:
            pose = self.plant.EvalBodyPoseInWorld(self.plant_context, body)
            w, x, y, z = pose.rotation().ToQuaternion().wxyz()
            poses.append([*pose.translation(), x, y, z, w])
        return [name for name, _ in self.bodies], np.asarray(poses)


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


# --------------------------------------------------------------------------------------------------- rollout


def run_rollout(policy: DeployPolicy, controller: ControllerKind | str, level: int, seed: int,
                cfg: RolloutCfg | None = None, recorder: Any = None) -> RolloutRecord:
    """Simulate one controller of ``policy`` on the level-``level`` ground of ``seed`` for ``cfg.duration``.

    Args:
        policy: The policy (checked by :func:`decap_diff.deploy.policy.load_policy`).
        controller: ``position``, ``torque`` or ``assisted``.
        level: Roughness level (0 = flat).
        seed: Terrain and command seed.
        cfg: Rollout settings.
        recorder: Fed every control period (a :class:`decap_diff.deploy.recording.RerunRecorder` or anything with
            ``begin`` / ``log_step`` / ``end``, see :class:`decap_diff.deploy.loop.Recorder`).

    Returns:
        The record: metrics (:func:`decap_diff.metrics.rollout_metrics`), terrain, commands, timing (CPU and wall
        seconds of the build and the simulation), traces with ``cfg.keep_trace``.

    Raises:
        PolicyError: If the policy does not fit the plant or the time steps do not divide.
    """
    cfg = cfg or RolloutCfg()
    cpu_start, wall_start = time.process_time(), time.perf_counter()
    law = Controller(policy, controller)
    terrain = rollout_terrain(level, seed, cfg)
    sim = DrakeSimulator(policy, law, terrain, cfg.dt)
    schedule = cfg.schedule(seed)
    cpu_built = time.process_time()
    (world,) = run_rollouts(sim, law, [schedule], cfg.duration, max_tilt=cfg.max_tilt,
                            min_height=cfg.base_height_threshold(sim.spec), recorder=recorder, seed=seed)
    cpu_end, wall_end = time.process_time(), time.perf_counter()
    samples = world.samples
    timing = {"cpu_s": cpu_end - cpu_start, "build_cpu_s": cpu_built - cpu_start, "sim_cpu_s": cpu_end - cpu_built,
              "wall_s": wall_end - wall_start, "control_steps": len(samples.time),
              "physics_steps": len(samples.time) * sim.decimation,
              "sim_time_s": float(samples.time[-1]) if samples.time else 0.0}
    return RolloutRecord(simulator="drake", controller=law.kind.value, level=int(level), seed=int(seed),
                         metrics=world.metrics, terrain=terrain_record(terrain), commands=schedule_record(schedule),
                         timing=timing, trace=trace_of(samples) if cfg.keep_trace else None)


# --------------------------------------------------------------------------------------------------- sweeps


@dataclass
class SweepPlan:
    """What a sweep runs: the policy, its controllers and the rollout settings (see :func:`prepare_sweep`).

    Attributes:
        source: Where the policy comes from (the worker processes load it again).
        policy: The loaded, checked policy.
        controllers: Controller names, in report order.
        cfg: The rollout settings.
        range_source: Where ``cfg.command_range`` came from.
    """

    source: PolicySource
    policy: DeployPolicy
    controllers: list[str]
    cfg: RolloutCfg
    range_source: str


def prepare_sweep(args: Any, **settings: Any) -> SweepPlan:
    """The sweep of the shared CLI options (:func:`decap_diff.deploy.cli.add_rollout_arguments`) plus ``settings``
    (other :class:`RolloutCfg` fields); each controller's plant is built once on flat ground, so that a joint, term
    or time-step problem stops before the sweep.

    Raises:
        BundleError: The policy's files are unreadable or invalid.
        PolicyError: The policy does not fit its robot, Drake or the request.
    """
    from decap_diff.deploy import cli
    from decap_diff.deploy.controllers import select_controllers
    from decap_diff.deploy.policy import policy_command_range

    source = cli.policy_source(args)
    policy = load_policy(source)
    controllers = [kind.value for kind in select_controllers(policy, args.controllers)]
    command_range, range_source = policy_command_range(policy, args.command_range)
    cfg = RolloutCfg(duration=args.duration, command_range=command_range, max_tilt=args.max_tilt,
                     min_base_height=args.min_base_height, constant_command=args.commands.constant,
                     command_segments=args.commands.segments, **settings)
    flat = rollout_terrain(0, 0, cfg)
    for name in controllers:
        DrakeSimulator(policy, Controller(policy, name), flat, cfg.dt)
    return SweepPlan(source, policy, controllers, cfg, range_source)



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
        from decap_diff.deploy.recording import RerunRecorder

        recorder = RerunRecorder(task.rerun_path, application="decap_diff_drake",
                                 recording_id=f"{policy.robot}-{task.controller}",
                                 info=f"policy {policy.source}\nsimulator drake\ncontroller {task.controller}\n"
                                      f"level {task.level}")
    cfg = dataclasses.replace(cfg, keep_trace=cfg.keep_trace or task.keep_trace)
    try:
        result = run_rollout(policy, task.controller, task.level, task.seed, cfg, recorder=recorder)
    finally:
        if recorder is not None:
            recorder.finish()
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
