"""Schedules for the DecAP prior weight w(t) in [0, 1].

Unit of the step ``t`` everywhere in this module: **global policy steps**, one counter incremented once per
vectorized env step (not per env and not per PPO iteration), as in the original DecAP code. With 24 steps per
env per PPO iteration, ``t = 24 * iteration``.

Every schedule has ``weight(step)``, ``state_dict()`` / ``load_state_dict()`` (exact round trip, contents
loadable with ``torch.load(..., weights_only=True)``) and ``log_scalars()`` for TensorBoard. Two schedules also
take feedback from the trainer: :class:`AdaptiveSchedule` (``observe``: the tracking error once per PPO
iteration) and :class:`LearnableSchedule` (``update_from_gradient``: dL/dw from a differentiable rollout). The
module never touches physics: the trainer measures and hands the numbers over.
"""

from __future__ import annotations

import abc
import bisect
import copy
import math
import operator
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, ClassVar

import torch

__all__ = [
    "SCHEDULE_NAMES",
    "AdaptiveSchedule",
    "ConstantSchedule",
    "ExponentialSchedule",
    "LearnableSchedule",
    "LinearSchedule",
    "NoneSchedule",
    "Schedule",
    "ScheduleCfg",
    "make_schedule",
]


def _check_step(step: int) -> int:
    """Returns ``step`` as a Python int after checking that it is a non-negative integer."""
    value = operator.index(step)
    if value < 0:
        raise ValueError(f"step must be a non-negative number of global policy steps, got {value}")
    return value


def _check_unit(name: str, value: float, *, open_low: bool = False) -> float:
    """Returns ``value`` as a float after checking that it lies in [0, 1] (or (0, 1] with ``open_low``)."""
    value = float(value)
    low_ok = value > 0.0 if open_low else value >= 0.0
    if not (low_ok and value <= 1.0):
        interval = "(0, 1]" if open_low else "[0, 1]"
        raise ValueError(f"{name} must lie in {interval}, got {value}")
    return value


def _check_positive(name: str, value: float) -> float:
    value = float(value)
    if not (math.isfinite(value) and value > 0.0):
        raise ValueError(f"{name} must be finite and > 0, got {value}")
    return value


class Schedule(abc.ABC):
    """Maps an explicit global policy step ``t`` to the prior weight ``w(t)`` in [0, 1].

    Subclasses implement :meth:`_weight` (pure in the step, given the schedule's state) and
    :meth:`_params` / :meth:`_load_params` for their state. The base class records the most recent step it was
    asked about (:attr:`last_step`) so that :meth:`log_scalars` can be called without arguments after
    :meth:`weight`.

    Attributes:
        name: Factory name of the schedule (see :data:`SCHEDULE_NAMES`).
        last_step: Most recent step passed to :meth:`weight` (or to a feedback method) [policy steps].
    """

    name: ClassVar[str] = ""

    def __init__(self) -> None:
        self.last_step = 0

    @property
    def group_count(self) -> int:
        """Number of independently weighted joint groups; 1 for all but a per-group learnable schedule."""
        return 1

    def weight(self, step: int) -> float:
        """Returns the prior weight at ``step``.

        Args:
            step: Global policy steps since the start of the torque stage (>= 0).

        Returns:
            The weight w in [0, 1] as a plain Python float (a per-group schedule returns a tensor instead).
        """
        step = _check_step(step)
        self.last_step = step
        return self._weight(step)

    @abc.abstractmethod
    def _weight(self, step: int) -> Any:
        """Weight at an already validated step."""

    @abc.abstractmethod
    def _params(self) -> dict[str, Any]:
        """This schedule's parameters and state (plain numbers, lists and tensors)."""

    @abc.abstractmethod
    def _load_params(self, state: dict[str, Any]) -> None:
        """Restores what :meth:`_params` returned."""

    def state_dict(self) -> dict[str, Any]:
        """Returns everything needed to restore this schedule exactly (no references to live state)."""
        return {"schedule": self.name, "last_step": self.last_step, **copy.deepcopy(self._params())}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restores a :meth:`state_dict`.

        Raises:
            ValueError: If the state belongs to another schedule type or lacks entries.
        """
        kind = state.get("schedule")
        if kind != self.name:
            raise ValueError(f"state is for schedule {kind!r}, cannot load it into {self.name!r}")
        expected = set(self._params()) | {"schedule", "last_step"}
        missing = expected - set(state)
        if missing:
            raise ValueError(f"{self.name} schedule state lacks {sorted(missing)}")
        state = copy.deepcopy(state)
        self._load_params(state)
        self.last_step = int(state["last_step"])

    def log_scalars(self, step: int | None = None) -> dict[str, float]:
        """Returns scalars for TensorBoard: at least ``weight``, plus parameters and gradients where relevant.

        Args:
            step: Step to report the weight at; ``None`` uses :attr:`last_step`. Does not change
                :attr:`last_step`.
        """
        weight = self._weight(self.last_step if step is None else _check_step(step))
        if isinstance(weight, torch.Tensor):
            values = weight.detach().cpu().reshape(-1).tolist()
            scalars = {"weight": float(sum(values) / len(values))}
            scalars.update({f"weight/g{g}": float(v) for g, v in enumerate(values)})
            return scalars
        return {"weight": float(weight)}

    def __repr__(self) -> str:
        params = ", ".join(f"{k}={v}" for k, v in self._params().items() if isinstance(v, int | float | str))
        return f"{type(self).__name__}({params})"


class ExponentialSchedule(Schedule):
    """The paper's decay ``w(t) = gamma ** (t / k)`` (Sood et al., IROS 2024).

    With gamma 0.99 and k 100: w = 0.786 at t = 2400 (iteration 100 at 24 steps per iteration), 0.30 at
    iteration 500, 0.090 at iteration 1000; the half-life is ``k * ln 2 / -ln gamma`` = 6897 steps.
    """

    name = "exponential"

    def __init__(self, gamma: float = 0.99, k: float = 100.0) -> None:
        """Builds the schedule.

        Args:
            gamma: Decay factor per ``k`` steps, in (0, 1].
            k: Steps per decay factor [policy steps], > 0.
        """
        super().__init__()
        self.gamma = _check_unit("gamma", gamma, open_low=True)
        self.k = _check_positive("k", k)

    @property
    def half_life(self) -> float:
        """Step at which the weight reaches 0.5 [policy steps] (``inf`` for gamma = 1)."""
        return math.inf if self.gamma == 1.0 else self.k * math.log(2.0) / -math.log(self.gamma)

    def _weight(self, step: int) -> float:
        return self.gamma ** (step / self.k)

    def _params(self) -> dict[str, Any]:
        return {"gamma": self.gamma, "k": self.k}

    def _load_params(self, state: dict[str, Any]) -> None:
        self.gamma = _check_unit("gamma", state["gamma"], open_low=True)
        self.k = _check_positive("k", state["k"])


class LinearSchedule(Schedule):
    """Linear decay: 1 up to ``start_step``, linearly to 0 at ``end_step``, 0 afterwards."""

    name = "linear"

    def __init__(self, start_step: int = 0, end_step: int = 24000) -> None:
        """Builds the schedule.

        Args:
            start_step: Last step with full weight [policy steps], >= 0.
            end_step: First step with zero weight [policy steps], > ``start_step``.
        """
        super().__init__()
        self.start_step, self.end_step = self._check(start_step, end_step)

    @staticmethod
    def _check(start_step: int, end_step: int) -> tuple[int, int]:
        start_step, end_step = _check_step(start_step), _check_step(end_step)
        if end_step <= start_step:
            raise ValueError(f"end_step ({end_step}) must be greater than start_step ({start_step})")
        return start_step, end_step

    def _weight(self, step: int) -> float:
        if step <= self.start_step:
            return 1.0
        if step >= self.end_step:
            return 0.0
        return (self.end_step - step) / (self.end_step - self.start_step)

    def _params(self) -> dict[str, Any]:
        return {"start_step": self.start_step, "end_step": self.end_step}

    def _load_params(self, state: dict[str, Any]) -> None:
        self.start_step, self.end_step = self._check(state["start_step"], state["end_step"])


class ConstantSchedule(Schedule):
    """A fixed weight (``value = 1`` keeps the full prior for the whole run)."""

    name = "constant"

    def __init__(self, value: float = 1.0) -> None:
        """Builds the schedule.

        Args:
            value: The weight, in [0, 1].
        """
        super().__init__()
        self.value = _check_unit("value", value)

    def _weight(self, step: int) -> float:
        return self.value

    def _params(self) -> dict[str, Any]:
        return {"value": self.value}

    def _load_params(self, state: dict[str, Any]) -> None:
        self.value = _check_unit("value", state["value"])


class NoneSchedule(Schedule):
    """No prior: the weight is exactly 0.0 at every step (the imitation-only baseline of the paper)."""

    name = "none"

    def _weight(self, step: int) -> float:
        return 0.0

    def _params(self) -> dict[str, Any]:
        return {}

    def _load_params(self, state: dict[str, Any]) -> None:
        pass


class AdaptiveSchedule(Schedule):
    """Performance-based decay: the prior is let go only while the policy tracks the reference.

    The paper's future work asks for decay driven by performance instead of time. Rule, with
    ``r = ln(gamma) / k`` (the exponential schedule's log-decay per policy step), observations
    ``(s_i, e_i)`` from :meth:`observe` (step, joint-angle RMSE [rad]):

    1. Gate: during ``[s_i, s_{i+1})`` the gate is open iff ``e_i < error_threshold`` (a NaN error closes it).
       Before the first observation it is closed.
    2. Performance path: ``w_perf(t) = w_i * (exp(r * (t - s_i)) if the gate is open else 1)`` for
       ``s_i <= t < s_{i+1}``, where ``w_i = w(s_i)`` is the actual weight at the observation (so decay
       resumes from where the envelope may have pushed it), and ``w_perf = 1`` before the first observation.
    3. Guarantee: an envelope ``w_env(t) = 1`` up to ``t_force = force_fraction * deadline_step``, then
       ``final_weight ** ((t - t_force) / (deadline_step - t_force))``: log-linear to ``final_weight`` at the
       deadline and on at the same rate afterwards.
    4. ``w(t) = min(w_perf(t), w_env(t))``.

    Both terms are non-increasing in ``t``, so ``w`` is monotone non-increasing, ``w(0) = 1`` and
    ``w(deadline_step) <= final_weight`` whatever the errors were. With errors always low and the defaults
    it follows the paper's exponential until the envelope takes over. Weights at steps before the last
    observation are answered from the stored history, so ``weight`` stays a pure function of the step.

    Attributes:
        history: ``(step, weight, gate_open, tracking_error)`` per observation, in step order.
    """

    name = "adaptive"

    def __init__(
        self,
        gamma: float = 0.99,
        k: float = 100.0,
        error_threshold: float = 0.1,
        deadline_step: int = 24000,
        final_weight: float = 0.01,
        force_fraction: float = 0.5,
    ) -> None:
        """Builds the schedule with no observations yet (gate closed: weight 1 until the envelope starts).

        Args:
            gamma: Decay factor per ``k`` steps while the gate is open, in (0, 1].
            k: Steps per decay factor [policy steps], > 0.
            error_threshold: Joint-angle RMSE below which the prior decays [rad], > 0.
            deadline_step: Step by which the weight is at most ``final_weight`` [policy steps], > 0.
            final_weight: Guaranteed weight bound at the deadline, in (0, 0.01].
            force_fraction: Fraction of the deadline after which the guaranteed envelope starts, in [0, 1).
        """
        super().__init__()
        self._set_params(gamma, k, error_threshold, deadline_step, final_weight, force_fraction)
        self.history: list[tuple[int, float, bool, float]] = []

    def _set_params(
        self,
        gamma: float,
        k: float,
        error_threshold: float,
        deadline_step: int,
        final_weight: float,
        force_fraction: float,
    ) -> None:
        self.gamma = _check_unit("gamma", gamma, open_low=True)
        self.k = _check_positive("k", k)
        self.error_threshold = _check_positive("error_threshold", error_threshold)
        self.deadline_step = _check_step(deadline_step)
        if self.deadline_step == 0:
            raise ValueError("deadline_step must be > 0")
        self.final_weight = float(final_weight)
        if not 0.0 < self.final_weight <= 0.01:
            raise ValueError(f"final_weight must lie in (0, 0.01], got {self.final_weight}")
        self.force_fraction = float(force_fraction)
        if not 0.0 <= self.force_fraction < 1.0:
            raise ValueError(f"force_fraction must lie in [0, 1), got {self.force_fraction}")
        self._rate = math.log(self.gamma) / self.k
        self._force_step = self.force_fraction * self.deadline_step

    def envelope(self, step: int) -> float:
        """Guaranteed upper bound on the weight at ``step`` (rule 3 of the class docstring)."""
        if step <= self._force_step:
            return 1.0
        return self.final_weight ** ((step - self._force_step) / (self.deadline_step - self._force_step))

    def _performance_weight(self, step: int) -> float:
        index = bisect.bisect_right(self.history, step, key=operator.itemgetter(0)) - 1
        if index < 0:
            return 1.0
        obs_step, weight, gate_open, _ = self.history[index]
        # Multiplying the stored weight by a factor <= 1 keeps the curve exactly monotone under rounding.
        return weight * math.exp(self._rate * (step - obs_step)) if gate_open else weight

    def _weight(self, step: int) -> float:
        return min(self._performance_weight(step), self.envelope(step))

    def observe(self, step: int, tracking_error: float) -> None:
        """Records the imitation tracking error measured up to ``step``; call once per PPO iteration.

        Args:
            step: Global policy step of the measurement, >= the previous observation's step.
            tracking_error: Joint-angle RMSE to the reference over the last iteration [rad].

        Raises:
            ValueError: If ``step`` is earlier than the previous observation.
        """
        step = _check_step(step)
        if self.history and step < self.history[-1][0]:
            raise ValueError(f"observations must come in step order: got step {step} after {self.history[-1][0]}")
        error = float(tracking_error)
        self.history.append((step, self._weight(step), bool(error < self.error_threshold), error))
        self.last_step = step

    @property
    def decaying(self) -> bool:
        """Whether the gate is open after the latest observation."""
        return bool(self.history and self.history[-1][2])

    def log_scalars(self, step: int | None = None) -> dict[str, float]:
        scalars = super().log_scalars(step)
        at = self.last_step if step is None else step
        scalars["envelope"] = self.envelope(at)
        scalars["decaying"] = float(self.decaying)
        scalars["error_threshold"] = self.error_threshold
        if self.history:
            scalars["tracking_error"] = self.history[-1][3]
        return scalars

    def _params(self) -> dict[str, Any]:
        return {
            "gamma": self.gamma,
            "k": self.k,
            "error_threshold": self.error_threshold,
            "deadline_step": self.deadline_step,
            "final_weight": self.final_weight,
            "force_fraction": self.force_fraction,
            "history": [list(entry) for entry in self.history],
        }

    def _load_params(self, state: dict[str, Any]) -> None:
        self._set_params(
            state["gamma"],
            state["k"],
            state["error_threshold"],
            state["deadline_step"],
            state["final_weight"],
            state["force_fraction"],
        )
        self.history = [(int(s), float(w), bool(g), float(e)) for s, w, g, e in state["history"]]


class LearnableSchedule(Schedule):
    """A monotone decay curve whose shape is trained from differentiable-rollout gradients.

    Curve: over training progress ``p = t / deadline_step``, ``K = knot_count`` equal segments with knots
    ``p_i = i / K``. Per joint group g, ``c = [0, cumsum(softmax(theta_g))]`` (normalised so ``c_K = 1``) and
    ``w(p_i) = final_weight ** c_i``, linear in log-space between knots. Hence, by construction and after every
    update, ``w(0) = 1``, ``w`` is non-increasing and ``w(deadline_step) = final_weight``; after the deadline
    it keeps decaying at the curve's average rate, ``w = final_weight ** p``. ``theta = 0`` gives the
    log-linear (exponential) curve ``final_weight ** p``. The learnable part is *when* the prior is let go, the
    end point is fixed, which keeps the paper's promise that the policy ends up running on its own.

    Objective, minimised by one gradient step per :meth:`update_from_gradient` call at the current step t:
    ``J(theta) = L^(w_theta(t)) + weight_penalty * sum_g w_theta,g(t)``, where ``L^ = L(w) / L(0)`` is the
    imitation tracking error of a short differentiable rollout at this weight, relative to the same rollout's error
    without the prior (the trainer computes both, ``decap_diff.learnable``). The relative error is dimensionless
    and barely depends on the horizon: from the same Go1 states, dL/dw at w = 0.5 is -0.0029, -0.0034 and -0.039
    rad² over 0.05, 0.1 and 0.2 s, while dL^/dw is -0.39, -0.41 and -0.42 (at w = 0.1 it still grows from -0.79 to
    -1.83; ``experiments/schedules/relative_gradient.py``). The ``weight_penalty`` term rewards
    letting go of the prior; the tracking term penalises letting go faster than the policy can track without it
    (dL^/dw is usually negative: more prior, less error). By the chain rule
    ``dJ/dtheta = (dL^/dw + weight_penalty) * dw/dtheta``: the weight at t goes down while
    ``-dL^/dw < weight_penalty`` (the prior removes less than ``weight_penalty`` of the prior-free error per unit
    weight) and up otherwise. The step is plain gradient descent, so it is proportional to that balance: a
    gradient ten times larger moves the curve ten times further (Adam, used before, normalised it away and learned
    the same curve from any gradient of the same sign). ``lr`` scales the step; one step moves each logit by at most
    ``max_step``.

    Shapes: with ``group_count`` G = 1, :meth:`weight` returns a float and dL/dw is a scalar; with G > 1 the
    weight and dL/dw have shape (G,), one entry per joint group (the trainer maps groups to joints).
    :meth:`weight_tensor` always returns shape (G,) and is differentiable w.r.t. :attr:`theta`.

    Attributes:
        theta: Segment logits, shape (group_count, knot_count), float64 ``nn.Parameter`` on the CPU.
        last_grad_norm: Euclidean norm of dJ/dtheta at the latest update (0 before the first).
        last_dloss_dw: dL/dw received at the latest update, one float per group.
        update_count: Number of optimizer steps taken.
        skipped_count: Number of updates skipped because dL/dw was not finite.
    """

    name = "learnable"

    def __init__(
        self,
        deadline_step: int = 24000,
        final_weight: float = 0.01,
        knot_count: int = 8,
        group_count: int = 1,
        lr: float = 0.5,
        weight_penalty: float = 0.1,
        max_step: float = 0.5,
    ) -> None:
        """Builds the schedule with theta = 0 (the log-linear curve ``final_weight ** p``).

        Args:
            deadline_step: Step at which the weight equals ``final_weight`` [policy steps], > 0.
            final_weight: Weight at the deadline, in (0, 0.01].
            knot_count: Number of curve segments K, >= 1.
            group_count: Number of independently scheduled joint groups G, >= 1.
            lr: Gradient-descent step size on theta, > 0.
            weight_penalty: lambda, the cost per unit weight, in units of the relative tracking error L(w) / L(0)
                (0.1: keep the prior while a unit of weight removes more than 10 % of the prior-free error), >= 0.
            max_step: Largest change of one logit in one update (a guard against a wild gradient), > 0.
        """
        super().__init__()
        self._set_params(deadline_step, final_weight, knot_count, group_count, lr, weight_penalty, max_step)
        self._reset_parameters(torch.zeros(self.group_count, self.knot_count, dtype=torch.float64))
        self.last_grad_norm = 0.0
        self.last_dloss_dw = [0.0] * self.group_count
        self.update_count = 0
        self.skipped_count = 0

    def _set_params(
        self,
        deadline_step: int,
        final_weight: float,
        knot_count: int,
        group_count: int,
        lr: float,
        weight_penalty: float,
        max_step: float = 0.5,
    ) -> None:
        self.max_step = _check_positive("max_step", max_step)
        self.deadline_step = _check_step(deadline_step)
        if self.deadline_step == 0:
            raise ValueError("deadline_step must be > 0")
        self.final_weight = float(final_weight)
        if not 0.0 < self.final_weight <= 0.01:
            raise ValueError(f"final_weight must lie in (0, 0.01], got {self.final_weight}")
        self.knot_count = operator.index(knot_count)
        self._group_count = operator.index(group_count)
        if self.knot_count < 1 or self._group_count < 1:
            raise ValueError(f"knot_count and group_count must be >= 1, got {self.knot_count}, {self._group_count}")
        self.lr = _check_positive("lr", lr)
        self.weight_penalty = float(weight_penalty)
        if not (math.isfinite(self.weight_penalty) and self.weight_penalty >= 0.0):
            raise ValueError(f"weight_penalty must be finite and >= 0, got {self.weight_penalty}")

    def _reset_parameters(self, theta: torch.Tensor) -> None:
        self.theta = torch.nn.Parameter(theta.detach().to(dtype=torch.float64, device="cpu").clone())

    @property
    def group_count(self) -> int:
        return self._group_count

    def knot_offsets(self) -> torch.Tensor:
        """Cumulative log-weight fractions ``c`` at the knots, differentiable w.r.t. theta.

        Returns:
            ``[0, cumsum(softmax(theta))]`` normalised so the last column is exactly 1, shape
            (group_count, knot_count + 1); ``w(p_i) = final_weight ** c[:, i]``.
        """
        # A hand-written softmax: torch.softmax over a few rows dispatches to the thread pool (~0.2 ms on CPU).
        exponentials = torch.exp(self.theta - self.theta.detach().amax(dim=-1, keepdim=True))
        cumulative = torch.cumsum(exponentials, dim=-1)
        cumulative = cumulative / cumulative[:, -1:]
        return torch.cat([cumulative.new_zeros(self.group_count, 1), cumulative], dim=-1)

    def knot_weights(self) -> torch.Tensor:
        """Weights at the knots ``p_i = i / knot_count``, shape (group_count, knot_count + 1), detached."""
        with torch.no_grad():
            return torch.pow(torch.tensor(self.final_weight, dtype=torch.float64), self.knot_offsets())

    def set_knot_weights(self, weights: Sequence[float] | torch.Tensor) -> None:
        """Sets theta so that the curve passes through given weights at the interior knots.

        Args:
            weights: Weights at ``p_1 .. p_{K-1}``, shape (K - 1,) (same for all groups) or (G, K - 1);
                non-increasing. Values are clipped to [final_weight, 1].
        """
        target = torch.as_tensor(weights, dtype=torch.float64).detach().cpu()
        target = target.unsqueeze(0).expand(self.group_count, -1) if target.dim() == 1 else target
        if target.shape != (self.group_count, self.knot_count - 1):
            raise ValueError(
                f"knot weights must have shape ({self.knot_count - 1},) or "
                f"({self.group_count}, {self.knot_count - 1}), got {tuple(target.shape)}"
            )
        if bool((target.diff(dim=-1) > 0).any()):
            raise ValueError("knot weights must be non-increasing")
        target = target.clamp(self.final_weight, 1.0)
        offsets = torch.log(target) / math.log(self.final_weight)
        zeros = torch.zeros(self.group_count, 1, dtype=torch.float64)
        increments = torch.diff(torch.cat([zeros, offsets, zeros + 1.0], dim=-1), dim=-1)
        self._reset_parameters(torch.log(increments.clamp_min(1e-12)))

    def weight_tensor(self, step: int) -> torch.Tensor:
        """Weight at ``step``, shape (group_count,), float64, differentiable w.r.t. :attr:`theta`."""
        step = _check_step(step)
        base = torch.tensor(self.final_weight, dtype=torch.float64)
        if step >= self.deadline_step:
            # theta no longer matters; keep it in the graph so backward yields an exact zero gradient.
            offset = self.theta.sum(dim=-1) * 0.0 + step / self.deadline_step
            return torch.pow(base, offset)
        scaled = step * self.knot_count  # integer arithmetic: exact segment index and fraction
        index = scaled // self.deadline_step
        fraction = (scaled - index * self.deadline_step) / self.deadline_step
        offsets = self.knot_offsets()
        low, high = offsets[:, index], offsets[:, index + 1]
        # The clamp keeps the curve exactly monotone across knots despite rounding.
        offset = torch.minimum(low + fraction * (high - low), high)
        return torch.pow(base, offset)

    def weight(self, step: int) -> float | torch.Tensor:  # type: ignore[override]
        """Returns the weight at ``step``: a float for one group, else a detached tensor of shape (group_count,)."""
        return super().weight(step)

    def _weight(self, step: int) -> float | torch.Tensor:
        with torch.no_grad():
            weight = self.weight_tensor(step)
        return float(weight[0]) if self.group_count == 1 else weight

    def update_from_gradient(self, step: int, dloss_dw: float | Sequence[float] | torch.Tensor) -> None:
        """Takes one gradient step on ``J = L^(w(t)) + weight_penalty * sum(w(t))`` at the current step.

        Args:
            step: Current global policy step t.
            dloss_dw: dL^/dw at ``w(t)``, the gradient of the relative tracking error ``L(w) / L(0)`` from the
                trainer's differentiable rollout: a scalar, or shape (group_count,) [per unit weight]. A non-finite
                value skips the update (counted in :attr:`skipped_count`).
        """
        step = _check_step(step)
        self.last_step = step
        grad = torch.as_tensor(dloss_dw, dtype=torch.float64).detach().cpu().reshape(-1)
        if grad.numel() == 1:
            grad = grad.expand(self.group_count)
        if grad.numel() != self.group_count:
            raise ValueError(
                f"dloss_dw must be a scalar or have shape ({self.group_count},), got {grad.numel()} values"
            )
        if not bool(torch.isfinite(grad).all()):
            self.skipped_count += 1
            return
        self.last_dloss_dw = grad.tolist()
        self.theta.grad = None
        surrogate = ((grad + self.weight_penalty) * self.weight_tensor(step)).sum()
        surrogate.backward()
        self.last_grad_norm = float(self.theta.grad.norm())
        with torch.no_grad():
            self.theta -= torch.clamp(self.lr * self.theta.grad, -self.max_step, self.max_step)
        self.update_count += 1

    def log_scalars(self, step: int | None = None) -> dict[str, float]:
        scalars = super().log_scalars(step)
        scalars["grad_norm"] = self.last_grad_norm
        scalars["update_count"] = float(self.update_count)
        scalars["skipped_count"] = float(self.skipped_count)
        for g, value in enumerate(self.last_dloss_dw):
            scalars[f"dloss_dw/g{g}"] = value
        knots = self.knot_weights()
        theta = self.theta.detach()
        for g in range(self.group_count):
            for i in range(self.knot_count):
                scalars[f"theta/g{g}/k{i}"] = float(theta[g, i])
                scalars[f"knot_weight/g{g}/k{i + 1}"] = float(knots[g, i + 1])
        return scalars

    def _params(self) -> dict[str, Any]:
        return {
            "deadline_step": self.deadline_step,
            "final_weight": self.final_weight,
            "knot_count": self.knot_count,
            "group_count": self.group_count,
            "lr": self.lr,
            "weight_penalty": self.weight_penalty,
            "max_step": self.max_step,
            "theta": self.theta.detach().clone(),
            "last_grad_norm": self.last_grad_norm,
            "last_dloss_dw": list(self.last_dloss_dw),
            "update_count": self.update_count,
            "skipped_count": self.skipped_count,
        }

    def _load_params(self, state: dict[str, Any]) -> None:
        self._set_params(
            state["deadline_step"],
            state["final_weight"],
            state["knot_count"],
            state["group_count"],
            state["lr"],
            state["weight_penalty"],
            state.get("max_step", 0.5),  # checkpoints before the gradient-descent update carry none
        )
        theta = torch.as_tensor(state["theta"], dtype=torch.float64)
        if theta.shape != (self.group_count, self.knot_count):
            raise ValueError(f"theta must have shape ({self.group_count}, {self.knot_count}), got {tuple(theta.shape)}")
        self._reset_parameters(theta)
        self.last_grad_norm = float(state["last_grad_norm"])
        self.last_dloss_dw = [float(v) for v in state["last_dloss_dw"]]
        self.update_count = int(state["update_count"])
        self.skipped_count = int(state["skipped_count"])


@dataclass
class ScheduleCfg:
    """Structured config of the prior-weight schedule (Hydra group ``prior``); steps are global policy steps.

    Attributes:
        name: One of ``exponential, linear, constant, none, adaptive, learnable``.
        gamma: Decay factor per ``k`` steps (exponential; adaptive decay rate; learnable ``exponential`` init).
        k: Steps per decay factor [policy steps].
        start_step: Linear: last step at full weight.
        end_step: Linear: first step at zero weight.
        value: Constant: the weight.
        error_threshold: Adaptive: joint-angle RMSE below which the prior decays [rad].
        deadline_step: Adaptive and learnable: step by which the weight is at most ``final_weight``.
        final_weight: Adaptive and learnable: weight bound at the deadline, <= 0.01.
        force_fraction: Adaptive: fraction of the deadline after which the guaranteed decay starts.
        knot_count: Learnable: number of curve segments.
        group_count: Learnable: number of independently scheduled joint groups.
        lr: Learnable: gradient-descent step size on the curve's logits.
        weight_penalty: Learnable: lambda, the cost per unit weight, in units of the relative tracking error
            L(w) / L(0) (see :class:`LearnableSchedule`).
        learnable_init: Learnable: initial curve, ``exponential`` (the paper's ``gamma ** (t / k)`` at the
            interior knots, then down to ``final_weight``) or ``loglinear`` (theta = 0).
    """

    name: str = "exponential"
    gamma: float = 0.99
    k: float = 100.0
    start_step: int = 0
    end_step: int = 24000
    value: float = 1.0
    error_threshold: float = 0.1
    deadline_step: int = 24000
    final_weight: float = 0.01
    force_fraction: float = 0.5
    knot_count: int = 8
    group_count: int = 1
    lr: float = 0.5
    weight_penalty: float = 0.1
    learnable_init: str = "exponential"


def _make_learnable(cfg: ScheduleCfg) -> LearnableSchedule:
    schedule = LearnableSchedule(
        cfg.deadline_step, cfg.final_weight, cfg.knot_count, cfg.group_count, cfg.lr, cfg.weight_penalty
    )
    if cfg.learnable_init == "exponential":
        interior = [i * cfg.deadline_step / cfg.knot_count for i in range(1, cfg.knot_count)]
        schedule.set_knot_weights([cfg.gamma ** (t / cfg.k) for t in interior])
    elif cfg.learnable_init != "loglinear":
        raise ValueError(f"unknown learnable_init {cfg.learnable_init!r}; valid: exponential, loglinear")
    return schedule


_FACTORIES: dict[str, Callable[[ScheduleCfg], Schedule]] = {
    "exponential": lambda cfg: ExponentialSchedule(cfg.gamma, cfg.k),
    "linear": lambda cfg: LinearSchedule(cfg.start_step, cfg.end_step),
    "constant": lambda cfg: ConstantSchedule(cfg.value),
    "none": lambda cfg: NoneSchedule(),
    "adaptive": lambda cfg: AdaptiveSchedule(
        cfg.gamma, cfg.k, cfg.error_threshold, cfg.deadline_step, cfg.final_weight, cfg.force_fraction
    ),
    "learnable": _make_learnable,
}

SCHEDULE_NAMES: tuple[str, ...] = tuple(_FACTORIES)
"""Valid values of ``ScheduleCfg.name``."""


def make_schedule(cfg: ScheduleCfg) -> Schedule:
    """Builds the schedule that ``cfg.name`` selects (``cfg`` may also be an OmegaConf node of this schema).

    Raises:
        ValueError: If ``cfg.name`` is not one of :data:`SCHEDULE_NAMES`, or a parameter is out of range.
    """
    factory = _FACTORIES.get(cfg.name)
    if factory is None:
        raise ValueError(f"unknown schedule {cfg.name!r}; valid names: {', '.join(SCHEDULE_NAMES)}")
    return factory(cfg)
