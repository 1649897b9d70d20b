"""Imitation data: what the position policy's rollouts record for the torque stage (``imitation.npz``).

Arrays have shape (trajectories, T, ...) and hold the *tracked* motion (not the policy's targets): joint angles
q̂, base height ĥ, foot positions in the body frame r̂ᵉ, foot heights in the world frame r̂ᶻ, and the commands
each trajectory followed. The DecAP authors' reference CSV (legged_gym layout) converts into the same form
(:func:`imitation_from_csv`); :func:`load_reference` reads either by suffix. NumPy only.
"""

from __future__ import annotations

import csv
import json
import zipfile
import zlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from decap_diff.atomic import atomic_write
from decap_diff.paths import ASSET_ROOT

ARRAYS = ("q_ref", "base_height", "ee_pos_body", "foot_height", "cmd_lin_vel", "cmd_ang_vel")


class ImitationDataError(ValueError):
    """An imitation data file is malformed or does not match the robot."""


@dataclass
class ImitationData:
    """Reference trajectories.

    Attributes:
        q_ref: Tracked joint angles [rad], (N, T, J), joints in ``joint_names`` order.
        base_height: Base height above ground [m], (N, T).
        ee_pos_body: Foot positions relative to the base in the base frame [m], (N, T, F, 3).
        foot_height: Foot-centre heights above ground [m], (N, T, F).
        cmd_lin_vel: Commanded base velocity v_x, v_y [m/s], (N, T, 2).
        cmd_ang_vel: Commanded yaw rate ω_z [rad/s], (N, T).
        meta: robot, joint_names, foot_names, dt (policy period [s]), source policy, seed, and anything else.
    """

    q_ref: np.ndarray
    base_height: np.ndarray
    ee_pos_body: np.ndarray
    foot_height: np.ndarray
    cmd_lin_vel: np.ndarray
    cmd_ang_vel: np.ndarray
    meta: dict = field(default_factory=dict)

    @property
    def trajectory_count(self) -> int:
        return int(self.q_ref.shape[0])

    @property
    def length(self) -> int:
        """Steps per trajectory (T)."""
        return int(self.q_ref.shape[1])

    @property
    def commands(self) -> np.ndarray:
        """Commands (v_x, v_y, ω_z), shape (N, T, 3)."""
        return np.concatenate([self.cmd_lin_vel, self.cmd_ang_vel[..., None]], axis=-1)

    def validate(self, source: str = "imitation data", robot: str | None = None,
                 joint_names: list[str] | None = None, foot_names: list[str] | None = None) -> ImitationData:
        """Check shapes, finiteness and (optionally) that it belongs to ``robot``; raise naming the problem."""
        for key in ("robot", "joint_names", "foot_names", "dt"):
            if key not in self.meta:
                raise ImitationDataError(f"{source}: metadata has no '{key}' (keys: {sorted(self.meta)})")
        n, t, j = self.q_ref.shape if self.q_ref.ndim == 3 else (None, None, None)
        if n is None:
            raise ImitationDataError(f"{source}: q_ref has shape {self.q_ref.shape}, expected (N, T, J)")
        f = len(self.meta["foot_names"])
        expected = {
            "q_ref": (n, t, j),
            "base_height": (n, t),
            "ee_pos_body": (n, t, f, 3),
            "foot_height": (n, t, f),
            "cmd_lin_vel": (n, t, 2),
            "cmd_ang_vel": (n, t),
        }
        for name, shape in expected.items():
            array = getattr(self, name)
            if array.shape != shape:
                raise ImitationDataError(f"{source}: {name} has shape {array.shape}, expected {shape}")
            if not np.all(np.isfinite(array)):
                raise ImitationDataError(f"{source}: {name} has {int(np.sum(~np.isfinite(array)))} non-finite values")
        if n == 0 or t == 0:
            raise ImitationDataError(f"{source}: holds no trajectories (shape {self.q_ref.shape})")
        if len(self.meta["joint_names"]) != j:
            raise ImitationDataError(f"{source}: {len(self.meta['joint_names'])} joint names for {j} joints in q_ref")
        if robot is not None and self.meta["robot"] != robot:
            raise ImitationDataError(f"{source}: recorded on robot '{self.meta['robot']}', expected '{robot}'")
        if joint_names is not None and list(self.meta["joint_names"]) != list(joint_names):
            raise ImitationDataError(
                f"{source}: joint order {self.meta['joint_names']} differs from the robot's {list(joint_names)}"
            )
        if foot_names is not None and list(self.meta["foot_names"]) != list(foot_names):
            raise ImitationDataError(f"{source}: feet {self.meta['foot_names']} differ from {list(foot_names)}")
        return self


def save_imitation(data: ImitationData, path: str | Path) -> Path:
    """Write ``data`` to ``path`` (.npz) atomically after validating it."""
    path = Path(path)
    data.validate(str(path))
    arrays = {name: np.asarray(getattr(data, name), dtype=np.float32) for name in ARRAYS}
    with atomic_write(path) as file:
        np.savez_compressed(file, meta=np.array(json.dumps(data.meta)), **arrays)
    return path


def load_imitation(path: str | Path, robot: str | None = None, joint_names: list[str] | None = None,
                   foot_names: list[str] | None = None) -> ImitationData:
    """Read and validate ``imitation.npz``; errors name the file and the problem."""
    path = Path(path)
    if not path.exists():
        raise ImitationDataError(f"{path}: no such file")
    try:
        loaded = np.load(path, allow_pickle=False)
        if not isinstance(loaded, np.lib.npyio.NpzFile):
            raise ImitationDataError(f"{path}: not a readable imitation .npz (it holds a single array)")
        with loaded as npz:
            missing = [k for k in (*ARRAYS, "meta") if k not in npz.files]
            if missing:
                raise ImitationDataError(f"{path}: missing arrays {missing} (has {npz.files})")
            arrays = {k: np.asarray(npz[k]) for k in ARRAYS}
            meta = json.loads(str(npz["meta"]))
    except ImitationDataError:
        raise
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, zlib.error, json.JSONDecodeError) as exc:
        raise ImitationDataError(f"{path}: not a readable imitation .npz ({exc})") from exc
    return ImitationData(**arrays, meta=meta).validate(str(path), robot, joint_names, foot_names)


def standing_reference(spec, steps: int, dt: float, trajectories: int = 1) -> ImitationData:
    """A reference that stands still in the default pose (for benchmarks and tests, not for training).

    Args:
        spec: The robot (``decap_diff.robots.RobotSpec``).
        steps: Steps per trajectory (T).
        dt: Policy period [s].
        trajectories: Number of identical trajectories (N).
    """
    from decap_diff.robots.spec import link_poses, standing_height

    poses = link_poses(spec, spec.default_joint_pos)
    feet = np.array([poses[f][1] for f in spec.feet])  # base frame, base upright at the origin
    height = standing_height(spec)
    shape = (trajectories, steps)
    return ImitationData(
        q_ref=np.broadcast_to(spec.per_joint(spec.default_joint_pos), (*shape, spec.dof_count)).copy(),
        base_height=np.full(shape, height),
        ee_pos_body=np.broadcast_to(feet, (*shape, *feet.shape)).copy(),
        foot_height=np.broadcast_to(feet[:, 2] + height, (*shape, len(spec.feet))).copy(),
        cmd_lin_vel=np.zeros((*shape, 2)),
        cmd_ang_vel=np.zeros(shape),
        meta={"robot": spec.name, "joint_names": spec.joint_names, "foot_names": list(spec.feet), "dt": dt,
              "source_policy": "standing_reference", "seed": 0},
    )


# --- the DecAP authors' CSV (legged_gym layout) ---------------------------------------------------------------------

DECAP_CSV_DT = 0.02
"""Control period of the authors' CSV [s]: one row per legged_gym policy step (the file has no time column)."""

DECAP_GO1_CSV = ASSET_ROOT / "reference/decap_go1/imitation_data_go1_and_go2.csv"
"""The authors' Go1 reference gait, committed with its MIT license (``assets/reference/decap_go1/``)."""

_DECAP_LEGS = ("FL", "FR", "RL", "RR")  # the CSV's legs 1-4
_DECAP_JOINTS = (("hip", "base"), ("thigh", "shoulder"), ("calf", "elbow"))  # spec joint word, CSV column stem
_JOINT_LIMIT_SLACK = 0.05  # [rad] recorded angles may overshoot a limit a little (soft limits in Isaac Gym)
_QUAT_NORM_TOL = 1e-3  # the file stores float32 quaternions; |q| - 1 is ~2e-7 there


def _decap_columns() -> dict[str, list[str]]:
    """The CSV columns the converter reads, grouped by what they hold."""
    legs = range(1, len(_DECAP_LEGS) + 1)
    return {
        "joints": [f"{stem}{leg}" for leg in legs for _, stem in _DECAP_JOINTS],
        "command": ["com_vx", "com_vy", "com_wz"],
        "height": ["height"],
        "feet_yaw": [f"e{leg}{axis}" for leg in legs for axis in "xyz"],
        "quat": ["quat_x", "quat_y", "quat_z", "quat_w"],
        "feet_world_z": [f"e{leg}z_wf" for leg in legs],
    }


def _read_csv_columns(path: Path, required: list[str]) -> dict[str, np.ndarray]:
    """Read the header-named ``required`` columns of ``path`` as float arrays, shape (rows,) each."""
    if not path.exists():
        raise ImitationDataError(f"{path}: no such file")
    with path.open(newline="") as handle:
        rows = list(csv.reader(handle))
    if not rows:
        raise ImitationDataError(f"{path}: empty file (expected a header row naming the columns)")
    header = [name.strip() for name in rows[0]]
    duplicated = sorted({name for name in header if header.count(name) > 1})
    if duplicated:
        raise ImitationDataError(f"{path}: duplicated columns {duplicated}")
    missing = [name for name in required if name not in header]
    if missing:
        raise ImitationDataError(f"{path}: missing columns {missing} (the DecAP layout needs {required})")
    body = [row for row in rows[1:] if row]
    if not body:
        raise ImitationDataError(f"{path}: has a header but no data rows")
    for line, row in enumerate(body, start=2):
        if len(row) != len(header):
            raise ImitationDataError(f"{path}: line {line} has {len(row)} fields, the header has {len(header)}")
    columns = {}
    for name in required:
        index = header.index(name)
        try:
            values = np.array([float(row[index]) for row in body])
        except ValueError as exc:
            raise ImitationDataError(f"{path}: column '{name}' holds a non-number ({exc})") from exc
        bad = np.flatnonzero(~np.isfinite(values))
        if bad.size:
            raise ImitationDataError(f"{path}: column '{name}' has {bad.size} non-finite values (first at line "
                                     f"{int(bad[0]) + 2})")
        columns[name] = values
    return columns


def _decap_joint_columns(spec, path: Path) -> list[str]:
    """The CSV column of each spec joint, in the spec's joint order; raises if the joints do not map."""
    columns = _decap_columns()["joints"]
    by_joint: dict[str, str] = {}
    for leg_index, leg in enumerate(_DECAP_LEGS):
        for part_index, (word, _) in enumerate(_DECAP_JOINTS):
            column = columns[leg_index * len(_DECAP_JOINTS) + part_index]
            matches = [n for n in spec.joint_names if n.startswith(leg) and word in n]
            if len(matches) != 1:
                raise ImitationDataError(
                    f"{path}: robot '{spec.name}' has {len(matches)} joints {matches} for CSV column '{column}' "
                    f"(leg {leg}, {word}); the DecAP layout maps columns {columns} to quadruped joints named "
                    f"FL/FR/RL/RR + hip/thigh/calf, the robot's joints are {spec.joint_names}"
                )
            by_joint[matches[0]] = column
    unmapped = [n for n in spec.joint_names if n not in by_joint]
    if unmapped:
        raise ImitationDataError(f"{path}: robot '{spec.name}' joints {unmapped} have no column in the DecAP layout "
                                 f"(columns {columns})")
    return [by_joint[n] for n in spec.joint_names]


def _decap_foot_legs(spec, path: Path) -> list[int]:
    """The CSV leg index (0-3) of each spec foot, in the spec's foot order; raises if the feet do not map."""
    legs = []
    for foot in spec.feet:
        matches = [i for i, leg in enumerate(_DECAP_LEGS) if foot.startswith(leg)]
        if len(matches) != 1:
            raise ImitationDataError(f"{path}: robot '{spec.name}' foot '{foot}' matches no leg of the DecAP layout "
                                     f"({', '.join(_DECAP_LEGS)} = legs 1-4); feet: {list(spec.feet)}")
        legs.append(matches[0])
    if sorted(legs) != list(range(len(_DECAP_LEGS))):
        raise ImitationDataError(f"{path}: robot '{spec.name}' feet {list(spec.feet)} do not map one to one onto "
                                 f"legs {', '.join(_DECAP_LEGS)}")
    return legs


def _quat_to_matrix(quat: np.ndarray) -> np.ndarray:
    """Rotation matrices of unit quaternions (x, y, z, w), shape (..., 4) -> (..., 3, 3)."""
    x, y, z, w = np.moveaxis(quat, -1, 0)
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], axis=-1),
        np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], axis=-1),
        np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], axis=-1),
    ], axis=-2)


def _heading_quat(quat: np.ndarray) -> np.ndarray:
    """legged_gym's ``quat_apply_yaw`` rotation: ``quat`` with x, y zeroed and renormalised, shape (..., 4).

    This is not the Z-Y-X Euler yaw (they differ at second order in roll x pitch, up to 2 mm on the authors' feet);
    it is what the authors' yaw-frame foot columns were computed with: they match it to float32 precision.
    """
    heading = quat * np.array([0.0, 0.0, 1.0, 1.0])
    return heading / np.linalg.norm(heading, axis=-1, keepdims=True)


def yaw_to_base_frame(vectors: np.ndarray, quat: np.ndarray) -> np.ndarray:
    """Express yaw-aligned vectors in the base frame: ``p_base = R_baseᵀ R_yaw p_yaw``.

    Args:
        vectors: Vectors in the yaw-aligned (heading) frame [m], shape (T, F, 3).
        quat: Base orientation in the world, unit quaternions (x, y, z, w), shape (T, 4).

    Returns:
        The same vectors in the base frame [m], shape (T, F, 3). Only roll and pitch act: the yaw cancels.
    """
    base_from_yaw = np.swapaxes(_quat_to_matrix(quat), -1, -2) @ _quat_to_matrix(_heading_quat(quat))
    return np.einsum("tij,tfj->tfi", base_from_yaw, vectors)


def imitation_from_csv(path: str | Path, spec, control_dt: float = DECAP_CSV_DT) -> ImitationData:
    """Convert the DecAP authors' reference CSV (legged_gym layout) into one trajectory of :class:`ImitationData`.

    The layout (marmotlab/decaying_action_priors, ``imitation_data/``): header-named columns, one row per control
    step of 0.02 s; ``base{i},shoulder{i},elbow{i}`` the hip, thigh, calf angles [rad] of legs i = 1-4 = FL, FR,
    RL, RR; ``com_vx,com_vy,com_wz`` the command; ``height`` the base height [m]; ``e{i}x,e{i}y,e{i}z`` the foot
    positions relative to the base in the yaw-aligned frame [m]; ``quat_x..quat_w`` the base orientation;
    ``e{i}z_wf`` the foot heights in the world [m]. Joints and feet are matched to the spec by name (the joint
    whose name starts with the leg prefix and contains hip/thigh/calf), so the arrays follow the spec's order.
    Foot heights are the world z of the foot centres (the authors recorded on flat ground).

    Args:
        path: The CSV file.
        spec: The robot (``decap_diff.robots.RobotSpec``): a quadruped with FL/FR/RL/RR hip/thigh/calf joints.
        control_dt: The environment's control period [s]; must equal the CSV's 0.02 s, since the file has no time
            column and a reference played at another rate would be a different motion.

    Returns:
        Validated imitation data, N = 1 trajectory of T = rows steps, ``meta["dt"] = 0.02``.

    Raises:
        ImitationDataError: Naming the file and the column: a missing column, a non-finite value, a joint angle
            more than 0.05 rad outside the spec's limits, a base height outside (0, 2) m, a quaternion that is not
            unit-norm, joints or feet that do not map onto the layout, or a control period other than 0.02 s.
    """
    path = Path(path)
    if not np.isclose(control_dt, DECAP_CSV_DT):
        raise ImitationDataError(f"{path}: the DecAP CSV is recorded at one row per {DECAP_CSV_DT} s, the "
                                 f"environment's control dt is {control_dt} s")
    joint_columns = _decap_joint_columns(spec, path)
    foot_legs = _decap_foot_legs(spec, path)
    groups = _decap_columns()
    data = _read_csv_columns(path, [name for names in groups.values() for name in names])

    q_ref = np.stack([data[c] for c in joint_columns], axis=-1)  # (T, J), spec joint order
    for index, joint in enumerate(spec.actuated_joints):
        lower = -np.inf if joint.lower is None else joint.lower
        upper = np.inf if joint.upper is None else joint.upper
        values = q_ref[:, index]
        outside = np.flatnonzero((values < lower - _JOINT_LIMIT_SLACK) | (values > upper + _JOINT_LIMIT_SLACK))
        if outside.size:
            row = int(outside[0])
            raise ImitationDataError(
                f"{path}: column '{joint_columns[index]}' (joint '{joint.name}') is {values[row]:.4f} rad at line "
                f"{row + 2}, outside the limits [{lower}, {upper}] rad by more than {_JOINT_LIMIT_SLACK} rad "
                f"({outside.size} rows outside)"
            )
    height = data["height"]
    bad = np.flatnonzero((height <= 0.0) | (height >= 2.0))
    if bad.size:
        raise ImitationDataError(f"{path}: column 'height' is {height[bad[0]]:.4f} m at line {int(bad[0]) + 2}, "
                                 f"expected a base height in (0, 2) m ({bad.size} rows outside)")
    quat = np.stack([data[c] for c in groups["quat"]], axis=-1)
    norm_error = np.abs(np.linalg.norm(quat, axis=-1) - 1.0)
    if np.any(norm_error > _QUAT_NORM_TOL):
        row = int(np.argmax(norm_error))
        raise ImitationDataError(f"{path}: columns {groups['quat']} are not a unit quaternion at line {row + 2} "
                                 f"(|q| = {np.linalg.norm(quat[row]):.6f}, tolerance {_QUAT_NORM_TOL})")

    feet_yaw = np.stack([data[c] for c in groups["feet_yaw"]], axis=-1).reshape(-1, len(_DECAP_LEGS), 3)
    ee_pos_body = yaw_to_base_frame(feet_yaw[:, foot_legs], quat)
    foot_height = np.stack([data[groups["feet_world_z"][leg]] for leg in foot_legs], axis=-1)
    return ImitationData(
        q_ref=q_ref[None],
        base_height=height[None],
        ee_pos_body=ee_pos_body[None],
        foot_height=foot_height[None],
        cmd_lin_vel=np.stack([data["com_vx"], data["com_vy"]], axis=-1)[None],
        cmd_ang_vel=data["com_wz"][None],
        meta={"robot": spec.name, "joint_names": list(spec.joint_names), "foot_names": list(spec.feet),
              "dt": DECAP_CSV_DT, "source_policy": str(path), "seed": None, "source_format": "decap_csv",
              "csv_joint_columns": joint_columns},
    ).validate(str(path), spec.name, spec.joint_names, list(spec.feet))


REFERENCE_SUFFIXES = (".npz", ".csv")


def load_reference(path: str | Path, spec, control_dt: float) -> ImitationData:
    """Load a reference for the torque stage: ``imitation.npz`` or the DecAP authors' CSV, by suffix.

    Args:
        path: An ``.npz`` written by :func:`save_imitation` or a ``.csv`` in the DecAP layout
            (:func:`imitation_from_csv`).
        spec: The robot (``decap_diff.robots.RobotSpec``) the reference must belong to.
        control_dt: The environment's control period [s]; must match the reference's ``meta["dt"]``.

    Returns:
        Validated imitation data for ``spec``.

    Raises:
        ImitationDataError: An unknown suffix (the message lists the accepted ones), a reference recorded at
            another control period (the message names both), or anything :func:`load_imitation` or
            :func:`imitation_from_csv` refuses.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == ".csv":
        return imitation_from_csv(path, spec, control_dt)
    if suffix != ".npz":
        raise ImitationDataError(f"{path}: unknown reference format '{path.suffix}'; accepted suffixes: "
                                 f"{', '.join(REFERENCE_SUFFIXES)}")
    data = load_imitation(path, spec.name, spec.joint_names, list(spec.feet))
    if not np.isclose(float(data.meta["dt"]), control_dt):
        raise ImitationDataError(f"{path}: recorded at a control dt of {data.meta['dt']} s, the environment's "
                                 f"control dt is {control_dt} s")
    return data
