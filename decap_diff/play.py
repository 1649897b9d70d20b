"""``python -m decap_diff.play POLICY [--sidecar FILE]``: the Newton backend of the deployment loop, and its CLI.

A policy (a bundle, or a foreign ONNX/TorchScript network with its sidecar, :mod:`decap_diff.deploy.policy`) runs
every requested controller (:mod:`decap_diff.deploy.controllers`) in a :class:`DeployEnv` (a :class:`LeggedEnv`)
of ``--worlds`` worlds, world ``i`` with seed ``--seed + i``, through :func:`decap_diff.deploy.loop.run_rollouts`,
the loop the Drake backend (``verify/rollout.py``) runs too: the same command schedules (:mod:`decap_diff.commands`:
the seeded one, ``--commands constant:VX,VY,WZ`` or ``--commands FILE``), the same spawn (standing still at the
default pose and the spec's spawn height), the same fall and metric definitions (:mod:`decap_diff.metrics`), the
same records and the same rerun recorder (:mod:`decap_diff.deploy.recording`), so its figures compare one to one
with ``verify/drake_rollout.py`` (``verify/sim2sim.py`` compares the two on level 0). ``--terrain KIND --level L``
puts every world on the seeded terrain that ``verify/drake_rollout.py`` builds for the same kind, level, seed and
size (``--terrain-size``; Drake's default size depends on the commands, so pass it to both to compare).

:class:`NewtonSimulator` is the backend: the policy's observation terms from the env's frame (the term table of
:mod:`decap_diff.deploy.terms`, permuted by joint name), the controller's τ_ff, q* and PD weight held over the
period and applied at every physics substep by the env's torque kernel ``τ = clamp(τ_ff + w·(Kp (q* − q) − Kd q̇),
±τ_max)`` with the controller's gains (:meth:`~decap_diff.sim.env.LeggedEnv.set_pd_gains`). Worlds are not reset: a
world's rollout ends at its first fall, as in Drake.

The rerun recording (``--rerun``) holds the first world of each controller; its entities are those of
:mod:`decap_diff.deploy.recording`; the bundle's DecAP prior at export is in ``world/info``.
"""

from __future__ import annotations

import argparse
import logging
import sys
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np
import torch

from decap_diff.commands import CommandSegment, rollout_schedule
from decap_diff.deploy import loop
from decap_diff.deploy.controllers import CONTROLLERS, Controller, JointCommand, select_controllers  # noqa: F401
from decap_diff.deploy.controllers import REQUIRED_NETWORKS as _REQUIRED_NETWORKS
from decap_diff.deploy.policy import DeployPolicy, PolicyError, from_bundle, load_policy, policy_command_range
from decap_diff.deploy.report import summary_table as _summary_table
from decap_diff.deploy.report import write_json
from decap_diff.deploy.terms import CONTROLLER_TERMS, OBS_TERMS
from decap_diff.metrics import aggregate, collapse_height, roll_pitch_yaw
from decap_diff.policies.bundle import BundleError, PolicyBundle
from decap_diff.robots import get_spec
from decap_diff.robots.spec import RobotSpec
from decap_diff.sim.env import LeggedEnv

log = logging.getLogger(__name__)

FORMAT = "decap_diff.play"
VERSION = 1

REQUIRED_NETWORKS: dict[str, tuple[str, ...]] = {kind.value: names for kind, names in _REQUIRED_NETWORKS.items()}
"""Networks each controller runs, by controller name."""

class PlayError(PolicyError):
    """A policy does not fit the Newton env or the request (names the file and the problem)."""


@dataclass
class PlayCfg:
    """Settings of a play run.

    Attributes:
        duration: Rollout length [s].
        worlds: Parallel worlds per controller; world ``i`` uses seed ``seed + i``.
        seed: Seed of the first world (command schedule).
        device: ``cpu``, ``cuda`` or ``cuda:N``; empty selects CUDA when present.
        command_range: Largest |v_x| [m/s], |v_y| [m/s], |ω_z| [rad/s] of the seeded schedule; ``None``: the
            policy's training ranges (as the Drake report takes them), else
            :data:`decap_diff.commands.DEFAULT_COMMAND_RANGE`.
        max_tilt: |roll| or |pitch| beyond this is a fall [rad].
        min_base_height: A base height below this is a fall [m]; ``None``: where the level base's
            collision shapes reach the ground (:func:`decap_diff.metrics.collapse_height`).
        graph: Capture the physics substeps in a graph (``False`` steps them eagerly; for debugging and tests).
        reset_joint_scale: Spawn joint angles are the default pose times U(lo, hi), drawn per world and joint from
            ``seed``; (1, 1), the default, spawns at the default pose, as the Drake rollout does.
        reset_base_vel: Spawn base linear and angular velocities are U(−v, v) per axis [m/s, rad/s]; 0 (default)
            spawns standing still.
        terrain: Ground kind (``decap_diff.terrain.KINDS``): ``flat`` (default), ``boards``, ``steps``,
            ``heightfield``, at roughness ``level`` on a ``terrain_size`` m square, seed ``terrain_seed``; every
            world stands on the same ground (Drake's seeded terrain of the same kind, level, size and seed is the same
            ground).
        level: Roughness level (0: flat).
        terrain_size: Side of the terrain square [m].
        terrain_seed: Terrain seed.
        constant_command: Hold this (v_x, v_y, ω_z) for the whole rollout instead of the seeded schedule (as
            ``verify/drake_rollout.py --commands constant:VX,VY,WZ``).
        command_segments: Follow this fixed schedule (``--commands FILE``) instead of the seeded one.
    """

    duration: float = 10.0
    worlds: int = 1
    seed: int = 0
    device: str = ""
    command_range: tuple[float, float, float] | None = None
    max_tilt: float = 1.0
    min_base_height: float | None = None
    graph: bool = True
    reset_joint_scale: tuple[float, float] = (1.0, 1.0)
    reset_base_vel: float = 0.0
    terrain: str = "flat"
    level: int = 0
    terrain_size: float = 8.0
    terrain_seed: int = 0
    constant_command: tuple[float, float, float] | None = None
    command_segments: tuple[CommandSegment, ...] | None = None

    @property
    def seeds(self) -> list[int]:
        """The seed of each world."""
        return [self.seed + i for i in range(self.worlds)]


# --------------------------------------------------------------------------------------------------- checks


def as_policy(policy: DeployPolicy | PolicyBundle, source: str = "<bundle>") -> DeployPolicy:
    """A :class:`DeployPolicy` from itself or from a bundle in memory."""
    return policy if isinstance(policy, DeployPolicy) else from_bundle(policy, source)


def available_controllers(policy: DeployPolicy | PolicyBundle) -> list[str]:
    """The controllers a policy supports (its networks and deployment gains), in :data:`CONTROLLERS` order."""
    from decap_diff.deploy.controllers import available_controllers as available

    return [kind.value for kind in available(as_policy(policy))]


def parse_controllers(text: str | Sequence[str] | None, policy: DeployPolicy | PolicyBundle,
                      source: str = "<bundle>") -> list[str]:
    """Controllers from ``"torque,assisted"`` (or a list; ``None``: every supported one); unknown or unsupported
    ones raise :class:`PlayError`."""
    try:
        return [kind.value for kind in select_controllers(as_policy(policy, source), text)]
    except PolicyError as err:
        raise PlayError(str(err)) from None


def check_bundle(policy: DeployPolicy | PolicyBundle, source: str = "<bundle>") -> RobotSpec:
    """Check that a policy fits the Newton env of its robot; return the robot's spec.

    Checks: the robot exists; its joints are the spec's actuated joints (any order) with the spec's default pose (the
    env spawns at it); every observation term is one of the term table with the env's dim, and a bundle's scales are
    the env's (a bundle whose layout differs from the env that trained it was edited or mixed up); control_dt is an
    even multiple of the physics step (the env's substep ping-pong).

    Raises:
        PlayError: Naming the file, the field and what was expected.
    """
    policy = as_policy(policy, source)
    source = policy.source if source == "<bundle>" else source
    try:
        spec = get_spec(policy.robot)
    except ValueError as err:
        raise PlayError(f"{source}: {err}") from None
    unknown = [n for n in policy.joint_names if n not in spec.joint_names]
    missing = [n for n in spec.joint_names if n not in policy.joint_names]
    if unknown or missing:
        raise PlayError(f"{source}: joint_names do not match robot {spec.name!r}: not in the model {unknown}, not "
                        f"driven {missing}; model joints {spec.joint_names}")
    default = dict(zip(policy.joint_names, policy.default_joint_pos, strict=True))
    off = {n: (float(default[n]), spec.default_joint_pos[n]) for n in spec.joint_names
           if abs(default[n] - spec.default_joint_pos[n]) > 1e-5}
    if off:
        raise PlayError(f"{source}: default_joint_pos differs from robot {spec.name!r}'s (policy, spec) {off}; the "
                        "Newton env spawns at and measures joint_pos_rel from the spec's pose")
    joint_count, foot_count = spec.dof_count, len(spec.feet)
    for i, term in enumerate(policy.obs_layout):
        where = f"{source}: obs_layout[{i}] ({term.name})"
        if term.name not in OBS_TERMS:
            raise PlayError(f"{where}: the Newton env has no such observation term; valid: {', '.join(OBS_TERMS)}")
        table = OBS_TERMS[term.name]
        dim = table.dim(joint_count, foot_count)
        if term.dim != dim:
            raise PlayError(f"{where}: dim {term.dim}, the env's is {dim}")
        env_scale = np.broadcast_to(np.asarray(table.scale, dtype=float), (dim,))
        scale = np.broadcast_to(np.asarray(term.scale, dtype=float), (dim,))
        if policy.origin == "bundle" and not np.allclose(scale, env_scale, rtol=1e-6, atol=0.0):
            raise PlayError(f"{where}: scale {term.scale}, the env's is {table.scale}")
    decimation = _decimation(policy)
    if decimation % 2:
        raise PlayError(f"{source}: control_dt {policy.control_dt} s is {decimation} x sim_dt {_sim_dt(policy)} s; the "
                        "Newton env needs an even number of substeps")
    return spec


def _sim_dt(policy: DeployPolicy) -> float:
    """The physics step: the policy's, else the env's default."""
    from decap_diff.sim.model import SimCfg

    return policy.sim_dt if policy.sim_dt is not None else SimCfg().dt


def _decimation(policy: DeployPolicy) -> int:
    return round(policy.control_dt / _sim_dt(policy))


def command_range_of(policy: DeployPolicy | PolicyBundle, requested: Sequence[float] | None,
                     ) -> tuple[tuple[float, ...], str]:
    """The command range of the seeded schedule and where it came from, chosen as the Drake report chooses it."""
    return policy_command_range(as_policy(policy), requested)


# --------------------------------------------------------------------------------------------------- env


class DeployEnv(LeggedEnv):
    """A :class:`LeggedEnv` that applies a deployment controller's command and never resets its worlds after
    construction.

    Each substep applies ``τ = clamp(τ_ff + w·(Kp (q* − q) − Kd q̇), ±τ_max)`` with the τ_ff, q* and w of
    :meth:`hold` (env joint order) and the gains written by :meth:`~decap_diff.sim.env.LeggedEnv.set_pd_gains`; the
    actions passed to :meth:`step` are not applied.

    Args:
        cfg: Environment settings.
        sim: Physics settings.
        seed: Seed of the env's random draws.
    """

    def __init__(self, cfg, sim, seed: int = 0) -> None:
        super().__init__(cfg, sim, seed=seed)
        self.auto_reset = False  # a world's rollout ends at its fall (decided by the loop), as in Drake
        self.held_feedforward = torch.zeros(self.num_envs, self.num_actions, device=self.torch_device)
        """Feed-forward torques τ_ff [N·m], shape (world_count, joint_count), env joint order."""
        self.held_target = self.default_joint_pos.expand(self.num_envs, -1).clone()
        """Joint targets q* [rad], shape (world_count, joint_count), env joint order."""
        self.held_weight = 0.0
        """Weight w of the PD term."""

    def hold(self, feedforward: torch.Tensor, target: torch.Tensor, weight: float) -> None:
        """Apply τ_ff [N·m] and q* [rad] (each (world_count, joint_count), env joint order) with PD weight w from the
        next step on."""
        self.held_feedforward.copy_(feedforward)
        self.held_target.copy_(target)
        self.held_weight = float(weight)

    def _apply_action(self) -> None:
        self.tau_ff.copy_(self.held_feedforward)
        self.q_target.copy_(self.held_target)
        self.pd_weight.fill_(self.held_weight)


def _sim_cfg(policy: DeployPolicy, worlds: int, device: str, graph: bool = True):
    """Physics settings: the policy's time steps, its training run's solver settings where it records them."""
    from decap_diff.sim.model import SimCfg

    keep = {f.name for f in fields(SimCfg)} - {"device", "world_count", "dt", "decimation", "graph"}
    values = {k: v for k, v in policy.sim_settings.items() if k in keep}
    if policy.min_armature and "min_armature" in keep:
        values.setdefault("min_armature", policy.min_armature)
    return SimCfg(device=device, world_count=worlds, dt=_sim_dt(policy), decimation=_decimation(policy), graph=graph,
                  **values)


def build_env(policy: DeployPolicy | PolicyBundle, controller: str, cfg: PlayCfg) -> DeployEnv:
    """A :class:`DeployEnv` of ``cfg.worlds`` worlds on ``cfg.terrain`` with one controller's gains and limits."""
    from decap_diff.sim.env import CommandCfg, EnvCfg
    from decap_diff.terrain import TerrainCfg

    policy = as_policy(policy)
    spec = get_spec(policy.robot)
    names = [term.name for term in policy.obs_layout]
    env_cfg = EnvCfg(
        robot=policy.robot,
        action_mode="torque",  # DeployEnv applies the controller's command itself
        episode_length_s=cfg.duration + 1.0,
        obs_clip=policy.obs_clip,
        action_clip=policy.action_clip,
        rewards={},
        imitation_rewards={},
        policy_obs=names,
        critic_obs=names,
        reset_joint_scale=cfg.reset_joint_scale,  # by default standing still at the default pose, as in Drake
        reset_base_vel=cfg.reset_base_vel,
        max_tilt=cfg.max_tilt,
        commands=CommandCfg(resample_s=0.0),
        terrain=TerrainCfg(kind=cfg.terrain, roughness=cfg.level if cfg.terrain != "flat" else 0,
                           size=(cfg.terrain_size, cfg.terrain_size), seed=cfg.terrain_seed),
    )
    env = DeployEnv(env_cfg, _sim_cfg(policy, cfg.worlds, cfg.device, cfg.graph), seed=cfg.seed)
    to_env = [policy.joint_names.index(n) for n in spec.joint_names]
    kp, kd = Controller(policy, controller).gains
    effort = np.array([j.effort for j in spec.actuated_joints], dtype=float)
    limits = np.minimum(np.asarray(policy.torque_limits, dtype=float)[to_env], effort)
    env.set_pd_gains(kp[to_env], kd[to_env], limits)
    return env


# --------------------------------------------------------------------------------------------------- simulator


def _host(tensor: torch.Tensor) -> np.ndarray:
    """A host copy of a tensor (``.cpu()`` of a CPU tensor would alias the env's live state buffers)."""
    return tensor.detach().to("cpu", copy=True).numpy()


def _frame_terms(env: LeggedEnv, policy: DeployPolicy | PolicyBundle, names: Sequence[str]) -> dict[str, torch.Tensor]:
    """Raw terms ``names`` of the env's current frame, joint-indexed ones in the policy's joint order."""
    from decap_diff.sim import terms

    to_policy = [env.spec.joint_names.index(n) for n in policy.joint_names]
    values = {}
    for name in names:
        value = terms.OBS_TERMS[name].fn(env.frame)
        values[name] = value[:, to_policy] if OBS_TERMS[name].joint_indexed else value
    return values


def policy_observation(env: LeggedEnv, policy: DeployPolicy | PolicyBundle, last_action: torch.Tensor | None = None,
                       ) -> torch.Tensor:
    """A network's observation: the env's terms of the current frame in the policy's layout and joint order.

    Args:
        env: The env (its :attr:`LeggedEnv.frame` is read).
        policy: The policy (layout, scales, clips, joint order).
        last_action: The network's own previous raw output, shape (world_count, J), policy joint order; ``None``
            takes the env's last action.

    Returns:
        Observations, shape (world_count, obs_dim); equal to ``env.obs_policy`` for a policy in the env's joint
        order and its own last action.
    """
    values = _frame_terms(env, policy, [term.name for term in policy.obs_layout])
    if last_action is not None:
        values["last_action"] = last_action
    return policy.observation(values)


class NewtonSimulator:
    """The worlds of a :class:`DeployEnv` as a :class:`decap_diff.deploy.loop.Simulator` (see the module docstring).

    Observations and commands stay torch tensors on the env's device; the measurements are host copies.

    Args:
        env: A fresh env from :func:`build_env`.
        policy: The policy it runs.
        pd_weight: Weight w of the PD term in the torque law (the controller's).
    """

    def __init__(self, env: DeployEnv, policy: DeployPolicy, pd_weight: float) -> None:
        spec = env.spec
        self.env, self.policy, self.spec = env, policy, spec
        self.world_count, self.terrain = env.num_envs, env.terrain
        self.joint_names = list(policy.joint_names)
        dev = env.torch_device
        self.to_env = torch.as_tensor([policy.joint_names.index(n) for n in spec.joint_names], device=dev)
        self.to_policy = [spec.joint_names.index(n) for n in policy.joint_names]
        effort = np.array([j.effort for j in spec.actuated_joints], dtype=float)
        self.torque_limits = np.minimum(np.asarray(policy.torque_limits, dtype=float), effort[self.to_policy])
        self.observed = [t.name for t in policy.obs_layout if t.name not in CONTROLLER_TERMS]
        self.com_b = torch.as_tensor(spec.link(spec.base).inertial.com, dtype=torch.float32, device=dev)
        self.actions = torch.zeros(env.num_envs, env.num_actions, device=dev)
        self.pd_weight = float(pd_weight)
        self.steps = 0

    def observe(self) -> dict[str, torch.Tensor]:
        """The policy's terms of the current frame, policy joint order, on the env's device."""
        return _frame_terms(self.env, self.policy, self.observed)

    def apply(self, command: JointCommand) -> None:
        """Hold the command's τ_ff and q* (permuted to the env's joint order)."""
        self.env.hold(command.feedforward[:, self.to_env], command.target[:, self.to_env], self.pd_weight)

    def advance(self) -> None:
        """One env step (its decimation substeps)."""
        self.env.step(self.actions)
        self.steps += 1

    def measure(self) -> loop.Measurement:
        """Host copies of the frame; the base velocity is the origin's (Newton's free joint gives the COM's)."""
        env, f = self.env, self.env.frame
        W = env.num_envs
        lin_vel = f.base_lin_vel_b - torch.cross(f.base_ang_vel_b, self.com_b.expand(W, 3), dim=-1)  # COM -> origin
        finite = torch.isfinite(env.joint_q).all(dim=1) & torch.isfinite(env.joint_qd).all(dim=1)
        return loop.Measurement(time=self.steps * self.policy.control_dt, base_position=_host(f.base_pos_w),
                           rpy=roll_pitch_yaw(_host(f.base_quat_w)), lin_vel=_host(lin_vel),
                           ang_vel=_host(f.base_ang_vel_b), torque=_host(env.joint_torque[:, self.to_policy]),
                           joint_vel=_host(f.joint_vel[:, self.to_policy]), height=_host(f.base_height),
                           finite=_host(finite))

    def contacts(self) -> loop.Contacts:
        """Feet and termination links touching the ground."""
        env = self.env
        return loop.Contacts(feet=_host(env.frame.foot_contact > 0),
                        termination=_host(env.body_contact[:, env.termination_index] > 0))

    def body_poses(self, world: int) -> tuple[list[str], np.ndarray]:
        """Spec link names and poses of one world's bodies, shape (B, 7)."""
        return list(self.env.layout.body_names), _host(self.env.body_q[world])


def build_simulator(policy: DeployPolicy | PolicyBundle, controller: str, cfg: PlayCfg, env: DeployEnv | None = None,
                    ) -> tuple[NewtonSimulator, Controller]:
    """The Newton simulator of one controller (``env``, or a fresh one from :func:`build_env`) and the controller,
    its networks on the env's device."""
    env = env or build_env(policy, controller, cfg)
    law = Controller(as_policy(policy).to(env.torch_device), controller)
    return NewtonSimulator(env, law.policy, law.pd_weight), law


# --------------------------------------------------------------------------------------------------- rollout


@dataclass
class ControllerRun:
    """The rollouts of one controller (one per world) and what the player measured.

    Attributes:
        controller: Controller name.
        device: The env's Warp device (``cpu``, ``cuda:0``).
        records: One plain-data :class:`decap_diff.deploy.loop.RolloutRecord` per world.
        timing: Wall seconds of the env build and the rollout loop, control steps run.
    """

    controller: str
    device: str
    records: list[dict[str, Any]]
    timing: dict[str, float]


def run_controller(policy: DeployPolicy | PolicyBundle, controller: str, cfg: PlayCfg, recorder: Any = None,
                   env: DeployEnv | None = None) -> ControllerRun:
    """Roll out one controller of a checked policy in ``cfg.worlds`` Newton worlds for ``cfg.duration``.

    Args:
        policy: The policy (see :func:`check_bundle`).
        controller: ``position``, ``torque`` or ``assisted``.
        cfg: Play settings.
        recorder: Records the first world, if given (:class:`decap_diff.deploy.recording.RerunRecorder`).
        env: A fresh env from :func:`build_env` for this controller (built here when ``None``).

    Returns:
        The per-world records and timing.
    """
    policy = as_policy(policy)
    spec = get_spec(policy.robot)
    wall = time.perf_counter()
    env = env or build_env(policy, controller, cfg)
    build_s = time.perf_counter() - wall
    sim, law = build_simulator(policy, controller, cfg, env)
    command_range, _ = command_range_of(policy, cfg.command_range)
    schedules = [rollout_schedule(s, cfg.duration, command_range, cfg.constant_command, cfg.command_segments)
                 for s in cfg.seeds]
    min_height = cfg.min_base_height if cfg.min_base_height is not None else collapse_height(spec)
    loop_start = time.perf_counter()
    worlds = loop.run_rollouts(sim, law, schedules, cfg.duration, max_tilt=cfg.max_tilt, min_height=min_height,
                          recorder=recorder, seed=cfg.seeds[0])
    loop_s = time.perf_counter() - loop_start
    terrain = loop.terrain_record(env.terrain)
    ran = sim.steps
    timing = {"build_wall_s": build_s, "loop_wall_s": loop_s, "control_steps": ran, "worlds": env.num_envs,
              "wall_s_per_step": loop_s / max(ran, 1)}
    records = []
    for seed, world, schedule in zip(cfg.seeds, worlds, schedules, strict=True):
        n = len(world.samples.time)
        records.append(loop.RolloutRecord(
            simulator="newton", controller=controller, level=cfg.level, seed=int(seed), metrics=world.metrics,
            terrain=terrain, commands=loop.schedule_record(schedule),
            timing={"sim_time_s": n * policy.control_dt, "control_steps": n}).to_dict())
        log.info("%s seed %d: %s", controller, seed,
                 f"fell ({world.fall_reason}) at {world.fall_time:.2f} s" if world.fall_reason else "survived")
    return ControllerRun(controller, env.device, records, timing)


def play(policy: DeployPolicy | PolicyBundle, controllers: Sequence[str], cfg: PlayCfg, source: str = "<bundle>",
         rerun_path: str | Path | None = None, video_path: str | Path | None = None, viewer: str = "none",
         viser_port: int = 8080) -> dict[str, Any]:
    """Roll out each controller of a checked policy and return the play report (the ``--json`` document).

    Args:
        policy: The policy (checked with :func:`check_bundle`).
        controllers: Controllers to run.
        cfg: Play settings.
        source: The policy's file.
        rerun_path: Write a rerun recording of the first world of every controller here.
        video_path: Write an MP4 of the first world of every controller here
            (:class:`decap_diff.viewers.VideoRecorder`).
        viewer: Show the first world live: ``viser`` (a web page on ``viser_port``), ``gl`` (a window) or ``none``.
        viser_port: Port of the viser viewer.

    Returns:
        ``format``, ``version``, ``policy`` (source, robot, networks, prior), ``settings``, ``records`` (one per
        controller and world, :class:`decap_diff.deploy.loop.RolloutRecord`), ``aggregates``
        (:func:`decap_diff.metrics.aggregate`), ``performance`` (per controller: build and loop wall seconds) and
        ``device``.
    """
    policy = as_policy(policy, source)
    spec = check_bundle(policy, source)
    command_range, range_source = command_range_of(policy, cfg.command_range)
    summary = policy.summary
    recorder = None
    if rerun_path is not None:
        from decap_diff.deploy.recording import RerunRecorder

        prior = summary.get("prior")
        prior = "none" if prior is None else (f"{prior['schedule']}, weight {prior['weight']:.4f} at step "
                                              f"{prior['step']}")
        recorder = RerunRecorder(rerun_path, application="decap_diff_play", recording_id=f"{policy.robot}-newton",
                                 info=f"policy {source}\nsimulator newton\nrobot {policy.robot}\ncontrollers "
                                      f"{', '.join(controllers)}\ncommand range {tuple(command_range)}\n"
                                      f"DecAP prior at export: {prior}")
    from decap_diff import viewers
    from decap_diff.deploy.recording import Recorders
    from decap_diff.sim.model import device_name

    recorders = Recorders([r for r in (recorder,) if r is not None])
    if video_path is not None:
        recorders.recorders.append(viewers.VideoRecorder(video_path, policy.control_dt))
    if viewer != "none":
        recorders.recorders.append(viewers.LiveRecorder(viewer, policy.control_dt, viser_port))
    runs = []
    try:
        for controller in controllers:
            runs.append(run_controller(policy, controller, cfg, recorders if recorders.recorders else None))
    finally:
        recorders.finish()
    records = [r for run in runs for r in run.records]
    min_height = cfg.min_base_height if cfg.min_base_height is not None else collapse_height(spec)
    return {
        "format": FORMAT,
        "version": VERSION,
        "simulator": "newton",
        "device": device_name(runs[0].device) if runs else None,
        "policy": {"source": source, "origin": policy.origin, "robot": policy.robot,
                   "networks": sorted(policy.networks), "control_dt": policy.control_dt, "sim_dt": _sim_dt(policy),
                   "git_commit": summary.get("git_commit"), "prior": summary.get("prior")},
        "settings": {"duration": cfg.duration, "worlds": cfg.worlds, "seeds": cfg.seeds,
                     "controllers": list(controllers), "level": cfg.level, "terrain_kind": cfg.terrain,
                     "dt": _sim_dt(policy), "decimation": _decimation(policy),
                     "command_range": list(command_range), "command_range_source": range_source,
                     "constant_command": None if cfg.constant_command is None else list(cfg.constant_command),
                     "command_file": (None if cfg.command_segments is None
                                      else loop.schedule_record(cfg.command_segments)),
                     "max_tilt": cfg.max_tilt, "min_base_height": min_height, "contact": "MuJoCo-Warp",
                     "rerun": None if rerun_path is None else str(rerun_path),
                     "video": None if video_path is None else str(video_path)},
        "records": records,
        "aggregates": aggregate(records),
        "performance": {run.controller: run.timing for run in runs},
    }



def summary_table(report: Mapping[str, Any]) -> str:
    """A plain-text table of a play report's aggregates, one row per controller."""
    return _summary_table(report["aggregates"])


# --------------------------------------------------------------------------------------------------- CLI


def build_parser() -> argparse.ArgumentParser:
    """The command-line parser."""
    from decap_diff.deploy import cli

    parser = cli.parser(
        "python -m decap_diff.play",
        "Newton rollouts of a policy (a bundle, or a foreign ONNX/TorchScript network with --sidecar) through the\n"
        "deployment loop verify/drake_rollout.py runs in Drake: the same commands, falls and outcomes. Prints a table\n"
        "per controller (falls, outcomes, tracking, attitude, torque); --json writes the records, --rerun a recording.",
        "  python -m decap_diff.play runs/go1/T/policy.pt --rerun go1.rrd\n"
        "  python -m decap_diff.play policy.pt --controllers torque --video go1.mp4   # headless MP4\n"
        "  python -m decap_diff.play policy.pt --controllers torque --commands constant:0.4,0,0 --worlds 4\n"
        "  python -m decap_diff.play policy.pt --commands walk.yaml   # segments: [{duration_s: 3, vx: 0.4}, ...]\n"
        "  python -m decap_diff.play policy.onnx --sidecar policy.yaml --terrain boards --level 1")
    cli.add_rollout_arguments(parser)
    parser.add_argument("--rerun", help="write a rerun recording (.rrd) of the first world of every controller")
    parser.add_argument("--video", help="write an MP4 of the first world of every controller, rendered headless by "
                        "Newton's GL viewer (needs the viewer extra and an EGL library)")
    parser.add_argument("--viewer", default="none", choices=("none", "viser", "gl"),
                        help="watch the first world live in Newton's viser (web page) or GL (window) viewer, at "
                        "real-time speed (none)")
    parser.add_argument("--viser-port", type=cli.positive(int), default=8080, help="port of --viewer viser (8080)")
    parser.add_argument("--worlds", type=cli.positive(int), default=1,
                        help="parallel worlds per controller; world i uses seed SEED + i (1)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the first world (0)")
    parser.add_argument("--device", type=cli.device, default="",
                        help="cpu, cuda or cuda:N (default: CUDA when present)")
    parser.add_argument("--json", help="write the metrics per rollout and the aggregates here")
    parser.add_argument("--terrain", default="flat", choices=("flat", "boards", "steps", "heightfield"),
                        help="ground (flat); with --level >= 1 the seeded terrain verify/drake_rollout.py builds "
                        "for the same level, seed and --terrain-size")
    parser.add_argument("--level", type=cli.non_negative_int, default=0, help="roughness level of --terrain (0)")
    parser.add_argument("--terrain-size", type=cli.positive(float), default=8.0, help="terrain side [m] (8)")
    parser.add_argument("--terrain-seed", type=int, default=0, help="terrain seed (0)")
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run the CLI; returns the exit code (0 success, 2 bad input)."""
    from decap_diff.deploy import cli
    from decap_diff.viewers import ViewerUnavailable

    args = build_parser().parse_args(argv)
    cli.start(args)  # one torch thread: torch's pool contends with Warp's CPU kernels (a 40x slowdown on 2 cores)
    try:
        policy = load_policy(cli.policy_source(args))
        check_bundle(policy, args.policy)
        controllers = parse_controllers(args.controllers, policy, args.policy)
    except (BundleError, PolicyError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    import warp as wp

    wp.config.log_level = wp.LOG_WARNING  # no init banner, no "Module ... load" line per kernel module on stdout
    cfg = PlayCfg(duration=args.duration, worlds=args.worlds, seed=args.seed, device=args.device,
                  command_range=args.command_range, max_tilt=args.max_tilt, min_base_height=args.min_base_height,
                  terrain=args.terrain, level=args.level, terrain_size=args.terrain_size,
                  terrain_seed=args.terrain_seed, constant_command=args.commands.constant,
                  command_segments=args.commands.segments)
    try:
        report = play(policy, controllers, cfg, str(args.policy), args.rerun, args.video, args.viewer,
                      args.viser_port)
    except ViewerUnavailable as err:  # its message says why and what works instead
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(summary_table(report))
    if args.json:
        print(f"json: {write_json(args.json, report)}")
    if args.rerun:
        print(f"rerun recording: {args.rerun} (open it with: rerun {args.rerun})")
    if args.video:
        print(f"video: {args.video} (any video player)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
