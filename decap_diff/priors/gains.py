"""Learnable gains of the DecAP prior: how its stiffness is shared over the joints and how damped each joint is.

The prior torque is ``w(t) (Kp (q̂ - q) - Kd q̇)``. Its overall strength is the schedule's business: ``w`` multiplies
both gains, so gains free to grow would undo the decay (``w Kp`` is what acts). What ``w`` cannot set is the
prior's *shape*, and that is what :class:`LearnableGains` learns from the same differentiable-rollout gradients
as :class:`~decap_diff.priors.schedules.LearnableSchedule`:

- the distribution of stiffness over joint groups (hip / thigh / calf on a quadruped) at a fixed geometric mean:
  ``Kp_j = Kp0_j exp(a_g)`` with ``mean_g(a) = 0``;
- the damping ratio of each group: ``Kd_j = Kd0_j exp(a_g + b_g)``, so ``Kd / Kp`` changes by ``exp(b_g)``.

Both log factors stay within ``[-log(bound), log(bound)]``: the gains never leave a factor ``bound`` of the
robot's nominal ones (and Kd/Kp a factor ``bound`` of its nominal ratio). Like the schedule, the module never
touches physics: the trainer hands over dL^/dKp and dL^/dKd, the gradients of the relative tracking error
``L(w) / L(0)``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import torch

__all__ = ["LearnableGains"]


class LearnableGains:
    """Per-group log factors on the prior's nominal gains, trained by projected gradient descent.

    Objective, one step per :meth:`update_from_gradient`: the relative tracking error ``L^ = L(w) / L(0)`` of the
    trainer's differentiable rollout at the current gains. By the chain rule, with ``a`` the stiffness and ``b`` the
    damping-ratio log factors, ``dL^/da_g = sum_{j in g} (Kp_j dL^/dKp_j + Kd_j dL^/dKd_j)`` and
    ``dL^/db_g = sum_{j in g} Kd_j dL^/dKd_j``. The step is ``lr`` times that gradient (each entry at most
    ``max_step``), then the projection onto ``mean(a) = 0`` and the ``bound`` box (exact, by bisection on a common
    shift of ``a``).

    Args:
        kp: Nominal prior stiffness per joint [N·m/rad], shape (J,), > 0.
        kd: Nominal prior damping per joint [N·m·s/rad], shape (J,), >= 0.
        joint_group: Group index per joint, shape (J,), values 0 .. G - 1, each group non-empty.
        lr: Gradient-descent step size on the log factors, > 0.
        bound: Largest factor between a learned and a nominal gain (and damping ratio), > 1.
        max_step: Largest change of one log factor in one update, > 0.

    Attributes:
        theta: Log factors, shape (2, G) float64: row 0 the stiffness factors ``a``, row 1 the damping-ratio
            factors ``b``.
        update_count: Steps taken. skipped_count: Updates skipped for a non-finite gradient.
        last_grad: dL^/dtheta of the latest update, shape (2, G).
    """

    def __init__(self, kp: Sequence[float], kd: Sequence[float], joint_group: Sequence[int], *, lr: float = 0.1,
                 bound: float = 2.0, max_step: float = 0.1) -> None:
        self.kp0 = torch.as_tensor(kp, dtype=torch.float64).detach().clone().reshape(-1)
        self.kd0 = torch.as_tensor(kd, dtype=torch.float64).detach().clone().reshape(-1)
        self.joint_group = torch.as_tensor(joint_group, dtype=torch.long).reshape(-1)
        J = self.kp0.numel()
        if self.kd0.numel() != J or self.joint_group.numel() != J:
            raise ValueError(f"kp, kd and joint_group must have one entry per joint, got {J}, {self.kd0.numel()} and "
                             f"{self.joint_group.numel()}")
        if not bool((self.kp0 > 0).all()) or not bool((self.kd0 >= 0).all()):
            raise ValueError(f"nominal gains must have kp > 0 and kd >= 0, got kp={self.kp0.tolist()}, "
                             f"kd={self.kd0.tolist()}")
        self.group_count = int(self.joint_group.max()) + 1 if J else 0
        if J == 0 or int(self.joint_group.min()) < 0 or torch.bincount(self.joint_group).min() == 0:
            raise ValueError(f"joint_group must number the groups 0 .. G - 1, each with a joint; got "
                             f"{self.joint_group.tolist()}")
        for name, value in (("lr", lr), ("max_step", max_step)):
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be finite and > 0, got {value}")
        if not (math.isfinite(bound) and bound > 1.0):
            raise ValueError(f"bound must be finite and > 1, got {bound}")
        self.lr, self.bound, self.max_step = float(lr), float(bound), float(max_step)
        self.theta = torch.zeros(2, self.group_count, dtype=torch.float64)
        self.last_grad = torch.zeros_like(self.theta)
        self.update_count = 0
        self.skipped_count = 0

    def gains(self) -> tuple[torch.Tensor, torch.Tensor]:
        """The current gains ``(Kp [N·m/rad], Kd [N·m·s/rad])``, each shape (J,) float64."""
        a, b = self.theta[0, self.joint_group], self.theta[1, self.joint_group]
        return self.kp0 * torch.exp(a), self.kd0 * torch.exp(a + b)

    def update_from_gradient(self, dloss_dkp: Sequence[float] | torch.Tensor,
                             dloss_dkd: Sequence[float] | torch.Tensor) -> None:
        """One projected gradient step on the relative tracking error.

        Args:
            dloss_dkp: dL^/dKp at the current gains, shape (J,) [per N·m/rad].
            dloss_dkd: dL^/dKd, shape (J,) [per N·m·s/rad]. A non-finite entry in either skips the update.
        """
        gkp = torch.as_tensor(dloss_dkp, dtype=torch.float64).detach().cpu().reshape(-1)
        gkd = torch.as_tensor(dloss_dkd, dtype=torch.float64).detach().cpu().reshape(-1)
        if gkp.numel() != self.kp0.numel() or gkd.numel() != self.kp0.numel():
            raise ValueError(f"gradients must have shape ({self.kp0.numel()},), got {gkp.numel()} and {gkd.numel()}")
        if not (bool(torch.isfinite(gkp).all()) and bool(torch.isfinite(gkd).all())):
            self.skipped_count += 1
            return
        kp, kd = self.gains()
        damping = kd * gkd
        grad = torch.zeros_like(self.theta)
        grad[0].index_add_(0, self.joint_group, kp * gkp + damping)
        grad[1].index_add_(0, self.joint_group, damping)
        self.last_grad = grad
        theta = self.theta - torch.clamp(self.lr * grad, -self.max_step, self.max_step)
        limit = math.log(self.bound)
        theta[0] = _centred_in_box(theta[0], limit)
        theta[1] = theta[1].clamp(-limit, limit)
        self.theta = theta
        self.update_count += 1

    def log_scalars(self) -> dict[str, float]:
        """The gains' factors and the latest gradient per group, for TensorBoard."""
        out = {}
        for g in range(self.group_count):
            out[f"kp_factor/g{g}"] = math.exp(float(self.theta[0, g]))
            out[f"damping_ratio_factor/g{g}"] = math.exp(float(self.theta[1, g]))
            out[f"dloss_dlogkp/g{g}"] = float(self.last_grad[0, g])
            out[f"dloss_dlogratio/g{g}"] = float(self.last_grad[1, g])
        return out

    def state_dict(self) -> dict[str, Any]:
        """Everything needed to resume: nominal gains, groups, settings, factors and counters (tensors and plain
        numbers, loadable with ``torch.load(..., weights_only=True)``)."""
        return {"kp0": self.kp0.clone(), "kd0": self.kd0.clone(), "joint_group": self.joint_group.clone(),
                "lr": self.lr, "bound": self.bound, "max_step": self.max_step, "theta": self.theta.clone(),
                "update_count": self.update_count, "skipped_count": self.skipped_count}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restores :meth:`state_dict`'s contents; the nominal gains and groups must be this object's."""
        for name in ("kp0", "kd0", "joint_group"):
            saved = torch.as_tensor(state[name])
            if saved.shape != getattr(self, name).shape or not torch.equal(saved.to(getattr(self, name).dtype),
                                                                            getattr(self, name)):
                raise ValueError(f"saved learnable gains have {name}={saved.tolist()}, this run "
                                 f"{getattr(self, name).tolist()}: a different robot or prior")
        theta = torch.as_tensor(state["theta"], dtype=torch.float64)
        if theta.shape != self.theta.shape:
            raise ValueError(f"theta must have shape {tuple(self.theta.shape)}, got {tuple(theta.shape)}")
        self.lr, self.bound, self.max_step = float(state["lr"]), float(state["bound"]), float(state["max_step"])
        self.theta = theta.clone()
        self.update_count, self.skipped_count = int(state["update_count"]), int(state["skipped_count"])


def _centred_in_box(values: torch.Tensor, limit: float) -> torch.Tensor:
    """The nearest point to ``values`` with mean 0 and every entry in [-limit, limit]: ``clamp(values - c)`` for
    the shift ``c`` that zeroes the mean (the mean is monotone in ``c``; bisection to float64 precision)."""
    low, high = float(values.min()) - limit, float(values.max()) + limit
    for _ in range(100):
        shift = 0.5 * (low + high)
        if float((values - shift).clamp(-limit, limit).mean()) > 0.0:
            low = shift
        else:
            high = shift
    return (values - 0.5 * (low + high)).clamp(-limit, limit)
