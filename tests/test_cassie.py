"""Cassie (``cassie_decap``): figures, kinematics against hand-derived numbers, and the environment on it.

The generic twin checks (Newton/Drake load, mass matrix, COM, feet, PD stand) run for every robot in
``test_robots.py``; these are the Cassie-specific ones.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from decap_diff.robots import get_spec
from decap_diff.robots.spec import link_poses, standing_height, whole_body_com


@pytest.fixture(scope="module")
def spec():
    return get_spec("cassie_decap")


def _rx(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def _ry(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def _rz(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def _left_foot_by_hand(roll, yaw, pitch, knee, ankle, toe) -> np.ndarray:
    """Left sole centre in the pelvis frame, written out from menagerie's cassie.xml without the spec's helpers.

    Hip roll turns about pelvis x at (0.021, 0.135, 0); the yaw joint sits 0.07 m behind it (menagerie's (0, 0,
    -0.07) in the roll frame, whose z is pelvis x) and turns about pelvis z; the pitch joint sits 0.09 m below and
    turns about pelvis -y. Below it the leg is planar in the hip-pitch frame (x down the leg, y forward, z = pelvis
    -y): knee at (0.12, 0, 0.0045); tarsus at knee-to-shin (0.06068, 0.04741) + shin (0.43476, 0.02); toe at
    (0.408, -0.04); sole centre at the midpoint of the foot capsule (-0.052821, 0.092622) .. (0.069746, -0.010224).
    """
    hip_pitch_frame = np.array([[0, 1, 0], [0, 0, -1], [-1, 0, 0]])  # columns: x down, y forward, z = -y
    sole = np.array([(-0.052821 + 0.069746) / 2, (0.092622 - 0.010224) / 2, 0.0])
    planar = np.array([0.12, 0.0, 0.0045]) + _rz(knee) @ (
        np.array([0.06068 + 0.43476, 0.04741 + 0.02, 0.0]) + _rz(ankle) @ (
            np.array([0.408, -0.04, 0.0]) + _rz(toe) @ sole))
    return np.array([0.021, 0.135, 0.0]) + _rx(roll) @ (
        np.array([-0.07, 0.0, 0.0]) + _rz(yaw) @ (np.array([0.0, 0.0, -0.09]) + _ry(-pitch) @ hip_pitch_frame @ planar))


def _both_legs(values: dict[str, float]) -> dict[str, float]:
    """Joint angles for both legs from left-leg values (the right leg's abduction and rotation mirrored)."""
    q = {}
    for side, sign in (("left", 1), ("right", -1)):
        for part, v in values.items():
            q[f"{side}_{part}_joint"] = sign * v if part in ("hip_abduction", "hip_rotation") else v
    return q


def test_figures(spec):
    # Menagerie's total (10.33 pelvis + 2 x 11.491 leg bodies): every body kept, passive ones merged.
    assert spec.total_mass == pytest.approx(33.312, abs=1e-9)
    assert spec.dof_count == 12 and spec.feet == ("left_foot", "right_foot")
    efforts = [j.effort for j in spec.actuated_joints]
    assert efforts == pytest.approx([112.5, 112.5, 195, 195, 195, 45] * 2)
    armature = [j.armature for j in spec.actuated_joints]
    assert armature == pytest.approx([0.038125, 0.038125, 0.09344, 0.09344, 0.09344, 0.01225] * 2)
    velocity = [j.velocity for j in spec.actuated_joints]
    assert velocity == pytest.approx([12.147, 12.147, 8.508, 8.508, 8.508, 11.519] * 2, abs=1e-3)
    assert spec.per_joint(spec.kp) == pytest.approx([100, 100, 200, 200, 200, 40] * 2)
    assert spec.per_joint(spec.kd) == pytest.approx([3, 3, 6, 6, 6, 1] * 2)
    right_abduction = next(j for j in spec.joints if j.name == "right_hip_abduction_joint")
    assert (right_abduction.lower, right_abduction.upper) == (-0.3927, 0.2618)  # DecAP URDF, mirrored


def test_foot_at_default_pose_matches_hand_kinematics(spec):
    poses = link_poses(spec, spec.default_joint_pos)
    left = _left_foot_by_hand(0.1, 0.0, 1.0, -1.8, 1.57, -1.57)
    np.testing.assert_allclose(poses["left_foot"][1], left, atol=1e-12)
    # The numbers: the sole centre 2 cm in front of the pelvis origin, 0.22 m to the side, 0.9005 m below.
    np.testing.assert_allclose(left, [0.0215, 0.2208, -0.9005], atol=1e-4)
    np.testing.assert_allclose(poses["right_foot"][1], left * [1, -1, 1], atol=1e-12)
    assert standing_height(spec) == pytest.approx(0.9005 + 0.02, abs=1e-4)  # + foot radius 0.02
    # The soles tilt 4.1° in DecAP's pose, so their lower ends touch first, 5.8 mm lower; the spawn clears both.
    rot, _ = poses["left_foot"]
    assert math.degrees(math.asin(abs(rot[2, 0]))) == pytest.approx(4.14, abs=0.01)
    assert spec.spawn_height - (standing_height(spec) + 0.08 * abs(rot[2, 0])) > 0.01


def test_random_poses_match_hand_kinematics(spec):
    rng = np.random.default_rng(0)
    names = ("hip_abduction", "hip_rotation", "hip_flexion", "knee", "ankle", "toe")
    joints = {j.name: j for j in spec.actuated_joints}
    for _ in range(10):
        left = {n: rng.uniform(joints[f"left_{n}_joint"].lower, joints[f"left_{n}_joint"].upper) for n in names}
        poses = link_poses(spec, _both_legs(left))
        hand = _left_foot_by_hand(*(left[n] for n in names))
        np.testing.assert_allclose(poses["left_foot"][1], hand, atol=1e-12)
        # The right leg mirrors the left at mirrored angles, every link and its COM.
        for link in spec.links[1:]:
            if link.name.startswith("left_"):
                mirror = "right_" + link.name[len("left_"):]
                np.testing.assert_allclose(poses[mirror][1], poses[link.name][1] * [1, -1, 1], atol=1e-12)
        com = whole_body_com(spec, _both_legs(left))
        pelvis_only = spec.link("pelvis").inertial
        legs_y = com[1] * spec.total_mass - pelvis_only.mass * pelvis_only.com[1]
        assert abs(legs_y) < 1e-9  # the legs' COM is on the sagittal plane


def test_home_keyframe_stands_at_menagerie_height(spec):
    """Menagerie's ``home`` keyframe (qpos of cassie.xml): the soles lie flat, 1.0063 m below the pelvis, against the
    keyframe's pelvis height 1.0059 m (settled onto its soft contacts). Checks frames, offsets and the sole together."""
    home = {"hip_abduction": 0.00449956, "hip_rotation": 0.0, "hip_flexion": 0.497301, "knee": -1.1997,
            "ankle": 1.42671, "toe": -1.59681}
    poses = link_poses(spec, _both_legs(home))
    for foot in spec.feet:
        rot, pos = poses[foot]
        assert abs(rot[2, 0]) < 1e-3  # sole axis horizontal (0.01°)
        assert pos[0] == pytest.approx(0.0, abs=1e-4)  # right under the hip joints
        assert -pos[2] + spec.foot_radius == pytest.approx(1.0059, abs=1e-3)


@pytest.fixture(scope="module")
def cassie_env():
    import warp as wp

    from decap_diff.sim.env import CommandCfg, EnvCfg, LeggedEnv
    from decap_diff.sim.model import SimCfg

    wp.config.log_level = wp.LOG_WARNING
    cfg = EnvCfg(robot="cassie_decap", action_mode="position", position_action_scale=0.5,
                 commands=CommandCfg(lin_vel_y=(-0.3, 0.3)))
    return LeggedEnv(cfg, SimCfg(device="cpu", world_count=2), seed=0)


def test_env_reset_and_zero_steps(cassie_env):
    import torch

    env = cassie_env
    assert env.num_actions == 12
    obs = env.get_observations()
    assert obs["policy"].shape == (2, 3 + 3 + 12 + 12 + 12)
    for _ in range(20):
        obs, rewards, dones, extras = env.step(torch.zeros(2, 12))
        assert obs["policy"].shape == (2, 42)
        assert rewards.shape == (2,) and dones.shape == (2,)
        assert torch.isfinite(obs["policy"]).all() and torch.isfinite(obs["critic"]).all()
        assert torch.isfinite(rewards).all()
        assert torch.isfinite(env.joint_q).all() and torch.isfinite(env.joint_qd).all()
    assert env.frame.foot_pos_b.shape == (2, 2, 3)
    np.testing.assert_array_equal(env.joint_groups(6), [0, 1, 2, 3, 4, 5] * 2)
    assert int(env.nonfinite_count) == 0
