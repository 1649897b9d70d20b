"""Observation and reward terms: small pure functions of one step's :class:`Frame`, composed by name.

Rewards follow the paper's Table I (task and shaping) and Table II (imitation); where the paper and the original
code differ, the original code's constants are used (``shared/reference/decap_method.md``) and the docstring says
so. Position-stage shaping against a crouched shuffle (base height, feet air time, swing height, soft joint limits,
stand still; legged_gym's set, their targets in :class:`ShapingTargets`; for a biped also half the feet in contact
and a termination penalty, the DecAP authors' Cassie terms) is not in the paper's tables. Every reward
returns shape ``(world_count,)``; the environment multiplies by weight x control dt.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch

from decap_diff.deploy import terms as deploy_terms

Tensor = torch.Tensor


@dataclass(frozen=True)
class ShapingTargets:
    """Targets of the shaping terms, resolved for one robot (``EnvCfg.shaping`` + the robot spec).

    Attributes:
        base_height: Base height the body should hold [m] (the spec's nominal height by default).
        swing_height: Foot-centre height above the ground a foot in the air should reach [m].
        air_time: Swing duration from which a touch-down earns reward [s] (shorter swings are penalised).
        command_deadband: Commands with ‖(v_x, v_y, ω_z)‖ below this mean "stand still" [m/s, rad/s mixed].
        joint_soft_lower: Soft lower joint limits [rad], shape (J,).
        joint_soft_upper: Soft upper joint limits [rad], shape (J,).
    """

    base_height: float
    swing_height: float
    air_time: float
    command_deadband: float
    joint_soft_lower: Tensor
    joint_soft_upper: Tensor


@dataclass
class Frame:
    """Everything the terms read at one policy step (torch tensors on the simulation device).

    Shapes use W worlds, J actuated joints, F feet, B bodies per world. Vectors ``*_b`` are in the base frame,
    ``*_w`` in the world frame.
    """

    base_pos_w: Tensor  # (W, 3) [m]
    base_quat_w: Tensor  # (W, 4) xyzw
    base_lin_vel_b: Tensor  # (W, 3) [m/s]
    base_ang_vel_b: Tensor  # (W, 3) [rad/s]
    projected_gravity_b: Tensor  # (W, 3) unit gravity direction in the base frame
    base_height: Tensor  # (W,) above the ground under the base [m]
    joint_pos: Tensor  # (W, J) [rad]
    joint_pos_rel: Tensor  # (W, J) q - q_default [rad]
    joint_vel: Tensor  # (W, J) [rad/s]
    joint_acc: Tensor  # (W, J) [rad/s²], finite difference over one policy step
    joint_torque: Tensor  # (W, J) applied at the last substep [N·m]
    action: Tensor  # (W, J) raw policy output
    last_action: Tensor  # (W, J) raw policy output of the previous step
    foot_pos_b: Tensor  # (W, F, 3) relative to the base, base frame [m]
    foot_height: Tensor  # (W, F) foot-centre height above the ground under it [m]
    foot_vel_w: Tensor  # (W, F, 3) [m/s]
    foot_contact: Tensor  # (W, F) 1 when touching the ground
    penalised_contact: Tensor  # (W, P) 1 per penalised link touching the ground
    commands: Tensor  # (W, 3) v_x, v_y [m/s], ω_z [rad/s]
    ref_joint_pos: Tensor | None = None  # (W, J) reference q̂ [rad]
    ref_base_height: Tensor | None = None  # (W,) ĥ [m]
    ref_foot_pos_b: Tensor | None = None  # (W, F, 3) r̂ᵉ [m]
    ref_foot_height: Tensor | None = None  # (W, F) r̂ᶻ [m]
    foot_touchdown_air_time: Tensor | None = None  # (W, F) [s] air time of a swing ending at this step, else 0
    foot_last_air_time: Tensor | None = None  # (W, F) [s] duration of each foot's last complete swing
    foot_last_stance_time: Tensor | None = None  # (W, F) [s] duration of each foot's last complete stance
    terminated: Tensor | None = None  # (W,) 1 where the episode ends at this step by a failure (not the time limit)
    shaping: ShapingTargets | None = None


# --- observations ------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ObsTermSpec:
    """An observation term of the env: how to read it from a frame, its size, and its scale (a float or one per
    element); size and scale come from the deployment table (:data:`decap_diff.deploy.terms.OBS_TERMS`)."""

    fn: Callable[[Frame], Tensor]
    dim: Callable[[int, int], int]  # (joint_count, foot_count) -> dim
    scale: float | tuple[float, ...] = 1.0


OBS_READERS: dict[str, Callable[[Frame], Tensor]] = {
    "projected_gravity": lambda f: f.projected_gravity_b,
    "commands": lambda f: f.commands,
    "joint_pos_rel": lambda f: f.joint_pos_rel,
    "joint_vel": lambda f: f.joint_vel,
    "last_action": lambda f: f.action,  # the action just applied = a_{t-1} for t+1
    "base_lin_vel": lambda f: f.base_lin_vel_b,
    "base_ang_vel": lambda f: f.base_ang_vel_b,
    "base_height": lambda f: f.base_height[:, None],
    "foot_contact": lambda f: f.foot_contact,
}
"""How each term of the deployment table is read from a :class:`Frame`."""

OBS_TERMS: dict[str, ObsTermSpec] = {
    name: ObsTermSpec(OBS_READERS[name], term.dim, term.scale) for name, term in deploy_terms.OBS_TERMS.items()
}

POLICY_OBS = ("projected_gravity", "commands", "joint_pos_rel", "joint_vel", "last_action")  # the paper's 42 (Go1)
CRITIC_OBS = POLICY_OBS + ("base_lin_vel", "base_ang_vel", "base_height", "foot_contact")

check_obs_names = deploy_terms.check_obs_names


# --- rewards -----------------------------------------------------------------------------------------------------

TRACKING_SIGMA = 0.25  # paper Table I: φ(x) = exp(-‖x‖²/σ), σ = 0.25


def track_lin_vel_xy_exp(f: Frame) -> Tensor:
    """φ(v_cmd − v) on the base-frame xy velocity."""
    return torch.exp(-torch.sum((f.commands[:, :2] - f.base_lin_vel_b[:, :2]) ** 2, dim=1) / TRACKING_SIGMA)


def track_ang_vel_z_exp(f: Frame) -> Tensor:
    """φ(ω_cmd − ω_z) on the base yaw rate."""
    return torch.exp(-((f.commands[:, 2] - f.base_ang_vel_b[:, 2]) ** 2) / TRACKING_SIGMA)


def lin_vel_z_l2(f: Frame) -> Tensor:
    """v_z² of the base (penalty: negative weight)."""
    return f.base_lin_vel_b[:, 2] ** 2


def ang_vel_xy_l2(f: Frame) -> Tensor:
    """‖ω_xy‖² of the base (penalty)."""
    return torch.sum(f.base_ang_vel_b[:, :2] ** 2, dim=1)


def flat_orientation_l2(f: Frame) -> Tensor:
    """roll² + pitch², as the squared xy of projected gravity (penalty)."""
    return torch.sum(f.projected_gravity_b[:, :2] ** 2, dim=1)


def joint_torques_l2(f: Frame) -> Tensor:
    """‖τ‖² (penalty)."""
    return torch.sum(f.joint_torque**2, dim=1)


def joint_motion_l2(f: Frame) -> Tensor:
    """‖q̈‖² + ‖q̇‖² (penalty)."""
    return torch.sum(f.joint_acc**2, dim=1) + torch.sum(f.joint_vel**2, dim=1)


def action_rate_l2(f: Frame) -> Tensor:
    """‖a_t − a_{t−1}‖² (penalty; legged_gym squares it)."""
    return torch.sum((f.action - f.last_action) ** 2, dim=1)


def collisions_count(f: Frame) -> Tensor:
    """Number of penalised links touching the ground (penalty)."""
    return torch.sum(f.penalised_contact, dim=1)


def feet_slip_l2(f: Frame) -> Tensor:
    """Σ over feet in contact of ‖v_foot,xy‖² (penalty; the original code's contact-filtered squared speed)."""
    return torch.sum(f.foot_contact * torch.sum(f.foot_vel_w[:, :, :2] ** 2, dim=2), dim=1)


def imitation_joint_pos_exp(f: Frame) -> Tensor:
    """exp(−10·Σ(q − q̂)²): the original code's constant (paper: σ = 0.1)."""
    return torch.exp(-10.0 * torch.sum((f.joint_pos - f.ref_joint_pos) ** 2, dim=1))


def imitation_foot_pos_exp(f: Frame) -> Tensor:
    """exp(−40·Σ‖rᵉ − r̂ᵉ‖²) on body-frame foot positions (original code's constant)."""
    return torch.exp(-40.0 * torch.sum((f.foot_pos_b - f.ref_foot_pos_b) ** 2, dim=(1, 2)))


def imitation_foot_height_exp(f: Frame) -> Tensor:
    """exp(−40·Σ(rᶻ − r̂ᶻ)²) on world-frame foot heights (original code's constant)."""
    return torch.exp(-40.0 * torch.sum((f.foot_height - f.ref_foot_height) ** 2, dim=1))


def imitation_base_height_l2(f: Frame) -> Tensor:
    """(h − ĥ)² (penalty; the original code squares it, the paper writes |ĥ − h|)."""
    return (f.base_height - f.ref_base_height) ** 2


def base_height_l2(f: Frame) -> Tensor:
    """(h − h_target)² toward the robot's nominal base height (penalty; legged_gym's ``base_height``)."""
    return (f.base_height - f.shaping.base_height) ** 2


def _moving_command(f: Frame) -> Tensor:
    """1 where the command asks to move (‖command‖ at or above the dead band), else 0; shape (W,)."""
    return (torch.linalg.vector_norm(f.commands, dim=1) >= f.shaping.command_deadband).float()


def feet_air_time(f: Frame) -> Tensor:
    """Σ over feet touching down at this step of (air time − target), only while the command asks to move.

    Rewards swings longer than ``shaping.air_time`` and penalises shorter ones (legged_gym's ``feet_air_time``):
    a shuffle of short, low steps earns less than a gait that lifts its feet.
    """
    touchdown = (f.foot_touchdown_air_time > 0).float()
    return torch.sum((f.foot_touchdown_air_time - f.shaping.air_time) * touchdown, dim=1) * _moving_command(f)


GAIT_TIME_CLIP_S = 0.5
"""Swing and stance durations above this count as this in :func:`feet_air_time_variance` [s] (Isaac Lab's Spot)."""


def feet_air_time_variance(f: Frame) -> Tensor:
    """Variance over the feet of their last swing's duration plus that of their last stance's, each clipped at
    :data:`GAIT_TIME_CLIP_S`, while the command asks to move (penalty).

    Isaac Lab's Spot ``air_time_variance_penalty`` (unbiased variance, as ``torch.var``), gated by the command like
    :func:`feet_air_time` (a standing robot's last swings are stale): every foot should swing and stand as long as
    the others, so a foot that drags (short hops, long stances) pays where the others step properly.
    """
    air = torch.clamp(f.foot_last_air_time, max=GAIT_TIME_CLIP_S)
    stance = torch.clamp(f.foot_last_stance_time, max=GAIT_TIME_CLIP_S)
    return (torch.var(air, dim=1) + torch.var(stance, dim=1)) * _moving_command(f)


def feet_swing_height_l2(f: Frame) -> Tensor:
    """Σ over feet in the air of (foot-centre height − swing target)² (penalty; unitree_rl_gym's
    ``feet_swing_height``)."""
    return torch.sum((1.0 - f.foot_contact) * (f.foot_height - f.shaping.swing_height) ** 2, dim=1)


FOOT_SPEED_GAIN = 2.0
"""Gain inside ``tanh`` of :func:`feet_clearance_l2` [s/m]: a foot-speed factor of 0.76 at 0.5 m/s, 0.96 at 1 m/s."""


def feet_clearance_l2(f: Frame) -> Tensor:
    """Σ over feet of (foot-centre height − swing target)² · tanh(2‖v_foot,xy‖) (penalty), contact or not.

    After Isaac Lab's Spot ``foot_clearance_reward`` (squared height error times tanh of the foot's horizontal
    speed), as a penalty. A foot that moves over the ground below the swing height pays whether the contact sensor
    calls it a swing or not, so a foot that drags (it slides forward in "contact" and lifts a few millimetres) is
    penalised where :func:`feet_swing_height_l2` (swing feet only) and :func:`feet_air_time` (touch-downs only) are
    silent; a foot at rest in stance costs nothing.
    """
    speed = torch.linalg.vector_norm(f.foot_vel_w[:, :, :2], dim=2)
    return torch.sum((f.foot_height - f.shaping.swing_height) ** 2 * torch.tanh(FOOT_SPEED_GAIN * speed), dim=1)


def joint_pos_limits_l1(f: Frame) -> Tensor:
    """Σ of how far joints are past their soft limits [rad] (penalty; legged_gym's ``dof_pos_limits``)."""
    below = torch.clamp(f.shaping.joint_soft_lower - f.joint_pos, min=0.0)
    above = torch.clamp(f.joint_pos - f.shaping.joint_soft_upper, min=0.0)
    return torch.sum(below + above, dim=1)


def stand_still_l1(f: Frame) -> Tensor:
    """Σ|q − q_default| while the command is inside the dead band (penalty; legged_gym's ``stand_still``)."""
    return torch.sum(torch.abs(f.joint_pos_rel), dim=1) * (1.0 - _moving_command(f))


def feet_half_contact(f: Frame) -> Tensor:
    """1 where exactly half the feet touch the ground, else 0: a biped's single stance, a hexapod's tripod.

    The DecAP authors' ``no_fly`` (``cassie.py``: one of two feet; ``yuna.py``: three of six), after legged_gym's
    Cassie: it pays for stepping with one foot at a time instead of hopping or shuffling on both.
    """
    return (torch.sum(f.foot_contact, dim=1) * 2 == f.foot_contact.shape[1]).float()


def is_terminated(f: Frame) -> Tensor:
    """1 where the episode ends at this step by a failure, not the time limit (penalty; legged_gym's
    ``termination``): without it a policy whose per-step reward is negative earns more by falling early."""
    return f.terminated


REWARD_TERMS: dict[str, Callable[[Frame], Tensor]] = {
    fn.__name__: fn
    for fn in (
        track_lin_vel_xy_exp,
        track_ang_vel_z_exp,
        lin_vel_z_l2,
        ang_vel_xy_l2,
        flat_orientation_l2,
        joint_torques_l2,
        joint_motion_l2,
        action_rate_l2,
        collisions_count,
        feet_slip_l2,
        imitation_joint_pos_exp,
        imitation_foot_pos_exp,
        imitation_foot_height_exp,
        imitation_base_height_l2,
        base_height_l2,
        feet_air_time,
        feet_air_time_variance,
        feet_swing_height_l2,
        feet_clearance_l2,
        joint_pos_limits_l1,
        stand_still_l1,
        feet_half_contact,
        is_terminated,
    )
}

IMITATION_TERMS = tuple(n for n in REWARD_TERMS if n.startswith("imitation_"))
IMITATION_EXP_TERMS = tuple(n for n in IMITATION_TERMS if n.endswith("_exp"))
"""The three exponential imitation terms: what the paper's reward-scale study (``EnvCfg.imitation_scale``) scales."""
SHAPING_TERMS = ("base_height_l2", "feet_air_time", "feet_air_time_variance", "feet_swing_height_l2",
                 "feet_clearance_l2", "joint_pos_limits_l1", "stand_still_l1")
"""Terms that read :attr:`Frame.shaping` (the env fills it)."""


def check_reward_names(names) -> None:
    """Raise ``ValueError`` naming unknown reward terms."""
    unknown = [n for n in names if n not in REWARD_TERMS]
    if unknown:
        raise ValueError(f"unknown reward term(s) {unknown}; valid: {', '.join(REWARD_TERMS)}")


# --- quaternion helpers (xyzw, as Newton stores them) -------------------------------------------------------------


def quat_rotate_inverse(q: Tensor, v: Tensor) -> Tensor:
    """Rotate world vectors ``v`` (..., 3) into the frame of unit quaternions ``q`` (..., 4) xyzw."""
    xyz, w = q[..., :3], q[..., 3:4]
    t = 2.0 * torch.cross(xyz.expand_as(v), v, dim=-1)
    return v - w * t + torch.cross(xyz.expand_as(v), t, dim=-1)


def roll_pitch(q: Tensor) -> tuple[Tensor, Tensor]:
    """Roll and pitch [rad] of unit quaternions (W, 4) xyzw (intrinsic z-y-x convention)."""
    x, y, z, w = q.unbind(-1)
    roll = torch.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = torch.asin(torch.clamp(2 * (w * y - z * x), -1.0, 1.0))
    return roll, pitch
