"""The three deployment controllers a policy bundle gives, as laws for Drake's built-in joint PD.

Every controller runs its networks once per control period (the bundle's ``control_dt``) and hands Drake a
feed-forward torque τ_ff and a joint target q*; Drake's joint PD then applies, at every physics step,

    τ = clamp(τ_ff + Kp (q* − q) − Kd q̇, ±τ_max)

with the controller's gains (set per plant, before ``Finalize``) and the torque limits:

- ``position``: the position network alone, ``q* = default + scale·a``, gains = the network's ``pd_gains``, τ_ff = 0.
- ``torque``: the torque network alone, ``τ_ff = scale·a``, gains zero (Drake's PD removed; only the clamp).
- ``assisted``: the paper's deployment (Sood et al., "DecAP: Decaying Action Priors for Accelerated Imitation
  Learning of Torque-Based Legged Locomotion Policies", IROS 2024): the torque network's τ_ff plus a low-gain PD
  (``deployment_gains``) toward the position network's q*.

Each network sees the same observation except ``last_action``, which is its own previous (clipped) raw output.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from enum import StrEnum

import numpy as np

from verify.policy import DeployPolicy, PolicyError


class ControllerKind(StrEnum):
    """Which law a controller applies (see the module docstring)."""

    POSITION = "position"
    TORQUE = "torque"
    ASSISTED = "assisted"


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
            raise ValueError(f"unknown controller {item!r}; valid controllers: "
                             f"{', '.join(k.value for k in ControllerKind)}") from None
    if not kinds:
        raise ValueError("no controller given")
    return list(dict.fromkeys(kinds))


@dataclass
class JointCommand:
    """What a controller hands Drake for one control period, in the policy's joint order.

    Attributes:
        feedforward: Feed-forward torque τ_ff [N·m], shape (J,).
        target: Joint position target q* [rad], shape (J,).
        target_vel: Joint velocity target [rad/s], shape (J,) (zero: the PD damps q̇).
    """

    feedforward: np.ndarray
    target: np.ndarray
    target_vel: np.ndarray


class Controller:
    """One of the three deployment controllers of a policy.

    Call :meth:`reset` at the start of a rollout, then :meth:`step` once per control period with the raw
    observation terms (everything but ``last_action``, which the controller keeps per network).
    """

    def __init__(self, policy: DeployPolicy, kind: ControllerKind | str) -> None:
        """Bind a controller law to a policy.

        Raises:
            PolicyError: If the policy lacks a network or the gains this controller needs.
        """
        self.policy = policy
        self.kind = ControllerKind(kind)
        missing = [name for name in REQUIRED_NETWORKS[self.kind] if name not in policy.networks]
        if missing:
            raise PolicyError(f"{policy.source}: controller {self.kind.value!r} needs network(s) {missing}; the "
                              f"policy has {sorted(policy.networks)}")
        count = policy.joint_count
        if self.kind is ControllerKind.POSITION:
            gains = policy.networks["position"].pd_gains
            self.kp, self.kd = np.asarray(gains.kp, dtype=float), np.asarray(gains.kd, dtype=float)
        elif self.kind is ControllerKind.TORQUE:
            self.kp, self.kd = np.zeros(count), np.zeros(count)
        else:
            if policy.deployment_gains is None:
                raise PolicyError(f"{policy.source}: controller 'assisted' needs deployment_gains (the low-gain PD)")
            self.kp = np.asarray(policy.deployment_gains.kp, dtype=float)
            self.kd = np.asarray(policy.deployment_gains.kd, dtype=float)
        self.networks = REQUIRED_NETWORKS[self.kind]
        self.last_action: dict[str, np.ndarray] = {}
        self.reset()

    @property
    def gains(self) -> tuple[np.ndarray, np.ndarray]:
        """PD gains Drake applies: (kp [N·m/rad], kd [N·m·s/rad]), each shape (J,), policy joint order."""
        return self.kp, self.kd

    def reset(self) -> None:
        """Zero every network's ``last_action``."""
        self.last_action = {name: np.zeros(self.policy.joint_count) for name in self.networks}

    def step(self, terms: Mapping[str, np.ndarray]) -> JointCommand:
        """Run the networks on one observation and return the joint command.

        Args:
            terms: Raw observation terms by name (see :data:`verify.policy.OBS_TERMS`), without ``last_action``.
        """
        policy = self.policy
        commands = {}
        for name in self.networks:
            obs = policy.observation({**terms, "last_action": self.last_action[name]})
            action = policy.act(name, obs)
            self.last_action[name] = action
            commands[name] = policy.action_command(name, action)
        count = policy.joint_count
        feedforward = commands.get("torque", np.zeros(count))
        target = commands.get("position", policy.default_joint_pos)
        return JointCommand(feedforward=feedforward, target=target, target_vel=np.zeros(count))
