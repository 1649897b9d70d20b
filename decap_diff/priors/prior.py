"""The PD action prior of DecAP: a joint-space torque that pulls the robot towards a reference motion."""

from __future__ import annotations

from collections.abc import Sequence

import torch

__all__ = ["Prior", "applied_torque"]


def applied_torque(tau_feedforward, pd, weight, limit, strength=1.0):
    """The library's torque law ``clamp(k * (tau_ff + w * pd), -limit, limit)`` [N·m] for torch tensors or NumPy.

    The same law as the Warp function ``decap_diff.sim.kernels.applied_torque`` that training and the
    differentiable rollout run (``tests/test_priors.py`` checks the two agree); arguments broadcast.

    Args:
        tau_feedforward: The policy's torque a·s [N·m].
        pd: The PD torque ``Kp (q* - q) - Kd q̇`` [N·m] (:meth:`Prior.torque`).
        weight: The PD term's weight w (DecAP's w(t)).
        limit: Symmetric torque limits [N·m].
        strength: Motor strength factor k (1 unless randomized).
    """
    raw = strength * (tau_feedforward + weight * pd)
    if isinstance(raw, torch.Tensor):
        limit = torch.as_tensor(limit, dtype=raw.dtype, device=raw.device)
        return torch.clamp(raw, -limit, limit)
    import numpy as np

    return np.clip(raw, -np.asarray(limit), np.asarray(limit))


def _as_gain(
    name: str, value: Sequence[float] | torch.Tensor, device: torch.device | str | None, dtype: torch.dtype
) -> torch.Tensor:
    """Converts one gain sequence to a validated 1-D tensor."""
    gain = torch.as_tensor(value, dtype=dtype, device=device).detach().clone()
    if gain.dim() != 1 or gain.numel() == 0:
        raise ValueError(f"{name} must be a non-empty 1-D sequence of per-joint gains, got shape {tuple(gain.shape)}")
    if not bool(torch.isfinite(gain).all()) or bool((gain < 0).any()):
        raise ValueError(f"{name} must be finite and non-negative, got {gain.tolist()}")
    return gain


class Prior:
    """PD action prior ``tau_prior = Kp * (q_ref - q) - Kd * qd`` [N·m] with per-joint gains.

    This is the imitation-based action prior of Decaying Action Priors (Sood, Zhang, Ha and Kanoulas, "DecAP:
    Decaying Action Priors for Accelerated Imitation Learning of Torque-Based Legged Locomotion Policies",
    IROS 2024). The torque stage applies ``tau = clip(tau_policy + w(t) * tau_prior, -tau_max, tau_max)`` with a
    decaying weight ``w(t)`` from a :class:`~decap_diff.priors.schedules.Schedule`; this class computes only
    ``tau_prior``; :func:`applied_torque` weights and clamps it (in training, its Warp twin in the substep kernel).

    The prior is evaluated at every physics substep inside a CUDA-graph-captured step, so :meth:`torque` is
    pure tensor arithmetic: no host data, no synchronisation, no Python branching on tensor values, and with
    ``out=`` no allocation either. Gains are validated once, at construction.

    Attributes:
        kp: Proportional gains [N·m/rad], shape (dof_count,).
        kd: Derivative gains [N·m·s/rad], shape (dof_count,).
    """

    def __init__(
        self,
        kp: Sequence[float] | torch.Tensor,
        kd: Sequence[float] | torch.Tensor,
        *,
        device: torch.device | str | None = None,
        dtype: torch.dtype = torch.float32,
    ) -> None:
        """Builds the prior from per-joint gains.

        Args:
            kp: Proportional gains [N·m/rad], length dof_count, each >= 0.
            kd: Derivative gains [N·m·s/rad], length dof_count, each >= 0.
            device: Device of the gain tensors (``None``: the device of tensor inputs, else CPU). Put them on
                the device of the joint-state tensors.
            dtype: Floating dtype of the gain tensors.

        Raises:
            ValueError: If a gain is not a non-empty 1-D sequence, is negative or not finite, or the two
                lengths differ.
        """
        self.kp = _as_gain("kp", kp, device, dtype)
        self.kd = _as_gain("kd", kd, self.kp.device, dtype)
        if self.kp.shape != self.kd.shape:
            raise ValueError(f"kp and kd must have the same length, got {self.kp.numel()} and {self.kd.numel()}")

    @classmethod
    def uniform(cls, kp: float, kd: float, dof_count: int, **kwargs: object) -> Prior:
        """Builds a prior with the same gains on every joint (e.g. Go1: ``Prior.uniform(20.0, 0.5, 12)``).

        Args:
            kp: Proportional gain [N·m/rad] for every joint.
            kd: Derivative gain [N·m·s/rad] for every joint.
            dof_count: Number of actuated joints.
            **kwargs: ``device`` and ``dtype``, as in the constructor.
        """
        return cls([float(kp)] * dof_count, [float(kd)] * dof_count, **kwargs)  # type: ignore[arg-type]

    @property
    def dof_count(self) -> int:
        """Number of actuated joints the gains cover."""
        return self.kp.numel()

    @property
    def device(self) -> torch.device:
        """Device of the gain tensors."""
        return self.kp.device

    def to(self, device: torch.device | str | None = None, dtype: torch.dtype | None = None) -> Prior:
        """Returns a copy of this prior with gains on ``device`` and/or in ``dtype``."""
        return Prior(self.kp, self.kd, device=device or self.kp.device, dtype=dtype or self.kp.dtype)

    def torque(
        self,
        q_ref: torch.Tensor,
        q: torch.Tensor,
        qd: torch.Tensor,
        out: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Computes the unweighted prior torque ``Kp * (q_ref - q) - Kd * qd``.

        Args:
            q_ref: Reference joint angles [rad], shape (world_count, dof_count).
            q: Current joint angles [rad], shape (world_count, dof_count).
            qd: Current joint velocities [rad/s], shape (world_count, dof_count).
            out: Optional preallocated result, shape (world_count, dof_count), on the gains' device. It may be
                the same tensor as ``q_ref`` or ``q`` but must not share memory with ``qd``.

        Returns:
            Prior torque [N·m], shape (world_count, dof_count): ``out`` when given, else a new tensor.
        """
        if out is None:
            return self.kp * (q_ref - q) - self.kd * qd
        torch.sub(q_ref, q, out=out)
        out.mul_(self.kp)
        out.addcmul_(self.kd, qd, value=-1.0)
        return out

    __call__ = torque

    def state_dict(self) -> dict[str, torch.Tensor]:
        """Returns the gains as CPU tensors (loadable with ``torch.load(..., weights_only=True)``)."""
        return {"kp": self.kp.detach().cpu().clone(), "kd": self.kd.detach().cpu().clone()}

    @classmethod
    def from_state_dict(cls, state: dict[str, torch.Tensor], **kwargs: object) -> Prior:
        """Rebuilds a prior from :meth:`state_dict`; ``kwargs`` are ``device`` and ``dtype``."""
        missing = {"kp", "kd"} - set(state)
        if missing:
            raise ValueError(f"prior state lacks {sorted(missing)}; expected keys 'kp' and 'kd'")
        return cls(state["kp"], state["kd"], **kwargs)  # type: ignore[arg-type]

    def __repr__(self) -> str:
        return f"Prior(kp={self.kp.tolist()}, kd={self.kd.tolist()})"
