"""Differentiable short-horizon rollouts of the DecAP torque law, and their gradient check.

A :class:`DiffRollout` builds, once, a ``requires_grad`` Newton model of a few worlds of one robot on a ground plane,
a :class:`newton.solvers.SolverFeatherstone`, and every buffer a taped rollout of ``steps`` physics steps needs (one
state, control and contact set per step). Each :meth:`DiffRollout.loss_and_grad` call starts from the joint states
the caller gives, applies at every physics step the DecAP law (Sood et al., "DecAP: Decaying Action Priors for
Accelerated Imitation Learning of Torque-Based Legged Locomotion Policies", IROS 2024)

    ``tau = clamp(tau_policy + tau_offset + w[g] * (Kp * (q_ref - q) - Kd * qd), -tau_max, tau_max)``

with ``w[g]`` the prior weight of the joint's group ``g``, records the rollout on a ``wp.Tape`` and returns the
tracking loss and its gradients w.r.t. the prior weights (what ``LearnableSchedule.update_from_gradient`` consumes
as dL/dw) and optionally w.r.t. Kp, Kd, the torque offset, the policy's torques, the start state and contact
figures. :meth:`DiffRollout.rollout` is the general form: a user loss per world (a Warp kernel run after every
physics step, or a torch function of the recorded :class:`Trajectory`) and per-world gradients w.r.t. shared or
per-world parameters, masses, joint armature and damping and contact figures included.

Why these choices (DESIGN.md §3, "Differentiable physics"):

- Only gradient-capable solvers are accepted (:data:`GRADIENT_SOLVERS`): MuJoCo-Warp returns zero gradients through
  a tape *silently*, so asking for it raises ``ValueError`` instead of producing a plausible-looking zero.
- ``dt <= 0.0005`` s: taped Featherstone matched central differences at 0.0005 s and was 36x off at 0.002 s.
- Horizons of 50-100 ms (default 0.1 s = 200 steps), where the tape was measured to match finite differences.
- Collision detection runs every ``collide_every`` steps (default: every step) *outside* the tape, each pass into
  its own contact buffer. The backward pass thus replays every step's contact forces with the contacts that step
  saw, and does not differentiate the (piecewise-constant) contact set. Sphere feet on a plane store their contact
  point as the sphere centre in the foot frame, so their differentiated contact force is exact.
- Newton's Featherstone keeps its mass-matrix scratch buffers (M, J, P, H, L) on the solver, shared by all steps,
  so a backward pass reads the last step's mass matrix and mixes the steps' adjoints. :class:`DiffRollout` swaps in
  a private copy per step (``private_mass_matrix``); without it tape and finite differences differed by about 6 %.
- Its ``eval_rigid_tau`` stores the contact wrench's solve-frame form over its input, and the backward pass replays
  it with the stored value: pose gradients through contact were 9-17 % off (the right sign but not the size; with
  a constant external force, the opposite sign). A function recorded after each step restores the public wrench
  before the step's adjoint runs (:func:`public_body_force_kernel`).
- Its armature enters inside a Cholesky factorisation with an empty adjoint; :meth:`DiffRollout.rollout` assembles
  the armature's gradient from the solve's adjoint instead.
- Worlds never interact (a ground shared by all; robots do not self-collide), so the prior's figures and the contact
  materials are held per world: one backward pass of the sum of the worlds' losses gives each world's gradient.

Contact model: a penalty contact (per shape pair the mean of both shapes' materials; all shapes get the same values
here), evaluated by :func:`penalty_contact_kernel` into the state's external wrench; the solver itself sees no
contacts. Two laws (``DiffCfg.contact_law``): ``"penalty"`` (:func:`penalty_force`), Newton's with a Hunt-Crossley
normal damper and capped viscous friction, the default; and ``"pyramid"`` (:func:`pyramid_force`), MuJoCo's
pyramidal soft contact without its added mass, which the calibrated twins use (below). The ``"penalty"`` defaults,
chosen for a 13 kg Go1 at dt 0.0005 s and measured against central differences over 0.1 s of standing under the
prior (2 worlds, 3 start states each):

- ``ke`` 2e4 N/m: about 1.6 mm static penetration per foot; 5e4 N/m agreed about as well (within 3 %).
- ``kd`` 0 N·s/m (the calibrated twins fit it). Newton's own damper acts only while a contact compresses
  (``kd min(v_n, 0)``), a kink standing feet cross many times per horizon: tape and finite differences disagreed by
  up to 12 % at kd 10-20 and 16-54 % at kd 50-225. A two-sided damper ``ke d + kd v_n`` was smooth while standing
  (dL/dw within 0.2 % at kd 225) but jumps at touchdown: dropped onto the ground, the start state's and torque
  offset's gradients were 22-66 % off at kd 100. Damping in proportion to the penetration (``kd`` at
  ``contact_damping_depth``) is continuous there too: 0.1-0.3 % on that drop; at kd 0 the kernel reproduces
  Newton's contact to float round-off.
- ``kf`` 500 N·s/m: viscous friction slope below the Coulomb limit (a foot creeps at 1 cm/s under 5 N of shear);
  kf 1000 made the explicit friction unstable at this dt (tape gradients 2-100x off).
- ``mu``: the spec's friction (Go1: 1.0).

The calibrated twin (``decap_diff.sim.sysid``): against MuJoCo-Warp, the training simulator, the defaults above
differ most in contact. MuJoCo's soft constraint pushes each pyramid edge with ``D (a_ref - a)``: a spring and a
damper, which the ``"pyramid"`` law has with MuJoCo's own figures (``TrainingSimRollout.pyramid_contact_figures``),
and an added mass ``D`` on the contact, which no force law can have (``experiments/sysid/README.md``). They differ
also in three things a fit does not need to find: MuJoCo evaluates the torque law once per 5 ms step
(``torque_hold``), its semi-implicit Euler lets the joint angles lead the continuous motion by half a step
(``position_lead``), and it has joint friction (0.2 N·m on Go1; ``joint_friction``, smoothed) and the training
config's armature floor (``min_armature``). In the air, with those three, the twin follows MuJoCo to 2-4 mrad over
0.1 s (6-20 mrad without); the fitted contact figures live in the robot's config (``train.learnable.twin``), which
:class:`decap_diff.learnable.ScheduleUpdater` reads.

Entry point: ``python -m decap_diff.sim.diff --check [--robot go1] [--worlds 2] [--steps 200] [--dt 0.0005]
[--device cpu] [--json FILE]`` compares tape gradients with central finite differences of the same forward and
exits non-zero when their relative error exceeds the threshold (5 %); ``--random-directions [--scenarios stand,drop]
[--horizons 0.05,0.1,0.2] [--twin calibrated|default]`` checks every parameter, input and contact figure along a
random direction instead (:func:`random_direction_check`), with the robot's calibrated twin by default.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import functools
import json
import logging
import math
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass

import numpy as np
import warp as wp

from decap_diff.robots.spec import RobotSpec
from decap_diff.sim.kernels import applied_torque, pd_torque
from decap_diff.sim.model import FREE_COORDS, FREE_DOFS, SimCfg, build_model, initial_joint_q

log = logging.getLogger(__name__)

GRADIENT_SOLVERS: dict[str, str] = {
    "featherstone": "newton.solvers.SolverFeatherstone: generalized coordinates, semi-implicit Euler, penalty "
    "contact; gradient-checked against central differences at dt <= 0.0005 s",
}
"""Solvers a :class:`DiffRollout` may differentiate through: name -> what it is."""

NON_GRADIENT_SOLVERS: dict[str, str] = {
    "mujoco": "SolverMuJoCo (MuJoCo-Warp) returns zero gradients through wp.Tape without raising an error",
}
"""Solvers refused for gradients, with the reason."""

PARAMETERS: tuple[str, ...] = ("weight", "kp", "kd", "tau_offset")
"""The prior's parameters :meth:`DiffRollout.loss_and_grad` can differentiate w.r.t. (its ``wrt`` argument)."""

INPUTS: tuple[str, ...] = ("tau_policy", "joint_q", "joint_qd")
"""Rollout inputs it can differentiate w.r.t. too: the policy's torque sequence, shape (S, W, J), and the start
state, shapes (W, 7 + J) and (W, 6 + J)."""

CONTACT_PARAMETERS: tuple[str, ...] = ("contact_ke", "contact_kd", "contact_kf")
"""Contact figures it can differentiate w.r.t. (one value for every world; the gradient is a scalar)."""

CONTACT_FIGURES: tuple[str, ...] = ("contact_ke", "contact_kd", "contact_kf", "contact_mu")
"""Contact figures :meth:`DiffRollout.rollout` takes per world and differentiates w.r.t."""

MODEL_PARAMETERS: tuple[str, ...] = ("body_mass", "joint_armature", "joint_damping") + CONTACT_FIGURES
"""Model figures :meth:`DiffRollout.rollout` sets per call (per world or shared) and differentiates w.r.t."""

ROLLOUT_PARAMETERS: tuple[str, ...] = PARAMETERS + INPUTS + ("q_ref",) + MODEL_PARAMETERS
"""Everything :meth:`DiffRollout.rollout` takes in ``params`` and differentiates w.r.t. (``wrt``)."""

MAX_DT = 0.0005
"""Largest physics step [s] whose tape gradients were found to match finite differences."""

CONTACT_LAWS: tuple[str, ...] = ("penalty", "pyramid")
"""The twin's contact force laws (``DiffCfg.contact_law``), in the order :func:`penalty_contact_kernel` numbers them."""

DAMPING_DEPTH: dict[str, float] = {"penalty": 0.004, "pyramid": 0.0005}
"""Penetration [m] at which each contact law's damper reaches ``contact_kd`` (``DiffCfg.contact_damping_depth``)."""

NO_IMPEDANCE_RAMP: tuple[float, ...] = (0.5, 0.5, 0.0, 0.5, 1.0)
"""A solimp whose impedance is the same at every penetration: :func:`impedance_scales` gives 1 throughout."""


def check_solver(name: str) -> str:
    """``name`` if it is a gradient-capable solver, else raise ``ValueError`` saying why not.

    Raises:
        ValueError: For a solver known not to differentiate (e.g. ``mujoco``) or an unknown name.
    """
    if name in GRADIENT_SOLVERS:
        return name
    valid = ", ".join(sorted(GRADIENT_SOLVERS))
    if name in NON_GRADIENT_SOLVERS:
        raise ValueError(
            f"solver '{name}' cannot be used for differentiable rollouts: {NON_GRADIENT_SOLVERS[name]}; "
            f"gradient-capable solvers: {valid}"
        )
    raise ValueError(f"unknown solver '{name}'; gradient-capable solvers: {valid}")


def groups_by_name(joint_names: Sequence[str], patterns: Sequence[str]) -> np.ndarray:
    """Joint group per joint: the index of the first of ``patterns`` contained in the joint's name.

    Example: ``groups_by_name(spec.joint_names, ("hip", "thigh", "calf"))`` gives Go1 three groups.

    Returns:
        Group index per joint, shape (len(joint_names),), int32.

    Raises:
        ValueError: If a joint matches no pattern.
    """
    groups = []
    for name in joint_names:
        match = next((g for g, pattern in enumerate(patterns) if pattern in name), None)
        if match is None:
            raise ValueError(f"joint '{name}' matches none of the group patterns {list(patterns)}")
        groups.append(match)
    return np.asarray(groups, dtype=np.int32)


@dataclass
class Trajectory:
    """A recorded rollout as torch tensors (float32, on the rollout's device): the start state, then the state after
    each of the T physics steps. Shapes use W worlds, J actuated joints and B bodies per world.

    Attributes:
        joint_q: Joint coordinates (T + 1, W, 7 + J): base position [m], quaternion xyzw, joint angles [rad] (the
            twin's own angles, without ``DiffCfg.position_lead``).
        joint_qd: Joint velocities (T + 1, W, 6 + J): base linear and angular velocity [m/s, rad/s], joint
            velocities [rad/s].
        body_q: Body poses (T + 1, W, B, 7), world frame: position [m], quaternion xyzw.
        body_qd: Body twists (T + 1, W, B, 6) as Newton's ``State.body_qd``: linear [m/s], angular [rad/s].
        dt: Physics step [s].
    """

    joint_q: object
    joint_qd: object
    body_q: object
    body_qd: object
    dt: float


@dataclass
class DiffCfg:
    """Settings of a differentiable rollout.

    Attributes:
        device: Warp device (``cpu``, ``cuda``, ``cuda:N``); empty selects CUDA when present.
        world_count: Worlds rolled out in parallel (a few: 2-16).
        dt: Physics step [s], at most :data:`MAX_DT`.
        steps: Physics steps per rollout (default 200 = 0.1 s at dt 0.0005).
        control_substeps: Physics steps per policy step, for ``q_ref`` / ``tau_policy`` given per policy step
            (default 40 = the env's 0.02 s policy period at dt 0.0005).
        solver: Name in :data:`GRADIENT_SOLVERS`.
        contact_ke: Contact normal stiffness [N/m].
        contact_kd: Contact normal damping [N·s/m] from ``contact_damping_depth`` of penetration on, in proportion
            to it before (:func:`penalty_contact_kernel`); the normal force never pulls.
        contact_kf: Viscous friction slope below the Coulomb limit [N·s/m] (``"penalty"`` only: the pyramid's is
            ``contact_mu² contact_kd / 2``).
        contact_mu: Coulomb friction coefficient; ``None`` takes the spec's.
        contact_law: ``"penalty"`` (:func:`penalty_force`: Hunt-Crossley damper, capped viscous friction) or
            ``"pyramid"`` (:func:`pyramid_force`: MuJoCo's pyramidal soft contact without its added mass).
        contact_impedance: With ``"pyramid"``, MuJoCo's solimp ``(d0, d_max, width [m], mid, power)`` whose impedance
            ramp scales the spring and damper over the first ``width`` of penetration (``contact_ke`` /
            ``contact_kd`` hold at full impedance); ``None``: no ramp.
        contact_damping_depth: Penetration [m] at which the contact damping reaches ``contact_kd``; it grows in
            proportion to the penetration before (Hunt-Crossley), so the normal force does not jump when a foot
            lands and the tape can follow touchdowns. ``None``: the law's :data:`DAMPING_DEPTH` (``"penalty"``
            0.004 m, about a standing Go1's penetration at its calibrated stiffness, where a ramp over the whole
            stance was what fitted; ``"pyramid"`` 0.0005 m, a short onset on MuJoCo's damper, which jumps).
        contact_gap: Contact detection gap added to every shape [m].
        contacts_per_world: Contact capacity per world.
        collide_every: Physics steps per collision pass (1: every step). A contact found once is re-evaluated
            against the current poses at every step it is kept, so sphere feet on a plane stay exact as long as no
            *new* contact starts within the gap (``contact_gap``) in between; larger values save collision time.
        height_weight: Weight of the base-height term in the loss [rad²/m²]; 0 disables it.
        private_mass_matrix: Give every step its own copy of the solver's mass-matrix scratch buffers (correct
            adjoints; costs memory of about ``steps * world_count`` mass matrices and Jacobians).
        tile_gemm: Featherstone's joint-space inertia H = Jᵀ M J and its Cholesky factor through Warp's tile API,
            a thread block per articulation (``SolverFeatherstone(use_tile_gemm=True)``), instead of one thread per
            articulation, which is 80 % of a schedule update on the CPU (``benchmarks/learnable_kernels_cpu.py``).
        torque_hold: Physics steps the DecAP torque is held after it is computed (zero-order hold): 10 at dt 0.5 ms
            reproduces the training simulator, which evaluates the law once per 5 ms step; 1 evaluates it every step.
        loss_every: Physics steps between loss samples: 10 at dt 0.5 ms samples the states the training simulator
            has (after each of its 5 ms steps), so that the twin's loss and MuJoCo-Warp's are the same sum.
        min_armature: Lower bound on every actuated joint's armature [kg·m²], the training simulator's
            ``sim.min_armature`` (``go1_decap``: 0.005).
        armature_scale: Factor on every actuated joint's armature after the floor (a fitted figure, 1: the spec's).
        joint_damping: Viscous damping of every actuated joint [N·m·s/rad]; ``None`` keeps the spec's.
        joint_friction: Coulomb friction of every actuated joint [N·m], smoothed as
            ``joint_friction * tanh(qd / friction_velocity)`` (Featherstone has no joint friction; MuJoCo's is a
            soft constraint); 0 disables it.
        friction_velocity: Joint speed [rad/s] over which the smoothed joint friction reaches 76 % of its limit.
        position_lead: How far [s] the training simulator's joint angles run ahead of the continuous motion: its
            semi-implicit Euler at step h advances angles with each step's end velocity, so they lead by about
            ``(h / 2) * (qd - qd_start)``. The twin's law and loss read ``q + position_lead * (qd - qd_start)``;
            0.0025 matches MuJoCo-Warp at 5 ms (early joint error 5-8x smaller), 0 reads the twin's own angles.
        graph: On CUDA, capture the forward and backward pass of :meth:`DiffRollout.loss_and_grad`,
            :meth:`DiffRollout.loss` and :meth:`DiffRollout.rollout` (built-in loss) as CUDA graphs at the second call
            of each kind and replay them from then on: the same kernels on the same buffers, without Python's cost
            per launch (about 4300 launches per taped 8 x 100 rollout). Ignored on the CPU. Off by default until
            ``tests/test_diff.py::test_graph_replay_equals_eager_calls`` has passed on a GPU.
    """

    device: str = ""
    world_count: int = 2
    dt: float = 0.0005
    steps: int = 200
    control_substeps: int = 40
    solver: str = "featherstone"
    contact_ke: float = 2.0e4
    contact_kd: float = 0.0
    contact_kf: float = 500.0
    contact_mu: float | None = None
    contact_law: str = "penalty"
    contact_impedance: tuple[float, ...] | None = None
    contact_damping_depth: float | None = None
    contact_gap: float = 0.01
    contacts_per_world: int = 64
    collide_every: int = 1
    height_weight: float = 0.0
    private_mass_matrix: bool = True
    tile_gemm: bool = False
    torque_hold: int = 1
    loss_every: int = 1
    min_armature: float = 0.0
    armature_scale: float = 1.0
    joint_damping: float | None = None
    joint_friction: float = 0.0
    friction_velocity: float = 0.1
    position_lead: float = 0.0
    graph: bool = False

    @property
    def damping_depth(self) -> float:
        """``contact_damping_depth``, or the contact law's default (:data:`DAMPING_DEPTH`) [m]."""
        if self.contact_damping_depth is not None:
            return self.contact_damping_depth
        return DAMPING_DEPTH[self.contact_law]

    @property
    def horizon(self) -> float:
        """Rollout duration [s]."""
        return self.dt * self.steps

    @property
    def segment_count(self) -> int:
        """Policy steps the horizon spans (length of per-policy-step ``q_ref`` / ``tau_policy`` sequences)."""
        return math.ceil(self.steps / self.control_substeps)

    def validate(self) -> DiffCfg:
        """Check the settings; raise ``ValueError`` naming the first problem."""
        check_solver(self.solver)
        if not 0.0 < self.dt <= MAX_DT:
            raise ValueError(
                f"dt must lie in (0, {MAX_DT}] s for tape gradients to match finite differences, got {self.dt} "
                "(at 0.002 s they were measured 36x off)"
            )
        for name in ("world_count", "steps", "control_substeps", "contacts_per_world", "collide_every", "torque_hold",
                     "loss_every"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.steps % self.loss_every:
            raise ValueError(f"steps ({self.steps}) must be a multiple of loss_every ({self.loss_every})")
        if self.contact_law not in CONTACT_LAWS:
            raise ValueError(f"contact_law must be one of {', '.join(CONTACT_LAWS)}, got {self.contact_law!r}")
        if self.contact_impedance is not None:
            solimp = tuple(self.contact_impedance)
            if len(solimp) != 5 or not (0.0 < solimp[0] < 1.0 and 0.0 < solimp[1] < 1.0 and solimp[2] >= 0.0
                                        and 0.0 < solimp[3] < 1.0 and solimp[4] >= 1.0):
                raise ValueError("contact_impedance must be MuJoCo's solimp (d0, d_max, width, mid, power) with d0, "
                                 f"d_max, mid in (0, 1), width >= 0 and power >= 1, got {self.contact_impedance}")
        if not (math.isfinite(self.damping_depth) and self.damping_depth > 0.0):
            raise ValueError(f"contact_damping_depth must be finite and > 0, got {self.contact_damping_depth}")
        for name in ("contact_ke", "contact_kd", "contact_kf", "contact_gap", "height_weight", "min_armature",
                     "armature_scale", "joint_friction", "position_lead"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{name} must be finite and >= 0, got {value}")
        if self.contact_mu is not None and not self.contact_mu >= 0.0:
            raise ValueError(f"contact_mu must be >= 0, got {self.contact_mu}")
        if self.joint_damping is not None and not self.joint_damping >= 0.0:
            raise ValueError(f"joint_damping must be >= 0, got {self.joint_damping}")
        if not self.friction_velocity > 0.0:
            raise ValueError(f"friction_velocity must be > 0, got {self.friction_velocity}")
        return self


# --- kernels ----------------------------------------------------------------------------------------------------


@wp.kernel
def decap_torque_kernel(
    joint_q: wp.array[float],
    joint_qd: wp.array[float],
    joint_qd_now: wp.array[float],
    joint_qd_start: wp.array[float],
    lead: float,
    q_index: wp.array2d[int],
    qd_index: wp.array2d[int],
    joint_group: wp.array[int],
    segment: int,
    q_ref: wp.array3d[float],
    tau_policy: wp.array3d[float],
    weight: wp.array2d[float],
    kp: wp.array2d[float],
    kd: wp.array2d[float],
    tau_offset: wp.array2d[float],
    tau_limit: wp.array[float],
    friction: float,
    friction_velocity: float,
    joint_f: wp.array[float],
):
    """DecAP torque of joint j in world w [N·m] into ``joint_f``; launch dim (world_count, dof_count).

    The prior's figures are per world: ``weight`` (world_count, group_count), ``kp`` / ``kd`` / ``tau_offset``
    (world_count, dof_count), so that one backward pass gives each world's gradient apart.

    The law reads ``joint_q`` / ``joint_qd`` (the state its held torque was computed from), the angle as the
    training simulator would see it, ``q + lead * (qd - qd_start)`` (see ``DiffCfg.position_lead``); the smoothed
    joint friction ``-friction * tanh(qd / friction_velocity)`` reads the current velocities ``joint_qd_now``.
    """
    w, j = wp.tid()
    qd = joint_qd[qd_index[w, j]]
    q = joint_q[q_index[w, j]] + lead * (qd - joint_qd_start[qd_index[w, j]])
    prior = pd_torque(q_ref[segment, w, j], q, qd, kp[w, j], kd[w, j])
    tau_ff = tau_policy[segment, w, j] + tau_offset[w, j]
    tau = applied_torque(tau_ff, prior, weight[w, joint_group[j]], 1.0, tau_limit[j])
    if friction > 0.0:
        tau -= friction * wp.tanh(joint_qd_now[qd_index[w, j]] / friction_velocity)
    joint_f[qd_index[w, j]] = tau


@wp.kernel
def joint_tracking_l2_kernel(
    joint_q: wp.array[float],
    joint_qd: wp.array[float],
    joint_qd_start: wp.array[float],
    lead: float,
    q_index: wp.array2d[int],
    qd_index: wp.array2d[int],
    segment: int,
    q_ref: wp.array3d[float],
    scale: float,
    per_world: int,
    loss: wp.array[float],
):
    """Add ``scale * (q - q_ref)²`` of joint j in world w to ``loss[0]`` (``loss[w]`` with ``per_world``); launch
    dim (world_count, dof_count).

    ``q`` is read as the training simulator would see it, ``q + lead * (qd - qd_start)``.
    """
    w, j = wp.tid()
    i = qd_index[w, j]
    error = joint_q[q_index[w, j]] + lead * (joint_qd[i] - joint_qd_start[i]) - q_ref[segment, w, j]
    wp.atomic_add(loss, w * per_world, scale * error * error)


@wp.kernel
def base_height_l2_kernel(
    joint_q: wp.array[float],
    z_index: wp.array[int],
    height_ref: wp.array[float],
    scale: float,
    per_world: int,
    loss: wp.array[float],
):
    """Add ``scale * (z - height_ref)²`` of world w's base to ``loss[0]`` (``loss[w]`` with ``per_world``); launch
    dim (world_count,)."""
    w = wp.tid()
    error = joint_q[z_index[w]] - height_ref[w]
    wp.atomic_add(loss, w * per_world, scale * error * error)


@wp.kernel
def public_body_force_kernel(
    body_q_com: wp.array[wp.transform],
    body_solve_origin: wp.array[wp.vec3],
    body_f: wp.array[wp.spatial_vector],
):
    """Undo ``eval_rigid_tau``'s in-place conversion of body ``b``'s external wrench; launch dim (body_count,).

    Featherstone (newton 1.8) turns the public wrench (force, torque about the COM) [N, N·m] into the solve frame's
    ``-(force, torque + x × force)``, ``x`` the COM relative to the solve origin [m], and stores it over its input.
    """
    b = wp.tid()
    f = body_f[b]
    force = -wp.spatial_top(f)
    x = wp.transform_get_translation(body_q_com[b]) - body_solve_origin[b]
    body_f[b] = wp.spatial_vector(force, -wp.spatial_bottom(f) - wp.cross(x, force))


vec5 = wp.types.vector(length=5, dtype=float)


@wp.func
def penalty_force(n: wp.vec3, v: wp.vec3, p: float, ke: float, kd: float, kf: float, mu: float,
                  damping_depth: float) -> wp.vec3:
    """The ``"penalty"`` law's force on shape A [N] (on B: its negative), normal ``n`` from B to A, penetration
    ``p > 0`` [m], A's velocity relative to B ``v`` [m/s].

    Newton's penalty contact (``eval_body_contact``, newton 1.8) except for the damper: a push of
    ``max(ke p - kd (p / damping_depth) v_n, 0)`` [N] (it never pulls) instead of Newton's ``ke p - kd min(v_n, 0)``,
    and viscous friction ``kf v_t`` capped at ``mu`` times the push. The damping grows with the penetration (Hunt
    and Crossley 1975), ``kd`` at ``damping_depth`` [m]: the force is smooth while a foot stays down and continuous
    as it lands. Newton's damper acts only while a contact compresses, a kink standing feet cross many times per
    horizon, and jumps to ``kd v_n`` at touchdown.
    """
    vn = wp.dot(n, v)
    vt = v - n * vn
    push = wp.max(ke * p - kd * (p / damping_depth) * vn, 0.0)
    ft = wp.vec3(0.0)
    limit = mu * push
    if limit > 0.0 and kf > 0.0:
        ft = -kf * vt  # the viscous branch without normalising: its derivative at rest is kf, not singular
        speed_sq = wp.dot(vt, vt)
        if speed_sq * kf * kf > limit * limit:
            ft = vt * (-limit / wp.sqrt(speed_sq))
    return n * push + ft


@wp.func
def impedance_scales(p: float, solimp: vec5) -> wp.vec2:
    """``(stiffness, damping)`` factors of a MuJoCo soft contact at penetration ``p`` [m] relative to full impedance.

    MuJoCo's impedance d(p) ramps from ``solimp[0]`` to ``solimp[1]`` over ``solimp[2]`` [m] of penetration (a
    two-piece power ``solimp[4]`` meeting at ``solimp[3]``; ``mujoco_warp/_src/constraint.py:_contact_kbimp``). A
    row's spring ``D k d`` and damper ``D b``, with ``D = d / ((1 - d) w)``, then scale as ``d² / (1 - d)`` and
    ``d / (1 - d)``; both factors are 1 beyond the ramp.
    """
    d0 = wp.clamp(solimp[0], 0.0001, 0.9999)
    dmax = wp.clamp(solimp[1], 0.0001, 0.9999)
    width = solimp[2]
    mid = wp.clamp(solimp[3], 0.0001, 0.9999)
    power = wp.max(1.0, solimp[4])
    d = dmax
    if d0 == dmax or width <= 1.0e-15:
        d = 0.5 * (d0 + dmax)
        dmax = d
    else:
        x = p / width
        if x < 1.0:
            y = x
            if power != 1.0:
                if x <= mid:
                    y = wp.pow(x, power) / wp.pow(mid, power - 1.0)
                else:
                    y = 1.0 - wp.pow(1.0 - x, power) / wp.pow(1.0 - mid, power - 1.0)
            d = d0 + y * (dmax - d0)
    gain, gain_max = d / (1.0 - d), dmax / (1.0 - dmax)
    return wp.vec2(gain * d / (gain_max * dmax), gain / gain_max)


@wp.func
def pyramid_force(n: wp.vec3, v: wp.vec3, p: float, ke: float, kd: float, mu: float, solimp: vec5,
                  damping_depth: float) -> wp.vec3:
    """The ``"pyramid"`` law's force on shape A [N]: MuJoCo's pyramidal soft contact in its penalty limit.

    MuJoCo (condim 3, pyramidal cone) gives a contact four rows along the pyramid's edges ``e = n ± mu t_i``
    (tangents ``t_1, t_2`` as ``mujoco_warp``'s ``math.orthogonals(n)``); each pushes ``D (a_ref - a_e)`` >= 0 along
    its edge, ``a_ref = -k d (-p) - b v_e``. Without the added mass ``D a_e`` (the part a penalty contact cannot
    have) a row pushes ``max(K s_k p - B s_b v_e, 0)`` with ``K = ke / 4``, ``B = kd / 4`` and ``s_k, s_b`` the
    impedance ramp (:func:`impedance_scales`): while all four push, a spring ``ke`` and a damper ``kd`` along the
    normal and a viscous friction ``mu² kd / 2`` along each tangent; a sliding contact leans on the edges facing
    the slip, which caps the friction at ``mu`` times the push per tangent. One change to MuJoCo's: the damper
    grows over the first ``damping_depth`` [m] of penetration instead of jumping to ``B s_b v_e`` at touchdown,
    which a tape cannot differentiate (the calibrated Go1 twin dropped onto the ground, three random directions:
    tape against central differences up to 119 % off without it; with 0.5 mm at most 1.9-4.8 %, the penalty law
    2.7-7.6 %; the onset moves the twin's held-out joint RMSE by 0.0005 rad at w = 0.02).
    """
    scale = impedance_scales(p, solimp)
    spring = 0.25 * ke * scale[0] * p
    damper = 0.25 * kd * scale[1] * wp.min(p / damping_depth, 1.0)
    t1 = wp.vec3(0.0, 0.0, 1.0)
    if -0.5 < n[1] and n[1] < 0.5:
        t1 = wp.vec3(0.0, 1.0, 0.0)
    t1 = wp.normalize(t1 - n * wp.dot(n, t1))
    t2 = wp.cross(n, t1)
    f = wp.vec3(0.0)
    for i in range(4):
        t = t1
        if i >= 2:
            t = t2
        sign = 1.0
        if i % 2 == 1:
            sign = -1.0
        edge = n + (sign * mu) * t
        f += wp.max(spring - damper * wp.dot(edge, v), 0.0) * edge
    return f


@wp.kernel
def penalty_contact_kernel(
    body_q: wp.array[wp.transform],
    body_qd: wp.array[wp.spatial_vector],
    body_com: wp.array[wp.vec3],
    shape_ke: wp.array[float],
    shape_kd: wp.array[float],
    shape_kf: wp.array[float],
    shape_mu: wp.array[float],
    shape_body: wp.array[int],
    contact_count: wp.array[int],
    contact_point0: wp.array[wp.vec3],
    contact_point1: wp.array[wp.vec3],
    contact_normal: wp.array[wp.vec3],
    contact_shape0: wp.array[int],
    contact_shape1: wp.array[int],
    contact_margin0: wp.array[float],
    contact_margin1: wp.array[float],
    damping_depth: float,
    law: int,
    impedance: vec5,
    body_f: wp.array[wp.spatial_vector],
):
    """Penalty contact into the public body wrenches; launch dim (capacity,).

    ``law`` :data:`CONTACT_LAWS` index: 0 (``"penalty"``) is :func:`penalty_force`, 1 (``"pyramid"``)
    :func:`pyramid_force` with ``impedance`` MuJoCo's solimp (:func:`impedance_scales`).

    Per contact the mean of the two shapes' figures, penetration ``p = -d > 0`` [m] and the velocity of shape A's
    point relative to B's; wrenches as ``State.body_f``: force [N] and torque about the body's centre of mass [N·m],
    world frame.
    """
    tid = wp.tid()
    if tid >= contact_count[0]:
        return
    shape_a = contact_shape0[tid]
    shape_b = contact_shape1[tid]
    if shape_a == shape_b:
        return
    ke = 0.0
    kd = 0.0
    kf = 0.0
    mu = 0.0
    count = 0.0
    body_a = -1
    body_b = -1
    if shape_a >= 0:
        ke += shape_ke[shape_a]
        kd += shape_kd[shape_a]
        kf += shape_kf[shape_a]
        mu += shape_mu[shape_a]
        count += 1.0
        body_a = shape_body[shape_a]
    if shape_b >= 0:
        ke += shape_ke[shape_b]
        kd += shape_kd[shape_b]
        kf += shape_kf[shape_b]
        mu += shape_mu[shape_b]
        count += 1.0
        body_b = shape_body[shape_b]
    ke = ke / count
    kd = kd / count
    kf = kf / count
    mu = mu / count
    n = -contact_normal[tid]  # B to A, as Newton's kernel
    x_a = contact_point0[tid]
    x_b = contact_point1[tid]
    r_a = wp.vec3(0.0)
    r_b = wp.vec3(0.0)
    v = wp.vec3(0.0)
    if body_a >= 0:
        x_a = wp.transform_point(body_q[body_a], x_a) - contact_margin0[tid] * n
        r_a = x_a - wp.transform_point(body_q[body_a], body_com[body_a])
        v += wp.spatial_top(body_qd[body_a]) + wp.cross(wp.spatial_bottom(body_qd[body_a]), r_a)
    if body_b >= 0:
        x_b = wp.transform_point(body_q[body_b], x_b) + contact_margin1[tid] * n
        r_b = x_b - wp.transform_point(body_q[body_b], body_com[body_b])
        v -= wp.spatial_top(body_qd[body_b]) + wp.cross(wp.spatial_bottom(body_qd[body_b]), r_b)
    d = wp.dot(n, x_a - x_b)
    if d >= 0.0:
        return
    f = wp.vec3(0.0)
    if law == 0:
        f = penalty_force(n, v, -d, ke, kd, kf, mu, damping_depth)
    else:
        f = pyramid_force(n, v, -d, ke, kd, mu, impedance, damping_depth)
    if body_a >= 0:  # f acts on A, its reaction on B
        wp.atomic_add(body_f, body_a, wp.spatial_vector(f, wp.cross(r_a, f)))
    if body_b >= 0:
        wp.atomic_sub(body_f, body_b, wp.spatial_vector(f, wp.cross(r_b, f)))


# --- rollout ----------------------------------------------------------------------------------------------------

_MASS_MATRIX_BUFFERS = ("M", "J", "P", "H", "L")  # SolverFeatherstone scratch shared across steps (newton 1.8)
_TILE_VIEWS = ("_J_by_size", "_M_by_size", "_H_by_size", "_L_by_size")  # its per-size views of them (tile path)


@dataclass
class _Graphs:
    """The CUDA graphs of one kind of :class:`DiffRollout` call (see ``DiffRollout._capture``)."""

    tape: wp.Tape | None  # records the captured forward kernels, for the backward capture; kept with the graphs
    forward: list[tuple[int, wp.Graph]]  # per piece: its first physics step and graph
    backward: wp.Graph | None
    zero: wp.Graph | None


def _as_numpy(value, name: str) -> np.ndarray:
    """A float64 NumPy copy of a NumPy array, torch tensor, sequence or scalar."""
    if hasattr(value, "detach"):  # torch tensor, without importing torch
        value = value.detach().cpu().numpy()
    array = np.array(value, dtype=np.float64)
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name} has non-finite values")
    return array


class DiffRollout:
    """Taped short-horizon rollouts of the DecAP torque law on Featherstone, with gradients of a tracking loss.

    Built once; every call reuses the model, solver, per-step states, controls, contact buffers and the tape.
    Shapes below use W = ``world_count``, J = ``dof_count`` (actuated joints), G = ``group_count``,
    S = ``cfg.segment_count`` (policy steps in the horizon).

    Loss (rad², plus m² weighted by ``cfg.height_weight``), over the states after each of the T = ``cfg.steps``
    physics steps, with ``seg(k)`` the policy step that physics step k belongs to:
    ``L = mean_{k,w,j} (q[k+1,w,j] - q_ref[seg(k),w,j])² + height_weight * mean_{k,w} (z[k+1,w] - h_ref[w])²``.

    Typical use by the trainer, with a learnable schedule of G groups::

        loss, grads = rollout.loss_and_grad(joint_q, joint_qd, q_ref, tau_policy, schedule.weight(t))
        schedule.update_from_gradient(t, grads["weight"])

    Attributes:
        spec: The robot.
        cfg: The settings.
        model: The ``requires_grad`` Newton model of W worlds.
        layout: Index bookkeeping of the model's worlds.
        device: The Warp device.
        solver: The ``SolverFeatherstone``.
        states: T + 1 states; ``states[k]`` is the state before physics step k of the latest rollout.
        joint_group: Group index per actuated joint, shape (J,).
        last_timing: Wall-clock seconds of the latest call: ``forward`` (taped in :meth:`loss_and_grad`),
            ``backward`` and ``total``. On CUDA the kernels run asynchronously: ``forward`` is the time to launch
            them, and ``total`` includes reading the results back.
        last_replayed: Whether the latest call replayed captured CUDA graphs (``cfg.graph``).
    """

    def __init__(
        self,
        spec: RobotSpec,
        cfg: DiffCfg | None = None,
        *,
        joint_group: Sequence[int] | np.ndarray | None = None,
    ) -> None:
        """Builds the model, the solver and all rollout buffers.

        Args:
            spec: The robot.
            cfg: Settings (default :class:`DiffCfg`).
            joint_group: Group index per actuated joint in action order, shape (dof_count,), values 0..G-1 each
                used; ``None`` puts every joint in one group (a scalar prior weight).

        Raises:
            ValueError: For an unusable setting, e.g. a solver without gradients (``mujoco``) or dt > 0.0005 s.
        """
        import newton

        self.spec = spec
        self.cfg = (cfg or DiffCfg()).validate()
        cfg = self.cfg
        dof_count = spec.dof_count
        group = np.zeros(dof_count, dtype=np.int32) if joint_group is None else np.asarray(joint_group, np.int32)
        if group.shape != (dof_count,) or group.min() < 0 or set(group.tolist()) != set(range(group.max() + 1)):
            raise ValueError(
                f"joint_group must give each of the {dof_count} joints a group index, using every index of "
                f"0..G-1; got {group.tolist()}"
            )
        self.joint_group = group

        sim_cfg = SimCfg(device=cfg.device, world_count=cfg.world_count, dt=cfg.dt, decimation=cfg.control_substeps,
                         contact_gap=cfg.contact_gap, contacts_per_world=cfg.contacts_per_world)
        self.model, self.layout = build_model(spec, sim_cfg, requires_grad=True)
        model = self.model
        self.device = model.device
        self._armature = model.joint_armature.numpy().copy()  # the spec's; _apply_figures floors and scales it
        self._joint_damping = model.joint_damping.numpy().copy()
        self._body_mass = model.body_mass.numpy().copy()
        self._shape_world = model.shape_world.numpy().astype(np.int64)
        if model.body_count % cfg.world_count or np.any(model.body_world.numpy() != np.repeat(
                np.arange(cfg.world_count), model.body_count // cfg.world_count)):
            raise ValueError("unexpected body layout: worlds' bodies are not contiguous and equal in number")
        self._apply_figures()

        self.solver = newton.solvers.SolverFeatherstone(model, use_tile_gemm=cfg.tile_gemm)
        self.pipeline = newton.CollisionPipeline(
            model, rigid_contact_max=cfg.contacts_per_world * cfg.world_count, requires_grad=False
        )
        steps = cfg.steps
        self.states = [model.state(requires_grad=True) for _ in range(steps + 1)]
        self.controls = [model.control(requires_grad=True) for _ in range(steps)]
        # One buffer per collision pass: the backward pass replays each step with the contacts it saw.
        self.contacts = [self.pipeline.contacts() for _ in range(math.ceil(steps / cfg.collide_every))]
        self._mass_buffers = self._allocate_mass_buffers() if cfg.private_mass_matrix else None

        q_index, qd_index, z_index = self._joint_indices()
        self._q_index = wp.array(q_index, dtype=int, device=self.device)
        self._qd_index = wp.array(qd_index, dtype=int, device=self.device)
        self._z_index = wp.array(z_index, dtype=int, device=self.device)
        self._joint_group = wp.array(group, dtype=int, device=self.device)
        self._tau_limit = wp.array([j.effort for j in spec.actuated_joints], dtype=float, device=self.device)

        shape = (cfg.segment_count, cfg.world_count, dof_count)
        self._q_ref = wp.zeros(shape, dtype=float, device=self.device, requires_grad=True)
        self._tau_policy = wp.zeros(shape, dtype=float, device=self.device, requires_grad=True)
        self._height_ref = wp.zeros(cfg.world_count, dtype=float, device=self.device)
        W = cfg.world_count
        self._params = {  # per world: one backward pass gives every world's gradient (worlds do not interact)
            "weight": wp.zeros((W, self.group_count), dtype=float, device=self.device, requires_grad=True),
            "kp": wp.zeros((W, dof_count), dtype=float, device=self.device, requires_grad=True),
            "kd": wp.zeros((W, dof_count), dtype=float, device=self.device, requires_grad=True),
            "tau_offset": wp.zeros((W, dof_count), dtype=float, device=self.device, requires_grad=True),
        }
        self._param_shapes: dict[str, tuple[int, ...]] = {}  # the shape each parameter was given in, last call
        self._loss = wp.zeros(1, dtype=float, device=self.device, requires_grad=True)
        self._world_loss = wp.zeros(cfg.world_count, dtype=float, device=self.device, requires_grad=True)
        self._views: list | None = None
        self._torch_views: dict | None = None
        self._tape = wp.Tape()
        self._ones = wp.ones(cfg.world_count, dtype=float, device=self.device)  # the per-world losses' seed
        self._graphs: dict[tuple, _Graphs | None] = {}  # captured calls by kind, None: not capturable (see _call)
        self._seen: set[tuple] = set()  # kinds called once eagerly: captured at their next call
        self.last_timing: dict[str, float] = {}
        self.last_replayed = False
        log.info("differentiable rollout: %d worlds of %s, %d steps of %g s on %s", cfg.world_count, spec.name,
                 steps, cfg.dt, self.device)

    # --- sizes ---

    @property
    def world_count(self) -> int:
        """Number of worlds W."""
        return self.cfg.world_count

    @property
    def dof_count(self) -> int:
        """Actuated joints per world J."""
        return self.spec.dof_count

    @property
    def group_count(self) -> int:
        """Number of prior-weight groups G."""
        return int(self.joint_group.max()) + 1

    @property
    def coord_count(self) -> int:
        """Joint coordinates per world (free joint 7 + J)."""
        return self.layout.coord_count

    @property
    def body_count(self) -> int:
        """Bodies per world B."""
        return self.model.body_count // self.world_count

    @property
    def velocity_count(self) -> int:
        """Joint DoFs per world (free joint 6 + J)."""
        return self.layout.dof_count

    # --- public API ---

    FIGURES: tuple[str, ...] = ("contact_ke", "contact_kd", "contact_kf", "contact_mu", "contact_law",
                                "contact_impedance", "min_armature",
                                "armature_scale", "joint_damping", "joint_friction", "friction_velocity",
                                "position_lead", "torque_hold", "loss_every")
    """The figures of :class:`DiffCfg` that :meth:`set_figures` changes without a rebuild."""

    def set_figures(self, **figures) -> None:
        """Change contact, armature and joint figures (names in :attr:`FIGURES`) for the following rollouts.

        Raises:
            ValueError: For a name outside :attr:`FIGURES` or an invalid value.
        """
        unknown = sorted(set(figures) - set(self.FIGURES))
        if unknown:
            raise ValueError(f"cannot set {unknown}; figures: {', '.join(self.FIGURES)}")
        self.cfg = dataclasses.replace(self.cfg, **figures).validate()
        if getattr(self.solver, "joint_armature_effective", self.model.joint_armature) is not self.model.joint_armature:
            raise RuntimeError("SolverFeatherstone keeps its own armature copy (kinematic joints); rebuild instead")
        self._apply_figures()  # in place: the solver reads the model's arrays
        self._graphs.clear()  # captured kernels hold the old figures' scalar arguments
        self._seen.clear()

    def loss_and_grad(
        self,
        joint_q,
        joint_qd=None,
        q_ref=None,
        tau_policy=None,
        weights=1.0,
        *,
        kp=None,
        kd=None,
        tau_offset=None,
        height_ref=None,
        wrt: Sequence[str] = ("weight",),
        policy=None,
    ) -> tuple[float, dict[str, np.ndarray]]:
        """Rolls out on the tape from the given states and returns the loss and its gradients.

        Args:
            joint_q: Start coordinates, shape (W, 7 + J) or (7 + J,) for all worlds: base position [m],
                quaternion xyzw, joint angles [rad]. NumPy array or torch tensor (any device).
            joint_qd: Start velocities, shape (W, 6 + J) or (6 + J,): base linear and angular velocity (world
                frame) [m/s, rad/s], joint velocities [rad/s]; ``None`` for zeros.
            q_ref: Reference joint angles [rad]: shape (J,), (W, J) held over the horizon, or (S, W, J) one per
                policy step; ``None`` for the spec's default pose.
            tau_policy: Policy torque [N·m] (the scaled action), same shapes as ``q_ref``; ``None`` for zeros.
            weights: Prior weight per group, a scalar or shape (G,), dimensionless, or per world (W, G).
            kp: Prior stiffness per joint [N·m/rad], shape (J,) or scalar, or per world (W, J); ``None`` for the
                spec's ``prior_kp``.
            kd: Prior damping per joint [N·m·s/rad], as ``kp``; ``None`` for the spec's ``prior_kd``.
            tau_offset: Constant torque added per joint [N·m], as ``kp``; ``None`` for zeros.
            height_ref: Base-height reference per world [m], shape (W,) or scalar, used when
                ``cfg.height_weight > 0``; ``None`` keeps each world's start height.
            wrt: Parameters to return gradients for, from :data:`PARAMETERS`, :data:`INPUTS` and
                :data:`CONTACT_PARAMETERS`.
            policy: Closed loop: ``policy(segment, joint_q, joint_qd) -> tau`` is called at the start of every
                policy step after the first with the twin's state, float32 torch tensors on the rollout's device of
                shapes (W, 7 + J) and (W, 6 + J) (copies: no host round trip), and returns that step's policy torque
                [N·m], shape (W, J) (a torch tensor, or NumPy), which replaces ``tau_policy[segment]``. The torque is
                an input of the tape (its gradient is returned under ``tau_policy``), not a function of the state:
                dL/dtau chains into the policy's parameters through :func:`rollout_loss`'s bridge, not into the
                state. ``None`` keeps ``tau_policy`` as given (open loop).

        Returns:
            ``(loss, grads)``: the loss [rad²] and, per name in ``wrt``, dL/d(parameter): ``weight`` shape (G,),
            ``kp`` / ``kd`` / ``tau_offset`` shape (J,) (given per world: (W, G), (W, J)), ``tau_policy`` shape
            (S, W, J) (per policy step of the horizon, per world; a torque held over the horizon has the sum over S
            as its gradient),
            ``joint_q`` (W, 7 + J) and ``joint_qd`` (W, 6 + J), ``contact_ke`` / ``contact_kf`` scalars.
        """
        valid = PARAMETERS + INPUTS + CONTACT_PARAMETERS
        unknown = [name for name in wrt if name not in valid]
        if unknown:
            raise ValueError(f"cannot differentiate w.r.t. {unknown}; valid: {', '.join(valid)}")
        self._set_inputs(joint_q, joint_qd, q_ref, tau_policy, weights, kp, kd, tau_offset, height_ref)
        with self._call(("loss_and_grad", policy is not None), policy,
                        backward=lambda tape: tape.backward(self._loss)) as timing:
            loss = float(self._loss.numpy()[0])
            state0, model = self.states[0], self.model
            arrays = dict(self._params, tau_policy=self._tau_policy, joint_q=state0.joint_q,
                          joint_qd=state0.joint_qd, contact_ke=model.shape_material_ke,
                          contact_kf=model.shape_material_kf)
            shapes = {"joint_q": (self.world_count, self.coord_count),
                      "joint_qd": (self.world_count, self.velocity_count)}
            grads = {}
            for name in wrt:
                if name in CONTACT_PARAMETERS:
                    grads[name] = float(self._material_grad(name).sum())
                    continue
                grad = arrays[name].grad.numpy().astype(np.float64)
                if name in self._params and len(self._param_shapes[name]) < 2:
                    grad = grad.sum(axis=0)  # a shared value: the sum of the worlds' gradients
                grads[name] = grad.reshape(shapes.get(name, grad.shape))
        self.last_timing = timing
        return loss, grads

    def rollout(
        self,
        params: dict | None = None,
        loss_fn=None,
        *,
        wrt: Sequence[str] = (),
        loss_inputs: Sequence = (),
        policy=None,
    ) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """Rolls out on the tape and returns a user loss per world and its gradients per world.

        Worlds do not interact, so one backward pass of the sum of the worlds' losses gives each world's gradient
        apart: world w's entries of a per-world parameter, or row w for a shared one, hold dL_w/d(parameter).

        Args:
            params: Values by name (see :data:`ROLLOUT_PARAMETERS`); each shared (the shapes of
                :meth:`loss_and_grad`, broadcast to every world) or per world (a leading W axis); absent ones take
                the config's figures and :meth:`loss_and_grad`'s defaults (start state: the spawn pose):

                - ``weight`` (G,) or (W, G); ``kp``, ``kd`` [N·m/rad, N·m·s/rad], ``tau_offset`` [N·m]: (J,) or (W, J);
                - ``tau_policy`` [N·m], ``q_ref`` [rad]: (J,), (W, J) or per policy step (S, W, J);
                - ``joint_q`` (W, 7 + J) or (7 + J,), ``joint_qd`` (W, 6 + J) or (6 + J,): the start state;
                - ``body_mass`` [kg]: (B,) or (W, B), B bodies per world (the inertia tensors stay);
                - ``joint_armature`` [kg·m²], ``joint_damping`` [N·m·s/rad] of the actuated joints: (J,) or (W, J);
                - ``contact_ke`` [N/m], ``contact_kd`` [N·s/m], ``contact_kf`` [N·s/m], ``contact_mu``: scalar or (W,).
                  Values apply to this call only.
            loss_fn: The loss, one value per world:

                - ``None``: the tracking loss of :meth:`loss_and_grad`, each world's own mean (their mean is
                  :meth:`loss_and_grad`'s loss);
                - a Warp kernel launched with dim W after every physics step, as
                  ``loss_fn(step, joint_q, joint_qd, body_q, *loss_inputs, loss)`` with ``step`` the state index
                  1..T, ``joint_q`` (W, 7 + J) and ``joint_qd`` (W, 6 + J) ``wp.array2d[float]``, ``body_q``
                  (W, B) ``wp.array2d[wp.transform]``, ``loss`` (W,) ``wp.array[float]``, into which world
                  ``w = wp.tid()`` adds (``loss[w] += ...``);
                - a Python function of the recorded :class:`Trajectory` (torch tensors, autograd recording) that
                  returns a torch tensor of shape (W,).
            wrt: Names from :data:`ROLLOUT_PARAMETERS` to return gradients for.
            loss_inputs: Extra inputs of a kernel ``loss_fn`` (Warp arrays or scalars), after ``body_q``.
            policy: A closed-loop policy, as in :meth:`loss_and_grad`.

        Returns:
            ``(loss, grads)``: the loss per world, shape (W,) float64, and per name in ``wrt`` its gradients with a
            world axis: ``weight`` (W, G); ``kp``, ``kd``, ``tau_offset``, ``joint_armature``, ``joint_damping``
            (W, J); ``tau_policy``, ``q_ref`` (S, W, J); ``joint_q`` (W, 7 + J); ``joint_qd`` (W, 6 + J);
            ``body_mass`` (W, B); contact figures (W,).

        Example, the base's final height per world and its gradients w.r.t. per-world masses and the shared Kp::

            @wp.kernel
            def final_height(step: int, joint_q: wp.array2d[float], joint_qd: wp.array2d[float],
                             body_q: wp.array2d[wp.transform], last: int, loss: wp.array[float]):
                w = wp.tid()
                if step == last:
                    loss[w] += joint_q[w, 2]

            loss, grads = rollout.rollout({"joint_q": q0, "body_mass": masses}, final_height,
                                          loss_inputs=[rollout.cfg.steps], wrt=("body_mass", "kp"))
            # loss (W,), grads["body_mass"] (W, B), grads["kp"] (W, J): row w is d(height_w)/dKp
        """
        import torch

        params = dict(params or {})
        unknown = sorted(set(params) - set(ROLLOUT_PARAMETERS)) + sorted(set(wrt) - set(ROLLOUT_PARAMETERS))
        if unknown:
            raise ValueError(f"unknown parameters {unknown}; valid: {', '.join(ROLLOUT_PARAMETERS)}")
        W = self.world_count
        overrides = {name: self._per_world_figure(name, params.pop(name)) for name in MODEL_PARAMETERS
                     if name in params}
        joint_q = params.pop("joint_q", None)
        self._set_inputs(initial_joint_q(self.spec) if joint_q is None else joint_q, params.pop("joint_qd", None),
                         params.pop("q_ref", None), params.pop("tau_policy", None), params.pop("weight", 1.0),
                         params.pop("kp", None), params.pop("kd", None), params.pop("tau_offset", None), None)
        if overrides or self._overridden:
            self._apply_figures(overrides)
        world_loss = self._world_loss
        trajectory = loss_fn is not None and not isinstance(loss_fn, wp.Kernel)
        if loss_fn is None:
            sample = self._tracking_sampler(world_loss, per_world=True)
        elif trajectory:
            def sample(k, state, segment):
                return None
        else:
            views = self._state_views()

            def sample(k, state, segment):
                wp.launch(loss_fn, dim=W, inputs=[k + 1, *views[k + 1], *loss_inputs], outputs=[world_loss],
                          device=self.device)

        result = {}

        def backward(tape) -> None:
            if not trajectory:
                tape.backward(grads={world_loss: self._ones})
                return
            # torch on Warp's stream (ordered with the rollout), with autograd also inside torch_rollout
            with self._torch_stream(), torch.enable_grad():
                recorded = self._trajectory()
                values = loss_fn(recorded)
                if not isinstance(values, torch.Tensor) or values.shape != (W,):
                    raise ValueError(f"loss_fn must return a torch tensor of shape ({W},), got "
                                     f"{getattr(values, 'shape', type(values))}")
                fields = [recorded.joint_q, recorded.joint_qd, recorded.body_q, recorded.body_qd]
                adjoints = torch.autograd.grad(values.sum(), fields, allow_unused=True)
                seeds = {}
                for k, state in enumerate(self.states):
                    for array, adjoint in zip((state.joint_q, state.joint_qd, state.body_q, state.body_qd),
                                              adjoints, strict=True):
                        if adjoint is not None:
                            seeds[array] = wp.from_torch(adjoint[k].reshape(array.shape[0], -1).squeeze(-1)
                                                         .contiguous().float(), dtype=array.dtype)
                result["loss"] = values.detach().double().cpu().numpy()
            tape.backward(grads=seeds)

        world_loss.zero_()
        # only the built-in loss is captured: a user kernel's scalar inputs would be frozen into the graph
        kind = ("rollout", policy is not None) if loss_fn is None else None
        with self._call(kind, policy, sample=sample, backward=backward) as timing:
            loss = result["loss"] if trajectory else world_loss.numpy().astype(np.float64)
            grads = {name: self._world_grad(name) for name in wrt}
        self.last_timing = timing
        return loss, grads

    def _per_world_figure(self, name: str, value) -> np.ndarray:
        """A model figure of :meth:`rollout` as a per-world array: (W,) contact, (W, J) joint, (W, B) mass."""
        W = self.world_count
        size = {"body_mass": self.body_count, "joint_armature": self.dof_count,
                "joint_damping": self.dof_count}.get(name)
        array = _as_numpy(value, name)
        if size is None:
            if array.shape not in ((), (1,), (W,)):
                raise ValueError(f"{name} must be a scalar or have shape ({W},) (per world), got {array.shape}")
            array = np.broadcast_to(array.reshape(-1), (W,))
        else:
            if array.shape not in ((), (size,), (W, size)):
                raise ValueError(f"{name} must be a scalar or have shape ({size},) (shared) or ({W}, {size}) (per "
                                 f"world), got {array.shape}")
            array = np.broadcast_to(array, (W, size))
        if np.any(array < 0.0) or (name == "body_mass" and np.any(array <= 0.0)):
            raise ValueError(f"{name} must be {'> 0' if name == 'body_mass' else '>= 0'}, got {array.tolist()}")
        return np.ascontiguousarray(array, dtype=np.float64)

    def _state_views(self) -> list[tuple[wp.array, wp.array, wp.array]]:
        """Per state, (W, 7 + J), (W, 6 + J) and (W, B) views of its ``joint_q``, ``joint_qd`` and ``body_q``."""
        if self._views is None:
            W = self.world_count
            self._views = [(s.joint_q.reshape((W, self.coord_count)), s.joint_qd.reshape((W, self.velocity_count)),
                            s.body_q.reshape((W, self.body_count))) for s in self.states]
        return self._views

    def _armature_grad(self) -> np.ndarray:
        """After a backward pass: dL/d(joint armature) per DoF, shape (joint_dof_count,), assembled by hand.

        Featherstone (newton 1.8) solves ``(H + diag(armature)) qdd = tau`` with the armature added inside its
        Cholesky factorisation, whose adjoint is empty: the solve's adjoint gives ``dL/dH = -t qdd^T``, with
        ``t = (H + diag(armature))^-1 dL/dqdd`` left in the step's ``joint_solve_tmp``, and the armature receives
        nothing. Its gradient is the diagonal of the same matrix, ``-t * qdd``, summed over the steps.
        """
        grad = np.zeros(self.model.joint_dof_count)
        for state in self.states[1:]:
            grad -= state.joint_solve_tmp.numpy() * state.joint_qdd.numpy()
        return grad

    def _trajectory(self) -> Trajectory:
        """The latest rollout's states as torch leaf tensors that require grad (see :class:`Trajectory`)."""
        import torch

        W, B = self.world_count, self.body_count

        def stack(name: str, *shape: int) -> torch.Tensor:
            return torch.stack([wp.to_torch(getattr(s, name), requires_grad=False).reshape(W, *shape)
                                for s in self.states]).detach().clone().requires_grad_(True)

        return Trajectory(joint_q=stack("joint_q", -1), joint_qd=stack("joint_qd", -1), body_q=stack("body_q", B, 7),
                          body_qd=stack("body_qd", B, 6), dt=self.cfg.dt)

    def _world_grad(self, name: str) -> np.ndarray:
        """After a backward pass: the gradient of :meth:`rollout`'s losses w.r.t. ``name``, with a world axis."""
        W, J, model = self.world_count, self.dof_count, self.model
        if name in self._params:
            return self._params[name].grad.numpy().astype(np.float64)
        if name in CONTACT_FIGURES:
            return self._material_grad(name)
        array = {"tau_policy": self._tau_policy, "q_ref": self._q_ref, "joint_q": self.states[0].joint_q,
                 "joint_qd": self.states[0].joint_qd, "body_mass": model.body_mass,
                 "joint_armature": model.joint_armature, "joint_damping": model.joint_damping}[name]
        grad = array.grad.numpy().astype(np.float64)
        if name == "joint_armature":
            grad = grad + self._armature_grad()
        if name in ("joint_armature", "joint_damping"):
            return grad[self._qd_actuated()].reshape(W, J)
        return grad if grad.ndim == 3 else grad.reshape(W, -1)

    def loss(
        self,
        joint_q,
        joint_qd=None,
        q_ref=None,
        tau_policy=None,
        weights=1.0,
        *,
        kp=None,
        kd=None,
        tau_offset=None,
        height_ref=None,
        policy=None,
    ) -> float:
        """The loss of :meth:`loss_and_grad` (same arguments and forward), without recording a tape."""
        self._set_inputs(joint_q, joint_qd, q_ref, tau_policy, weights, kp, kd, tau_offset, height_ref)
        with self._call(("loss", policy is not None), policy) as timing:
            loss = float(self._loss.numpy()[0])
        self.last_timing = timing
        return loss

    def settle(self, seconds: float = 0.5, joint_q=None, q_ref=None) -> tuple[np.ndarray, np.ndarray]:
        """Runs the full-weight prior (``w = 1``, no policy torque) from ``joint_q`` and returns the end state.

        A way to obtain standing start states: from the spawn pose the robot drops onto its feet and settles.

        Args:
            seconds: Simulated time [s].
            joint_q: Start coordinates, shape (W, 7 + J) or (7 + J,); ``None`` for the spawn pose.
            q_ref: Reference joint angles [rad], shape (J,) or (W, J); ``None`` for the default pose.

        Returns:
            ``(joint_q, joint_qd)``, shapes (W, 7 + J) and (W, 6 + J), float64.
        """
        import newton

        joint_q = initial_joint_q(self.spec) if joint_q is None else joint_q
        self._set_inputs(joint_q, None, q_ref, None, 1.0, None, None, None, None)
        state, scratch = self.states[0], self.states[1]
        newton.eval_fk(self.model, state.joint_q, state.joint_qd, state)
        for _ in range(round(seconds / self.cfg.dt)):
            self._step(state, scratch, self.controls[0], self.contacts[0], 0)
            state, scratch = scratch, state
        shape_q, shape_qd = (self.world_count, self.coord_count), (self.world_count, self.velocity_count)
        return (state.joint_q.numpy().reshape(shape_q).astype(np.float64),
                state.joint_qd.numpy().reshape(shape_qd).astype(np.float64))

    def joint_angle_trajectory(self, every: int = 1) -> np.ndarray:
        """Actuated joint angles of the latest rollout as the loss reads them (with ``cfg.position_lead``) [rad].

        Returns:
            Shape (T / every + 1, W, J): the start, then after every ``every``-th physics step.
        """
        W = self.world_count
        states = self.states[::every]
        qd0 = self.states[0].joint_qd.numpy().reshape(W, -1)[:, FREE_DOFS:]
        q = np.stack([s.joint_q.numpy().reshape(W, -1)[:, FREE_COORDS:] for s in states])
        qd = np.stack([s.joint_qd.numpy().reshape(W, -1)[:, FREE_DOFS:] for s in states])
        return (q + self.cfg.position_lead * (qd - qd0)).astype(np.float64)

    def joint_q_trajectory(self) -> np.ndarray:
        """Joint coordinates of the latest rollout, shape (T + 1, W, 7 + J): start state, then after each step."""
        shape = (self.world_count, self.coord_count)
        return np.stack([state.joint_q.numpy().reshape(shape) for state in self.states]).astype(np.float64)

    # --- internals ---

    def _apply_figures(self, overrides: dict[str, np.ndarray] | None = None) -> None:
        """Write contact materials, armature, joint damping and body masses into the model.

        The config's figures, or per world the values in ``overrides`` (names in :data:`MODEL_PARAMETERS`, shapes
        (W,) for contact figures, (W, J) for joint figures, (W, B) for masses).
        """
        cfg, model, spec, W = self.cfg, self.model, self.spec, self.world_count
        # the contact kernel's law arguments, once per change rather than per physics step
        self._contact_law_args = (cfg.damping_depth, CONTACT_LAWS.index(cfg.contact_law),
                                  vec5(*(cfg.contact_impedance or NO_IMPEDANCE_RAMP)))
        overrides = overrides or {}
        mu = spec.friction if cfg.contact_mu is None else cfg.contact_mu
        robot = self._shape_world >= 0
        for name, array, value in (("contact_ke", model.shape_material_ke, cfg.contact_ke),
                                   ("contact_kd", model.shape_material_kd, cfg.contact_kd),
                                   ("contact_kf", model.shape_material_kf, cfg.contact_kf),
                                   ("contact_mu", model.shape_material_mu, mu)):
            # A contact's figure is the mean of its two shapes' (Newton's penalty contact). The ground, shared by
            # all worlds, holds 0 and world w's shapes twice its figure: every ground contact of world w sees
            # world w's figure, and the gradient w.r.t. it is world w's shapes' alone (robots do not self-collide).
            per_world = overrides.get(name, np.full(W, value))
            values = np.zeros(model.shape_count)
            values[robot] = 2.0 * np.asarray(per_world)[self._shape_world[robot]]
            array.assign(values.astype(np.float32))
        actuated = self._qd_actuated()
        armature = self._armature.copy()
        armature[actuated] = np.maximum(armature[actuated], cfg.min_armature) * cfg.armature_scale
        if "joint_armature" in overrides:
            armature[actuated] = overrides["joint_armature"].reshape(-1)
        model.joint_armature.assign(armature.astype(np.float32))
        damping = self._joint_damping.copy()
        if cfg.joint_damping is not None:
            damping[actuated] = cfg.joint_damping
        if "joint_damping" in overrides:
            damping[actuated] = overrides["joint_damping"].reshape(-1)
        model.joint_damping.assign(damping.astype(np.float32))
        mass = overrides["body_mass"].reshape(-1) if "body_mass" in overrides else self._body_mass
        model.body_mass.assign(np.asarray(mass, np.float32))
        self._overridden = bool(overrides)

    def _material_grad(self, name: str) -> np.ndarray:
        """dL/d(contact figure ``name``) per world, shape (W,), from the shapes' gradients (see _apply_figures)."""
        grad = getattr(self.model, "shape_material_" + name.removeprefix("contact_")).grad.numpy().astype(np.float64)
        robot = self._shape_world >= 0
        return 2.0 * np.bincount(self._shape_world[robot], weights=grad[robot], minlength=self.world_count)

    def _qd_actuated(self) -> np.ndarray:
        """Indices of the actuated joints' DoFs in ``joint_qd`` over all worlds, shape (W * J,)."""
        world_qd = np.arange(self.world_count)[:, None] * self.layout.dof_count
        return (world_qd + FREE_DOFS + np.arange(self.dof_count)).reshape(-1)


    def policy_torques(self) -> np.ndarray:
        """The policy torque per policy step of the latest rollout [N·m], shape (S, W, J) (closed loop: as computed)."""
        return self._tau_policy.numpy().astype(np.float64)

    @contextlib.contextmanager
    def _call(self, kind: tuple | None, policy=None, sample=None, backward=None):
        """One call's forward pass and, with ``backward(tape)``, its backward pass; the body reads the results.

        Eager (the first call of each ``kind``; every call on the CPU, with ``cfg.graph`` off or ``kind`` None), or on
        CUDA from the CUDA graphs captured at the second call of its kind (:meth:`_capture`) and replayed since: the
        same kernels on the same buffers, with ``policy`` (torch, on Warp's stream) run between the policy steps'
        graphs. After the body the gradients are zeroed (and an eager tape forgets its launches), also after an
        error. Yields the timing dict that becomes :attr:`last_timing`.
        """
        taped = backward is not None
        use_graph = self.cfg.graph and self.device.is_cuda and kind is not None
        if use_graph and kind not in self._graphs and kind in self._seen:
            try:
                self._graphs[kind] = self._capture(taped, policy is not None, sample, backward)
            except Exception as error:  # e.g. a newer solver that syncs inside its step: stay eager for this kind
                log.warning("differentiable rollout: cannot capture %s as a CUDA graph (%s); running it eagerly",
                            kind, error)
                self._graphs[kind] = None
        self._seen.add(kind)
        entry = self._graphs.get(kind) if use_graph else None
        tape = self._tape if taped else None
        self.last_replayed = entry is not None
        timing = {}
        start = time.perf_counter()
        try:
            if entry is None:
                self._forward(tape, policy, sample)
                timing["forward"] = time.perf_counter() - start
                if taped:
                    backward(tape)
            else:
                for i, (first, graph) in enumerate(entry.forward):
                    if i:
                        self._apply_policy(policy, first // self.cfg.control_substeps, self.states[first])
                    wp.capture_launch(graph)
                timing["forward"] = time.perf_counter() - start
                if entry.backward is not None:
                    wp.capture_launch(entry.backward)
            yield timing
        finally:
            if entry is None:
                if tape is not None:
                    tape.reset()  # zeroes every gradient the tape touched and forgets the launches
            elif entry.zero is not None:
                wp.capture_launch(entry.zero)
        timing["total"] = time.perf_counter() - start
        if taped:
            timing["backward"] = timing["total"] - timing["forward"]

    def _capture(self, taped: bool, closed_loop: bool, sample, backward) -> _Graphs:
        """CUDA graphs of one kind of call: a forward graph per piece of :meth:`_pieces` (recorded on a tape of its
        own when ``taped``), the backward pass, and the zeroing of the gradients it writes.

        Capturing runs nothing; the kind's first call ran eagerly, so every kernel is loaded and every buffer the
        solver allocates on first use exists. Scalar kernel arguments are frozen into the graphs, so
        :meth:`set_figures` drops them.
        """
        tape = wp.Tape() if taped else None
        forward = []
        for first, run in self._pieces(tape, closed_loop, sample):
            with wp.ScopedCapture(device=self.device) as capture:
                run()
            forward.append((first, capture.graph))
        back = zero = None
        if taped:
            with wp.ScopedCapture(device=self.device) as capture:
                backward(tape)
            back = capture.graph
            with wp.ScopedCapture(device=self.device) as capture:
                tape.zero()
            zero = capture.graph
        log.info("differentiable rollout: captured %d forward graph(s)%s", len(forward),
                 " and the backward pass" if taped else "")
        return _Graphs(tape, forward, back, zero)

    def _forward(self, tape, policy=None, sample=None) -> None:
        """Runs the rollout from ``states[0]`` eagerly (recording kernels on ``tape`` unless ``None``).

        With a ``policy`` (see :meth:`loss_and_grad`), each policy step's torque is computed from the twin's state
        at its start, outside the tape, before that step's kernels are recorded. ``sample(k, state, segment)``
        launches the loss kernels after physics step k (state ``states[k + 1]``); ``None`` adds the tracking loss
        into ``_loss`` every ``cfg.loss_every`` steps.
        """
        for i, (first, run) in enumerate(self._pieces(tape, policy is not None, sample)):
            if i:
                self._apply_policy(policy, first // self.cfg.control_substeps, self.states[first])
            run()

    def _pieces(self, tape, closed_loop: bool, sample) -> list[tuple[int, Callable[[], None]]]:
        """The forward pass as ``(first physics step, run)`` pieces, run in order: one per policy step with a closed
        loop (the policy acts between them, outside the tape), else one. The first also zeroes ``_loss`` and does
        the forward kinematics of the start state."""
        import newton

        cfg = self.cfg
        if sample is None:
            sample = self._tracking_sampler(self._loss, per_world=False)
        recording = tape if tape is not None else contextlib.nullcontext()
        state0 = self.states[0]

        def run(first: int, end: int) -> None:
            if first == 0:
                self._loss.zero_()
                with recording:  # taped, so that the start state's gradient includes the first step's contacts
                    newton.eval_fk(self.model, state0.joint_q, state0.joint_qd, state0)
                    # The solver bakes body masses into spatial inertias (at construction): re-derive them on the
                    # tape so that they follow the model's masses and their gradient reaches ``model.body_mass``.
                    self.solver.notify_model_changed(newton.ModelFlags.BODY_INERTIAL_PROPERTIES)
            for k in range(first, end):
                state_in, state_out = self.states[k], self.states[k + 1]
                if self._mass_buffers is not None:
                    for name, array in self._mass_buffers[k].items():
                        setattr(self.solver, name, array)
                contacts = self.contacts[k // cfg.collide_every]
                if k % cfg.collide_every == 0:
                    self._collide(state_in, contacts)
                with recording:
                    held = self.states[k - k % cfg.torque_hold]
                    self._step(state_in, state_out, self.controls[k], contacts, k // cfg.control_substeps,
                               collide=False, held=held, start=state0, tape=tape)
                    sample(k, state_out, k // cfg.control_substeps)

        every = cfg.control_substeps if closed_loop else cfg.steps
        return [(first, functools.partial(run, first, min(first + every, cfg.steps)))
                for first in range(0, cfg.steps, every)]

    def _tracking_sampler(self, loss: wp.array, per_world: bool):
        """The built-in tracking loss as a ``sample`` of :meth:`_forward`, into ``loss[0]`` or ``loss[w]``: the mean
        over samples, joints (and with ``per_world`` False worlds) of the squared joint error, plus the height term."""
        cfg, W, J = self.cfg, self.world_count, self.dof_count
        samples = cfg.steps // cfg.loss_every
        worlds = 1 if per_world else W
        joint_scale = 1.0 / (samples * worlds * J)
        height_scale = cfg.height_weight / (samples * worlds)
        state0 = self.states[0]

        def sample(k: int, state, segment: int) -> None:
            if (k + 1) % cfg.loss_every:
                return
            wp.launch(joint_tracking_l2_kernel, dim=(W, J),
                      inputs=[state.joint_q, state.joint_qd, state0.joint_qd, cfg.position_lead, self._q_index,
                              self._qd_index, segment, self._q_ref, joint_scale, int(per_world)],
                      outputs=[loss], device=self.device)
            if cfg.height_weight > 0.0:
                wp.launch(base_height_l2_kernel, dim=W,
                          inputs=[state.joint_q, self._z_index, self._height_ref, height_scale, int(per_world)],
                          outputs=[loss], device=self.device)

        return sample

    def _apply_policy(self, policy, segment: int, state) -> None:
        """Write ``policy(segment, joint_q, joint_qd)`` [N·m] into the policy torque of ``segment``.

        Without a host round trip: the policy reads torch copies of the twin's state on its device, and its torque
        is copied into the torque sequence there, on Warp's stream (so both stay ordered with the rollout's kernels).
        """
        import torch

        W, J = self.world_count, self.dof_count
        if self._torch_views is None:
            self._torch_views = {"tau_policy": wp.to_torch(self._tau_policy, requires_grad=False)}
        sequence = self._torch_views["tau_policy"]
        with self._torch_stream():
            joint_q = wp.to_torch(state.joint_q, requires_grad=False).reshape(W, -1).clone()
            joint_qd = wp.to_torch(state.joint_qd, requires_grad=False).reshape(W, -1).clone()
            tau = policy(segment, joint_q, joint_qd)
            if not isinstance(tau, torch.Tensor):
                tau = torch.as_tensor(_as_numpy(tau, "policy torque"))
            if tuple(tau.shape) != (W, J):
                raise ValueError(f"the policy must return torques of shape ({W}, {J}), got {tuple(tau.shape)}")
            # Earlier policy steps' entries stay as they were, so the recorded kernels replay with their inputs.
            sequence[segment].copy_(tau.detach())

    def _torch_stream(self):
        """A context in which torch works on Warp's stream of the rollout's device (nothing to do on the CPU)."""
        import torch

        if not self.device.is_cuda:
            return contextlib.nullcontext()
        return torch.cuda.stream(wp.stream_to_torch(self.device))

    def _collide(self, state, contacts) -> None:
        # Outside any tape: the contact set is piecewise constant, and a recorded collision pass would cost
        # backward time without contributing gradient (see the module docstring).
        self.pipeline.collide(state, contacts)

    def _step(self, state_in, state_out, control, contacts, segment: int, collide: bool = True,
              held=None, start=None, tape=None) -> None:
        """One physics step under the DecAP law: torque kernel into ``control.joint_f``, then the solver.

        ``held`` is the state the (held) DecAP torque is computed from (``state_in`` when ``None``), ``start`` the
        rollout's start state, for ``cfg.position_lead`` (``held`` when ``None``: no lead); ``tape`` the tape recording
        the step (see the wrench restore below).
        """
        if collide:
            self._collide(state_in, contacts)
        held = state_in if held is None else held
        start = held if start is None else start
        p, cfg = self._params, self.cfg
        wp.launch(
            decap_torque_kernel,
            dim=(self.world_count, self.dof_count),
            inputs=[held.joint_q, held.joint_qd, state_in.joint_qd, start.joint_qd, cfg.position_lead,
                    self._q_index, self._qd_index, self._joint_group,
                    segment, self._q_ref, self._tau_policy, p["weight"], p["kp"], p["kd"], p["tau_offset"],
                    self._tau_limit, cfg.joint_friction, cfg.friction_velocity],
            outputs=[control.joint_f],
            device=self.device,
        )
        # The contact wrenches enter as the state's external wrench; the solver then sees no contacts
        state_in.body_f.zero_()
        model, c = self.model, contacts
        wp.launch(penalty_contact_kernel, dim=c.rigid_contact_max,
                  inputs=[state_in.body_q, state_in.body_qd, model.body_com, model.shape_material_ke,
                          model.shape_material_kd, model.shape_material_kf, model.shape_material_mu, model.shape_body,
                          c.rigid_contact_count, c.rigid_contact_point0, c.rigid_contact_point1,
                          c.rigid_contact_normal, c.rigid_contact_shape0, c.rigid_contact_shape1,
                          c.rigid_contact_margin0, c.rigid_contact_margin1, *self._contact_law_args],
                  outputs=[state_in.body_f], device=self.device)
        self.solver.step(state_in, state_out, control, None, self.cfg.dt)
        if tape is not None:
            # The step's eval_rigid_tau reads the external wrench (contact forces) from state_out.body_f_ext and
            # stores its solve-frame form over it. The backward pass replays that kernel with the stored value, so
            # its adjoint of the lever arm (x × force) took -force: pose gradients through contact were wrong
            # (start angles 10-60 % off their finite differences, with a constant external force even of the
            # opposite sign). Before the step's adjoint runs, put the public wrench back.
            out = state_out

            def restore():
                wp.launch(public_body_force_kernel, dim=self.model.body_count,
                          inputs=[out.body_q_com, out.body_solve_origin], outputs=[out.body_f_ext],
                          device=self.device)

            tape.record_func(backward=restore, arrays=[])

    def _set_inputs(self, joint_q, joint_qd, q_ref, tau_policy, weights, kp, kd, tau_offset, height_ref) -> None:
        """Validate the call's inputs and copy them into the rollout's buffers."""
        W, J, G = self.world_count, self.dof_count, self.group_count
        spec = self.spec
        q0 = self._per_world(joint_q, "joint_q", self.coord_count)
        qd0 = np.zeros((W, self.velocity_count)) if joint_qd is None else self._per_world(
            joint_qd, "joint_qd", self.velocity_count)
        self.states[0].joint_q.assign(q0.reshape(-1).astype(np.float32))
        self.states[0].joint_qd.assign(qd0.reshape(-1).astype(np.float32))
        default_pose = spec.per_joint(spec.default_joint_pos)
        self._q_ref.assign(self._per_segment(default_pose if q_ref is None else q_ref, "q_ref"))
        self._tau_policy.assign(self._per_segment(0.0 if tau_policy is None else tau_policy, "tau_policy"))
        values = {
            "weight": (weights, G),
            "kp": (spec.per_joint(spec.prior_kp) if kp is None else kp, J),
            "kd": (spec.per_joint(spec.prior_kd) if kd is None else kd, J),
            "tau_offset": (0.0 if tau_offset is None else tau_offset, J),
        }
        for name, (value, size) in values.items():
            array = _as_numpy(value, name)
            if array.shape not in ((), (1,), (size,), (W, size)):
                raise ValueError(f"{name} must be a scalar or have shape ({size},) (shared) or ({W}, {size}) (per "
                                 f"world), got shape {array.shape}")
            self._param_shapes[name] = array.shape
            per_world = array if array.shape == (W, size) else np.broadcast_to(array.reshape(-1), (size,))
            self._params[name].assign(np.ascontiguousarray(np.broadcast_to(per_world, (W, size)), np.float32))
        if height_ref is None:
            height = q0[:, 2]  # the free joint's z coordinate: base height [m]
        else:
            height = _as_numpy(height_ref, "height_ref")
            if height.size not in (1, W):
                raise ValueError(f"height_ref must be a scalar or have shape ({W},), got shape {height.shape}")
        self._height_ref.assign(np.broadcast_to(height.reshape(-1), (W,)).astype(np.float32))

    def _per_world(self, value, name: str, size: int) -> np.ndarray:
        array = _as_numpy(value, name)
        if array.shape == (size,):
            array = np.broadcast_to(array, (self.world_count, size))
        if array.shape != (self.world_count, size):
            raise ValueError(f"{name} must have shape ({self.world_count}, {size}) or ({size},), got {array.shape}")
        return array

    def _per_segment(self, value, name: str) -> np.ndarray:
        """A (S, W, J) float32 array from a scalar, (J,), (W, J) or (S, W, J) input."""
        W, J, S = self.world_count, self.dof_count, self.cfg.segment_count
        array = _as_numpy(value, name)
        if array.ndim == 3 and array.shape != (S, W, J):
            raise ValueError(
                f"{name} per policy step must have shape ({S}, {W}, {J}) (policy steps in {self.cfg.steps} physics "
                f"steps of {self.cfg.control_substeps}), got {array.shape}"
            )
        if array.ndim < 3 and array.shape not in ((), (J,), (W, J)):
            raise ValueError(f"{name} must have shape ({J},), ({W}, {J}) or ({S}, {W}, {J}), got {array.shape}")
        return np.ascontiguousarray(np.broadcast_to(array, (S, W, J)), dtype=np.float32)

    def _joint_indices(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per world and actuated joint, its index into ``joint_q`` and ``joint_qd``; per world the base z index.

        Returns:
            ``q_index`` (W, J), ``qd_index`` (W, J), ``z_index`` (W,), int32.
        """
        model, layout = self.model, self.layout
        q_start = model.joint_q_start.numpy()
        qd_start = model.joint_qd_start.numpy()
        dof_starts = np.append(qd_start, model.joint_dof_count)
        revolute = [i for i in range(model.joint_count) if dof_starts[i + 1] - dof_starts[i] == 1]
        J = self.dof_count
        if len(revolute) != self.world_count * J:
            raise ValueError(f"expected {self.world_count * J} one-DoF joints, found {len(revolute)}")
        q_index = q_start[revolute].reshape(self.world_count, J)
        qd_index = qd_start[revolute].reshape(self.world_count, J)
        world_q = np.arange(self.world_count) * layout.coord_count
        world_qd = np.arange(self.world_count) * layout.dof_count
        # replicate() lays worlds out contiguously: world w's free joint first, then its joints in action order
        if not (np.array_equal(q_index, world_q[:, None] + FREE_COORDS + np.arange(J))
                and np.array_equal(qd_index, world_qd[:, None] + FREE_DOFS + np.arange(J))):
            raise ValueError("unexpected joint layout: worlds are not contiguous free joint + joints in action order")
        return q_index.astype(np.int32), qd_index.astype(np.int32), (world_q + 2).astype(np.int32)

    def _allocate_mass_buffers(self) -> list[dict]:
        """Per step, private copies of the solver's mass-matrix scratch arrays (see the module docstring); with the
        tile path also the per-size views of them that its kernels read and write."""
        solver = self.solver
        missing = [name for name in _MASS_MATRIX_BUFFERS if not isinstance(getattr(solver, name, None), wp.array)]
        if solver.use_tile_gemm:
            missing += [name for name in _TILE_VIEWS if not isinstance(getattr(solver, name, None), dict)]
        if missing:
            raise RuntimeError(
                f"SolverFeatherstone no longer has the scratch buffers {missing} this code swaps per step "
                "(written for newton 1.8); set DiffCfg.private_mass_matrix=False"
            )
        starts = ({"J": solver.articulation_J_start.numpy(), "M": solver.articulation_M_start.numpy(),
                   "H": solver.articulation_H_start.numpy()} if solver.use_tile_gemm else None)
        return [self._private_mass_buffers(starts) for _ in range(self.cfg.steps)]

    def _private_mass_buffers(self, starts: dict[str, np.ndarray] | None) -> dict:
        """One step's copies of the mass-matrix scratch, and for the tile path (``starts``: the solver's matrix
        offsets per articulation) their per-size views, laid out as ``SolverFeatherstone._allocate_model_aux_vars``
        lays out the solver's own."""
        from newton._src.solvers.featherstone.solver_featherstone import _group_view

        solver = self.solver
        buffers: dict = {name: wp.zeros_like(getattr(solver, name)) for name in _MASS_MATRIX_BUFFERS}
        if starts is not None:
            for name in _TILE_VIEWS:
                buffers[name] = {}
            for size, arts in solver._group_to_art.items():
                joints, dofs = size
                first, n = int(arts.numpy()[0]), arts.shape[0]
                for name, (array, start, shape) in {
                        "_J_by_size": ("J", "J", (n, 6 * joints, dofs)),
                        "_M_by_size": ("M", "M", (n, 6 * joints, 6 * joints)),
                        "_H_by_size": ("H", "H", (n, dofs, dofs)),
                        "_L_by_size": ("L", "H", (n, dofs, dofs))}.items():
                    buffers[name][size] = _group_view(buffers[array], starts[start][first], shape)
        return buffers


# --- gradient check ---------------------------------------------------------------------------------------------


def rollout_loss(rollout: DiffRollout, joint_q, joint_qd=None, q_ref=None, tau_policy=None, *, weights,
                 kp=None, kd=None, tau_offset=None, height_ref=None, policy=None):
    """The rollout's loss as a torch scalar that backpropagates into the prior's parameters and the policy.

    A ``torch.autograd.Function`` over :meth:`DiffRollout.loss_and_grad`: torch code can compose the loss with
    anything upstream of the parameters (a schedule's logits, a learned gain scale) or of the policy's torques (an
    actor's weights) and call ``backward()``. The tape runs once in the forward pass, for the inputs that require
    grad.

    Example::

        theta = torch.zeros(1, requires_grad=True)
        loss = rollout_loss(rollout, joint_q, joint_qd, q_ref, weights=torch.sigmoid(theta))
        loss.backward()  # theta.grad = dL/dw * sigmoid'(theta)

    Closed loop: ``policy(segment, joint_q, joint_qd)`` returns a torch tensor (W, J) [N·m] for each policy step
    after the first, computed from the twin's state (torch tensors on its device) with autograd recording; the
    tape's dL/dtau of each step then flows into it (``sum_s <dL/dtau_s, tau_s>`` with dL/dtau_s held constant), so
    the actor's parameters receive the gradient of the loss through every torque it produced, the state treated as
    given.

    Args:
        rollout: The differentiable rollout.
        joint_q, joint_qd, q_ref, height_ref: As in :meth:`DiffRollout.loss_and_grad` (no gradient).
        tau_policy: Policy torque, NumPy or a torch tensor (gradient when it requires grad): shape (J,), (W, J) or
            (S, W, J); with a ``policy``, entry 0 (or the held torque) is the first step's.
        weights: Prior weight per group, a torch tensor of shape (G,) (or a scalar).
        kp, kd, tau_offset: Torch tensors of shape (J,) or scalars, or None for the defaults; a scalar's gradient
            is the sum over joints.
        policy: A closed-loop policy returning torch tensors, or ``None`` (open loop).

    Returns:
        The loss [rad²], a float64 scalar tensor.
    """
    import torch

    names = PARAMETERS + ("tau_policy",)

    def tensor(value):
        return None if value is None else torch.as_tensor(value, dtype=torch.float64)

    produced: dict[int, torch.Tensor] = {}  # the closed-loop policy's torques per policy step, with their graphs
    captured: dict[str, np.ndarray] = {}  # the tape's dL/dtau_policy, shape (S, W, J)

    def plain_policy(segment: int, q: torch.Tensor, qd: torch.Tensor) -> torch.Tensor:
        with torch.enable_grad():  # autograd.Function.forward runs without recording; the policy's graph is needed
            tau = policy(segment, q, qd)
        produced[segment] = tau
        return tau.detach()

    class _Loss(torch.autograd.Function):
        @staticmethod
        def forward(ctx, weights, kp, kd, tau_offset, tau_policy):
            params = dict(zip(names, (weights, kp, kd, tau_offset, tau_policy), strict=True))
            wrt = tuple(name for name, value in params.items() if value is not None and ctx.needs_input_grad[
                names.index(name)])
            if policy is not None and "tau_policy" not in wrt:
                wrt += ("tau_policy",)

            def plain(value):
                return None if value is None else value.detach().cpu().numpy()

            loss, grads = rollout.loss_and_grad(joint_q, joint_qd, q_ref, plain(tau_policy), plain(weights),
                                                kp=plain(kp), kd=plain(kd), tau_offset=plain(tau_offset),
                                                height_ref=height_ref, wrt=wrt,
                                                policy=plain_policy if policy is not None else None)
            ctx.grads = {}
            if "tau_policy" in grads:
                captured["tau_policy"] = grads["tau_policy"]
            for name, grad in grads.items():
                value = params[name]
                if value is None:
                    continue
                grad = torch.as_tensor(grad, dtype=value.dtype, device=value.device)
                if name == "tau_policy" and value.dim() < 3:
                    grad = grad[0] if policy is not None else grad.sum(0)  # a held torque: the sum over steps
                    grad = grad.sum(0) if value.dim() == 1 else grad
                ctx.grads[name] = grad.reshape(value.shape) if grad.numel() == value.numel() else \
                    grad.sum().reshape(value.shape)
            return torch.tensor(loss, dtype=torch.float64)

        @staticmethod
        def backward(ctx, grad_output):
            return tuple(grad_output * ctx.grads[name] if name in ctx.grads else None for name in names)

    tau = tau_policy if isinstance(tau_policy, torch.Tensor) else tensor(tau_policy)
    loss = _Loss.apply(tensor(weights), tensor(kp), tensor(kd), tensor(tau_offset), tau)
    if not produced:
        return loss
    # The torques the policy produced inside the forward: their gradient enters through a surrogate whose value is
    # zero and whose derivative w.r.t. each torque is the tape's dL/dtau of that step.
    surrogate = sum(torch.sum((tau_s - tau_s.detach()).double() * torch.as_tensor(
        captured["tau_policy"][s], dtype=torch.float64, device=tau_s.device)) for s, tau_s in produced.items())
    return loss + surrogate


def torch_rollout(rollout: DiffRollout, params: dict, loss_fn=None, **kwargs):
    """:meth:`DiffRollout.rollout` as a ``torch.autograd.Function``: the loss per world, a float64 tensor (W,), that
    backpropagates into every tensor of ``params`` that requires grad.

    Since world w's loss depends on world w's entries only, the gradient of ``sum_w c_w L_w`` w.r.t. a parameter is
    the per-world gradient weighted by ``c_w`` along its world axis, summed down to the shape it was given in (a shared
    value gets the sum over worlds). Example, a learned per-world stiffness scale through a torch loss::

        scale = torch.ones(W, 1, requires_grad=True)
        loss = torch_rollout(rollout, {"joint_q": q0, "kp": scale * kp}, foot_speed)
        loss.mean().backward()  # scale.grad: (W, 1)

    Args:
        rollout: The differentiable rollout.
        params: As :meth:`DiffRollout.rollout`'s; tensors that require grad are differentiated.
        loss_fn: As :meth:`DiffRollout.rollout`'s.
        **kwargs: ``loss_inputs``, ``policy`` (open-loop gradients only: the policy's own parameters get none).
    """
    import torch

    names = [name for name, value in params.items() if isinstance(value, torch.Tensor) and value.requires_grad]
    fixed = {name: value for name, value in params.items() if name not in names}

    class _Rollout(torch.autograd.Function):
        @staticmethod
        def forward(ctx, *values):
            call = dict(fixed, **{name: value.detach().cpu().numpy() for name, value in zip(names, values,
                                                                                             strict=True)})
            loss, grads = rollout.rollout(call, loss_fn, wrt=tuple(names), **kwargs)
            ctx.grads = [torch.as_tensor(grads[name], dtype=value.dtype, device=value.device)
                         for name, value in zip(names, values, strict=True)]
            ctx.shapes = [value.shape for value in values]
            return torch.as_tensor(loss, dtype=torch.float64)

        @staticmethod
        def backward(ctx, grad_output):
            out = []
            for name, grad, shape in zip(names, ctx.grads, ctx.shapes, strict=True):
                axis = 1 if name in ("tau_policy", "q_ref") else 0
                weight = grad_output.to(grad).reshape([-1 if i == axis else 1 for i in range(grad.dim())])
                weighted = grad * weight
                out.append(weighted.sum().reshape(shape) if len(shape) == 0 else weighted.sum_to_size(shape))
            return tuple(out)

    return _Rollout.apply(*(params[name] for name in names))


def standing_scenario(rollout: DiffRollout, seed: int = 0, settle_seconds: float = 0.5,
                      offset: float = 0.1) -> dict[str, np.ndarray]:
    """Start states and references of a standing robot whose reference differs from its pose.

    The robot drops from the spawn pose onto its feet and settles for ``settle_seconds`` under the full prior; the
    reference is the settled pose plus a seeded uniform offset in ``[-offset, offset]`` per world and joint.

    Returns:
        ``joint_q`` (W, 7 + J), ``joint_qd`` (W, 6 + J), ``q_ref`` (W, J) [rad], ``tau_policy`` zeros (W, J).
    """
    joint_q, joint_qd = rollout.settle(settle_seconds)
    rng = np.random.default_rng(seed)
    q_ref = joint_q[:, FREE_COORDS:] + rng.uniform(-offset, offset, (rollout.world_count, rollout.dof_count))
    return {"joint_q": joint_q, "joint_qd": joint_qd, "q_ref": q_ref,
            "tau_policy": np.zeros((rollout.world_count, rollout.dof_count))}


def drop_scenario(rollout: DiffRollout, seed: int = 0, settle_seconds: float = 0.5, height: float = 0.02,
                  speed: float = 0.5, offset: float = 0.1) -> dict[str, np.ndarray]:
    """The standing scenario lifted by ``height`` [m] and falling at ``speed`` [m/s]: the feet land about 30 ms in.

    Returns:
        As :func:`standing_scenario`.
    """
    scenario = standing_scenario(rollout, seed=seed, settle_seconds=settle_seconds, offset=offset)
    scenario["joint_q"][:, 2] += height
    scenario["joint_qd"][:] = 0.0
    scenario["joint_qd"][:, 2] = -speed
    return scenario


SCENARIOS = {"stand": standing_scenario, "drop": drop_scenario}
"""Gradient-check scenarios by name."""


def random_direction_check(
    rollout: DiffRollout,
    scenario: dict[str, np.ndarray],
    weights: float | Sequence[float] = 0.5,
    wrt: Sequence[str] = PARAMETERS + INPUTS + CONTACT_PARAMETERS,
    rel_eps: float = 3e-2,
    seed: int = 0,
    threshold: float = 0.05,
    levels: int = 4,
) -> dict:
    """Tape gradients against finite differences along a seeded random unit direction per parameter.

    Along ``u`` the tape's ``g·u`` is compared with a reference whose own error is known to be small against
    ``threshold``:

    1. **Central differences** ``(L(p + e·u) - L(p - e·u)) / (2 e)`` on a ladder ``e = e0 / 2^k``, k < ``levels``.
       Their error has two parts: float32 round-off of the forward, which chaos through contact turns into noise
       of the loss of standard deviation ``noise`` (the scatter about a line of the loss at 9 weights 1e-6 apart,
       relative), so ``2 * noise / (sqrt(2) e)`` at 2 sigma; and truncation (curvature, contact
       events inside the step), estimated from two neighbouring rungs as ``|fd(e) - fd(e/2)| / 3``. The rung pair
       with the smallest sum gives the reference ``fd(e/2)``; it is *usable* when that sum is at most a quarter
       of ``threshold`` relative to it. A ladder whose rungs differ by more than the noise allows shows a loss
       that is rough along ``u`` (kinks or jumps below ``e0``).
    2. Else **the integral of the tape**: by the fundamental theorem of calculus
       ``L(p + t·u) - L(p - t·u) = ∫_{-t}^{t} g(p + s·u)·u ds`` for any continuous piecewise smooth loss, so the tape
       evaluated at 9 points of the segment (composite Simpson; its error estimated against the 5-point rule) must
       integrate to the loss change, which at ``t = e0`` lies far above the noise. This checks the tape where the
       loss is too curved for a difference quotient at one point, without a smaller step. Jumps of the loss escape
       the integral; the scatter of the loss's increments about the tape's over the 9 points measures them and
       enters its uncertainty.

    A parameter passes when its error against the reference plus the reference's own uncertainty is at most
    ``threshold``: a reference too rough to tell the threshold apart fails the check, and says so.

    ``e0 = rel_eps * max(max|p|, 1)`` in the parameter's unit, except ``joint_q`` (``rel_eps * 0.1`` rad; only the
    joint angles move, the base pose and quaternion stay) and the contact figures (``rel_eps * p``; a figure at 0,
    such as ``contact_kd`` of an uncalibrated twin, has no such step and is left out, as is ``contact_kf`` under
    the ``"pyramid"`` law, which does not read it).

    Returns:
        A JSON-ready dict: ``loss``, ``noise`` (loss round-off, 1 sigma), per parameter ``tape_along``,
        ``fd_along`` (the best rung), ``fd_uncertainty`` (relative, of that rung), ``fd_usable``, ``fd_ladder``
        (``[e, fd]`` per rung), ``eps``, ``reference`` (``fd`` or ``integral``), ``rel_error`` (against the
        reference), ``reference_uncertainty`` (relative), ``passed``, and with
        ``reference == "integral"`` an ``integral`` entry; then ``max_rel_error`` and ``passed``.
    """
    spec = rollout.spec
    weight = np.broadcast_to(np.asarray(weights, dtype=np.float64).reshape(-1), (rollout.group_count,)).copy()
    base_inputs = dict(scenario)
    prior = {"kp": spec.per_joint(spec.prior_kp), "kd": spec.per_joint(spec.prior_kd),
             "tau_offset": np.zeros(rollout.dof_count)}
    point = {
        "weight": weight, **prior,
        "tau_policy": rollout._per_segment(scenario.get("tau_policy", 0.0), "tau_policy").astype(np.float64),
        "joint_q": np.asarray(scenario["joint_q"], np.float64),
        "joint_qd": np.asarray(scenario.get("joint_qd", np.zeros((rollout.world_count, rollout.velocity_count))),
                               np.float64),
        **{name: getattr(rollout.cfg, name) for name in CONTACT_PARAMETERS},
    }
    inert = {"contact_kf"} if rollout.cfg.contact_law == "pyramid" else set()  # the pyramid's friction is mu² kd / 2
    wrt = [name for name in wrt if name not in inert and (name not in CONTACT_PARAMETERS or point[name] > 0.0)]
    inputs = dict(base_inputs, tau_policy=point["tau_policy"], joint_qd=point["joint_qd"])

    def evaluate(name: str, value, taped: bool = False):
        """The loss (and with ``taped`` the tape's gradient w.r.t. ``name``) at ``name = value``."""
        call_inputs, params, w = dict(inputs), dict(prior), weight
        if name == "weight":
            w = value
        elif name in prior:
            params[name] = value
        elif name in INPUTS:
            call_inputs[name] = value
        if name in CONTACT_PARAMETERS:
            rollout.set_figures(**{name: float(value)})
        try:
            if taped:
                return rollout.loss_and_grad(weights=w, wrt=(name,), **call_inputs, **params)
            return rollout.loss(weights=w, **call_inputs, **params)
        finally:
            if name in CONTACT_PARAMETERS:
                rollout.set_figures(**{name: float(point[name])})

    loss, grads = rollout.loss_and_grad(weights=weight, wrt=tuple(wrt), **inputs, **prior)
    # Round-off noise of the loss: the scatter about a line of the loss at weights 1e-6 apart (relative), where the
    # loss is linear in the weight; what varies is the float32 rounding of the whole trajectory.
    steps = np.arange(-4, 5, dtype=np.float64)
    probes = np.array([evaluate("weight", weight * (1.0 + 1e-6 * k)) for k in steps])
    noise = float(np.std(probes - np.polyval(np.polyfit(steps, probes, 1), steps), ddof=2) * math.sqrt(9 / 7))
    rng = np.random.default_rng(seed)
    report: dict = {"loss": loss, "noise": noise, "params": {}}
    for name in wrt:
        value = np.asarray(point[name], dtype=np.float64)
        direction = rng.standard_normal(value.shape)
        if name == "joint_q":
            direction[:, :FREE_COORDS] = 0.0
        direction /= np.linalg.norm(direction)
        if name == "joint_q":
            eps = rel_eps * 0.1
        elif name in CONTACT_PARAMETERS:
            eps = rel_eps * float(value)
        else:
            eps = rel_eps * max(float(np.abs(value).max()), 1.0)
        along = float(np.sum(np.asarray(grads[name]) * direction))
        ladder = []
        for k in range(levels):
            e = eps / 2**k
            plus, minus = evaluate(name, value + e * direction), evaluate(name, value - e * direction)
            ladder.append([e, (plus - minus) / (2.0 * e)])
        best = None
        for k in range(levels - 1):
            (_, coarse), (fine_e, fine) = ladder[k], ladder[k + 1]
            error = abs(coarse - fine) / 3.0 + 2.0 * noise / (math.sqrt(2.0) * fine_e)
            if best is None or error < best[0]:
                best = (error, fine)
        fd_error, fd = best
        fd_uncertainty = fd_error / max(abs(fd), 1e-300)
        entry = {"tape_along": along, "fd_along": fd, "eps": eps, "fd_ladder": ladder,
                 "fd_uncertainty": fd_uncertainty, "fd_usable": fd_uncertainty <= threshold / 4.0}
        if entry["fd_usable"]:
            entry.update(reference="fd", rel_error=_relative_error(np.array([along]), np.array([fd])),
                         reference_uncertainty=fd_uncertainty)
        else:
            entry["reference"] = "integral"
            def tape_at(s: float, name=name, value=value, direction=direction) -> tuple[float, float]:
                node_loss, node_grads = evaluate(name, value + s * direction, taped=True)
                return node_loss, float(np.sum(np.asarray(node_grads[name]) * direction))

            entry["integral"] = _tape_integral(tape_at, eps, (loss, along), noise)
            entry["rel_error"] = entry["integral"]["rel_error"]
            entry["reference_uncertainty"] = entry["integral"]["uncertainty"]
        # Within the threshold even at the edge of the reference's own uncertainty (2 sigma).
        entry["passed"] = bool(entry["rel_error"] + entry["reference_uncertainty"] <= threshold)
        report["params"][name] = entry
    report["max_rel_error"] = max(entry["rel_error"] for entry in report["params"].values())
    report["passed"] = all(entry["passed"] for entry in report["params"].values())
    return report


def _tape_integral(tape_at, t: float, at_zero: tuple[float, float], noise: float) -> dict:
    """``∫_{-t}^{t} g(s) ds`` by composite Simpson on 9 points against ``L(t) - L(-t)``.

    ``tape_at(s) -> (L, g)`` gives the loss and the tape along the direction at ``s``; ``at_zero`` is that pair at
    s = 0 (already known). The uncertainty (relative to the loss change, 2 sigma) adds the quadrature's error
    ``|S9 - S5| / 15``, the round-off of the two end losses ``2 sqrt(2) noise``, and the loss's jumps along the
    segment (contact or stick-slip events, which the tape cannot see): the scatter of
    ``L(s_{i+1}) - L(s_i) - h (g_i + g_{i+1}) / 2`` over the 8 intervals less its round-off part (``2 noise²`` in
    variance; round-off telescopes, jumps add up like a random walk), times ``2 sqrt(8)``.
    """
    s = np.linspace(-t, t, 9)
    nodes = [at_zero if abs(x) < 1e-300 else tape_at(float(x)) for x in s]
    losses, values = np.array([n[0] for n in nodes]), np.array([n[1] for n in nodes])

    def simpson(points: np.ndarray, h: float) -> float:
        return float(h / 3.0 * (points[0] + points[-1] + 4.0 * points[1:-1:2].sum() + 2.0 * points[2:-1:2].sum()))

    fine, coarse = simpson(values, t / 4.0), simpson(values[::2], t / 2.0)
    change = float(losses[-1] - losses[0])
    increments = np.diff(losses) - 0.5 * (values[1:] + values[:-1]) * (t / 4.0)
    roughness = math.sqrt(max(float(np.var(increments, ddof=1)) - 2.0 * noise**2, 0.0))
    uncertainty = (abs(fine - coarse) / 15.0 + 2.0 * math.sqrt(2.0) * noise + 2.0 * math.sqrt(8.0) * roughness) / max(
        abs(change), 1e-300)
    return {"t": t, "nodes": s.tolist(), "tape_along_nodes": values.tolist(), "loss_nodes": losses.tolist(),
            "tape_integral": fine, "tape_integral_5": coarse, "loss_change": change, "roughness": roughness,
            "uncertainty": uncertainty, "rel_error": abs(fine - change) / max(abs(change), 1e-300)}


def _relative_error(tape: np.ndarray, fd: np.ndarray) -> float:
    return float(np.linalg.norm(tape - fd) / max(float(np.linalg.norm(fd)), 1e-12))


def gradient_check(
    rollout: DiffRollout,
    scenario: dict[str, np.ndarray],
    weights: float | Sequence[float] = 0.5,
    wrt: Sequence[str] = PARAMETERS,
    rel_eps: float = 1e-2,
) -> dict:
    """Tape gradients against central finite differences of the same (untaped, float32) forward.

    Prior weights are checked per group (``eps = rel_eps * max(|w_g|, 0.1)``). Kp, Kd and the torque offset, one
    value per joint, are checked along the unit direction ``u`` of their tape gradient, which carries the largest
    signal: ``g·u`` against ``(L(p + eps·u) - L(p - eps·u)) / (2 eps)`` with ``eps = rel_eps * max(max|p|, 1)``
    in the parameter's unit. Step sizes much below 1e-2 relative drown in float32 round-off of a 200-step
    forward; much larger ones average over contact events.

    Args:
        rollout: The rollout.
        scenario: Inputs of :meth:`DiffRollout.loss_and_grad` (e.g. from :func:`standing_scenario`).
        weights: Prior weight(s) at which to differentiate.
        wrt: Parameters to check, from :data:`PARAMETERS`.
        rel_eps: Relative finite-difference step.

    Returns:
        A JSON-ready dict: ``loss``, per parameter ``tape`` / ``fd`` / ``rel_error`` / ``eps``, ``max_rel_error``,
        ``repeatable`` (two taped calls gave identical results), ``timing_s`` (of the second, warm call:
        ``forward`` taped, ``backward``, ``total`` per loss_and_grad, and ``forward_untaped``).
    """
    weight = np.broadcast_to(np.asarray(weights, dtype=np.float64).reshape(-1), (rollout.group_count,)).copy()
    base = {
        "weight": weight,
        "kp": rollout.spec.per_joint(rollout.spec.prior_kp),
        "kd": rollout.spec.per_joint(rollout.spec.prior_kd),
        "tau_offset": np.zeros(rollout.dof_count),
    }
    inputs = dict(scenario)

    def loss_at(name: str, value: np.ndarray) -> float:
        params = {k: v for k, v in base.items() if k != "weight"}
        point = base["weight"]
        if name == "weight":
            point = value
        else:
            params[name] = value
        return rollout.loss(weights=point, **inputs, **params)

    params = {k: v for k, v in base.items() if k != "weight"}
    first = rollout.loss_and_grad(weights=weight, wrt=wrt, **inputs, **params)
    loss, grads = rollout.loss_and_grad(weights=weight, wrt=wrt, **inputs, **params)
    timing = dict(rollout.last_timing)
    repeatable = first[0] == loss and all(np.array_equal(first[1][k], grads[k]) for k in wrt)
    rollout.loss(weights=weight, **inputs, **params)
    timing["forward_untaped"] = rollout.last_timing["forward"]

    report: dict = {"loss": loss, "params": {}}
    for name in wrt:
        tape = grads[name]
        if name == "weight":
            fd = np.zeros_like(tape)
            eps = rel_eps * np.maximum(np.abs(weight), 0.1)
            for g in range(rollout.group_count):
                step = np.zeros_like(weight)
                step[g] = eps[g]
                fd[g] = (loss_at(name, weight + step) - loss_at(name, weight - step)) / (2.0 * eps[g])
            entry = {"tape": tape.tolist(), "fd": fd.tolist(), "eps": eps.tolist(),
                     "rel_error": _relative_error(tape, fd)}
        else:
            norm = float(np.linalg.norm(tape))
            direction = tape / norm if norm > 0 else np.full_like(tape, 1.0 / math.sqrt(tape.size))
            eps = rel_eps * max(float(np.abs(base[name]).max()), 1.0)
            fd = (loss_at(name, base[name] + eps * direction) - loss_at(name, base[name] - eps * direction)) / (2 * eps)
            along = float(tape @ direction)
            entry = {"tape_along_gradient": along, "fd_along_gradient": fd, "eps": eps,
                     "rel_error": _relative_error(np.array([along]), np.array([fd])), "tape": tape.tolist()}
        report["params"][name] = entry
    report["max_rel_error"] = max(entry["rel_error"] for entry in report["params"].values())
    report["repeatable"] = bool(repeatable)
    report["timing_s"] = timing
    return report


def main(argv: list[str] | None = None) -> int:
    """``python -m decap_diff.sim.diff --check ...``: gradient check, JSON on stdout (and in ``--json FILE``)."""
    from decap_diff.deploy.cli import device
    from decap_diff.robots import get_spec, robot_names

    parser = argparse.ArgumentParser(prog="python -m decap_diff.sim.diff", description=__doc__.split("\n")[0])
    parser.add_argument("--check", action="store_true", help="run the tape-vs-finite-difference gradient check")
    parser.add_argument("--robot", default="go1", choices=robot_names())
    parser.add_argument("--worlds", type=int, default=2)
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--dt", type=float, default=0.0005)
    parser.add_argument("--device", type=device, default="", help="cpu, cuda or cuda:N (default: CUDA when present)")
    parser.add_argument("--solver", default="featherstone")
    parser.add_argument("--collide-every", type=int, default=1, help="physics steps per collision pass")
    parser.add_argument("--groups", default="", help="comma-separated joint-name patterns, one group each "
                        "(e.g. hip,thigh,calf); default: one scalar weight")
    parser.add_argument("--weight", type=float, default=0.5, help="prior weight at which to differentiate")
    parser.add_argument("--wrt", default=",".join(PARAMETERS), help=f"parameters to check, from {PARAMETERS}")
    parser.add_argument("--rel-eps", type=float, default=None, help="relative finite-difference step (default 1e-2; "
                        "with --random-directions the largest rung of the ladder, default 3e-2)")
    parser.add_argument("--settle", type=float, default=0.5, help="settling time before the rollout [s]")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threshold", type=float, default=0.05, help="largest acceptable relative error")
    parser.add_argument("--json", default="", help="also write the report to this file")
    parser.add_argument("--random-directions", action="store_true",
                        help="check every parameter, input and contact figure along a seeded random direction, per "
                        "scenario and horizon (--scenarios, --horizons), instead of the prior's along its gradient")
    parser.add_argument("--scenarios", default="stand,drop", help=f"with --random-directions: from {list(SCENARIOS)}")
    parser.add_argument("--horizons", default="0.05,0.1,0.2", help="with --random-directions: horizons [s]")
    parser.add_argument("--twin", default="calibrated", choices=("calibrated", "default"),
                        help="with --random-directions: the robot config's calibrated twin (train.learnable.twin, "
                        "stepped as the schedule updater steps it) or DiffCfg's defaults")
    args = parser.parse_args(argv)
    if not args.check:
        parser.error("nothing to do: pass --check")
    wp.config.log_level = wp.LOG_WARNING  # Warp reports module loads on stdout, which carries the JSON
    if args.random_directions:
        return _random_direction_main(args)

    spec = get_spec(args.robot)
    cfg = DiffCfg(device=args.device, world_count=args.worlds, steps=args.steps, dt=args.dt, solver=args.solver,
                  collide_every=args.collide_every)
    groups = groups_by_name(spec.joint_names, args.groups.split(",")) if args.groups else None
    wrt = tuple(name for name in args.wrt.split(",") if name)
    build_start = time.perf_counter()
    rollout = DiffRollout(spec, cfg, joint_group=groups)
    build_s = time.perf_counter() - build_start
    scenario = standing_scenario(rollout, seed=args.seed, settle_seconds=args.settle)
    report = gradient_check(rollout, scenario, weights=args.weight, wrt=wrt,
                            rel_eps=1e-2 if args.rel_eps is None else args.rel_eps)
    report = {
        "robot": spec.name,
        "device": str(rollout.device),
        "worlds": cfg.world_count,
        "steps": cfg.steps,
        "dt": cfg.dt,
        "horizon_s": cfg.horizon,
        "solver": cfg.solver,
        "weight": args.weight,
        "group_count": rollout.group_count,
        "joint_group": rollout.joint_group.tolist(),
        "threshold": args.threshold,
        "passed": report["max_rel_error"] <= args.threshold and report["repeatable"],
        **report,
        "build_s": build_s,
        "start_base_height_m": scenario["joint_q"][:, 2].tolist(),
        "config": asdict(cfg),
    }
    text = json.dumps(report, indent=2)
    print(text)
    if args.json:
        with open(args.json, "w") as f:
            f.write(text + "\n")
    return 0 if report["passed"] else 1


def _random_direction_main(args) -> int:
    """``--check --random-directions``: every parameter along a random direction, per scenario and horizon."""
    from decap_diff.robots import get_spec

    spec = get_spec(args.robot)
    unknown = [name for name in args.scenarios.split(",") if name not in SCENARIOS]
    if unknown:
        raise SystemExit(f"unknown scenarios {unknown}; valid: {', '.join(SCENARIOS)}")
    logging.basicConfig(level=logging.INFO, stream=sys.stderr, format="%(message)s")
    wrt = PARAMETERS + INPUTS + CONTACT_PARAMETERS
    rel_eps = 3e-2 if args.rel_eps is None else args.rel_eps
    runs, table = [], []
    for horizon in (float(h) for h in args.horizons.split(",")):
        if args.twin == "calibrated":
            from decap_diff.sim.sysid import calibrated_twin_cfg

            cfg = calibrated_twin_cfg(spec.name, horizon, world_count=args.worlds, dt=args.dt, device=args.device)
            cfg = dataclasses.replace(cfg, collide_every=args.collide_every)
        else:
            cfg = DiffCfg(device=args.device, world_count=args.worlds, steps=int(round(horizon / args.dt)),
                          dt=args.dt, solver=args.solver, collide_every=args.collide_every)
        rollout = DiffRollout(spec, cfg)
        for name in args.scenarios.split(","):
            scenario = SCENARIOS[name](rollout, seed=args.seed, settle_seconds=args.settle)
            start = time.perf_counter()
            check = random_direction_check(rollout, scenario, weights=args.weight, wrt=wrt, rel_eps=rel_eps,
                                           seed=args.seed, threshold=args.threshold)
            runs.append({"scenario": name, "horizon_s": horizon, "wall_s": time.perf_counter() - start, **check})
            for parameter, entry in check["params"].items():
                reference = entry["integral"]["loss_change"] / (2 * entry["integral"]["t"]) if (
                    entry["reference"] == "integral") else entry["fd_along"]
                table.append({"parameter": parameter, "scenario": name, "horizon_s": horizon,
                              "tape": entry["tape_along"], "fd": entry["fd_along"],
                              "fd_uncertainty": entry["fd_uncertainty"], "reference": entry["reference"],
                              "reference_value": reference, "rel_error": entry["rel_error"],
                              "reference_uncertainty": entry["reference_uncertainty"], "passed": entry["passed"]})
                log.info("%-5s %.2f s %-11s tape %+.4e fd %+.4e (±%.1f %%) %-8s error %.2f %% ± %.1f %% %s", name,
                         horizon, parameter, entry["tape_along"], entry["fd_along"], 100 * entry["fd_uncertainty"],
                         entry["reference"], 100 * entry["rel_error"], 100 * entry["reference_uncertainty"],
                         "ok" if entry["passed"] else "FAIL (reference too rough)" if entry[
                             "reference_uncertainty"] > args.threshold / 2 else "FAIL")
    report = {"robot": spec.name, "twin": args.twin, "config": asdict(rollout.cfg), "worlds": args.worlds,
              "dt": args.dt, "weight": args.weight, "rel_eps": rel_eps, "threshold": args.threshold,
              "passed": all(run["passed"] for run in runs), "table": table, "runs": runs}
    text = json.dumps(report, indent=2)
    print(text)
    if args.json:
        with open(args.json, "w") as f:
            f.write(text + "\n")
    return 0 if report["passed"] else 1


if __name__ == "__main__":
    # Run the package module's main, so its kernels (not a second copy under ``__main__``) are compiled and cached.
    from decap_diff.sim.diff import main as _main

    sys.exit(_main())
