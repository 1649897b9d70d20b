"""HEBI Daisy hexapods (``daisy``, ``daisy_decap``): figures, kinematics against hand-derived numbers, the env on them.

The generic twin checks (Newton/Drake load, mass matrix, COM, feet, PD stand) run for every robot in
``test_robots.py``; these are the hexapod-specific ones. Hand numbers come from robots.md §5.3.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from decap_diff.robots import get_spec
from decap_diff.robots.spec import link_poses, standing_height

HEXAPODS = ("daisy", "daisy_decap")
# (leg, mount yaw [deg], mount radius [m], left +1 / right -1): HEBI Daisy.hrdf / hex_config.xml, the same in Yuna.
MOUNTS = (("L1", 30, 0.2375, 1), ("L2", -30, 0.2375, -1), ("L3", 90, 0.1875, 1), ("L4", -90, 0.1875, -1),
          ("L5", 150, 0.2375, 1), ("L6", -150, 0.2375, -1))
# Base (yaw) joint height above the mount plane [m]: X8 output 0.0451 above its input (hebi-py); Yuna's 0.03105.
YAW_HEIGHT = {"daisy": 0.0451, "daisy_decap": 0.03105}


def _rz(deg: float) -> np.ndarray:
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def _foot_in_leg_frame(name: str, elbow_down: bool) -> np.ndarray:
    """A left foot in its leg's mount frame (x outward, z up), written out from the figures without the spec.

    daisy (HEBI): the shoulder axis sits 0.055 (bracket) above the X8-9 output, which is 0.0451 above the mount, and
    0.0225 - 0.0451 = +0.0226 to the side (bracket output y -0.0225, then the X8-16 output 0.0451 along the rolled
    z); the elbow is 0.325 out and 0.0451 back along the shoulder axis; the foot is 0.325 further and 0.04 back
    (the second link's 0.02·(1 + cos 0) offset). At q = 0 that is (0.65, -0.0625, 0.1001), hebi-py's figure.
    With the elbow at -π/2 the second link points down: (0.325, -0.0625, 0.1001 - 0.325).
    daisy_decap (Yuna URDF): shoulder at (0, 0.00855, 0.055) above the 0.03105 yaw joint, elbow 0.3195 out and
    0.03105 back, foot 0.31 along the lower link and 0.02 back.
    """
    if name == "daisy":
        shoulder_z, side, upper, lower = 0.0451 + 0.055, -0.0225 + 0.0451 - 0.0451 - 0.04, 0.325, 0.325
    else:
        shoulder_z, side, upper, lower = 0.03105 + 0.055, 0.00855 - 0.03105 - 0.02, 0.3195, 0.31
    if elbow_down:
        return np.array([upper, side, shoulder_z - lower])
    return np.array([upper + lower, side, shoulder_z])


@pytest.mark.parametrize("name", HEXAPODS)
def test_leg_mounts(name):
    poses = link_poses(get_spec(name))
    for leg, yaw, radius, _ in MOUNTS:
        rot, pos = poses[f"{leg}_coxa"]
        expected = [radius * math.cos(math.radians(yaw)), radius * math.sin(math.radians(yaw)), YAW_HEIGHT[name]]
        np.testing.assert_allclose(pos, expected, atol=1e-12, err_msg=leg)
        np.testing.assert_allclose(rot[:, 2], [0, 0, 1], atol=1e-12)  # every base joint turns about the vertical


@pytest.mark.parametrize("name", HEXAPODS)
@pytest.mark.parametrize("elbow_down", [False, True], ids=["q0", "default"])
def test_feet_match_hand_kinematics(name, elbow_down):
    """Every foot at q = 0 and at the default pose (elbows ∓π/2): the left-leg hand figure, turned to the mount; the
    right legs are the mirror images (y negated in the leg frame)."""
    spec = get_spec(name)
    poses = link_poses(spec, spec.default_joint_pos if elbow_down else {})
    left = _foot_in_leg_frame(name, elbow_down)
    for leg, yaw, radius, side in MOUNTS:
        mount = radius * np.array([math.cos(math.radians(yaw)), math.sin(math.radians(yaw)), 0.0])
        expected = mount + _rz(yaw) @ (left * [1, side, 1])
        np.testing.assert_allclose(poses[f"{leg}_foot"][1], expected, atol=1e-12, err_msg=leg)


def test_daisy_hand_figures_are_hebis():
    # hebi-py's leg FK (robots.md §5.3, rounded to 0.1 mm / 1 mm): q = 0 and elbow -π/2.
    np.testing.assert_allclose(_foot_in_leg_frame("daisy", False), [0.65, -0.0625, 0.1001], atol=1e-4)
    np.testing.assert_allclose(_foot_in_leg_frame("daisy", True), [0.325, -0.0625, -0.225], atol=1e-3)
    # Yuna at its rest pose: feet 0.224 m below the base origin on a 0.51-0.56 m radius.
    spec = get_spec("daisy_decap")
    feet = np.array([p for n, (_, p) in link_poses(spec, spec.default_joint_pos).items() if n in spec.feet])
    np.testing.assert_allclose(feet[:, 2], -0.22395, atol=1e-12)
    radii = np.hypot(feet[:, 0], feet[:, 1])
    assert 0.505 < radii.min() < 0.51 and 0.555 < radii.max() < 0.56
    # HEBI's stance radius 0.55 m (hex_config.xml) is the mean of Daisy's: 4 corner feet at 0.566, 2 middle at 0.516.
    spec = get_spec("daisy")
    feet = np.array([p for n, (_, p) in link_poses(spec, spec.default_joint_pos).items() if n in spec.feet])
    assert np.hypot(feet[:, 0], feet[:, 1]).mean() == pytest.approx(0.55, abs=0.001)


def test_daisy_figures():
    spec = get_spec("daisy")
    # Chassis 5.0 kg (HRDF) + 6 legs of 2.333 kg (hebi-py: X8-9 0.48 + bracket 0.215 + X8-16 0.5 + link 0.329 +
    # X8-9 0.48 + link 0.329) + 6 feet of 0.06 kg.
    assert spec.total_mass == pytest.approx(5.0 + 6 * (2.333 + 0.06), abs=1e-9)
    assert spec.dof_count == 18 and len(spec.feet) == 6
    assert [j.effort for j in spec.actuated_joints] == [20.0, 38.0, 20.0] * 6  # X8-9 / X8-16 / X8-9 peak N·m
    assert [j.velocity for j in spec.actuated_joints] == pytest.approx([3.142, 1.571, 3.142] * 6)
    assert standing_height(spec) == pytest.approx(0.2249 + 0.025, abs=1e-12)  # feet below the chassis + radius


def test_daisy_decap_figures():
    spec = get_spec("daisy_decap")
    # Yuna URDF: base 1.8476 + D435 camera 0.564 + 6 legs x (base motor 1.2804 + shoulder 1.4679 + elbow 1.58985 +
    # last link 0.229433 + foot 0.06) = 30.18 kg, the URDF's "30.2 kg".
    leg = 1.2804 + 1.4679 + 1.58985 + 0.229433 + 0.06
    assert spec.total_mass == pytest.approx(1.8476 + 0.564 + 6 * leg, abs=1e-9)
    assert spec.total_mass == pytest.approx(30.2, abs=0.05)
    assert {j.effort for j in spec.actuated_joints} == {60.0}
    assert spec.per_joint(spec.kp) == pytest.approx([300.0] * 18)  # DecAP hexapod Kp
    # The DecAP variant is the heavier one with the stronger joints.
    daisy = get_spec("daisy")
    assert spec.total_mass > daisy.total_mass + 9
    assert min(j.effort for j in spec.actuated_joints) > max(j.effort for j in daisy.actuated_joints)


@pytest.fixture(scope="module", params=HEXAPODS)
def hexapod_env(request):
    import warp as wp

    from decap_diff.sim.env import CommandCfg, EnvCfg, LeggedEnv
    from decap_diff.sim.model import SimCfg

    wp.config.log_level = wp.LOG_WARNING
    cfg = EnvCfg(robot=request.param, action_mode="position", position_action_scale=0.5,
                 commands=CommandCfg(lin_vel_x=(-0.3, 0.3), lin_vel_y=(-0.2, 0.2), ang_vel_z=(-0.3, 0.3)))
    return LeggedEnv(cfg, SimCfg(device="cpu", world_count=2), seed=0)


def test_env_reset_and_zero_steps_stand(hexapod_env):
    """Zero position actions hold the default pose: 1 s later both worlds stand, chassis level, feet down."""
    import torch

    env = hexapod_env
    spec = env.spec
    assert env.num_actions == 18
    assert env.get_observations()["policy"].shape == (2, 3 + 3 + 18 + 18 + 18)
    for _ in range(50):
        obs, rewards, dones, _ = env.step(torch.zeros(2, 18))
        assert torch.isfinite(obs["policy"]).all() and torch.isfinite(obs["critic"]).all()
        assert torch.isfinite(rewards).all()
        assert not dones.any()  # no termination contact, no tilt
    assert int(env.nonfinite_count) == 0
    np.testing.assert_array_equal(env.joint_groups(3), [0, 1, 2] * 6)
    # The chassis rests on its legs: below first contact (the shoulders sag under the PD) but within 3 cm of it,
    # and every foot is on the ground (its sphere centre about one radius up).
    height = env.joint_q[:, 2].cpu().numpy()
    assert np.all(height < standing_height(spec)) and np.all(height > standing_height(spec) - 0.03), height
    foot_z = env.body_q[:, env.foot_index, 2].cpu().numpy()
    np.testing.assert_allclose(foot_z, spec.foot_radius, atol=0.005)
    assert env.frame.foot_pos_b.shape == (2, 6, 3)
