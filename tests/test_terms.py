"""Reward and observation terms (decap_diff.sim.terms) on hand-built frames, expected values worked out by hand."""

from __future__ import annotations

import math

import pytest
import torch

from decap_diff.sim import terms
from decap_diff.sim.terms import Frame

W, J, F, P = 2, 3, 2, 4  # worlds, joints, feet, penalised links


def _frame(**values) -> Frame:
    """A frame of zeros (upright: gravity (0, 0, -1), identity quaternion) with ``values`` set per field."""

    def t(rows):
        return torch.tensor(rows, dtype=torch.float32)

    fields = {
        "base_pos_w": torch.zeros(W, 3),
        "base_quat_w": t([[0.0, 0.0, 0.0, 1.0]] * W),
        "base_lin_vel_b": torch.zeros(W, 3),
        "base_ang_vel_b": torch.zeros(W, 3),
        "projected_gravity_b": t([[0.0, 0.0, -1.0]] * W),
        "base_height": torch.zeros(W),
        "joint_pos": torch.zeros(W, J),
        "joint_pos_rel": torch.zeros(W, J),
        "joint_vel": torch.zeros(W, J),
        "joint_acc": torch.zeros(W, J),
        "joint_torque": torch.zeros(W, J),
        "action": torch.zeros(W, J),
        "last_action": torch.zeros(W, J),
        "foot_pos_b": torch.zeros(W, F, 3),
        "foot_height": torch.zeros(W, F),
        "foot_vel_w": torch.zeros(W, F, 3),
        "foot_contact": torch.zeros(W, F),
        "penalised_contact": torch.zeros(W, P),
        "commands": torch.zeros(W, 3),
        "ref_joint_pos": torch.zeros(W, J),
        "ref_base_height": torch.zeros(W),
        "ref_foot_pos_b": torch.zeros(W, F, 3),
        "ref_foot_height": torch.zeros(W, F),
        "foot_touchdown_air_time": torch.zeros(W, F),
        "foot_last_air_time": torch.zeros(W, F),
        "foot_last_stance_time": torch.zeros(W, F),
        "terminated": torch.zeros(W),
    }
    fields.update({name: t(value) for name, value in values.items()})
    return Frame(**fields, shaping=SHAPING)


# Targets of the shaping cases: base 0.28 m, swing 0.08 m, air time 0.5 s, dead band 0.1, soft limits ±1 rad.
SHAPING = terms.ShapingTargets(base_height=0.28, swing_height=0.08, air_time=0.5, command_deadband=0.1,
                               joint_soft_lower=torch.full((J,), -1.0), joint_soft_upper=torch.full((J,), 1.0))


# One case per reward term: (frame values, expected (W,)). World 1 is usually the "perfect" or zero case.
CASES = {
    # cmd (0.5, 0), v (0.3, 0.1): error (0.2, -0.1), 0.04 + 0.01 = 0.05, exp(-0.05 / 0.25) = exp(-0.2).
    # World 1 tracks exactly (v_z and ω are ignored): exp(0) = 1.
    "track_lin_vel_xy_exp": (
        {"commands": [[0.5, 0.0, 0.3], [-0.2, 0.4, 0.0]], "base_lin_vel_b": [[0.3, 0.1, 0.7], [-0.2, 0.4, -1.0]]},
        [math.exp(-0.2), 1.0],
    ),
    # ω_cmd 0.5, ω_z 0: 0.25 / 0.25 -> exp(-1). World 1: ω_cmd -0.5, ω_z -0.5 (ω_x, ω_y ignored) -> 1.
    "track_ang_vel_z_exp": (
        {"commands": [[0.0, 0.0, 0.5], [0.0, 0.0, -0.5]], "base_ang_vel_b": [[0.0, 0.0, 0.0], [2.0, 3.0, -0.5]]},
        [math.exp(-1.0), 1.0],
    ),
    # v_z 0.3 -> 0.09; v_z -2 -> 4 (v_x, v_y ignored).
    "lin_vel_z_l2": ({"base_lin_vel_b": [[5.0, 5.0, 0.3], [0.0, 0.0, -2.0]]}, [0.09, 4.0]),
    # ω (0.1, 0.2, ω_z 0.5 ignored) -> 0.01 + 0.04 = 0.05; (1, -1, 0) -> 2.
    "ang_vel_xy_l2": ({"base_ang_vel_b": [[0.1, 0.2, 0.5], [1.0, -1.0, 0.0]]}, [0.05, 2.0]),
    # gravity in the base frame (0.6, 0, -0.8) (tilted 36.9° about y) -> 0.36; upright (0, 0, -1) -> 0.
    "flat_orientation_l2": ({"projected_gravity_b": [[0.6, 0.0, -0.8], [0.0, 0.0, -1.0]]}, [0.36, 0.0]),
    # τ (3, -4, 0) -> 9 + 16 = 25; (1, 1, 1) -> 3.
    "joint_torques_l2": ({"joint_torque": [[3.0, -4.0, 0.0], [1.0, 1.0, 1.0]]}, [25.0, 3.0]),
    # q̈ (10, 0, 0), q̇ (1, 2, 0): 100 + 1 + 4 = 105; world 1: q̈ 0, q̇ (0, 0, -3) -> 9.
    "joint_motion_l2": (
        {"joint_acc": [[10.0, 0.0, 0.0], [0.0, 0.0, 0.0]], "joint_vel": [[1.0, 2.0, 0.0], [0.0, 0.0, -3.0]]},
        [105.0, 9.0],
    ),
    # a - a_prev = (0.5, 0, 0) -> 0.25; (1, 1, 0) - (1, -1, 0) = (0, 2, 0) -> 4.
    "action_rate_l2": (
        {"action": [[0.5, 0.0, 0.0], [1.0, 1.0, 0.0]], "last_action": [[0.0, 0.0, 0.0], [1.0, -1.0, 0.0]]},
        [0.25, 4.0],
    ),
    # three of four penalised links touching -> 3; none -> 0.
    "collisions_count": ({"penalised_contact": [[1.0, 0.0, 1.0, 1.0], [0.0, 0.0, 0.0, 0.0]]}, [3.0, 0.0]),
    # World 0: foot 0 in contact sliding at (0.3, 0.4) (v_z 5 ignored) -> 0.25; foot 1 moves but is in the air.
    # World 1: both in contact, (0, 0, 1) -> 0 and (0.1, 0, 0) -> 0.01.
    "feet_slip_l2": (
        {"foot_contact": [[1.0, 0.0], [1.0, 1.0]],
         "foot_vel_w": [[[0.3, 0.4, 5.0], [1.0, 1.0, 1.0]], [[0.0, 0.0, 1.0], [0.1, 0.0, 0.0]]]},
        [0.25, 0.01],
    ),
    # q - q̂ = (0.1, 0.2, 0): 0.05 -> exp(-10 * 0.05) = exp(-0.5); world 1 on the reference -> 1.
    "imitation_joint_pos_exp": (
        {"joint_pos": [[0.6, 0.9, -1.8], [0.0, 0.7, -1.4]], "ref_joint_pos": [[0.5, 0.7, -1.8], [0.0, 0.7, -1.4]]},
        [math.exp(-0.5), 1.0],
    ),
    # Foot errors (0.05, 0, 0) and (0, 0.05, 0): 0.0025 + 0.0025 = 0.005 -> exp(-40 * 0.005) = exp(-0.2).
    # World 1: one foot off by 0.1 in z -> 0.01 -> exp(-0.4).
    "imitation_foot_pos_exp": (
        {"foot_pos_b": [[[0.25, 0.1, -0.3], [0.2, -0.05, -0.3]], [[0.2, 0.1, -0.2], [0.2, -0.1, -0.3]]],
         "ref_foot_pos_b": [[[0.2, 0.1, -0.3], [0.2, -0.1, -0.3]], [[0.2, 0.1, -0.3], [0.2, -0.1, -0.3]]]},
        [math.exp(-0.2), math.exp(-0.4)],
    ),
    # Foot heights (0.12, 0.02) vs (0.02, 0.02): 0.01 -> exp(-0.4); world 1 on the reference -> 1.
    "imitation_foot_height_exp": (
        {"foot_height": [[0.12, 0.02], [0.05, 0.02]], "ref_foot_height": [[0.02, 0.02], [0.05, 0.02]]},
        [math.exp(-0.4), 1.0],
    ),
    # (0.3 - 0.25)² = 0.0025; (0.2 - 0.3)² = 0.01.
    "imitation_base_height_l2": ({"base_height": [0.3, 0.2], "ref_base_height": [0.25, 0.3]}, [0.0025, 0.01]),
    # target 0.28: (0.16 - 0.28)² = 0.0144 (the crouch this term exists for); 0.28 -> 0.
    "base_height_l2": ({"base_height": [0.16, 0.28]}, [0.0144, 0.0]),
    # World 0 moves (cmd (0.4, 0, 0)): foot 0 lands after 0.7 s in the air -> 0.7 - 0.5 = 0.2, foot 1 after 0.2 s
    # -> -0.3; sum -0.1. World 1 has the same touch-downs but a command inside the dead band (0.05, 0, 0.05:
    # norm 0.0707 < 0.1) -> 0.
    "feet_air_time": (
        {"commands": [[0.4, 0.0, 0.0], [0.05, 0.0, 0.05]], "foot_touchdown_air_time": [[0.7, 0.2], [0.7, 0.2]]},
        [-0.1, 0.0],
    ),
    # Two feet: unbiased variance (a - b)² / 2, durations clipped at 0.5 s. World 0 moves (cmd (0.4, 0, 0)): swings
    # 0.3 and 0.1 s -> 0.02; stances 0.9 (-> 0.5) and 0.3 s -> 0.02; sum 0.04 (a foot with short hops and long
    # stances). World 1: the same feet with a command in the dead band -> 0.
    "feet_air_time_variance": (
        {"commands": [[0.4, 0.0, 0.0], [0.05, 0.0, 0.05]], "foot_last_air_time": [[0.3, 0.1], [0.3, 0.1]],
         "foot_last_stance_time": [[0.9, 0.3], [0.9, 0.3]]},
        [0.04, 0.0],
    ),
    # World 0: foot 0 in the air at 0.03 m -> (0.03 - 0.08)² = 0.0025; foot 1 in contact (ignored). World 1: both
    # in the air at the target and 0.1 m above it -> 0 + 0.01.
    "feet_swing_height_l2": (
        {"foot_contact": [[0.0, 1.0], [0.0, 0.0]], "foot_height": [[0.03, 0.02], [0.08, 0.18]]},
        [0.0025, 0.01],
    ),
    # Target 0.08, tanh(2‖v_xy‖). World 0: foot 0 drags at 0.02 m, moving (0.3, 0.4) (‖v_xy‖ 0.5, v_z ignored) while
    # the sensor says contact -> 0.06² · tanh(1) = 0.0036 · 0.761594 = 0.00274174; foot 1 at rest -> 0. World 1: foot
    # 0 at the target -> 0; foot 1 at 0.18 m moving (1, 0) -> 0.01 · tanh(2) = 0.01 · 0.964028 = 0.00964028.
    "feet_clearance_l2": (
        {"foot_contact": [[1.0, 1.0], [0.0, 0.0]], "foot_height": [[0.02, 0.02], [0.08, 0.18]],
         "foot_vel_w": [[[0.3, 0.4, 5.0], [0.0, 0.0, 0.0]], [[1.0, 0.0, 0.0], [1.0, 0.0, 0.0]]]},
        [0.0036 * math.tanh(1.0), 0.01 * math.tanh(2.0)],
    ),
    # Soft limits ±1: q (1.2, -1.5, 0.3) -> 0.2 + 0.5 + 0 = 0.7; inside -> 0.
    "joint_pos_limits_l1": ({"joint_pos": [[1.2, -1.5, 0.3], [0.9, -0.9, 0.0]]}, [0.7, 0.0]),
    # World 0 is told to stand (zero command): |0.1| + |-0.2| + |0| = 0.3. World 1 is told to move (ω 0.5):
    # its deviation from the default pose is not penalised.
    "stand_still_l1": (
        {"commands": [[0.0, 0.0, 0.0], [0.0, 0.0, 0.5]], "joint_pos_rel": [[0.1, -0.2, 0.0], [0.5, 0.5, 0.5]]},
        [0.3, 0.0],
    ),
    # Two feet: world 0 stands on foot 1 alone (single stance) -> 1; world 1 on both -> 0.
    "feet_half_contact": ({"foot_contact": [[0.0, 1.0], [1.0, 1.0]]}, [1.0, 0.0]),
    # World 0 fell at this step -> 1; world 1 goes on (or ran out of time) -> 0.
    "is_terminated": ({"terminated": [1.0, 0.0]}, [1.0, 0.0]),
}


def test_feet_half_contact_counts_a_hexapod_tripod():
    # Six feet: three down (a tripod) -> 1; four down -> 0; all in the air -> 0.
    contact = torch.tensor([[1, 0, 0, 1, 1, 0], [1, 1, 0, 1, 1, 0], [0, 0, 0, 0, 0, 0]], dtype=torch.float32)
    frame = Frame(**{**{k: v for k, v in vars(_frame()).items() if k not in ("foot_contact", "shaping")},
                     "foot_contact": contact}, shaping=SHAPING)
    torch.testing.assert_close(terms.feet_half_contact(frame), torch.tensor([1.0, 0.0, 0.0]))


def test_every_reward_term_has_a_hand_computed_case():
    assert set(CASES) == set(terms.REWARD_TERMS)


@pytest.mark.parametrize("name", list(CASES))
def test_reward_term_hand_computed(name):
    values, expected = CASES[name]
    result = terms.REWARD_TERMS[name](_frame(**values))
    assert result.shape == (W,)
    torch.testing.assert_close(result, torch.tensor(expected, dtype=torch.float32), rtol=1e-5, atol=1e-6)


def test_imitation_terms_are_the_imitation_prefixed_ones():
    assert set(terms.IMITATION_TERMS) == {"imitation_joint_pos_exp", "imitation_foot_pos_exp",
                                          "imitation_foot_height_exp", "imitation_base_height_l2"}
    # the paper's reward-scale study scales the three exponential terms, not the base-height penalty
    assert set(terms.IMITATION_EXP_TERMS) == set(terms.IMITATION_TERMS) - {"imitation_base_height_l2"}


# --- quaternions (xyzw) ------------------------------------------------------------------------------------------

S = math.sqrt(0.5)  # sin 45° = cos 45°


def test_quat_rotate_inverse_90_degree_yaw():
    # Yawed +90°: the base x axis points along world +y, the base y axis along world -x. So world x is
    # (0, -1, 0) in the base frame, world y is (1, 0, 0), world z stays (0, 0, 1).
    q = torch.tensor([[0.0, 0.0, S, S]]).expand(3, 4)
    v = torch.eye(3)
    expected = torch.tensor([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    torch.testing.assert_close(terms.quat_rotate_inverse(q, v), expected, atol=1e-6, rtol=0)


def test_quat_rotate_inverse_90_degree_roll_projects_gravity():
    # Rolled +90° about x: base y points along world +z, so gravity (0, 0, -1) is (0, -1, 0) in the base frame.
    q = torch.tensor([[S, 0.0, 0.0, S]])
    g = torch.tensor([[0.0, 0.0, -1.0]])
    torch.testing.assert_close(terms.quat_rotate_inverse(q, g), torch.tensor([[0.0, -1.0, 0.0]]), atol=1e-6, rtol=0)


def test_quat_rotate_inverse_broadcasts_over_feet():
    # (W, F, 4) quaternions with (W, F, 3) vectors, as the env uses it for foot positions; identity in world 1.
    q = torch.tensor([[[0.0, 0.0, S, S]] * 2, [[0.0, 0.0, 0.0, 1.0]] * 2])
    v = torch.tensor([[[1.0, 0.0, 0.0], [0.0, 2.0, 0.5]], [[1.0, 2.0, 3.0], [-1.0, 0.0, 0.0]]])
    expected = torch.tensor([[[0.0, -1.0, 0.0], [2.0, 0.0, 0.5]], [[1.0, 2.0, 3.0], [-1.0, 0.0, 0.0]]])
    torch.testing.assert_close(terms.quat_rotate_inverse(q, v), expected, atol=1e-6, rtol=0)


def test_roll_pitch():
    # roll 0.3 about x, pitch 0.4 about y, yaw 1.0 only, upside down (180° about x: roll π), identity.
    q = torch.tensor([
        [math.sin(0.15), 0.0, 0.0, math.cos(0.15)],
        [0.0, math.sin(0.2), 0.0, math.cos(0.2)],
        [0.0, 0.0, math.sin(0.5), math.cos(0.5)],
        [1.0, 0.0, 0.0, 0.0],
        [0.0, 0.0, 0.0, 1.0],
    ])
    roll, pitch = terms.roll_pitch(q)
    torch.testing.assert_close(roll, torch.tensor([0.3, 0.0, 0.0, math.pi, 0.0]), atol=1e-6, rtol=0)
    torch.testing.assert_close(pitch, torch.tensor([0.0, 0.4, 0.0, 0.0, 0.0]), atol=1e-6, rtol=0)


# --- observations and name checks ---------------------------------------------------------------------------------


def test_observation_dims_for_go1():
    # 12 joints, 4 feet: gravity 3 + commands 3 + joint pos 12 + joint vel 12 + last action 12 = 42 (the paper's);
    # the critic adds base lin vel 3, base ang vel 3, base height 1, foot contact 4 = 53.
    def dim(names):
        return sum(terms.OBS_TERMS[n].dim(12, 4) for n in names)

    assert dim(terms.POLICY_OBS) == 42
    assert dim(terms.CRITIC_OBS) == 53


def test_observation_terms_read_their_frame_fields():
    f = _frame(commands=[[0.5, -0.2, 0.1], [0.0, 0.0, 0.0]], joint_pos_rel=[[0.1, 0.2, 0.3], [0.0, 0.0, 0.0]],
               base_height=[0.3, 0.25])
    torch.testing.assert_close(terms.OBS_TERMS["commands"].fn(f), f.commands)
    assert terms.OBS_TERMS["commands"].scale == (2.0, 2.0, 0.25)
    torch.testing.assert_close(terms.OBS_TERMS["joint_pos_rel"].fn(f), f.joint_pos_rel)
    assert terms.OBS_TERMS["base_height"].fn(f).shape == (W, 1)


def test_unknown_reward_name_lists_valid_ones():
    terms.check_reward_names(["track_lin_vel_xy_exp", "feet_slip_l2"])
    with pytest.raises(ValueError, match="unknown reward term") as err:
        terms.check_reward_names(["track_lin_vel_xy_exp", "feet_contact_forces"])
    message = str(err.value)
    assert "feet_contact_forces" in message
    assert all(name in message for name in terms.REWARD_TERMS)


def test_unknown_observation_name_lists_valid_ones():
    terms.check_obs_names(terms.CRITIC_OBS)
    with pytest.raises(ValueError, match="unknown observation term") as err:
        terms.check_obs_names(["commands", "height_scan"])
    message = str(err.value)
    assert "height_scan" in message
    assert all(name in message for name in terms.OBS_TERMS)
