"""Imitation data: what the position policy's rollouts record for the torque stage (``imitation.npz``).

Arrays have shape (trajectories, T, ...) and hold the *tracked* motion (not the policy's targets): joint angles
q̂, base height ĥ, foot positions in the body frame r̂ᵉ, foot heights in the world frame r̂ᶻ, and the commands
each trajectory followed. NumPy only.
"""

from __future__ import annotations

import json
import os
import tempfile
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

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
    path.parent.mkdir(parents=True, exist_ok=True)
    arrays = {name: np.asarray(getattr(data, name), dtype=np.float32) for name in ARRAYS}
    with tempfile.NamedTemporaryFile(dir=path.parent, suffix=".npz.tmp", delete=False) as tmp:
        np.savez_compressed(tmp, meta=np.array(json.dumps(data.meta)), **arrays)
    os.replace(tmp.name, path)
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
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, json.JSONDecodeError) as exc:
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
