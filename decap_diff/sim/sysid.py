"""The calibrated twin: fit the differentiable rollout's physical figures to the training simulator.

The learnable schedule takes dL/dw from a Featherstone rollout (``sim/diff.py``) while the policy trains in
MuJoCo-Warp (``sim/env.py``). The two differ: a force law of contact at dt 0.5 ms against soft constraints at dt 5 ms
(whose added mass no force law has) with the torque law evaluated once per 5 ms step, MuJoCo's joint friction (a
constraint) and the training simulator's armature floor (``sim.min_armature``). This module

1. rolls the training simulator itself (a :class:`~decap_diff.sim.env.LeggedEnv` on the CPU, its model, solver and
   states, driven with the same DecAP torque kernel as the twin) from training-like states
   (:func:`training_states`: robots settled under the prior with random policy torques, then perturbed);
2. fits the twin's contact stiffness, damping, friction slope and coefficient, armature scale, joint damping and
   (smoothed) joint friction to those rollouts by a derivative-free search on the joint-angle RMSE (:func:`fit`),
   by default under the ``"pyramid"`` contact law (MuJoCo's own, without its added mass) from the figures MuJoCo's
   model implies (:meth:`TrainingSimRollout.pyramid_contact_figures`), with the twin's torque held over the
   training simulator's step and its loss sampled at the same instants (``DiffCfg.torque_hold``,
   ``DiffCfg.loss_every``);
3. measures, on held-out states, the joint RMSE and the ratio of the twin's tape gradient dL/dw to central
   differences of the same loss in MuJoCo-Warp (:func:`gradient_ratios`), before and after.

Entry point: ``python -m decap_diff.sim.sysid robot=go1 [--worlds 16] [--json FILE] [--write-config]``: the
before/after report as JSON; ``--reference drake`` fits to the Drake twin of ``verify/`` instead (a report only:
the learnable schedule's twin must match the training simulator); ``--write-config`` writes the fitted figures into
``conf/robot/<robot>.yaml`` as ``train.learnable.twin`` (read by :class:`decap_diff.learnable.ScheduleUpdater`).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import math
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from decap_diff.robots.spec import RobotSpec
from decap_diff.sim.model import FREE_COORDS, FREE_DOFS, SimCfg, initial_joint_q

log = logging.getLogger(__name__)

FITTED: tuple[str, ...] = ("contact_ke", "contact_kd", "contact_kf", "contact_mu", "armature_scale", "joint_damping",
                           "joint_friction", "friction_velocity")
"""The twin's figures the fit changes (fields of :class:`decap_diff.sim.diff.DiffCfg`)."""

BOUNDS: dict[str, tuple[float, float]] = {
    "contact_ke": (2.0e3, 2.0e5),  # [N/m]
    "contact_kd": (0.0, 1500.0),  # [N·s/m]; the pyramid law starts from 583 on Go1 (pyramid_contact_figures)
    # [N·s/m]: the explicit viscous friction of the tape is unstable above about 800 at dt 0.5 ms (Go1 on 16 Drake
    # states, w = 1: tape dL/dw = central difference to 0.03 % at kf 700, 570x off at 900, 4e8x at 1257)
    "contact_kf": (50.0, 700.0),
    "contact_mu": (0.3, 2.0),
    "armature_scale": (0.25, 4.0),
    "joint_damping": (0.0, 0.5),  # [N·m·s/rad]
    "joint_friction": (0.0, 0.5),  # [N·m]
    "friction_velocity": (0.005, 1.0),  # [rad/s]
}
"""Search range per fitted figure."""

REFERENCES: tuple[str, ...] = ("mujoco", "drake")
"""Simulators the twin can be fitted to (``--reference``): the training simulator, or verify/'s Drake twin
(``verify.drake_sysid.DrakeRollout``, a :class:`ReferenceRollout` as :class:`TrainingSimRollout` is)."""

WEIGHTS: tuple[float, ...] = (1.0, 0.5, 0.1, 0.02)
"""Prior weights at which the twin is compared (the acceptance's)."""


@dataclass
class Scenario:
    """Start states and inputs of rollouts compared between the twin and the training simulator.

    Shapes: W worlds, J joints, S policy steps in the horizon.

    Attributes:
        joint_q: Start coordinates (W, 7 + J): base position [m], quaternion xyzw, joint angles [rad].
        joint_qd: Start velocities (W, 6 + J) [m/s, rad/s].
        q_ref: Reference joint angles per policy step (S, W, J) [rad].
        tau_policy: Policy torque per policy step (S, W, J) [N·m].
    """

    joint_q: np.ndarray
    joint_qd: np.ndarray
    q_ref: np.ndarray
    tau_policy: np.ndarray

    def inputs(self) -> dict[str, np.ndarray]:
        """The keyword arguments of ``DiffRollout.loss_and_grad`` / :meth:`TrainingSimRollout.rollout`."""
        return dataclasses.asdict(self)


class ReferenceRollout:
    """What the twin is fitted to: open-loop DecAP rollouts of ``sim_cfg.world_count`` states at step ``sim_cfg.dt``
    (``rollout(joint_q, joint_qd, q_ref, tau_policy, weight, steps)`` and ``final_state()``, Newton's layout)."""

    sim_cfg: SimCfg

    @property
    def world_count(self) -> int:
        """Worlds W."""
        return self.sim_cfg.world_count

    @property
    def dt(self) -> float:
        """Physics step [s]."""
        return self.sim_cfg.dt


class TrainingSimRollout(ReferenceRollout):
    """Open-loop DecAP rollouts in the training simulator (MuJoCo-Warp through a ``LeggedEnv``), no gradients.

    The environment supplies the model, the solver with its training settings and the states; this class sets the
    states, writes the DecAP law of :func:`decap_diff.sim.diff.decap_torque_kernel` (the twin's kernel) into the
    control at every physics step and records the joint coordinates after each step.

    Args:
        spec: The robot.
        sim: The training simulator's settings (``dt``, ``decimation``, ``min_armature``, solver iterations);
            ``world_count`` and ``device`` are taken from here too (CPU, a few worlds).
        torque_hold: Physics steps the DecAP torque is held after it is computed (1: every step, as in training).
    """

    def __init__(self, spec: RobotSpec, sim: SimCfg, torque_hold: int = 1) -> None:
        import warp as wp

        from decap_diff.sim.env import EnvCfg, LeggedEnv

        self.spec = spec
        self.torque_hold = torque_hold
        self.sim_cfg = dataclasses.replace(sim, graph=False)
        self.env = LeggedEnv(EnvCfg(robot=spec.name, action_mode="torque"), self.sim_cfg)
        env, W, J = self.env, self.world_count, spec.dof_count
        self.device = env.model.device
        coord, dof = env.layout.coord_count, env.layout.dof_count
        self._q_index = wp.array(np.arange(W)[:, None] * coord + FREE_COORDS + np.arange(J), dtype=int,
                                 device=self.device)
        self._qd_index = wp.array(np.arange(W)[:, None] * dof + FREE_DOFS + np.arange(J), dtype=int, device=self.device)
        self._groups = wp.zeros(J, dtype=int, device=self.device)
        self._limit = wp.array([j.effort for j in spec.actuated_joints], dtype=float, device=self.device)
        # the twin's kernel takes the prior's figures per world
        self._kp = wp.array(np.tile(spec.per_joint(spec.prior_kp), (W, 1)), dtype=float, device=self.device)
        self._kd = wp.array(np.tile(spec.per_joint(spec.prior_kd), (W, 1)), dtype=float, device=self.device)
        self._offset = wp.zeros((W, J), dtype=float, device=self.device)
        self._weight = wp.zeros((W, 1), dtype=float, device=self.device)

    def set_prior_gains(self, kp, kd) -> None:
        """The prior's gains of the following rollouts, per joint (J,) [N·m/rad, N·m·s/rad] (default: the spec's)."""
        W = self.world_count
        self._kp.assign(np.tile(np.asarray(kp, np.float32), (W, 1)))
        self._kd.assign(np.tile(np.asarray(kd, np.float32), (W, 1)))

    def rollout(self, joint_q, joint_qd, q_ref, tau_policy, weight: float, steps: int,
                after_step: Callable[[], None] | None = None) -> np.ndarray:
        """Joint coordinates after each of ``steps`` physics steps, shape (steps + 1, W, 7 + J) (start first).

        Args:
            joint_q, joint_qd: Start states, shapes (W, 7 + J), (W, 6 + J).
            q_ref, tau_policy: Per policy step (``decimation`` physics steps), shape (S, W, J) with
                S >= steps / decimation.
            weight: Prior weight (one for all joints).
            after_step: Called after every physics step (e.g. to read the solver's constraint forces).
        """
        import newton
        import warp as wp

        from decap_diff.sim.diff import decap_torque_kernel

        env, W, J = self.env, self.world_count, self.spec.dof_count
        q_ref = wp.array(np.asarray(q_ref, np.float32), dtype=float, device=self.device)
        tau_policy = wp.array(np.asarray(tau_policy, np.float32), dtype=float, device=self.device)
        self._weight.fill_(float(weight))
        state, scratch = env.state_0, env.state_1  # local ping-pong: the env's own attributes stay as they are
        state.joint_q.assign(np.asarray(joint_q, np.float32).reshape(-1))
        state.joint_qd.assign(np.asarray(joint_qd, np.float32).reshape(-1))
        env.solver_warmstart.zero_()  # no warm start carried over from the previous rollout
        newton.eval_fk(env.model, state.joint_q, state.joint_qd, state)
        shape = (W, env.layout.coord_count)
        out = [state.joint_q.numpy().reshape(shape).copy()]
        for k in range(steps):
            if k % self.torque_hold == 0:
                wp.launch(decap_torque_kernel, dim=(W, J),
                          inputs=[state.joint_q, state.joint_qd, state.joint_qd, state.joint_qd, 0.0, self._q_index,
                                  self._qd_index, self._groups, k // self.sim_cfg.decimation, q_ref, tau_policy,
                                  self._weight, self._kp, self._kd, self._offset, self._limit, 0.0, 1.0],
                          outputs=[env.control.joint_f], device=self.device)
            env.solver.step(state, scratch, env.control, None, self.dt)
            state, scratch = scratch, state
            out.append(state.joint_q.numpy().reshape(shape).copy())
            if after_step is not None:
                after_step()
        return np.stack(out).astype(np.float64)

    def set_contact(self, time_constant: float | None = None,
                    impedance: float | tuple[float, float] | None = None, cone: str | None = None) -> dict:
        """Change MuJoCo's contact model (every geom alike) for the following rollouts; ``None`` keeps a setting.

        Args:
            time_constant: Contact time constant [s] (``geom_solref[0]``; training 0.02, MuJoCo clamps it at two steps).
            impedance: Contact impedance: d for both ends of ``geom_solimp``'s ramp, or ``(d0, d_width)`` (training
                0.9, 0.95).
            cone: Friction cone, ``"pyramidal"`` (training) or ``"elliptic"``.

        Returns:
            The settings before the change, such that ``set_contact(**before)`` restores them.
        """
        import mujoco_warp

        model = self.env.solver.mjw_model
        solref, solimp = model.geom_solref.numpy(), model.geom_solimp.numpy()
        cones = {"pyramidal": int(mujoco_warp.ConeType.PYRAMIDAL), "elliptic": int(mujoco_warp.ConeType.ELLIPTIC)}
        before = {"time_constant": float(solref[..., 0].max()),
                  "impedance": (float(solimp[..., 0].max()), float(solimp[..., 1].max())),
                  "cone": next(name for name, value in cones.items() if value == int(model.opt.cone))}
        if cone is not None:
            if cone not in cones:
                raise ValueError(f"cone must be one of {', '.join(cones)}, got {cone!r}")
            model.opt.cone = cones[cone]
        if time_constant is not None:
            solref = solref.copy()
            solref[..., 0] = time_constant
            model.geom_solref.assign(solref)
        if impedance is not None:
            solimp = solimp.copy()
            solimp[..., 0:2] = impedance
            model.geom_solimp.assign(solimp)
        return before

    def finer(self, dt: float) -> TrainingSimRollout:
        """This simulator at a finer physics step ``dt`` [s], the DecAP torque held over each of this one's steps
        (as the twin holds it): ``torque_hold`` fine steps make one step here, and policy steps stay as they are.

        Raises:
            ValueError: If ``dt`` does not divide this simulator's step at least twice.
        """
        ratio = round(self.dt / dt)
        if ratio < 2 or abs(ratio * dt - self.dt) > 1e-9:
            raise ValueError(f"step {dt} s must divide the training step {self.dt} s at least twice")
        cfg = self.sim_cfg
        return TrainingSimRollout(self.spec, dataclasses.replace(cfg, dt=dt, decimation=cfg.decimation * ratio),
                                  torque_hold=ratio * self.torque_hold)

    def pyramid_contact_figures(self) -> dict:
        """The twin's ``"pyramid"`` contact figures that reproduce this simulator's foot contacts, added mass aside.

        Per foot contact MuJoCo-Warp (condim 3, pyramidal cone) has four edge rows of inverse weight
        ``w = w_foot (1 + mu²) 2 mu² / impratio`` (``w_foot``: the foot body's ``body_invweight0``, the ground's is 0;
        ``mujoco_warp/_src/constraint.py``), each a spring ``D k d`` and a damper ``D b`` with
        ``D = d / ((1 - d) w)``, ``k = 1 / (d_max² tc² ζ²)``, ``b = 2 / (d_max tc)`` (time constant clamped at two
        steps) or the direct form's ``k``, ``b``. The four together, at full impedance d_max: ``contact_ke = 4 D k
        d_max`` [N/m] and ``contact_kd = 4 D b`` [N·s/m] along the normal; the geoms' solimp is the ramp
        (``contact_impedance``), the larger friction of foot and ground ``contact_mu``. Go1: 14565 N/m, 583 N·s/m.

        Raises:
            ValueError: If the feet and the ground differ in solref or solimp (MuJoCo would mix them), or the feet
                in inverse weight by more than 1 %, or the contacts are not pyramidal with condim 3.
        """
        import mujoco_warp

        model, solver = self.env.solver.mjw_model, self.env.solver
        to_newton = solver.mjc_body_to_newton.numpy()[0]
        feet = set(np.asarray(self.env.layout.foot_bodies).tolist())
        geom_body = model.geom_bodyid.numpy()
        foot_geoms = [g for g in range(model.ngeom) if to_newton[geom_body[g]] in feet]
        ground = [g for g in range(model.ngeom) if geom_body[g] == 0]
        solref = model.geom_solref.numpy().reshape(-1, model.ngeom, 2)[0]
        solimp = model.geom_solimp.numpy().reshape(-1, model.ngeom, 5)[0]
        condim = model.geom_condim.numpy()
        geoms = foot_geoms + ground
        if (int(model.opt.cone) != int(mujoco_warp.ConeType.PYRAMIDAL) or np.any(condim[geoms] != 3)
                or np.ptp(solref[geoms], axis=0).max() > 0 or np.ptp(solimp[geoms], axis=0).max() > 0):
            raise ValueError("pyramid_contact_figures needs pyramidal condim-3 contacts whose feet and ground share "
                             f"solref and solimp; got cone {int(model.opt.cone)}, condim {condim[geoms].tolist()}")
        invweight = model.body_invweight0.numpy().reshape(-1, model.nbody, 2)[0, geom_body[foot_geoms], 0]
        if np.ptp(invweight) > 0.01 * invweight.mean():
            raise ValueError(f"the feet's inverse weights differ: {invweight.tolist()}")
        mu = float(model.geom_friction.numpy().reshape(-1, model.ngeom, 3)[0, geoms, 0].max())
        impratio = 1.0 / float(model.opt.impratio_invsqrt.numpy().reshape(-1)[0]) ** 2
        w = float(invweight.mean()) * (1.0 + mu * mu) * 2.0 * mu * mu / impratio
        (tc, ratio), ramp = solref[foot_geoms[0]], solimp[foot_geoms[0]]
        d_max = float(np.clip(ramp[1], 0.0001, 0.9999))
        if tc > 0:
            tc = max(float(tc), 2.0 * self.dt)
            k, b = 1.0 / (d_max * d_max * tc * tc * ratio * ratio), 2.0 / (d_max * tc)
        else:
            k, b = -float(tc) / (d_max * d_max), -float(ratio) / d_max
        gain = d_max / ((1.0 - d_max) * w)
        return {"contact_ke": float(4.0 * gain * k * d_max), "contact_kd": float(4.0 * gain * b), "contact_mu": mu,
                "contact_impedance": [round(float(v), 6) for v in ramp]}

    def final_state(self) -> tuple[np.ndarray, np.ndarray]:
        """``(joint_q, joint_qd)`` after the latest :meth:`rollout` of an even number of steps, float64."""
        env = self.env
        return (env.state_0.joint_q.numpy().reshape(self.world_count, -1).astype(np.float64),
                env.state_0.joint_qd.numpy().reshape(self.world_count, -1).astype(np.float64))


def training_states(sim: TrainingSimRollout, seed: int, horizon_s: float, *, settle_s: float = 1.0,
                    joint_noise: float = 0.1, tau_std: float = 2.0) -> Scenario:
    """Training-like start states and rollout inputs from the training simulator.

    Each world spawns in the default pose with joints offset by U(-joint_noise, joint_noise) rad and runs
    ``settle_s`` under the full prior towards the default pose with random policy torques N(0, tau_std) N·m per
    policy step (a standing robot that a policy pushes around). The rollout inputs that follow: per policy step a
    reference of the default pose + U(-joint_noise, joint_noise) and policy torques N(0, tau_std).

    Args:
        sim: The training simulator.
        seed: Seed of every draw (held-out states use another seed).
        horizon_s: Duration [s] the rollout inputs must cover.
    """
    spec, W, J = sim.spec, sim.world_count, sim.spec.dof_count
    decimation = sim.sim_cfg.decimation
    rng = np.random.default_rng(seed)
    default_pose = spec.per_joint(spec.default_joint_pos)
    joint_q = np.tile(initial_joint_q(spec), (W, 1))
    joint_q[:, FREE_COORDS:] += rng.uniform(-joint_noise, joint_noise, (W, J))
    settle_steps = 2 * math.ceil(settle_s / sim.dt / 2)
    segments = math.ceil(settle_steps / decimation)
    sim.rollout(joint_q, np.zeros((W, FREE_DOFS + J)), np.broadcast_to(default_pose, (segments, W, J)),
                rng.normal(0.0, tau_std, (segments, W, J)), 1.0, settle_steps)
    joint_q, joint_qd = sim.final_state()
    S = math.ceil(round(horizon_s / sim.dt) / decimation)
    return Scenario(joint_q=joint_q, joint_qd=joint_qd,
                    q_ref=default_pose + rng.uniform(-joint_noise, joint_noise, (S, W, J)),
                    tau_policy=rng.normal(0.0, tau_std, (S, W, J)))


def tracking_loss(joint_angles: np.ndarray, q_ref: np.ndarray, decimation: int) -> float:
    """The twin's loss from the training simulator's states: mean squared joint error to the reference [rad²].

    Args:
        joint_angles: Actuated joint angles after each physics step, shape (T, W, J) (start excluded).
        q_ref: Reference per policy step, shape (S, W, J).
        decimation: Physics steps per policy step.
    """
    segment = np.arange(joint_angles.shape[0]) // decimation
    return float(np.mean((joint_angles - q_ref[segment]) ** 2))


class Comparison:
    """The twin and the training simulator from the same states: joint RMSE and dL/dw.

    Args:
        twin: A ``DiffRollout`` whose ``cfg.loss_every`` physics steps make one training-simulator step and whose
            horizon is a whole number of them.
        sim: The training simulator, with as many worlds as the twin.
        scenario: The states and inputs (from :func:`training_states`).
    """

    def __init__(self, twin, sim: TrainingSimRollout, scenario: Scenario) -> None:
        if twin.world_count != sim.world_count:
            raise ValueError(f"the twin has {twin.world_count} worlds, the training simulator {sim.world_count}")
        ratio = sim.dt / twin.cfg.dt
        if abs(ratio - twin.cfg.loss_every) > 1e-6 or twin.cfg.steps % twin.cfg.loss_every:
            raise ValueError(f"twin loss_every ({twin.cfg.loss_every}) must equal the training step / twin step "
                             f"({ratio:g}) and divide its steps ({twin.cfg.steps})")
        self.twin, self.sim, self.scenario = twin, sim, scenario
        self.sim_steps = twin.cfg.steps // twin.cfg.loss_every
        self._sim_angles: dict[float, np.ndarray] = {}

    def sim_angles(self, weight: float) -> np.ndarray:
        """Training-simulator joint angles after each of its steps, shape (T, W, J) [rad] (cached per weight)."""
        if weight not in self._sim_angles:
            s = self.scenario
            q = self.sim.rollout(s.joint_q, s.joint_qd, s.q_ref, s.tau_policy, weight, self.sim_steps)
            self._sim_angles[weight] = q[1:, :, FREE_COORDS:]
        return self._sim_angles[weight]

    def sim_loss(self, weight: float) -> float:
        """The tracking loss in the training simulator [rad²]."""
        return tracking_loss(self.sim_angles(weight), self.scenario.q_ref, self.sim.sim_cfg.decimation)

    def joint_rmse(self, weight: float) -> float:
        """Twin vs training simulator joint-angle RMSE over the horizon [rad]."""
        self.twin.loss(weights=weight, **self.scenario.inputs())
        twin = self.twin.joint_angle_trajectory(self.twin.cfg.loss_every)[1:]
        return float(np.sqrt(np.mean((twin - self.sim_angles(weight)) ** 2)))

    def gradient_ratio(self, weight: float, rel_eps: float = 0.1) -> dict[str, float]:
        """The twin's tape dL/dw against central differences of the same loss in the training simulator.

        ``eps = rel_eps * max(w, 0.1)``: the training simulator has no tape, and its float32 loss needs a step well
        above round-off; the loss is smooth in w over that range (a secant of a near-quadratic).

        Returns:
            ``twin_dL_dw``, ``sim_dL_dw``, ``ratio`` (twin / sim), ``eps``, ``twin_loss``, ``sim_loss``.
        """
        eps = rel_eps * max(weight, 0.1)
        twin_loss, grads = self.twin.loss_and_grad(weights=weight, wrt=("weight",), **self.scenario.inputs())
        twin_grad = float(np.sum(grads["weight"]))
        sim_grad = (self.sim_loss(weight + eps) - self.sim_loss(weight - eps)) / (2.0 * eps)
        return {"weight": weight, "twin_dL_dw": twin_grad, "sim_dL_dw": sim_grad,
                "ratio": twin_grad / sim_grad if sim_grad != 0 else math.inf, "eps": eps,
                "twin_loss": twin_loss, "sim_loss": self.sim_loss(weight)}


def _to_unit(name: str, value: float) -> float:
    low, high = BOUNDS[name]
    if low > 0:
        return math.log(value / low) / math.log(high / low)
    return (value - low) / (high - low)


def _from_unit(name: str, unit: float) -> float:
    low, high = BOUNDS[name]
    unit = min(max(unit, 0.0), 1.0)
    if low > 0:
        return low * (high / low) ** unit
    return low + unit * (high - low)


def fit(objective: Callable[[dict[str, float]], float], start: dict[str, float], names: Sequence[str] = FITTED,
        *, step: float = 0.125, min_step: float = 0.01, max_evaluations: int = 60) -> tuple[dict[str, float], list]:
    """Derivative-free compass search of ``objective`` over ``names`` within :data:`BOUNDS`.

    Each figure moves in a unit coordinate on its range (logarithmic for ranges above 0); every figure is tried
    at ``± step`` in turn, a better point is kept at once, and the step halves after a sweep without improvement.

    Returns:
        The best figures and the history ``[(figures, value), ...]``.
    """
    point = {name: _to_unit(name, start[name]) for name in names}
    figures = {name: _from_unit(name, u) for name, u in point.items()}
    best = objective(figures)
    history = [(figures, best)]
    while step >= min_step and len(history) < max_evaluations:
        improved = False
        for name in names:
            for sign in (1.0, -1.0):
                if len(history) >= max_evaluations:
                    break
                trial = dict(point, **{name: min(max(point[name] + sign * step, 0.0), 1.0)})
                if trial[name] == point[name]:
                    continue
                trial_figures = {n: _from_unit(n, u) for n, u in trial.items()}
                value = objective(trial_figures)
                history.append((trial_figures, value))
                log.info("fit %3d: %s = %.4g -> %.5f (best %.5f)", len(history), name, trial_figures[name], value,
                         best)
                if value < best:
                    point, best, improved = trial, value, True
                    break
        if not improved:
            step /= 2.0
    return {name: _from_unit(name, u) for name, u in point.items()}, history


def twin_figures(cfg) -> dict[str, float]:
    """The fitted figures of a ``DiffCfg`` (or any object with the :data:`FITTED` attributes), spec defaults filled."""
    return {name: getattr(cfg, name) for name in FITTED}


def training_step_figures(sim: SimCfg, twin_dt: float) -> dict[str, float]:
    """The twin settings that follow from the training simulator's step (not fitted).

    Torque held over one training step, loss sampled after each, angles read with the half-step lead of
    semi-implicit Euler, and the training simulator's armature floor.
    """
    hold = int(round(sim.dt / twin_dt))
    return {"torque_hold": hold, "loss_every": hold, "position_lead": 0.5 * sim.dt, "min_armature": sim.min_armature}


def twin_settings(twin, sim: SimCfg, dt: float) -> dict:
    """The ``DiffCfg`` settings of a twin (a ``TwinCfg``) for a training simulator ``sim``, at twin step ``dt``.

    Its fitted figures, the settings that follow from the training step (:func:`training_step_figures`, when
    ``twin.match_training_step``; else the armature floor alone) and the physics steps per policy step.
    """
    figures = dataclasses.asdict(twin)
    step = training_step_figures(sim, dt) if figures.pop("match_training_step") else {
        "min_armature": sim.min_armature}
    return {**figures, **step, "control_substeps": max(1, int(round(sim.control_dt / dt)))}


def robot_twin(robot: str):
    """``(twin, sim)``: the robot config's calibrated ``train.learnable.twin`` (a ``TwinCfg``) and its ``sim``."""
    cfg = _compose([f"robot={robot}"])
    return cfg.train.learnable.twin, cfg.sim


def calibrated_twin_cfg(robot: str, horizon_s: float, *, world_count: int = 2, dt: float = 0.0005,
                        device: str = "cpu"):
    """The ``DiffCfg`` the learnable schedule's updater builds for ``robot`` (its config's ``train.learnable.twin``
    and ``sim``), over ``horizon_s`` [s] rounded to whole training steps."""
    from decap_diff.sim.diff import DiffCfg

    twin, sim = robot_twin(robot)
    settings = twin_settings(twin, sim, dt)
    every = settings.get("loss_every", 1)
    steps = max(1, int(round(horizon_s / dt / every))) * every
    return DiffCfg(device=device, world_count=world_count, dt=dt, steps=steps, **settings)


def _compose(overrides: Sequence[str]):
    """The training configuration for Hydra ``overrides`` (as ``python -m decap_diff.train`` composes it)."""
    from hydra import compose, initialize_config_module
    from omegaconf import OmegaConf

    from decap_diff.conf.schema import register

    register()
    with initialize_config_module("decap_diff.conf", version_base=None):
        return OmegaConf.to_object(compose("config", overrides=list(overrides)))


def cpu_training_sim(overrides: Sequence[str], world_count: int = 16) -> tuple[RobotSpec, TrainingSimRollout]:
    """The robot and its training simulator on the CPU for Hydra ``overrides``, as sysid compares them (for the
    experiments under ``experiments/sysid/``; their held-out states are ``training_states(sim, 1, 0.1)``)."""
    import warp as wp

    from decap_diff.robots import get_spec

    wp.config.log_level = wp.LOG_WARNING  # Warp reports module loads on stdout, which carries the JSON
    cfg = _compose(overrides)
    spec = get_spec(cfg.env.robot)
    return spec, TrainingSimRollout(spec, dataclasses.replace(cfg.sim, device="cpu", world_count=world_count,
                                                              graph=False))


def emit_report(report: dict, path: str = "") -> None:
    """Print a JSON report on stdout and, with a ``path``, write it there too."""
    text = json.dumps(report, indent=2)
    if path:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        Path(path).write_text(text + "\n")
    print(text)


def _evaluate(comparison: Comparison, weights: Sequence[float]) -> dict:
    rows = []
    for w in weights:
        row = comparison.gradient_ratio(w)
        row["joint_rmse_rad"] = comparison.joint_rmse(w)
        rows.append(row)
        log.info("w %.2f: joint RMSE %.4f rad, dL/dw twin %.4g sim %.4g ratio %.3f", w, row["joint_rmse_rad"],
                 row["twin_dL_dw"], row["sim_dL_dw"], row["ratio"])
    return {"rows": rows, "max_joint_rmse_rad": max(r["joint_rmse_rad"] for r in rows)}


CONFIG_BEGIN = "# --- calibrated twin: written by python -m decap_diff.sim.sysid, do not edit by hand ---"
CONFIG_END = "# --- end of calibrated twin ---"


def _yaml_value(value) -> str:
    """A twin figure as YAML: a name as it is, a list in brackets, a number to six digits, ``None`` as null."""
    if value is None:
        return "null"
    if isinstance(value, str):
        return value
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(f"{v:.6g}" for v in value) + "]"
    return f"{value:.6g}"


def write_config(path: Path, figures: dict, note: str) -> None:
    """Write ``train.learnable.twin`` with ``figures`` into a robot config, replacing an earlier written block.

    Raises:
        ValueError: If the file sets ``train:`` outside the written block (the block would shadow it).
    """
    text = path.read_text()
    if CONFIG_BEGIN in text:
        head, rest = text.split(CONFIG_BEGIN, 1)
        text = head.rstrip("\n") + "\n" + rest.split(CONFIG_END, 1)[1].lstrip("\n")
    if any(line.startswith("train:") for line in text.splitlines()):
        raise ValueError(f"{path} sets train: itself; add the twin figures under its train.learnable.twin by hand")
    import textwrap

    lines = [CONFIG_BEGIN, *(f"# {line}" for line in textwrap.wrap(note, 116)), "train:", "  learnable:", "    twin:"]
    lines += [f"      {name}: {_yaml_value(value)}" for name, value in figures.items()]
    path.write_text(text.rstrip("\n") + "\n" + "\n".join(lines + [CONFIG_END]) + "\n")


def config_note(report: dict, path: str) -> str:
    """The comment above a written twin block: where the figures come from and what they gave on held-out states."""
    rows = report["after"]["rows"]
    weights = ", ".join(f"{row['weight']:g}" for row in rows)
    ratios = ", ".join(f"{row['ratio']:.2f}" for row in rows)
    rmse = ", ".join(f"{row['joint_rmse_rad']:.4f}" for row in rows)
    return (f"fitted to MuJoCo-Warp ({report['states']['worlds']} states, {report['twin']['horizon_s']} s; {path}); "
            f"held-out, w = {weights}: dL/dw twin/MuJoCo {ratios}, joint RMSE {rmse} rad")


def main(argv: list[str] | None = None) -> int:
    """``python -m decap_diff.sim.sysid robot=go1 ...``: fit the twin, report before/after as JSON."""
    import warp as wp

    from decap_diff.paths import PACKAGE_ROOT
    from decap_diff.robots import get_spec
    from decap_diff.sim.diff import CONTACT_LAWS, DiffCfg, DiffRollout

    parser = argparse.ArgumentParser(prog="python -m decap_diff.sim.sysid", description=__doc__.split("\n")[0])
    parser.add_argument("overrides", nargs="*", help="Hydra overrides of the training config, e.g. robot=go1 "
                        "(its sim.* settings, e.g. sim.min_armature, define the training simulator)")
    parser.add_argument("--worlds", type=int, default=16, help="states per set (fit and held-out)")
    parser.add_argument("--horizon", type=float, default=0.1, help="rollout horizon [s]")
    parser.add_argument("--dt", type=float, default=0.0005, help="twin physics step [s]")
    parser.add_argument("--fit-weights", default="1,0.1", help="prior weights whose RMSE the fit minimises")
    parser.add_argument("--evaluations", type=int, default=40, help="objective evaluations of the fit")
    parser.add_argument("--seed", type=int, default=0, help="fit states; held-out states use seed + 1")
    parser.add_argument("--start", default="", help="start the fit from the fitted figures of an earlier report "
                        "(its JSON); default: DiffCfg's defaults with the spec's joint damping and friction")
    parser.add_argument("--step", type=float, default=0.125, help="first search step, in units of each range")
    parser.add_argument("--fix", action="append", default=[], metavar="NAME=VALUE",
                        help=f"hold a figure at a value instead of fitting it (from {', '.join(FITTED)}); repeatable; "
                        "e.g. --fix contact_kd=0")
    parser.add_argument("--reference", default="mujoco", choices=REFERENCES,
                        help="the simulator the twin is fitted to: mujoco (MuJoCo-Warp, the training simulator) or "
                        "drake (the Drake twin of verify/, SAP point contact, at --drake-dt)")
    parser.add_argument("--drake-dt", type=float, default=0.002,
                        help="Drake step [s] with --reference drake (verify/'s default); a divisor of the policy step")
    parser.add_argument("--contact-law", default="pyramid", choices=CONTACT_LAWS,
                        help="the twin's contact law (DiffCfg.contact_law): pyramid (MuJoCo's pyramidal soft contact "
                        "without its added mass, started from the training simulator's own figures, "
                        "TrainingSimRollout.pyramid_contact_figures) or penalty (Hunt-Crossley, from DiffCfg's "
                        "defaults)")
    parser.add_argument("--json", default="", help="also write the report to this file")
    parser.add_argument("--write-config", action="store_true",
                        help="write the fitted figures into conf/robot/<robot>.yaml (train.learnable.twin)")
    args = parser.parse_args(argv)
    if args.write_config and args.reference != "mujoco":
        parser.error("--write-config writes the learnable schedule's twin, which must match the training simulator: "
                     "fit it with --reference mujoco")
    wp.config.log_level = wp.LOG_WARNING  # Warp reports module loads on stdout, which carries the JSON
    logging.basicConfig(level=logging.INFO, stream=sys.stderr, format="%(message)s")
    start_time = time.perf_counter()

    from hydra.errors import HydraException
    from omegaconf.errors import OmegaConfBaseException

    try:
        cfg = _compose(args.overrides)
    except (HydraException, OmegaConfBaseException) as err:  # a mistyped robot or key: say so, not a traceback
        parser.error(f"overrides {' '.join(args.overrides)}: {err}")
    spec = get_spec(cfg.env.robot)
    sim_cfg = dataclasses.replace(cfg.sim, device="cpu", world_count=args.worlds, graph=False)
    if args.reference == "drake":
        decimation = sim_cfg.control_dt / args.drake_dt
        if abs(decimation - round(decimation)) > 1e-6 or round(decimation) < 1:
            parser.error(f"--drake-dt {args.drake_dt}: must divide the policy step {sim_cfg.control_dt} s")
        from verify.drake_sysid import DrakeRollout

        sim_cfg = dataclasses.replace(sim_cfg, dt=args.drake_dt, decimation=round(decimation))
        sim = DrakeRollout(spec, sim_cfg)
    else:
        sim = TrainingSimRollout(spec, sim_cfg)
    steps = int(round(args.horizon / args.dt))
    step_figures = training_step_figures(sim_cfg, args.dt)
    law = {"contact_law": args.contact_law, "contact_impedance": None}
    derived = {}
    if args.contact_law == "pyramid" and args.reference == "mujoco":
        derived = sim.pyramid_contact_figures()
        law["contact_impedance"] = derived.pop("contact_impedance")
    twin = DiffRollout(spec, DiffCfg(device="cpu", world_count=args.worlds, dt=args.dt, steps=steps,
                                     control_substeps=int(round(sim_cfg.control_dt / args.dt)),
                                     loss_every=step_figures["loss_every"]))
    fit_set = Comparison(twin, sim, training_states(sim, args.seed, args.horizon))
    held_out = Comparison(twin, sim, training_states(sim, args.seed + 1, args.horizon))
    defaults = DiffCfg()

    log.info("before (DiffCfg defaults, loss sampled at the training step)")
    before_figures = twin_figures(defaults)
    before = _evaluate(held_out, WEIGHTS)
    twin.set_figures(**step_figures)
    log.info("training step matched, figures not fitted")
    matched = _evaluate(held_out, WEIGHTS)

    fit_weights = [float(w) for w in args.fit_weights.split(",")]
    start = dict(before_figures, contact_mu=spec.friction if defaults.contact_mu is None else defaults.contact_mu,
                 joint_damping=float(np.mean([j.damping for j in spec.actuated_joints])),
                 joint_friction=float(np.mean([j.friction for j in spec.actuated_joints])),
                 friction_velocity=0.05)
    start.update(derived)
    twin.set_figures(**law)  # the law is the twin's, not a fitted figure
    derived_rows = None
    if derived:
        twin.set_figures(**start)
        log.info("pyramid contact with the training simulator's own figures, not fitted")
        derived_rows = {"figures": dict(start, **law), **_evaluate(held_out, WEIGHTS)}
    if args.start:
        start = {name: value for name, value in json.loads(Path(args.start).read_text())["after"]["figures"].items()
                 if name in FITTED}

    def objective(figures: dict[str, float]) -> float:
        twin.set_figures(**figures)
        return float(np.mean([fit_set.joint_rmse(w) for w in fit_weights]))

    fit_start = time.perf_counter()
    fixed = {"contact_kf": start["contact_kf"]} if args.contact_law == "pyramid" else {}  # the pyramid's is mu² kd / 2
    for item in args.fix:
        name, _, value = item.partition("=")
        if name not in FITTED:
            parser.error(f"--fix {item}: {name!r} is not a fitted figure ({', '.join(FITTED)})")
        fixed[name] = float(value)
    start.update(fixed)
    names = tuple(name for name in FITTED if name not in fixed)
    fitted, history = fit(lambda figures: objective(dict(figures, **fixed)), start, names=names, step=args.step,
                          max_evaluations=args.evaluations)
    fitted = {name: dict(fitted, **fixed)[name] for name in FITTED} | law
    fit_s = time.perf_counter() - fit_start
    twin.set_figures(**fitted)
    log.info("after (fitted)")
    after = _evaluate(held_out, WEIGHTS)

    report = {
        "robot": spec.name,
        "device": "cpu",
        "reference": args.reference,
        "training_simulator": {"solver": {"mujoco": "mujoco_warp", "drake": "drake_sap_point_contact"}[args.reference],
                               "dt": sim_cfg.dt, "decimation": sim_cfg.decimation,
                               "min_armature": sim_cfg.min_armature, "iterations": sim_cfg.iterations},
        "twin": {"solver": "featherstone", "dt": args.dt, "steps": steps, "horizon_s": args.horizon,
                 **step_figures},
        "states": {"worlds": args.worlds, "fit_seed": args.seed, "held_out_seed": args.seed + 1,
                   "how": training_states.__doc__.split("\n\n")[1].strip()},
        "acceptance": {"joint_rmse_rad": 0.01, "ratio": [0.8, 1.25]},
        "before": {"figures": before_figures, "note": "DiffCfg defaults: torque every 0.5 ms, no lead, no armature "
                   "floor, no joint friction", **before},
        "matched_step": {"figures": before_figures, **matched},
        **({"derived": derived_rows} if derived_rows else {}),
        "after": {"figures": fitted, **after},
        "fit": {"weights": fit_weights, "evaluations": len(history),
                "start": args.start or ("the training simulator's figures" if derived else "defaults"),
                "step": args.step, "fixed": fixed, "objective_start": history[0][1],
                "objective_best": min(v for _, v in history), "wall_s": fit_s},
        "wall_s": time.perf_counter() - start_time,
    }
    report["passed"] = bool(after["max_joint_rmse_rad"] < 0.01 and all(
        0.8 <= r["ratio"] <= 1.25 for r in after["rows"]))
    emit_report(report, args.json)
    if args.write_config:
        path = PACKAGE_ROOT / "conf" / "robot" / f"{spec.name}.yaml"
        write_config(path, fitted, config_note(report, args.json or "report not saved"))
        log.info("wrote %s", path)
    return 0


if __name__ == "__main__":
    from decap_diff.sim.sysid import main as _main

    sys.exit(_main())
