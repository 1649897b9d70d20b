"""The three deployment controllers a policy gives, as objects that turn observations into joint commands.

Every controller runs its networks once per control period (the policy's ``control_dt``) and hands the simulator a
feed-forward torque τ_ff and a joint target q*; the simulator applies, at every physics step,

    τ = clamp(τ_ff + w·(Kp (q* − q) − Kd q̇), ±τ_max)

with the controller's gains and PD weight w (Newton's torque kernel; Drake's built-in joint PD, set before
``Finalize``, with w folded into its gains):

- ``position``: the position network alone, ``q* = default + scale·a``, gains = the network's ``pd_gains``, τ_ff = 0,
  w = 1.
- ``torque``: the torque network alone, ``τ_ff = scale·a``, w = 0 (no PD; only the clamp).
- ``assisted``: the paper's deployment (Sood et al., "DecAP: Decaying Action Priors for Accelerated Imitation
  Learning of Torque-Based Legged Locomotion Policies", IROS 2024): the torque network's τ_ff plus a low-gain PD
  (``deployment_gains``) toward the position network's q*, w = 1.

Each network sees the same observation except ``last_action``, which is its own previous (clipped) raw output.
:meth:`Controller.step` takes a batch of worlds, NumPy or torch (any device), and answers in the same kind.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from enum import StrEnum
from typing import Any

import numpy as np
import torch

from decap_diff.deploy.policy import DeployPolicy, PolicyError
from decap_diff.policies.bundle import ActionType

Array = Any
"""A NumPy array or a torch tensor."""


class ControllerKind(StrEnum):
    """Which law a controller applies (see the module docstring)."""

    POSITION = "position"
    TORQUE = "torque"
    ASSISTED = "assisted"


CONTROLLERS = tuple(kind.value for kind in ControllerKind)
"""Controller names, in report order."""

REQUIRED_NETWORKS: dict[ControllerKind, tuple[str, ...]] = {
    ControllerKind.POSITION: ("position",),
    ControllerKind.TORQUE: ("torque",),
    ControllerKind.ASSISTED: ("torque", "position"),
}
"""Networks each controller runs."""


def available_controllers(policy: DeployPolicy) -> list[ControllerKind]:
    """The controllers a policy supports (its networks and gains), in :class:`ControllerKind` order."""
    kinds = []
    for kind in ControllerKind:
        if all(name in policy.networks for name in REQUIRED_NETWORKS[kind]):
            if kind is ControllerKind.ASSISTED and policy.deployment_gains is None:
                continue
            kinds.append(kind)
    return kinds


def parse_controllers(names: str | list[str]) -> list[ControllerKind]:
    """Controller kinds from ``"position,torque"`` or a list; unknown names raise ``ValueError`` listing the valid."""
    items = names.split(",") if isinstance(names, str) else list(names)
    kinds = []
    for item in (i.strip() for i in items):
        if not item:
            continue
        try:
            kinds.append(ControllerKind(item))
        except ValueError:
            raise ValueError(f"unknown controller {item!r}; valid controllers: {', '.join(CONTROLLERS)}") from None
    if not kinds:
        raise ValueError("no controller given")
    return list(dict.fromkeys(kinds))


def unsupported_message(policy: DeployPolicy, kinds: list[ControllerKind]) -> str:
    """Why a policy cannot run ``kinds``: the networks (and gains) each lacks, what the policy has."""
    parts = []
    for kind in kinds:
        missing = [name for name in REQUIRED_NETWORKS[kind] if name not in policy.networks]
        lacks = [f"network(s) {missing}"] if missing else []
        if kind is ControllerKind.ASSISTED and policy.deployment_gains is None:
            lacks.append("deployment_gains (the low-gain PD)")
        parts.append(f"controller {kind.value!r} needs {' and '.join(lacks)}")
    needs = ", ".join(f"{k.value}: {list(v)}" for k, v in REQUIRED_NETWORKS.items())
    return (f"{policy.source}: {'; '.join(parts)}; the policy has networks {sorted(policy.networks)}, deployment "
            f"gains {'yes' if policy.deployment_gains is not None else 'no'} (controllers need networks {needs}, "
            "assisted also deployment_gains)")


def select_controllers(policy: DeployPolicy, names: str | list[str] | None) -> list[ControllerKind]:
    """The controllers to run: ``names`` (``"torque,assisted"`` or a list), or with ``None`` every one the policy
    supports.

    Raises:
        PolicyError: For an unknown name (listing the valid ones), a controller the policy cannot run (naming what
            it lacks), or a policy that supports none.
    """
    supported = available_controllers(policy)
    if names is None:
        if not supported:
            raise PolicyError(f"{policy.source}: supports no controller (networks {sorted(policy.networks)})")
        return supported
    try:
        kinds = parse_controllers(names)
    except ValueError as err:
        raise PolicyError(str(err)) from None
    missing = [kind for kind in kinds if kind not in supported]
    if missing:
        raise PolicyError(unsupported_message(policy, missing))
    return kinds


@dataclass
class JointCommand:
    """What a controller hands the simulator for one control period, policy joint order, batch of W worlds.

    Attributes:
        feedforward: Feed-forward torque τ_ff [N·m], shape (W, J).
        target: Joint position target q* [rad], shape (W, J).
    """

    feedforward: Array
    target: Array

    def finite(self) -> np.ndarray:
        """Per world, whether every figure is finite, shape (W,) bool on the host."""
        if isinstance(self.feedforward, torch.Tensor):
            ok = torch.isfinite(self.feedforward).all(dim=-1) & torch.isfinite(self.target).all(dim=-1)
            return ok.cpu().numpy()
        return np.all(np.isfinite(self.feedforward), axis=-1) & np.all(np.isfinite(self.target), axis=-1)


class Controller:
    """One of the three deployment controllers of a policy (see the module docstring).

    Call :meth:`reset` at the start of a rollout, then :meth:`step` once per control period.

    Args:
        policy: The policy.
        kind: ``position``, ``torque`` or ``assisted``.

    Raises:
        PolicyError: If the policy lacks a network or the gains this controller needs.
    """

    def __init__(self, policy: DeployPolicy, kind: ControllerKind | str) -> None:
        self.policy = policy
        self.kind = ControllerKind(kind)
        if self.kind not in available_controllers(policy):
            raise PolicyError(unsupported_message(policy, [self.kind]))
        count = policy.joint_count
        if self.kind is ControllerKind.POSITION:
            gains = policy.networks["position"].pd_gains
            self.kp, self.kd = np.asarray(gains.kp, dtype=float), np.asarray(gains.kd, dtype=float)
        elif self.kind is ControllerKind.TORQUE:
            self.kp, self.kd = np.zeros(count), np.zeros(count)
        else:
            self.kp = np.asarray(policy.deployment_gains.kp, dtype=float)
            self.kd = np.asarray(policy.deployment_gains.kd, dtype=float)
        self.networks = REQUIRED_NETWORKS[self.kind]
        self.last_action: dict[str, Array] = {}
        self._constants: dict[Any, tuple[dict[str, Array], Array]] = {}

    @property
    def gains(self) -> tuple[np.ndarray, np.ndarray]:
        """PD gains the simulator applies: (kp [N·m/rad], kd [N·m·s/rad]), each shape (J,), policy joint order."""
        return self.kp, self.kd

    @property
    def pd_weight(self) -> float:
        """Weight w of the PD term in the torque law: 0 for ``torque``, 1 otherwise."""
        return 0.0 if self.kind is ControllerKind.TORQUE else 1.0

    def reset(self) -> None:
        """Forget every network's ``last_action`` (zeros at the next step)."""
        self.last_action = {}

    def step(self, terms: Mapping[str, Array]) -> JointCommand:
        """Run the networks on one observation per world and return the joint command.

        Args:
            terms: Raw observation terms by name (:data:`decap_diff.deploy.terms.OBS_TERMS`), each (W, dim), NumPy or
                torch, including ``commands`` and without ``last_action`` (the controller keeps one per network).

        Returns:
            τ_ff and q*, shape (W, J), the kind of the terms (torch on their device, or float64 NumPy).
        """
        policy = self.policy
        reference = next(iter(terms.values()))
        if not self.last_action:
            self.last_action = {name: _zeros(reference, policy.joint_count) for name in self.networks}
        commands = {}
        for name in self.networks:
            action = policy.act(name, policy.observation({**terms, "last_action": self.last_action[name]}))
            self.last_action[name] = action
            scale, default = self._constants_like(action)
            command = action * scale[name]
            commands[name] = command + default if policy.networks[name].action_type is ActionType.POSITION \
                else command
        feedforward, target = commands.get("torque"), commands.get("position")
        if target is None:  # the torque controller holds no pose: q* is the default pose (its PD gains are zero)
            default = self._constants_like(feedforward)[1]
            target = default.expand_as(feedforward).clone() if isinstance(default, torch.Tensor) else \
                np.broadcast_to(default, np.shape(feedforward)).copy()
        if feedforward is None:
            feedforward = _zeros(target, policy.joint_count)
        return JointCommand(feedforward=feedforward, target=target)

    def _constants_like(self, like: Array) -> tuple[dict[str, Array], Array]:
        """The networks' action scales and the default pose, shape (J,) each, as ``like``'s kind (cached)."""
        key = (like.device, like.dtype) if isinstance(like, torch.Tensor) else "numpy"
        if key not in self._constants:
            scales = {name: network.action_scale for name, network in self.policy.networks.items()}
            default = self.policy.default_joint_pos
            if isinstance(like, torch.Tensor):
                scales = {name: torch.as_tensor(v, dtype=like.dtype, device=like.device) for name, v in scales.items()}
                default = torch.as_tensor(default, dtype=like.dtype, device=like.device)
            self._constants[key] = (scales, default)
        return self._constants[key]


def _zeros(like: Array, joint_count: int) -> Array:
    """Zeros of shape (W, J) of ``like``'s kind (float32 torch on its device, or float64 NumPy)."""
    if isinstance(like, torch.Tensor):
        dtype = like.dtype if like.is_floating_point() else torch.float32
        return torch.zeros(like.shape[0], joint_count, dtype=dtype, device=like.device)
    return np.zeros((np.shape(like)[0], joint_count))
