"""The DecAP authors' CSV reference (decap_diff.imitation.imitation_from_csv / load_reference), on CPU.

A hand-built three-row CSV checks the mapping (legs 1-4 -> FL, FR, RL, RR, by joint name) and the yaw-frame ->
base-frame rotation against vectors worked out by hand; error tests check that each refusal names the problem;
the committed authors' file is converted for both Go1 variants and checked against its own world-frame columns.
"""

from __future__ import annotations

import csv
import dataclasses
import math

import numpy as np
import pytest

from decap_diff.imitation import (
    DECAP_GO1_CSV,
    ImitationDataError,
    imitation_from_csv,
    load_reference,
    save_imitation,
    standing_reference,
)
from decap_diff.robots import get_spec

DT = 0.02
LEGS = (1, 2, 3, 4)  # FL, FR, RL, RR
# The authors' full header (the converter reads a subset; the rest must not confuse it).
HEADER = (
    ["vx", "vy", "vz", "wx", "wy", "wz"]
    + [f"{stem}{leg}" for leg in LEGS for stem in ("base", "shoulder", "elbow")]
    + ["com_vx", "com_vy", "com_wz", "height"]
    + [f"e{leg}{axis}" for leg in LEGS for axis in "xyz"]
    + ["x_pos", "y_pos", "quat_x", "quat_y", "quat_z", "quat_w"]
    + [f"e{leg}{axis}_wf" for leg in LEGS for axis in "xyz"]
)

# Foot vectors in the yaw-aligned frame [m], legs 1-4: front feet ahead (+x), left feet to the left (+y).
FOOT_YAW = {1: (0.2, 0.15, -0.25), 2: (0.2, -0.15, -0.25), 3: (-0.2, 0.15, -0.25), 4: (-0.2, -0.15, -0.25)}
FOOT_Z_WORLD = {1: 0.02, 2: 0.05, 3: 0.08, 4: 0.11}  # [m], distinct so the foot mapping shows
PITCH = 0.3  # [rad]

# Quaternions (x, y, z, w) of the three rows.
#   row 0: yaw 90 deg, no roll/pitch: (0, 0, sin 45deg, cos 45deg).
#   row 1: pitch 0.3 rad about y: (0, sin 0.15, 0, cos 0.15).
#   row 2: yaw 90 deg then pitch 0.3 (R = Rz Ry): q_yaw (x) q_pitch = (-s1 s2, c1 s2, s1 c2, c1 c2) with
#          s1 = c1 = sin 45deg, s2 = sin 0.15, c2 = cos 0.15. Zeroing x, y (legged_gym's heading) leaves exactly the
#          90 deg yaw, so the base-frame vector is the same as row 1's.
_S1 = _C1 = math.sqrt(0.5)
_S2, _C2 = math.sin(PITCH / 2), math.cos(PITCH / 2)
QUATS = [(0.0, 0.0, _S1, _C1), (0.0, _S2, 0.0, _C2), (-_S1 * _S2, _C1 * _S2, _S1 * _C2, _C1 * _C2)]

# Pitched base: p_base = Ry(0.3)^T p_yaw, Ry = [[c, 0, s], [0, 1, 0], [-s, 0, c]], c = cos 0.3 = 0.955336,
# s = sin 0.3 = 0.295520. For FL's (0.2, 0.15, -0.25):
#   x = c*0.2 - s*(-0.25) = 0.191067 + 0.073880 = 0.264947
#   y = 0.15 (pitch leaves y alone)
#   z = s*0.2 + c*(-0.25) = 0.059104 - 0.238834 = -0.179730
# i.e. the (x, z) direction turns from atan2(-0.25, 0.2) = -0.896055 rad to -0.596055 rad: by exactly +0.3 rad.
FL_PITCHED_BODY = (0.264947, 0.15, -0.179730)


def _angles(leg: int) -> tuple[float, float, float]:
    """Hip, thigh, calf [rad] of CSV leg ``leg``: distinct per leg, inside both Go1 variants' limits."""
    return 0.01 * leg, 0.8 + 0.01 * leg, -1.5 - 0.01 * leg


def _rows() -> list[dict[str, float]]:
    rows = []
    for quat in QUATS:
        row = dict.fromkeys(HEADER, 0.0)
        for leg in LEGS:
            row[f"base{leg}"], row[f"shoulder{leg}"], row[f"elbow{leg}"] = _angles(leg)
            row[f"e{leg}x"], row[f"e{leg}y"], row[f"e{leg}z"] = FOOT_YAW[leg]
            row[f"e{leg}z_wf"] = FOOT_Z_WORLD[leg]
        row.update(com_vx=0.4, com_vy=-0.1, com_wz=0.2, height=0.28)
        row["quat_x"], row["quat_y"], row["quat_z"], row["quat_w"] = quat
        rows.append(row)
    return rows


def _write(path, rows: list[dict[str, float]], drop: tuple[str, ...] = ()):
    columns = [c for c in HEADER if c not in drop]
    with path.open("w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(columns)
        writer.writerows([[row[c] for c in columns] for row in rows])
    return path


@pytest.fixture
def tiny_csv(tmp_path):
    return _write(tmp_path / "tiny.csv", _rows())


@pytest.fixture(scope="module")
def go1():
    return get_spec("go1")


def test_tiny_csv_maps_legs_and_joints_by_name(tiny_csv, go1):
    data = imitation_from_csv(tiny_csv, go1, DT)
    assert data.q_ref.shape == (1, 3, 12) and data.ee_pos_body.shape == (1, 3, 4, 3)
    q = dict(zip(go1.joint_names, data.q_ref[0, 0], strict=True))
    # Leg 2's angles (0.02, 0.82, -1.52) land on the FR joints.
    assert (q["FR_hip_joint"], q["FR_thigh_joint"], q["FR_calf_joint"]) == pytest.approx(_angles(2))
    assert (q["RR_hip_joint"], q["RR_thigh_joint"], q["RR_calf_joint"]) == pytest.approx(_angles(4))
    np.testing.assert_allclose(data.foot_height[0, 0], [0.02, 0.05, 0.08, 0.11])  # FL, FR, RL, RR
    np.testing.assert_allclose(data.base_height, 0.28)
    np.testing.assert_allclose(data.commands[0], [[0.4, -0.1, 0.2]] * 3)
    assert data.meta["dt"] == DT and data.meta["source_format"] == "decap_csv"
    assert data.meta["source_policy"] == str(tiny_csv) and data.meta["robot"] == "go1"
    assert data.meta["joint_names"] == go1.joint_names and data.meta["foot_names"] == list(go1.feet)


def test_mapping_follows_the_spec_order_not_the_csv_order(tiny_csv, go1):
    # The same robot with joints listed alphabetically (FL_calf, FL_hip, FL_thigh, FR_calf, ...) and feet reversed:
    # every array must follow that order, found by name.
    shuffled = dataclasses.replace(go1, joints=tuple(sorted(go1.joints, key=lambda j: j.name)),
                                   feet=tuple(reversed(go1.feet)))
    data = imitation_from_csv(tiny_csv, shuffled, DT)
    assert shuffled.joint_names[:3] == ["FL_calf_joint", "FL_hip_joint", "FL_thigh_joint"]
    np.testing.assert_allclose(data.q_ref[0, 0, :6], [-1.51, 0.01, 0.81, -1.52, 0.02, 0.82])
    np.testing.assert_allclose(data.foot_height[0, 0], [0.11, 0.08, 0.05, 0.02])  # RR, RL, FR, FL
    np.testing.assert_allclose(data.ee_pos_body[0, 0, 3], FOOT_YAW[1], atol=1e-12)  # FL is now last


def test_yaw_only_leaves_the_foot_vectors_unchanged(tiny_csv, go1):
    data = imitation_from_csv(tiny_csv, go1, DT)
    # Row 0: yawed 90 deg, no roll or pitch -> the yaw-aligned frame is the base frame.
    np.testing.assert_allclose(data.ee_pos_body[0, 0], [FOOT_YAW[leg] for leg in LEGS], atol=1e-12)


def test_pitch_rotates_the_foot_vector_by_the_pitch(tiny_csv, go1):
    data = imitation_from_csv(tiny_csv, go1, DT)
    fl_pitched, fl_yawed_and_pitched = data.ee_pos_body[0, 1, 0], data.ee_pos_body[0, 2, 0]
    np.testing.assert_allclose(fl_pitched, FL_PITCHED_BODY, atol=1e-6)
    np.testing.assert_allclose(fl_yawed_and_pitched, FL_PITCHED_BODY, atol=1e-6)  # the yaw cancels
    turned = math.atan2(fl_pitched[2], fl_pitched[0]) - math.atan2(FOOT_YAW[1][2], FOOT_YAW[1][0])
    assert turned == pytest.approx(PITCH, abs=1e-12)
    np.testing.assert_allclose(np.linalg.norm(data.ee_pos_body, axis=-1), np.linalg.norm(FOOT_YAW[1]))


# --- refusals ------------------------------------------------------------------------------------------------------


def test_missing_columns_are_listed(tmp_path, go1):
    path = _write(tmp_path / "short.csv", _rows(), drop=("height", "e3y"))
    with pytest.raises(ImitationDataError, match=r"short\.csv: missing columns \['height', 'e3y'\]"):
        imitation_from_csv(path, go1, DT)


def test_out_of_limit_joint_is_named(tmp_path, go1):
    rows = _rows()
    rows[1]["elbow2"] = 0.5  # FR calf; Go1's calf range is [-2.818, -0.888] rad
    path = _write(tmp_path / "bent.csv", rows)
    with pytest.raises(ImitationDataError, match=r"'elbow2' \(joint 'FR_calf_joint'\) is 0\.5000 rad at line 3.*"
                                                 r"\[-2\.818, -0\.888\]"):
        imitation_from_csv(path, go1, DT)


def test_slight_overshoot_of_a_limit_is_accepted(tmp_path, go1):
    rows = _rows()
    rows[0]["elbow2"] = -0.888 + 0.04  # within the 0.05 rad slack
    assert imitation_from_csv(_write(tmp_path / "ok.csv", rows), go1, DT).length == 3


@pytest.mark.parametrize(("column", "value", "pattern"), [
    ("height", float("nan"), r"column 'height' has 1 non-finite values \(first at line 2\)"),
    ("height", 2.5, r"column 'height' is 2\.5000 m at line 2, expected a base height in \(0, 2\) m"),
    ("height", 0.0, r"column 'height' is 0\.0000 m"),
    ("quat_w", 2.0, r"not a unit quaternion at line 2"),
    ("e1x", "abc", r"column 'e1x' holds a non-number"),
])
def test_bad_values_name_the_column(tmp_path, go1, column, value, pattern):
    rows = _rows()
    rows[0][column] = value
    with pytest.raises(ImitationDataError, match=pattern):
        imitation_from_csv(_write(tmp_path / "bad.csv", rows), go1, DT)


def test_wrong_control_dt_names_both(tiny_csv, go1):
    with pytest.raises(ImitationDataError, match=r"0\.02 s.*control dt is 0\.01 s"):
        imitation_from_csv(tiny_csv, go1, 0.01)
    with pytest.raises(ImitationDataError, match=r"0\.02 s.*control dt is 0\.04 s"):
        load_reference(tiny_csv, go1, 0.04)


def test_hexapod_is_refused_naming_robot_and_columns(tiny_csv):
    with pytest.raises(ImitationDataError, match=r"robot 'daisy'.*'base1'.*L1_base_joint"):
        imitation_from_csv(tiny_csv, get_spec("daisy"), DT)


def test_unknown_suffix_lists_the_accepted_ones(tmp_path, go1):
    with pytest.raises(ImitationDataError, match=r"unknown reference format '\.txt'; accepted suffixes: \.npz, \.csv"):
        load_reference(tmp_path / "reference.txt", go1, DT)


def test_missing_file_is_named(tmp_path, go1):
    with pytest.raises(ImitationDataError, match=r"nothere\.csv: no such file"):
        load_reference(tmp_path / "nothere.csv", go1, DT)


def test_load_reference_npz_checks_robot_and_dt(tmp_path, go1):
    path = save_imitation(standing_reference(go1, steps=4, dt=DT), tmp_path / "imitation.npz")
    assert load_reference(path, go1, DT).meta["robot"] == "go1"
    with pytest.raises(ImitationDataError, match=r"control dt of 0\.02 s, the environment's control dt is 0\.04 s"):
        load_reference(path, go1, 0.04)
    with pytest.raises(ImitationDataError, match="recorded on robot 'go1', expected 'go1_decap'"):
        load_reference(path, get_spec("go1_decap"), DT)


# --- the authors' file ---------------------------------------------------------------------------------------------


def test_authors_file_is_committed_with_its_license():
    folder = DECAP_GO1_CSV.parent
    assert DECAP_GO1_CSV.is_file() and (folder / "LICENSE").is_file() and (folder / "README.md").is_file()
    assert "MIT License" in (folder / "LICENSE").read_text()


@pytest.mark.parametrize("robot", ["go1", "go1_decap"])
def test_authors_file_converts(robot):
    spec = get_spec(robot)
    data = load_reference(DECAP_GO1_CSV, spec, DT)
    data.validate("authors' csv", spec.name, spec.joint_names, list(spec.feet))
    assert data.trajectory_count == 1 and data.length == 1003
    assert 0.27 < data.base_height.mean() < 0.29
    np.testing.assert_array_equal(data.commands[0], np.tile([0.4, 0.0, 0.0], (1003, 1)))
    fl = list(spec.feet).index("FL_foot")
    assert data.ee_pos_body[0, :, fl, 0].mean() > 0 and data.ee_pos_body[0, :, fl, 1].mean() > 0
    assert 0.015 < data.foot_height.min() and data.foot_height.max() < 0.2  # stance at the foot radius, swing


def test_authors_body_frame_feet_agree_with_their_world_columns(go1):
    # Independent route: p_base = R_base^T (p_world - p_base_world), from the world-frame columns the converter
    # does not use for this array. The authors' yaw-frame columns were computed with legged_gym's heading, so the
    # two agree to float32 precision.
    table = np.genfromtxt(DECAP_GO1_CSV, delimiter=",", names=True)
    x, y, z, w = (table[f"quat_{c}"] for c in "xyzw")
    rotation = np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], axis=-1),
        np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], axis=-1),
        np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], axis=-1),
    ], axis=-2)
    base = np.stack([table["x_pos"], table["y_pos"], table["height"]], axis=-1)
    world = np.stack([np.stack([table[f"e{leg}{a}_wf"] for a in "xyz"], axis=-1) for leg in LEGS], axis=1)
    expected = np.einsum("tji,tfj->tfi", rotation, world - base[:, None])
    data = imitation_from_csv(DECAP_GO1_CSV, go1, DT)
    np.testing.assert_allclose(data.ee_pos_body[0], expected, atol=2e-6)
    np.testing.assert_allclose(data.foot_height[0], world[..., 2])
