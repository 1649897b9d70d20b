"""Imitation data (decap_diff.imitation): save/load round trip and load errors that name the problem."""

from __future__ import annotations

import json

import numpy as np
import pytest

from decap_diff.imitation import (
    ARRAYS,
    ImitationData,
    ImitationDataError,
    load_imitation,
    save_imitation,
    standing_reference,
)

DT = 0.02


@pytest.fixture(scope="module")
def reference(go1_spec) -> ImitationData:
    return standing_reference(go1_spec, steps=7, dt=DT, trajectories=3)


@pytest.fixture(scope="module")
def saved(reference, tmp_path_factory):
    return save_imitation(reference, tmp_path_factory.mktemp("imitation") / "imitation.npz")


def _raw(data: ImitationData) -> dict:
    """The arrays and metadata exactly as ``save_imitation`` stores them (to write broken files by hand)."""
    return {"meta": np.array(json.dumps(data.meta)), **{k: np.asarray(getattr(data, k), np.float32) for k in ARRAYS}}


def test_standing_reference_shapes(reference, go1_spec):
    n, t, j, f = 3, 7, go1_spec.dof_count, len(go1_spec.feet)
    assert reference.q_ref.shape == (n, t, j)
    assert reference.base_height.shape == (n, t)
    assert reference.ee_pos_body.shape == (n, t, f, 3)
    assert reference.foot_height.shape == (n, t, f)
    assert reference.commands.shape == (n, t, 3)
    assert reference.trajectory_count == n and reference.length == t
    np.testing.assert_allclose(reference.q_ref[1, 4], go1_spec.per_joint(go1_spec.default_joint_pos))
    # Standing: the feet touch the ground (foot-centre height = foot radius) and the base is above them.
    np.testing.assert_allclose(reference.foot_height.min(), go1_spec.foot_radius, atol=1e-9)
    assert np.all(reference.base_height > 0.2)
    assert not np.any(reference.commands)


def test_round_trip(reference, saved, go1_spec):
    loaded = load_imitation(saved, go1_spec.name, go1_spec.joint_names, list(go1_spec.feet))
    for name in ARRAYS:
        np.testing.assert_array_equal(getattr(loaded, name), getattr(reference, name).astype(np.float32), name)
    assert loaded.meta == json.loads(json.dumps(reference.meta))
    assert loaded.meta["robot"] == "go1" and loaded.meta["dt"] == DT


def test_save_is_atomic_and_leaves_no_temp_file(saved):
    assert [p.name for p in saved.parent.iterdir()] == [saved.name]


def test_wrong_robot(saved):
    with pytest.raises(ImitationDataError, match="recorded on robot 'go1', expected 'go1_decap'"):
        load_imitation(saved, robot="go1_decap")


def test_wrong_joint_order(saved, go1_spec):
    swapped = list(go1_spec.joint_names)
    swapped[0], swapped[1] = swapped[1], swapped[0]
    with pytest.raises(ImitationDataError, match="joint order") as err:
        load_imitation(saved, joint_names=swapped)
    assert str(saved) in str(err.value)


def test_wrong_feet(saved, go1_spec):
    with pytest.raises(ImitationDataError, match="feet"):
        load_imitation(saved, foot_names=list(reversed(go1_spec.feet)))


def test_nan(reference, tmp_path):
    raw = _raw(reference)
    raw["q_ref"][0, 3, 5] = np.nan
    path = tmp_path / "nan.npz"
    np.savez(path, **raw)
    with pytest.raises(ImitationDataError, match="q_ref has 1 non-finite values") as err:
        load_imitation(path)
    assert str(path) in str(err.value)


def test_missing_array(reference, tmp_path):
    raw = _raw(reference)
    del raw["foot_height"]
    path = tmp_path / "missing.npz"
    np.savez(path, **raw)
    with pytest.raises(ImitationDataError, match=r"missing arrays \['foot_height'\]"):
        load_imitation(path)


def test_missing_metadata_key(reference, tmp_path):
    raw = _raw(reference)
    raw["meta"] = np.array(json.dumps({k: v for k, v in reference.meta.items() if k != "dt"}))
    path = tmp_path / "meta.npz"
    np.savez(path, **raw)
    with pytest.raises(ImitationDataError, match="metadata has no 'dt'"):
        load_imitation(path)


def test_wrong_shape(reference, tmp_path):
    raw = _raw(reference)
    raw["base_height"] = raw["base_height"][:, :-1]  # one step short
    path = tmp_path / "shape.npz"
    np.savez(path, **raw)
    with pytest.raises(ImitationDataError, match=r"base_height has shape \(3, 6\), expected \(3, 7\)"):
        load_imitation(path)


def test_save_refuses_invalid_data(reference, tmp_path):
    bad = ImitationData(**{k: np.array(getattr(reference, k), copy=True) for k in ARRAYS}, meta=dict(reference.meta))
    bad.base_height[0, 0] = np.inf
    with pytest.raises(ImitationDataError, match="base_height"):
        save_imitation(bad, tmp_path / "bad.npz")
    assert not (tmp_path / "bad.npz").exists()


def test_no_such_file(tmp_path):
    with pytest.raises(ImitationDataError, match="no such file"):
        load_imitation(tmp_path / "absent.npz")


def test_not_an_npz(tmp_path):
    path = tmp_path / "notes.npz"
    path.write_text("these are not arrays\n")
    with pytest.raises(ImitationDataError, match="not a readable imitation .npz") as err:
        load_imitation(path)
    assert str(path) in str(err.value)


def test_truncated_file(saved, tmp_path):
    path = tmp_path / "truncated.npz"
    path.write_bytes(saved.read_bytes()[: saved.stat().st_size // 2])
    with pytest.raises(ImitationDataError, match="not a readable imitation .npz") as err:
        load_imitation(path)
    assert str(path) in str(err.value)


def test_npy_instead_of_npz(tmp_path):
    path = tmp_path / "array.npz"
    with open(path, "wb") as f:
        np.save(f, np.zeros((3, 7, 12), np.float32))
    with pytest.raises(ImitationDataError, match="not a readable imitation .npz") as err:
        load_imitation(path)
    assert str(path) in str(err.value)


def test_a_corrupted_npz_is_one_clear_error(tmp_path):
    # Flipped bytes inside a compressed array used to surface as a raw zlib.error (or a BadZipFile CRC error).
    import zipfile

    from decap_diff.imitation import ImitationDataError, load_imitation, save_imitation, standing_reference
    from decap_diff.robots import get_spec

    path = save_imitation(standing_reference(get_spec("go1"), steps=200, dt=0.02), tmp_path / "imitation.npz")
    with zipfile.ZipFile(path) as archive:
        member = max(archive.infolist(), key=lambda i: i.compress_size)
    data = bytearray(path.read_bytes())
    name_len = int.from_bytes(data[member.header_offset + 26:member.header_offset + 28], "little")
    extra_len = int.from_bytes(data[member.header_offset + 28:member.header_offset + 30], "little")
    start = member.header_offset + 30 + name_len + extra_len + member.compress_size // 2
    data[start:start + 16] = bytes(b ^ 0xFF for b in data[start:start + 16])
    broken = tmp_path / "broken.npz"
    broken.write_bytes(bytes(data))
    with pytest.raises(ImitationDataError, match="not a readable imitation .npz"):
        load_imitation(broken)
