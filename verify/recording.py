"""A rerun (``.rrd``) recording of one Drake rollout: terrain, robot links as primitives, base path, torques, commands.

Entities (timeline ``time``, seconds of simulation):

- ``world/terrain``: the ground (static boxes);
- ``world/robot/<link>``: each link's pose per control step, its collision primitives as static children;
- ``world/base_path``: the base trajectory so far;
- ``torques/<joint>``: net joint torques [N·m]; ``commands/{vx,vy,wz}`` and ``velocity/{vx,vy,wz}`` (base
  frame, [m/s] and [rad/s]); ``attitude/{roll,pitch}`` [rad].
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

_LINK_COLOR = (70, 130, 180)
_FOOT_COLOR = (220, 120, 40)
_GROUND_COLOR = (115, 115, 120)
_BOX_COLOR = (158, 133, 97)


def _z_to_axis(axis: str) -> tuple[list[float], float]:
    """Axis-angle turning +z onto the link axis ``x``, ``y`` or ``z``."""
    return {"x": ([0.0, 1.0, 0.0], math.pi / 2), "y": ([1.0, 0.0, 0.0], -math.pi / 2),
            "z": ([0.0, 0.0, 1.0], 0.0)}[axis]


class RerunRecorder:
    """Feeds one rollout into a rerun recording saved to ``path`` (see the module docstring).

    Used by :func:`verify.rollout.run_rollout`: ``start`` once, ``log_step`` every control period, ``finish``.
    """

    def __init__(self, path: str | Path, path_every: int = 10) -> None:
        """Create the recorder.

        Args:
            path: Destination ``.rrd`` file (parent folders are created).
            path_every: Re-log the base path every this many control steps.
        """
        self.path = Path(path)
        self.path_every = path_every
        self.stream: Any = None
        self.bodies: list[tuple[str, Any]] = []
        self.joint_names: list[str] = []
        self.base_path: list[list[float]] = []
        self.step = 0

    def start(self, twin, spec, terrain, policy, controller: str, schedule) -> None:
        """Open the recording and log the static scene (terrain, link shapes)."""
        import rerun as rr

        self.path.parent.mkdir(parents=True, exist_ok=True)
        stream = rr.RecordingStream("decap_diff_drake", recording_id=f"{policy.robot}-{controller}")
        stream.save(self.path)
        self.stream = stream
        stream.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        ground = "custom" if terrain.cfg is None else f"{terrain.cfg.kind} level {terrain.cfg.roughness} seed " \
            f"{terrain.cfg.seed}"
        commands = "; ".join(f"{s.name} {s.start:.1f}-{s.end:.1f} s {s.command}" for s in schedule)
        stream.log("world/info", rr.TextDocument(f"policy {policy.source}\ncontroller {controller}\nrobot "
                                                 f"{spec.name}\nterrain {ground}\ncommands {commands}"), static=True)
        x0, y0, x1, y1 = terrain.bounds
        margin = 2.0
        stream.log("world/terrain/ground", rr.Boxes3D(
            centers=[[0.5 * (x0 + x1), 0.5 * (y0 + y1), -0.005]],
            half_sizes=[[0.5 * (x1 - x0) + margin, 0.5 * (y1 - y0) + margin, 0.005]],
            colors=[_GROUND_COLOR], fill_mode="solid"), static=True)
        centers, half_extents = terrain.boxes(depth=0.01)
        if len(centers):
            stream.log("world/terrain/boxes", rr.Boxes3D(centers=centers, half_sizes=half_extents,
                                                         colors=[_BOX_COLOR], fill_mode="solid"), static=True)
        plant = twin.plant
        for link in spec.links:
            body = plant.GetBodyByName(link.name, twin.robot)
            self.bodies.append((link.name, body))
            color = _FOOT_COLOR if link.name in spec.feet else _LINK_COLOR
            for k, shape in enumerate(link.shapes):
                self._log_shape(f"world/robot/{link.name}/shape_{k}", shape, color)
        self.joint_names = list(policy.joint_names)

    def _log_shape(self, entity: str, shape, color) -> None:
        import rerun as rr

        pos = list(shape.pos)
        if shape.kind == "box":
            archetype = rr.Boxes3D(centers=[pos], half_sizes=[[s / 2 for s in shape.size]], colors=[color],
                                   fill_mode="solid")
        elif shape.kind == "sphere":
            archetype = rr.Ellipsoids3D(centers=[pos], half_sizes=[[shape.size[0]] * 3], colors=[color],
                                        fill_mode="solid")
        else:
            axis, angle = _z_to_axis(shape.axis)
            radius, length = shape.size
            rotation = rr.RotationAxisAngle(axis=axis, angle=angle)
            if shape.kind == "capsule":
                # Rerun's capsule runs from its origin along +z; start it half a length below the centre.
                direction = {"x": [1.0, 0.0, 0.0], "y": [0.0, 1.0, 0.0], "z": [0.0, 0.0, 1.0]}[shape.axis]
                start = (np.asarray(pos) - 0.5 * length * np.asarray(direction)).tolist()
                archetype = rr.Capsules3D(lengths=[length], radii=[radius], translations=[start],
                                          rotation_axis_angles=[rotation], colors=[color])
            else:
                archetype = rr.Cylinders3D(lengths=[length], radii=[radius], centers=[pos],
                                           rotation_axis_angles=[rotation], colors=[color], fill_mode="solid")
        self.stream.log(entity, archetype, static=True)

    def log_step(self, state, plant_context, command: np.ndarray, torque: np.ndarray) -> None:
        """Log one control step: link poses, base path, torques, commands, velocities, attitude."""
        import rerun as rr

        stream = self.stream
        stream.set_time("time", duration=float(state.time))
        plant = self.bodies[0][1].GetParentPlant()
        for name, body in self.bodies:
            pose = plant.EvalBodyPoseInWorld(plant_context, body)
            w, x, y, z = pose.rotation().ToQuaternion().wxyz()
            stream.log(f"world/robot/{name}", rr.Transform3D(translation=pose.translation(),
                                                             quaternion=rr.Quaternion(xyzw=[x, y, z, w])))
        self.base_path.append(state.base_position.tolist())
        if self.step % self.path_every == 0:
            stream.log("world/base_path", rr.LineStrips3D([self.base_path], colors=[(230, 60, 60)]))
        self.step += 1
        for joint, tau in zip(self.joint_names, torque, strict=True):
            stream.log(f"torques/{joint}", rr.Scalars(float(tau)))
        measured = (state.base_lin_vel[0], state.base_lin_vel[1], state.base_ang_vel[2])
        for key, cmd, value in zip(("vx", "vy", "wz"), command, measured, strict=True):
            stream.log(f"commands/{key}", rr.Scalars(float(cmd)))
            stream.log(f"velocity/{key}", rr.Scalars(float(value)))
        roll, pitch, _ = state.roll_pitch_yaw
        stream.log("attitude/roll", rr.Scalars(float(roll)))
        stream.log("attitude/pitch", rr.Scalars(float(pitch)))

    def finish(self) -> None:
        """Flush and close the file."""
        import rerun as rr

        if self.stream is not None:
            self.stream.log("world/base_path", rr.LineStrips3D([self.base_path], colors=[(230, 60, 60)]))
            self.stream.flush()
            self.stream.disconnect()
            self.stream = None
