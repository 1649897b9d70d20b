"""``python -m decap_diff.play POLICY``: Newton rollouts of a policy bundle (flat or seeded rough ground), metrics,
rerun recording.

Every requested deployment controller of the bundle runs in a :class:`DeployEnv` (a :class:`LeggedEnv`) of
``--worlds`` worlds, world ``i`` with seed ``--seed + i``: the seeded command schedule of the Drake report
(:mod:`decap_diff.commands`), the same spawn (standing still at the default pose and the spec's spawn height),
and the same fall and metric definitions (:mod:`decap_diff.metrics`), so its figures compare one to one with
``verify/drake_rollout.py`` (``verify/sim2sim.py`` compares the two on level 0). ``--terrain KIND --level L`` puts
every world on the seeded terrain that ``verify/drake_rollout.py`` builds for the same kind, level, seed and size
(``--terrain-size``; Drake's default size depends on the commands, so pass it to both to compare).

Controllers (the laws of ``verify/controllers.py``, applied at every physics substep by the env's torque kernel
``τ = clamp(τ_ff + w·(Kp (q* − q) − Kd q̇), ±τ_max)``):

- ``position``: the position network, env action mode ``position`` (τ_ff = 0, q* = default + s·a, w = 1), gains
  = the network's ``pd_gains``;
- ``torque``: the torque network alone, env action mode ``torque`` (τ_ff = s·a, w = 0);
- ``assisted``: the paper's deployment: the torque network's τ_ff plus the low-gain PD ``deployment_gains``
  toward the position network's q* (w = 1).

Each network sees the bundle's observation built from the env's terms (the bundle's layout must be the env's:
same term names, dims and scales), with its own previous raw output as ``last_action``. Worlds are not reset:
a world's rollout ends at its first fall, as in Drake.

The rerun recording (``--rerun``; entities under timeline ``time``, the first world of each controller):

- ``world/ground``: the ground; ``world/<controller>/robot/<link>``: link poses from ``env.body_q``, with the
  spec's collision primitives as static children; ``world/<controller>/base_path``: the base trajectory;
- ``<controller>/torques/<joint>``: applied joint torques [N·m]; ``<controller>/commands/{vx,vy,wz}`` and
  ``<controller>/velocity/{vx,vy,wz}`` (base frame, [m/s] and [rad/s]); ``<controller>/attitude/{roll,pitch}``;
- ``<controller>/prior/weight``: weight w of the PD term in the torque law (0 torque, 1 position and assisted) and
  ``<controller>/prior/pd_share``: the PD term's share of |τ|; the bundle's DecAP prior at export is in
  ``world/info``.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import sys
import time
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np
import torch

from decap_diff.commands import (
    DEFAULT_COMMAND_RANGE,
    CommandSegment,
    command_at,
    command_schedule,
    constant_schedule,
    parse_constant_command,
    training_command_range,
)
from decap_diff.metrics import (
    RolloutSamples,
    aggregate,
    collapse_height,
    fall_reason,
    format_outcomes,
    roll_pitch_yaw,
    rollout_metrics,
)
from decap_diff.policies.bundle import BundleError, PolicyBundle, load_bundle
from decap_diff.robots import get_spec
from decap_diff.robots.spec import RobotSpec, nominal_base_height
from decap_diff.sim.env import LeggedEnv

log = logging.getLogger(__name__)

FORMAT = "decap_diff.play"
VERSION = 1

CONTROLLERS = ("position", "torque", "assisted")
"""Deployment controllers, in report order."""

REQUIRED_NETWORKS: dict[str, tuple[str, ...]] = {
    "position": ("position",),
    "torque": ("torque",),
    "assisted": ("torque", "position"),
}
"""Networks each controller runs (the first is the one whose output is the env's action)."""

_JOINT_TERMS = ("joint_pos_rel", "joint_vel", "last_action")
"""Observation terms indexed by joint (permuted between the bundle's and the env's joint order)."""


class PlayError(ValueError):
    """A bundle does not fit the Newton env or the request (names the file and the problem)."""


@dataclass
class PlayCfg:
    """Settings of a play run.

    Attributes:
        duration: Rollout length [s].
        worlds: Parallel worlds per controller; world ``i`` uses seed ``seed + i``.
        seed: Seed of the first world (command schedule).
        device: ``cpu``, ``cuda`` or ``cuda:N``; empty selects CUDA when present.
        command_range: Largest |v_x| [m/s], |v_y| [m/s], |ω_z| [rad/s] of the commands; ``None``: the bundle's
            training ranges (as the Drake report takes them), else :data:`DEFAULT_COMMAND_RANGE`.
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

    @property
    def seeds(self) -> list[int]:
        """The seed of each world."""
        return [self.seed + i for i in range(self.worlds)]


# --------------------------------------------------------------------------------------------------- checks


def available_controllers(bundle: PolicyBundle) -> list[str]:
    """The controllers a bundle supports (its networks and deployment gains), in :data:`CONTROLLERS` order."""
    out = []
    for name in CONTROLLERS:
        if all(n in bundle.networks for n in REQUIRED_NETWORKS[name]):
            if name == "assisted" and bundle.deployment_gains is None:
                continue
            out.append(name)
    return out


def parse_controllers(text: str | Sequence[str], bundle: PolicyBundle, source: str = "<bundle>") -> list[str]:
    """Controllers from ``"torque,assisted"`` (or a list); unknown or unsupported ones raise :class:`PlayError`."""
    items = [i.strip() for i in (text.split(",") if isinstance(text, str) else text) if i.strip()]
    unknown = [i for i in items if i not in CONTROLLERS]
    if unknown or not items:
        raise PlayError(f"unknown controller(s) {unknown or items}; valid controllers: {', '.join(CONTROLLERS)}")
    supported = available_controllers(bundle)
    missing = [i for i in items if i not in supported]
    if missing:
        raise PlayError(f"{source}: controller(s) {missing} need networks {[REQUIRED_NETWORKS[m] for m in missing]} "
                        f"(and deployment_gains for assisted); the bundle has networks {sorted(bundle.networks)}, "
                        f"deployment gains {'yes' if bundle.deployment_gains is not None else 'no'}")
    return list(dict.fromkeys(items))


def check_bundle(bundle: PolicyBundle, source: str = "<bundle>") -> RobotSpec:
    """Check that a bundle fits the Newton env of its robot; return the robot's spec.

    Checks: the robot exists; its joints are the spec's actuated joints (any order) with the spec's default pose;
    every observation term is one the env computes, with the env's dim and scale; the action scales are uniform
    (the env takes one per mode); control_dt is an even multiple of sim_dt (the env's substep ping-pong).

    Raises:
        PlayError: Naming the file, the field and what was expected.
    """
    from decap_diff.sim import terms

    try:
        spec = get_spec(bundle.robot)
    except ValueError as err:
        raise PlayError(f"{source}: {err}") from None
    unknown = [n for n in bundle.joint_names if n not in spec.joint_names]
    missing = [n for n in spec.joint_names if n not in bundle.joint_names]
    if unknown or missing:
        raise PlayError(f"{source}: joint_names do not match robot {spec.name!r}: not in the model {unknown}, not "
                        f"driven {missing}; model joints {spec.joint_names}")
    default = dict(zip(bundle.joint_names, bundle.default_joint_pos, strict=True))
    off = {n: (default[n], spec.default_joint_pos[n]) for n in spec.joint_names
           if abs(default[n] - spec.default_joint_pos[n]) > 1e-5}
    if off:
        raise PlayError(f"{source}: default_joint_pos differs from robot {spec.name!r}'s (bundle, spec) {off}; the "
                        "Newton env spawns at and measures joint_pos_rel from the spec's pose")
    joint_count, foot_count = spec.dof_count, len(spec.feet)
    for i, term in enumerate(bundle.obs_layout):
        where = f"{source}: obs_layout[{i}] ({term.name})"
        if term.name not in terms.OBS_TERMS:
            raise PlayError(f"{where}: the Newton env has no such observation term; valid: "
                            f"{', '.join(terms.OBS_TERMS)}")
        env_term = terms.OBS_TERMS[term.name]
        dim = env_term.dim(joint_count, foot_count)
        if term.dim != dim:
            raise PlayError(f"{where}: dim {term.dim}, the env's is {dim}")
        env_scale = np.broadcast_to(np.asarray(env_term.scale, dtype=float), (dim,))
        scale = np.broadcast_to(np.asarray(term.scale, dtype=float), (dim,))
        if not np.allclose(scale, env_scale, rtol=1e-6, atol=0.0):
            raise PlayError(f"{where}: scale {term.scale}, the env's is {env_term.scale}")
    for name, network in bundle.networks.items():
        scale = np.atleast_1d(np.asarray(network.action_scale, dtype=float))
        if not np.allclose(scale, scale[0]):
            raise PlayError(f"{source}: networks.{name}.action.scale {network.action_scale} is not uniform; the env "
                            "takes one action scale per mode")
    if bundle.decimation % 2:
        raise PlayError(f"{source}: control_dt {bundle.control_dt} s is {bundle.decimation} x sim_dt "
                        f"{bundle.sim_dt} s; the Newton env needs an even number of substeps")
    return spec


def controller_gains(bundle: PolicyBundle, controller: str) -> tuple[np.ndarray, np.ndarray]:
    """PD gains of a controller (kp [N·m/rad], kd [N·m·s/rad]), each shape (J,), bundle joint order."""
    count = bundle.joint_count
    if controller == "position":
        gains = bundle.network("position").pd_gains
    elif controller == "assisted":
        gains = bundle.deployment_gains
    else:
        return np.zeros(count), np.zeros(count)
    return np.asarray(gains.kp, dtype=float), np.asarray(gains.kd, dtype=float)


def command_range_of(bundle: PolicyBundle, requested: Sequence[float] | None) -> tuple[tuple[float, ...], str]:
    """The command range and where it came from, chosen as ``verify/drake_rollout.py`` chooses it."""
    if requested is not None:
        return tuple(float(v) for v in requested), "--command-range"
    trained = training_command_range(bundle.config, torque="torque" in bundle.networks)
    if trained is not None:
        return trained, "the policy's training config"
    return DEFAULT_COMMAND_RANGE, "default"


# --------------------------------------------------------------------------------------------------- env


class DeployEnv(LeggedEnv):
    """A :class:`LeggedEnv` that runs a deployment controller and never resets its worlds after construction.

    ``position`` and ``torque`` are the env's own action modes; ``assisted`` runs mode ``torque`` and adds, in
    :meth:`_apply_action`, the PD toward :attr:`assist_target` with weight 1, so each substep applies
    ``τ = clamp(s·a + Kp (q* − q) − Kd q̇, ±τ_max)`` with the gains written by
    :meth:`~decap_diff.sim.env.LeggedEnv.set_pd_gains`.

    Args:
        cfg: Environment settings (action mode ``position`` or ``torque``).
        sim: Physics settings.
        assisted: Add the PD toward :attr:`assist_target` to the torque mode.
        seed: Seed of the env's random draws.
    """

    def __init__(self, cfg, sim, assisted: bool = False, seed: int = 0) -> None:
        super().__init__(cfg, sim, seed=seed)
        if assisted and self.cfg.action_mode != "torque":
            raise ValueError(f"the assisted controller runs action mode 'torque', got {self.cfg.action_mode!r}")
        self.assisted = assisted
        self.assist_target = self.default_joint_pos.expand(self.num_envs, -1).clone()
        """Joint targets q* of the assisted PD [rad], shape (world_count, joint_count), env joint order."""
        self.auto_reset = False  # a world's rollout ends at its fall (decided by the player), as in Drake

    def _apply_action(self) -> None:
        super()._apply_action()
        if self.assisted:
            self.q_target.copy_(self.assist_target)
            self.pd_weight.fill_(1.0)



def _sim_cfg(bundle: PolicyBundle, worlds: int, device: str, graph: bool = True):
    """Physics settings: the bundle's time steps, its training run's solver settings where it records them."""
    from decap_diff.sim.model import SimCfg

    trained = bundle.config.get("sim") if isinstance(bundle.config.get("sim"), Mapping) else {}
    keep = {f.name for f in fields(SimCfg)} - {"device", "world_count", "dt", "decimation", "graph"}
    values = {k: v for k, v in trained.items() if k in keep}
    return SimCfg(device=device, world_count=worlds, dt=bundle.sim_dt, decimation=bundle.decimation, graph=graph,
                  **values)


def build_env(bundle: PolicyBundle, controller: str, cfg: PlayCfg) -> DeployEnv:
    """A :class:`DeployEnv` of ``cfg.worlds`` worlds on ``cfg.terrain`` for one controller of a checked bundle."""
    from decap_diff.sim.env import CommandCfg, EnvCfg
    from decap_diff.terrain import TerrainCfg

    spec = get_spec(bundle.robot)
    names = [term.name for term in bundle.obs_layout]
    mode = "position" if controller == "position" else "torque"
    scales = {name: float(np.atleast_1d(net.action_scale)[0]) for name, net in bundle.networks.items()}
    env_cfg = EnvCfg(
        robot=bundle.robot,
        action_mode=mode,
        position_action_scale=scales.get("position", 0.25),
        torque_action_scale=scales.get("torque", 8.0),
        episode_length_s=cfg.duration + 1.0,
        obs_clip=bundle.obs_clip,
        action_clip=bundle.action_clip,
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
    env = DeployEnv(env_cfg, _sim_cfg(bundle, cfg.worlds, cfg.device, cfg.graph), assisted=controller == "assisted",
                    seed=cfg.seed)
    layout = env.observation_layout()
    if [t["name"] for t in layout] != names or env.cfg.policy_obs != names:
        raise PlayError(f"the env's policy observation {env.cfg.policy_obs} differs from the bundle's {names}")
    to_env = [bundle.joint_names.index(n) for n in spec.joint_names]
    kp, kd = controller_gains(bundle, controller)
    effort = np.array([j.effort for j in spec.actuated_joints], dtype=float)
    limits = np.minimum(np.asarray(bundle.torque_limits, dtype=float)[to_env], effort)
    env.set_pd_gains(kp[to_env], kd[to_env], limits)
    return env


# --------------------------------------------------------------------------------------------------- rollout


@dataclass
class ControllerRun:
    """The rollouts of one controller (one per world) and what the player measured.

    Attributes:
        controller: Controller name.
        device: The env's Warp device (``cpu``, ``cuda:0``).
        records: One plain-data record per world: ``simulator``, ``controller``, ``level``, ``seed``,
            ``metrics`` (:func:`decap_diff.metrics.rollout_metrics`), ``terrain``, ``commands``, ``timing``.
        timing: Wall seconds of the env build and the rollout loop, control steps run.
    """

    controller: str
    device: str
    records: list[dict[str, Any]]
    timing: dict[str, float]


def _host(tensor: torch.Tensor) -> np.ndarray:
    """A host copy of a tensor (``.cpu()`` of a CPU tensor would alias the env's live state buffers)."""
    return tensor.detach().to("cpu", copy=True).numpy()


def policy_observation(env: LeggedEnv, bundle: PolicyBundle, last_action: torch.Tensor | None = None,
                       ) -> torch.Tensor:
    """A network's observation: the env's terms of the current frame in the bundle's layout and joint order.

    Args:
        env: The env (its :attr:`LeggedEnv.frame` is read).
        bundle: The bundle (layout, scales, clips, joint order).
        last_action: The network's own previous raw output, shape (world_count, J), bundle joint order; ``None``
            takes the env's last action (the network whose output the env applied).

    Returns:
        Observations, shape (world_count, obs_dim); equal to ``env.obs_policy`` for a bundle in the env's joint
        order and its own last action.
    """
    from decap_diff.sim import terms

    spec = env.spec
    to_bundle = [spec.joint_names.index(n) for n in bundle.joint_names]
    values = {}
    for term in bundle.obs_layout:
        value = terms.OBS_TERMS[term.name].fn(env.frame)
        values[term.name] = value[:, to_bundle] if term.name in _JOINT_TERMS else value
    if last_action is not None:
        values["last_action"] = last_action
    return bundle.observation(values)


def _actors(bundle: PolicyBundle, names: Sequence[str], device: torch.device) -> dict[str, torch.nn.Module]:
    return {name: bundle.actor(name).to(device) for name in names}


def run_controller(bundle: PolicyBundle, controller: str, cfg: PlayCfg, recorder: NewtonRecorder | None = None,
                   env: DeployEnv | None = None) -> ControllerRun:
    """Roll out one controller of a checked bundle in ``cfg.worlds`` Newton worlds for ``cfg.duration``.

    Args:
        bundle: The bundle (see :func:`check_bundle`).
        controller: ``position``, ``torque`` or ``assisted``.
        cfg: Play settings.
        recorder: Records the first world, if given (after its ``start``).
        env: A fresh env from :func:`build_env` for this controller (built here when ``None``).

    Returns:
        The per-world records and timing.
    """
    spec = get_spec(bundle.robot)
    wall = time.perf_counter()
    env = env or build_env(bundle, controller, cfg)
    build_s = time.perf_counter() - wall
    dev, W = env.torch_device, env.num_envs
    to_env = torch.as_tensor([bundle.joint_names.index(n) for n in spec.joint_names], device=dev)
    to_bundle = torch.as_tensor([spec.joint_names.index(n) for n in bundle.joint_names], device=dev)
    networks = REQUIRED_NETWORKS[controller]
    actors = _actors(bundle, networks, dev)
    own_last = {name: torch.zeros(W, bundle.joint_count, device=dev) for name in networks[1:]}
    command_range, _ = command_range_of(bundle, cfg.command_range)
    seeds = cfg.seeds
    schedules = [constant_schedule(cfg.duration, cfg.constant_command) if cfg.constant_command is not None
                 else command_schedule(s, cfg.duration, command_range) for s in seeds]
    min_height = cfg.min_base_height if cfg.min_base_height is not None else collapse_height(spec)
    com_b = torch.as_tensor(spec.link(spec.base).inertial.com, dtype=torch.float32, device=dev)
    if recorder is not None:
        recorder.begin(controller, spec, env.terrain, env.layout.body_names, schedules[0], seeds[0])

    steps = round(cfg.duration / bundle.control_dt)
    trace: dict[str, list[np.ndarray]] = {k: [] for k in ("quat", "lin_vel", "ang_vel", "command", "torque",
                                                          "joint_vel", "feet", "height", "position")}
    alive = np.ones(W, dtype=bool)
    end_step = np.full(W, steps, dtype=int)  # samples [0, end_step) belong to the rollout
    reasons: list[str | None] = [None] * W
    fall_times: list[float | None] = [None] * W
    loop_start = time.perf_counter()
    ran = 0
    with torch.no_grad():
        for k in range(steps):
            t = k * bundle.control_dt
            command = np.stack([command_at(s, t) for s in schedules])
            env.set_commands(torch.as_tensor(command, dtype=torch.float32, device=dev))
            raw = {name: torch.clamp(actors[name](policy_observation(env, bundle, own_last.get(name))),
                                     -bundle.action_clip, bundle.action_clip) for name in networks}
            if controller == "assisted":
                env.assist_target.copy_(bundle.action_command("position", raw["position"])[:, to_env])
            for name in own_last:
                own_last[name] = raw[name]
            env.step(raw[networks[0]][:, to_env])
            ran = k + 1

            f = env.frame
            quat = _host(f.base_quat_w)
            lin_vel = (f.base_lin_vel_b - torch.cross(f.base_ang_vel_b, com_b.expand(W, 3), dim=-1))  # COM -> origin
            sample = {
                "quat": quat,
                "lin_vel": _host(lin_vel),
                "ang_vel": _host(f.base_ang_vel_b),
                "command": command,
                "torque": _host(env.joint_torque[:, to_bundle]),
                "joint_vel": _host(f.joint_vel[:, to_bundle]),
                "feet": _host(f.foot_contact > 0),
                "height": _host(f.base_height),
                "position": _host(f.base_pos_w),
            }
            for key, value in sample.items():
                trace[key].append(value)
            touching = _host(env.body_contact[:, env.termination_index] > 0)
            finite = _host(torch.isfinite(env.joint_q).all(dim=1) & torch.isfinite(env.joint_qd).all(dim=1))
            rpy = roll_pitch_yaw(quat)
            if recorder is not None and alive[0]:
                recorder.log_step(controller, (k + 1) * bundle.control_dt, _host(env.body_q[0]),
                                  command[0], sample["lin_vel"][0], sample["ang_vel"][0], rpy[0],
                                  sample["torque"][0], float(env.pd_weight.mean()),
                                  env.joint_torque_pd[0].abs().sum().item(), env.tau_ff[0].abs().sum().item())
            for w in np.flatnonzero(alive):
                links = [spec.termination_links[i] for i in np.flatnonzero(touching[w])]
                reason = fall_reason(bool(finite[w]), links, float(rpy[w, 0]), float(rpy[w, 1]),
                                     float(sample["height"][w]), cfg.max_tilt, min_height)
                if reason is not None:
                    alive[w] = False
                    reasons[w], fall_times[w], end_step[w] = reason, (k + 1) * bundle.control_dt, k + 1
            if not alive.any():
                break
    loop_s = time.perf_counter() - loop_start
    if recorder is not None:
        recorder.end(controller)

    arrays = {key: np.stack(values, axis=0) for key, values in trace.items()}  # (T, W, ...)
    effort = np.array([j.effort for j in spec.actuated_joints], dtype=float)
    limits = np.minimum(np.asarray(bundle.torque_limits, dtype=float), effort[to_bundle.cpu().numpy()])
    terrain = {**env.terrain.to_dict(), "boxes": len(env.terrain.boxes(depth=0.01)[0])}
    timing = {"build_wall_s": build_s, "loop_wall_s": loop_s, "control_steps": ran, "worlds": W,
              "wall_s_per_step": loop_s / max(ran, 1)}
    records = []
    for w, seed in enumerate(seeds):
        n = min(end_step[w], ran)
        samples = RolloutSamples(
            time=[(i + 1) * bundle.control_dt for i in range(n)],
            rpy=roll_pitch_yaw(arrays["quat"][:n, w]),
            lin_vel=arrays["lin_vel"][:n, w],
            ang_vel=arrays["ang_vel"][:n, w],
            command=arrays["command"][:n, w],
            torque=arrays["torque"][:n, w],
            joint_vel=arrays["joint_vel"][:n, w],
            feet=arrays["feet"][:n, w],
            height=arrays["height"][:n, w],
            position=arrays["position"][:n, w],
        )
        metrics = rollout_metrics(samples, limits, spec.feet, reasons[w], fall_times[w], cfg.duration,
                                  nominal_base_height(spec))
        records.append({"simulator": "newton", "controller": controller, "level": cfg.level, "seed": int(seed),
                        "metrics": metrics, "terrain": terrain,
                        "commands": [asdict(segment) for segment in schedules[w]],
                        "timing": {"sim_time_s": n * bundle.control_dt, "control_steps": int(n)}})
        log.info("%s seed %d: %s", controller, seed,
                 f"fell ({reasons[w]}) at {fall_times[w]:.2f} s" if reasons[w] else "survived")
    return ControllerRun(controller, env.device, records, timing)


# --------------------------------------------------------------------------------------------------- recording

_LINK_COLOR = (70, 130, 180)
_FOOT_COLOR = (220, 120, 40)
_GROUND_COLOR = (115, 115, 120)
_BOX_COLOR = (158, 133, 97)  # as verify/recording.py draws Drake's boxes


def _z_to_axis(axis: str) -> tuple[list[float], float]:
    """Axis-angle turning +z onto the link axis ``x``, ``y`` or ``z``."""
    return {"x": ([0.0, 1.0, 0.0], math.pi / 2), "y": ([1.0, 0.0, 0.0], -math.pi / 2),
            "z": ([0.0, 0.0, 1.0], 0.0)}[axis]


def _shape_archetype(shape, color):
    """A rerun archetype of one spec collision primitive in its link frame."""
    import rerun as rr

    pos = list(shape.pos)
    if shape.kind == "box":
        return rr.Boxes3D(centers=[pos], half_sizes=[[s / 2 for s in shape.size]], colors=[color], fill_mode="solid")
    if shape.kind == "sphere":
        return rr.Ellipsoids3D(centers=[pos], half_sizes=[[shape.size[0]] * 3], colors=[color], fill_mode="solid")
    axis, angle = _z_to_axis(shape.axis)
    radius, length = shape.size
    rotation = rr.RotationAxisAngle(axis=axis, angle=angle)
    if shape.kind == "capsule":
        # Rerun's capsule runs from its origin along +z; start it half a length below the centre.
        direction = {"x": [1.0, 0.0, 0.0], "y": [0.0, 1.0, 0.0], "z": [0.0, 0.0, 1.0]}[shape.axis]
        start = (np.asarray(pos) - 0.5 * length * np.asarray(direction)).tolist()
        return rr.Capsules3D(lengths=[length], radii=[radius], translations=[start], rotation_axis_angles=[rotation],
                             colors=[color])
    return rr.Cylinders3D(lengths=[length], radii=[radius], centers=[pos], rotation_axis_angles=[rotation],
                          colors=[color], fill_mode="solid")


class NewtonRecorder:
    """Feeds play rollouts (the first world of each controller) into one rerun recording (module docstring).

    ``start`` once, then per controller ``begin``, ``log_step`` every control period and ``end``; ``finish``.
    """

    def __init__(self, path: str | Path, path_every: int = 10) -> None:
        """Create the recorder.

        Args:
            path: Destination ``.rrd`` file (parent folders are created).
            path_every: Re-log the base path every this many control steps.
        """
        self.path = Path(path)
        self.path_every = path_every
        self.stream: Any = None
        self.body_names: list[str] = []
        self.joint_names: list[str] = []
        self.ground_logged = False
        self.base_path: list[list[float]] = []
        self.step = 0

    def start(self, bundle: PolicyBundle, source: str, controllers: Sequence[str], command_range: Sequence[float],
              ) -> None:
        """Open the recording and log the run's description."""
        import rerun as rr

        self.path.parent.mkdir(parents=True, exist_ok=True)
        stream = rr.RecordingStream("decap_diff_play", recording_id=f"{bundle.robot}-newton")
        stream.save(self.path)
        self.stream = stream
        self.joint_names = list(bundle.joint_names)
        stream.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        prior = "none" if bundle.prior is None else (f"{bundle.prior.schedule}, weight {bundle.prior.weight:.4f} at "
                                                      f"step {bundle.prior.step}")
        stream.log("world/info", rr.TextDocument(
            f"policy {source}\nsimulator newton\nrobot {bundle.robot}\ncontrollers {', '.join(controllers)}\n"
            f"command range {tuple(command_range)}\nDecAP prior at export: {prior}"), static=True)
        self.ground_logged = False

    def begin(self, controller: str, spec: RobotSpec, terrain, body_names: Sequence[str],
              schedule: Sequence[CommandSegment], seed: int) -> None:
        """Log the ground (once), one controller's static link shapes and its command schedule.

        Args:
            controller: Controller name (entity prefix).
            spec: The robot.
            terrain: The env's ``decap_diff.terrain.Terrain``.
            body_names: Spec link name of each Newton body of a world, in body order.
            schedule: The recorded world's command schedule.
            seed: The recorded world's seed.
        """
        import rerun as rr

        if not self.ground_logged:
            x0, y0, x1, y1 = terrain.bounds
            self.stream.log("world/ground", rr.Boxes3D(centers=[[0.5 * (x0 + x1), 0.5 * (y0 + y1), -0.005]],
                                                       half_sizes=[[0.5 * (x1 - x0), 0.5 * (y1 - y0), 0.005]],
                                                       colors=[_GROUND_COLOR], fill_mode="solid"), static=True)
            centers, half_extents = terrain.boxes(depth=0.01)
            if len(centers):
                self.stream.log("world/terrain", rr.Boxes3D(centers=centers, half_sizes=half_extents,
                                                            colors=[_BOX_COLOR], fill_mode="solid"), static=True)
            self.ground_logged = True
        self.body_names = list(body_names)

        for link in spec.links:
            color = _FOOT_COLOR if link.name in spec.feet else _LINK_COLOR
            for k, shape in enumerate(link.shapes):
                self.stream.log(f"world/{controller}/robot/{link.name}/shape_{k}", _shape_archetype(shape, color),
                                static=True)
        commands = "; ".join(f"{s.name} {s.start:.1f}-{s.end:.1f} s {s.command}" for s in schedule)
        self.stream.log(f"world/{controller}/info", rr.TextDocument(f"seed {seed}\ncommands {commands}"),
                        static=True)
        self.base_path, self.step = [], 0

    def log_step(self, controller: str, t: float, body_q: np.ndarray, command: np.ndarray, lin_vel: np.ndarray,
                 ang_vel: np.ndarray, rpy: np.ndarray, torque: np.ndarray, pd_weight: float, pd_abs: float,
                 ff_abs: float) -> None:
        """Log one control step of one world.

        Args:
            controller: Controller name (entity prefix).
            t: Simulation time [s].
            body_q: Body poses (position [m], quaternion xyzw), shape (body_count, 7), layout body order.
            command: (v_x, v_y, ω_z) command, shape (3,).
            lin_vel: Base linear velocity in the base frame [m/s], shape (3,).
            ang_vel: Base angular velocity in the base frame [rad/s], shape (3,).
            rpy: Base roll, pitch, yaw [rad], shape (3,).
            torque: Applied joint torques [N·m], shape (J,), bundle joint order.
            pd_weight: Weight of the PD term in the torque law.
            pd_abs: Σ_j |weighted PD torque| [N·m].
            ff_abs: Σ_j |feed-forward torque| [N·m].
        """
        import rerun as rr

        stream = self.stream
        stream.set_time("time", duration=float(t))
        for name, pose in zip(self.body_names, body_q, strict=True):
            stream.log(f"world/{controller}/robot/{name}",
                       rr.Transform3D(translation=pose[:3], quaternion=rr.Quaternion(xyzw=pose[3:7])))
        self.base_path.append(body_q[0, :3].tolist())
        if self.step % self.path_every == 0:
            stream.log(f"world/{controller}/base_path", rr.LineStrips3D([self.base_path], colors=[(230, 60, 60)]))
        self.step += 1
        for joint, tau in zip(self.joint_names, torque, strict=True):
            stream.log(f"{controller}/torques/{joint}", rr.Scalars(float(tau)))
        measured = (lin_vel[0], lin_vel[1], ang_vel[2])
        for key, cmd, value in zip(("vx", "vy", "wz"), command, measured, strict=True):
            stream.log(f"{controller}/commands/{key}", rr.Scalars(float(cmd)))
            stream.log(f"{controller}/velocity/{key}", rr.Scalars(float(value)))
        stream.log(f"{controller}/attitude/roll", rr.Scalars(float(rpy[0])))
        stream.log(f"{controller}/attitude/pitch", rr.Scalars(float(rpy[1])))
        stream.log(f"{controller}/prior/weight", rr.Scalars(float(pd_weight)))
        stream.log(f"{controller}/prior/pd_share", rr.Scalars(pd_abs / max(pd_abs + ff_abs, 1e-9)))

    def end(self, controller: str) -> None:
        """Log a controller's whole base path."""
        import rerun as rr

        if self.base_path:
            self.stream.log(f"world/{controller}/base_path", rr.LineStrips3D([self.base_path], colors=[(230, 60, 60)]))

    def finish(self) -> None:
        """Flush and close the file."""
        if self.stream is not None:
            self.stream.flush()
            self.stream.disconnect()
            self.stream = None


# --------------------------------------------------------------------------------------------------- play


def play(bundle: PolicyBundle, controllers: Sequence[str], cfg: PlayCfg, source: str = "<bundle>",
         rerun_path: str | Path | None = None) -> dict[str, Any]:
    """Roll out each controller of a checked bundle and return the play report (the ``--json`` document).

    Args:
        bundle: The bundle (checked with :func:`check_bundle`).
        controllers: Controllers to run.
        cfg: Play settings.
        source: The bundle's file.
        rerun_path: Write a rerun recording of the first world of every controller here.

    Returns:
        ``format``, ``version``, ``policy`` (source, robot, networks, prior), ``settings``, ``records`` (one per
        controller and world, see :class:`ControllerRun`), ``aggregates`` (:func:`decap_diff.metrics.aggregate`),
        ``performance`` (per controller: build and loop wall seconds) and ``device``.
    """
    spec = check_bundle(bundle, source)
    command_range, range_source = command_range_of(bundle, cfg.command_range)
    recorder = NewtonRecorder(rerun_path) if rerun_path is not None else None
    runs = []
    if recorder is not None:
        recorder.start(bundle, source, controllers, command_range)
    try:
        for controller in controllers:
            runs.append(run_controller(bundle, controller, cfg, recorder))
    finally:
        if recorder is not None:
            recorder.finish()
    records = [r for run in runs for r in run.records]
    min_height = cfg.min_base_height if cfg.min_base_height is not None else collapse_height(spec)
    return {
        "format": FORMAT,
        "version": VERSION,
        "simulator": "newton",
        "device": _device_name(runs[0].device if runs else None),
        "policy": {"source": source, "robot": bundle.robot, "networks": sorted(bundle.networks),
                   "control_dt": bundle.control_dt, "sim_dt": bundle.sim_dt, "git_commit": bundle.git_commit,
                   "prior": None if bundle.prior is None else {"schedule": bundle.prior.schedule,
                                                               "weight": bundle.prior.weight,
                                                               "step": bundle.prior.step}},
        "settings": {"duration": cfg.duration, "worlds": cfg.worlds, "seeds": cfg.seeds,
                     "controllers": list(controllers), "level": cfg.level, "terrain_kind": cfg.terrain,
                     "dt": bundle.sim_dt,
                     "decimation": bundle.decimation,
                     "command_range": list(command_range), "command_range_source": range_source,
                     "constant_command": None if cfg.constant_command is None else list(cfg.constant_command),
                     "max_tilt": cfg.max_tilt, "min_base_height": min_height, "contact": "MuJoCo-Warp",
                     "rerun": None if rerun_path is None else str(rerun_path)},
        "records": records,
        "aggregates": aggregate(records),
        "performance": {run.controller: run.timing for run in runs},
    }


def _device_name(device: str | None) -> str | None:
    if device is None or not device.startswith("cuda"):
        return device
    return torch.cuda.get_device_name(torch.device(device))


def _json_safe(value: Any) -> Any:
    """NaN/inf -> None and numpy scalars -> Python, so the file is strict JSON."""
    if isinstance(value, Mapping):
        return {str(k): _json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_json_safe(v) for v in value]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def write_json(report: Mapping[str, Any], path: str | Path) -> Path:
    """Write a play report as strict JSON (NaN/inf as null); parent folders are created."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(_json_safe(report), indent=1, allow_nan=False) + "\n")
    return path


def summary_table(report: Mapping[str, Any]) -> str:
    """A plain-text table of the aggregates, one row per controller."""
    def fmt(value: Any, digits: int = 3) -> str:
        return "-" if value is None else f"{value:.{digits}f}"

    lines = [f"{'controller':<10} {'falls':>7} {'survived[s]':>11} {'v err[m/s]':>10} {'w err[rad/s]':>12} "
             f"{'roll RMS':>8} {'pitch RMS':>9} {'|tau|[Nm]':>9} {'max tau':>7}  outcomes"]
    for row in report["aggregates"]:
        lines.append(f"{row['controller']:<10} {row['falls']:>3}/{row['rollouts']:<3} "
                     f"{fmt(row['survival_time_mean'], 2):>11} {fmt(row['lin_vel_error_rms_mean']):>10} "
                     f"{fmt(row['yaw_rate_error_rms_mean']):>12} {fmt(row['roll_rms_mean']):>8} "
                     f"{fmt(row['pitch_rms_mean']):>9} {fmt(row['torque_abs_mean_mean'], 2):>9} "
                     f"{fmt(row['torque_max_max'], 1):>7}  {format_outcomes(row)}")
    return "\n".join(lines)


# --------------------------------------------------------------------------------------------------- CLI


def _positive(kind):
    def parse(text: str):
        value = kind(text)
        if not value > 0:
            raise argparse.ArgumentTypeError(f"must be > 0, got {text}")
        return value

    return parse


def _command_range(text: str) -> tuple[float, float, float]:
    try:
        values = tuple(float(item) for item in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"command range must be VX,VY,WZ numbers, got {text!r}") from None
    if len(values) != 3 or any(not v >= 0 for v in values):
        raise argparse.ArgumentTypeError(f"command range must be three numbers >= 0 (VX,VY,WZ), got {text!r}")
    return values  # type: ignore[return-value]


def build_parser() -> argparse.ArgumentParser:
    """The command-line parser."""
    parser = argparse.ArgumentParser(prog="python -m decap_diff.play",
                                     description="Newton rollouts of a policy bundle (module docstring)")
    parser.add_argument("policy", help="policy bundle (policy.pt)")
    parser.add_argument("--rerun", help="write a rerun recording (.rrd) of the first world of every controller")
    parser.add_argument("--controller", "--controllers", dest="controller", default=None,
                        help="position, torque or assisted, or a comma-separated list (default: all the bundle "
                        "supports)")
    parser.add_argument("--duration", type=_positive(float), default=10.0, help="rollout length [s] (10)")
    parser.add_argument("--worlds", type=_positive(int), default=1,
                        help="parallel worlds per controller; world i uses seed SEED + i (1)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the first world (0)")
    parser.add_argument("--device", default="", help="cpu, cuda or cuda:N (default: CUDA when present)")
    parser.add_argument("--json", help="write the metrics per rollout and the aggregates here")
    parser.add_argument("--command-range", type=_command_range, default=None,
                        help="largest |v_x| [m/s], |v_y| [m/s], |ω_z| [rad/s] of the commands, e.g. 0.5,0.25,0.5 "
                        "(default: the training ranges in the bundle's config, else 0.5,0.25,0.5)")
    parser.add_argument("--max-tilt", type=_positive(float), default=1.0, help="fall at |roll| or |pitch| above "
                        "this [rad] (1.0)")
    parser.add_argument("--terrain", default="flat", choices=("flat", "boards", "steps", "heightfield"),
                        help="ground (flat); with --level >= 1 the seeded terrain verify/drake_rollout.py builds "
                        "for the same level, seed and --terrain-size")
    parser.add_argument("--level", type=_non_negative_int, default=0, help="roughness level of --terrain (0)")
    parser.add_argument("--terrain-size", type=_positive(float), default=8.0, help="terrain side [m] (8)")
    parser.add_argument("--terrain-seed", type=int, default=0, help="terrain seed (0)")
    parser.add_argument("--commands", type=_constant_command, default=None, metavar="constant:VX,VY,WZ",
                        help="hold one command for the whole rollout instead of the seeded forward, lateral, turn, "
                        "stop schedule (the same option as verify/drake_rollout.py)")
    parser.add_argument("--min-base-height", type=_positive(float), default=None,
                        help="fall at a base height below this [m] (default: where the level base's collision "
                        "shapes reach the ground)")
    parser.add_argument("-q", "--quiet", action="store_true", help="only errors on stderr")
    return parser


def _constant_command(text: str) -> tuple[float, float, float]:
    try:
        return parse_constant_command(text)
    except ValueError as err:
        raise argparse.ArgumentTypeError(str(err)) from None


def _non_negative_int(text: str) -> int:
    value = int(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {value}")
    return value


def main(argv: list[str] | None = None) -> int:
    """Run the CLI; returns the exit code (0 success, 2 bad input)."""
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.WARNING if args.quiet else logging.INFO, format="%(message)s")
    torch.set_num_threads(1)  # torch's pool contends with Warp's CPU kernels (a 40x slowdown on 2 cores)
    try:
        bundle = load_bundle(args.policy)
        check_bundle(bundle, args.policy)
        if args.controller is None:
            controllers = available_controllers(bundle)
            if not controllers:
                raise PlayError(f"{args.policy}: supports no controller (networks {sorted(bundle.networks)})")
        else:
            controllers = parse_controllers(args.controller, bundle, args.policy)
    except (BundleError, PlayError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    import warp as wp

    wp.config.quiet = True  # no init banner
    wp.config.log_level = wp.LOG_WARNING  # no "Module ... load" line per kernel module on stdout
    cfg = PlayCfg(duration=args.duration, worlds=args.worlds, seed=args.seed, device=args.device,
                  command_range=args.command_range, max_tilt=args.max_tilt, min_base_height=args.min_base_height,
                  terrain=args.terrain, level=args.level, terrain_size=args.terrain_size,
                  terrain_seed=args.terrain_seed, constant_command=args.commands)
    report = play(bundle, controllers, cfg, str(args.policy), args.rerun)
    print(summary_table(report))
    if args.json:
        print(f"json: {write_json(report, args.json)}")
    if args.rerun:
        print(f"rerun recording: {args.rerun} (open it with: rerun {args.rerun})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
