"""The policy bundle's format (``policy.pt``): the dataclasses a bundle is made of and its saved layout.

A bundle is a plain dict written with ``torch.save`` and read with ``torch.load(path, weights_only=True)``: only
dicts, lists, tuples, str, int, float, bool, None and tensors, so loading a downloaded bundle cannot run code.
The package splits it by concern: this module (the format), :mod:`~decap_diff.policies.bundle.validate` (the one
field validator, shared with the sidecars of foreign networks), :mod:`~decap_diff.policies.bundle.io` (atomic save,
checked load); exports of the networks (ONNX, TorchScript, ``torch.export``) live in
:mod:`decap_diff.policies.export`.

Imports only torch, numpy and the standard library: the Drake verification loads bundles without Warp, Newton or
rsl_rl.

Saved layout (``FORMAT``, ``VERSION`` 1), see :meth:`PolicyBundle.to_dict`::

    format            str    "decap_diff.policy_bundle"
    version           int    1
    robot             str    robot name, e.g. "go1"
    joint_names       list[str]     actuated joints in action order (J of them)
    default_joint_pos list[float]   default joint positions [rad], length J
    control_dt        float  policy period [s]
    sim_dt            float  physics step [s]; control_dt is an integer multiple of it
    obs_layout        list[dict]    ordered terms {"name": str, "dim": int, "scale": float | list[float],
                                    "clip": float | None}; observation = concat(clip(term * scale))
    obs_clip          float  clip of the whole observation vector (may be inf)
    action_clip       float  clip of the raw policy output a before scaling (may be inf)
    torque_limits     list[float]   symmetric torque limits [N·m], length J
    networks          dict[str, dict]  "torque" and/or "position", each
                          {"arch": dict (see networks.py), "state_dict": dict[str, Tensor],
                           "action": {"type": "torque" | "position", "scale": float | list[float]},
                           "pd_gains": {"kp": list[float], "kd": list[float]} | None}
                      torque:   tau = scale * a [N·m]; pd_gains None
                      position: q* = default_joint_pos + scale * a [rad]; pd_gains = the PD gains it was trained
                                with (kp [N·m/rad], kd [N·m·s/rad])
    deployment_gains  {"kp": list[float], "kd": list[float]} | None   low-gain PD on the position policy's targets
                      added to the torque policy in the position-assisted controller
    prior             {"schedule": str, "weight": float, "step": int | None, "kp": list[float], "kd": list[float],
                       "schedule_state": dict} | None   the decaying prior at export
    config            dict   resolved training config (plain data)
    git_commit        str | None
    created           str    ISO 8601 UTC timestamp
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from datetime import UTC, datetime
from enum import StrEnum
from typing import Any

import numpy as np
import torch

from decap_diff.deploy.terms import ObservationInterface, ObsTerm, as_term, like, plain_scale
from decap_diff.policies.networks import Actor, build_actor

FORMAT = "decap_diff.policy_bundle"
"""Format tag stored under ``"format"``."""

VERSION = 1
"""Format version this code writes and reads."""

NETWORK_NAMES = ("torque", "position")
"""Valid network names in ``networks``."""


class BundleError(ValueError):
    """A policy bundle is unreadable or invalid; the message names the file, the field and what was expected."""


class ActionType(StrEnum):
    """How a network's raw output ``a`` becomes a joint command."""

    TORQUE = "torque"
    """Joint torque ``scale * a`` [N·m]."""
    POSITION = "position"
    """Joint position target ``default_joint_pos + scale * a`` [rad], tracked by a PD controller."""


@dataclass
class Gains:
    """Per-joint PD gains: ``kp`` [N·m/rad] and ``kd`` [N·m·s/rad], each of length joint count."""

    kp: list[float]
    kd: list[float]

    def to_dict(self) -> dict[str, list[float]]:
        """Plain-data form, as stored in a bundle."""
        return {"kp": [float(v) for v in self.kp], "kd": [float(v) for v in self.kd]}


@dataclass
class NetworkSpec:
    """One deployable network: architecture, weights and the meaning of its output.

    Attributes:
        arch: Architecture dict of :mod:`decap_diff.policies.networks`.
        state_dict: Weights for ``build_actor(arch)``.
        action_type: How the raw output ``a`` becomes a command.
        action_scale: Scale of ``a`` (scalar or per joint).
        pd_gains: For a position network, the PD gains it was trained with; ``None`` for a torque network.
    """

    arch: dict[str, Any]
    state_dict: dict[str, torch.Tensor]
    action_type: ActionType
    action_scale: float | list[float]
    pd_gains: Gains | None = None

    def __post_init__(self) -> None:
        self.action_type = ActionType(self.action_type)  # accept the plain string too

    def to_dict(self) -> dict[str, Any]:
        """Plain-data form, as stored in a bundle (tensors as detached CPU copies)."""
        return {
            "arch": plain_copy(self.arch),
            "state_dict": {key: value.detach().to("cpu", copy=True) for key, value in self.state_dict.items()},
            "action": {"type": str(ActionType(self.action_type)), "scale": plain_scale(self.action_scale)},
            "pd_gains": None if self.pd_gains is None else self.pd_gains.to_dict(),
        }


@dataclass
class PriorSpec:
    """The decaying action prior at export (Sood et al., IROS 2024): ``w(t) * (Kp (q_ref - q) - Kd q̇)``.

    Attributes:
        schedule: Schedule name, e.g. ``"exp"``.
        weight: Prior weight w at export, in [0, 1].
        kp: Prior stiffness per joint [N·m/rad] (the learned gains with ``train.learnable.gains``).
        kd: Prior damping per joint [N·m·s/rad].
        step: Schedule step at export [policy steps], if known.
        schedule_state: The schedule's ``state_dict()`` (plain data and tensors).
    """

    schedule: str
    weight: float
    kp: list[float]
    kd: list[float]
    step: int | None = None
    schedule_state: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        """Plain-data form, as stored in a bundle."""
        return {
            "schedule": self.schedule,
            "weight": float(self.weight),
            "step": None if self.step is None else int(self.step),
            "kp": [float(v) for v in self.kp],
            "kd": [float(v) for v in self.kd],
            "schedule_state": plain_copy(self.schedule_state),
        }


def _utc_now() -> str:
    return datetime.now(UTC).isoformat(timespec="seconds")


@dataclass
class PolicyBundle(ObservationInterface):
    """A trained controller with everything needed to deploy it (see the module docstring for the saved layout).

    Attributes:
        robot: Robot name, e.g. ``"go1"``.
        joint_names: Actuated joints in action order.
        default_joint_pos: Default joint positions [rad], one per joint.
        control_dt: Policy period [s].
        sim_dt: Physics step [s].
        obs_layout: Ordered observation terms.
        obs_clip: Symmetric clip of the whole observation vector.
        action_clip: Symmetric clip of the raw policy output before scaling.
        torque_limits: Symmetric joint torque limits [N·m], one per joint.
        networks: ``"torque"`` and/or ``"position"`` network.
        deployment_gains: Low-gain PD of the position-assisted controller, or ``None``.
        prior: The prior at export, or ``None`` (e.g. a position-only or imitation-only bundle).
        config: Resolved training config (plain data).
        git_commit: Commit of the training code, if known.
        created: ISO 8601 UTC creation time.
    """

    robot: str
    joint_names: list[str]
    default_joint_pos: list[float]
    control_dt: float
    sim_dt: float
    obs_layout: list[ObsTerm]
    obs_clip: float
    action_clip: float
    torque_limits: list[float]
    networks: dict[str, NetworkSpec]
    deployment_gains: Gains | None = None
    prior: PriorSpec | None = None
    config: dict[str, Any] = field(default_factory=dict)
    git_commit: str | None = None
    created: str = field(default_factory=_utc_now)

    @property
    def decimation(self) -> int:
        """Physics steps per policy step."""
        return round(self.control_dt / self.sim_dt)

    def network(self, name: str) -> NetworkSpec:
        """The network called ``name``; raises ``ValueError`` listing the available ones."""
        if name not in self.networks:
            raise ValueError(f"bundle has no network {name!r}; available: {sorted(self.networks)}")
        return self.networks[name]

    def actor(self, name: str) -> Actor:
        """Rebuild network ``name`` as a plain-torch deterministic actor in eval mode.

        Input: observations, shape (batch, obs_dim); output: raw actions a, shape (batch, joint_count).
        """
        spec = self.network(name)
        actor = build_actor(spec.arch, spec.state_dict)
        for parameter in actor.parameters():
            parameter.requires_grad_(False)
        return actor

    def action_command(self, name: str, actions: Any) -> Any:
        """Turn raw actions of network ``name`` into joint commands (numpy or torch, shape (..., joint_count)).

        The raw action is clipped to ``±action_clip`` and scaled; a torque network gives torques [N·m] (not yet
        clamped to ``torque_limits``: the controller adds its PD terms first), a position network gives joint
        position targets [rad] (``default_joint_pos + scale * a``).
        """
        spec = self.network(name)
        if isinstance(actions, torch.Tensor):
            clipped = torch.clamp(actions, -self.action_clip, self.action_clip)
            scale = like(spec.action_scale, clipped)
            command = clipped * scale
            if spec.action_type is ActionType.POSITION:
                command = command + like(self.default_joint_pos, clipped)
            return command
        clipped = np.clip(np.asarray(actions, dtype=float), -self.action_clip, self.action_clip)
        command = clipped * np.asarray(spec.action_scale, dtype=float)
        if spec.action_type is ActionType.POSITION:
            command = command + np.asarray(self.default_joint_pos, dtype=float)
        return command

    def to_dict(self) -> dict[str, Any]:
        """The plain-data dict :func:`save_bundle` writes (not validated; see :meth:`from_dict`)."""
        return {
            "format": FORMAT,
            "version": VERSION,
            "robot": self.robot,
            "joint_names": list(self.joint_names),
            "default_joint_pos": [float(v) for v in self.default_joint_pos],
            "control_dt": float(self.control_dt),
            "sim_dt": float(self.sim_dt),
            "obs_layout": [as_term(term).to_dict() for term in self.obs_layout],
            "obs_clip": float(self.obs_clip),
            "action_clip": float(self.action_clip),
            "torque_limits": [float(v) for v in self.torque_limits],
            "networks": {name: spec.to_dict() for name, spec in self.networks.items()},
            "deployment_gains": None if self.deployment_gains is None else self.deployment_gains.to_dict(),
            "prior": None if self.prior is None else self.prior.to_dict(),
            "config": plain_copy(self.config),
            "git_commit": self.git_commit,
            "created": self.created,
        }

    @classmethod
    def from_dict(cls, raw: Any, source: str = "<bundle>", robot: str | None = None) -> PolicyBundle:
        """Validate a bundle dict (as :meth:`to_dict` makes it) and build the bundle.

        Args:
            raw: The loaded object.
            source: Name used in error messages (the file path).
            robot: If given, the robot the bundle must be for.

        Raises:
            BundleError: Naming the first invalid field and what was expected.
        """
        from decap_diff.policies.bundle.validate import BundleParser

        return BundleParser(source).bundle(raw, robot)


def plain_copy(value: Any) -> Any:
    """Copy nested dicts/lists, detaching tensors to the CPU; other leaves are kept (checked by the saver)."""
    if isinstance(value, Mapping):
        return {key: plain_copy(item) for key, item in value.items()}
    if isinstance(value, list | tuple):
        return [plain_copy(item) for item in value]
    if isinstance(value, torch.Tensor):
        return value.detach().to("cpu", copy=True)
    return value
