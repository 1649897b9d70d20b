"""The rerun (``.rrd``) recording of deployment rollouts, for every simulator: ground, robot, torques, commands.

One recording holds the first world of one or more rollouts (Newton's ``play``: one per controller; Drake: one
rollout), fed by :func:`decap_diff.deploy.loop.run_rollouts`. Entities (timeline ``time``, simulated seconds):

- ``world/info``: what was run; ``world/ground`` and ``world/terrain``: the ground and its boxes (static);
- ``world/<controller>/robot/<link>``: link poses, the spec's collision primitives as static children;
  ``world/<controller>/base_path``: the base trajectory; ``world/<controller>/info``: seed and command schedule;
- ``<controller>/torques/<joint>``: applied joint torques [N·m]; ``<controller>/commands/{vx,vy,wz}`` and
  ``<controller>/velocity/{vx,vy,wz}`` (base frame, [m/s] and [rad/s]); ``<controller>/attitude/{roll,pitch}``
  [rad];
- ``<controller>/prior/weight``: weight w of the PD term in the torque law (0 torque, 1 position and assisted) and
  ``<controller>/prior/pd_share``: the PD part's share of Σ|τ| (τ − τ_ff against τ_ff).

rerun is imported when the recording opens.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from decap_diff.commands import CommandSegment

LINK_COLOR = (70, 130, 180)
FOOT_COLOR = (220, 120, 40)
GROUND_COLOR = (115, 115, 120)
BOX_COLOR = (158, 133, 97)
PATH_COLOR = (230, 60, 60)


def _z_to_axis(axis: str) -> tuple[list[float], float]:
    """Axis-angle turning +z onto the link axis ``x``, ``y`` or ``z``."""
    return {"x": ([0.0, 1.0, 0.0], math.pi / 2), "y": ([1.0, 0.0, 0.0], -math.pi / 2),
            "z": ([0.0, 0.0, 1.0], 0.0)}[axis]


def shape_archetype(shape, color):
    """A rerun archetype of one spec collision primitive in its link frame."""
    import rerun as rr

    pos = list(shape.pos)
    if shape.kind == "box":
        return rr.Boxes3D(centers=[pos], half_sizes=[[s / 2 for s in shape.size]], colors=[color], fill_mode="solid")
    if shape.kind == "sphere":
        return rr.Ellipsoids3D(centers=[pos], half_sizes=[[shape.size[0]] * 3], colors=[color], fill_mode="solid")
    axis, angle = _z_to_axis(shape.axis)
    radius, length = shape.size
    rotation = rr.RotationAxisAngle(axis=axis, angle=angle)
    if shape.kind == "capsule":
        # Rerun's capsule runs from its origin along +z; start it half a length below the centre.
        direction = {"x": [1.0, 0.0, 0.0], "y": [0.0, 1.0, 0.0], "z": [0.0, 0.0, 1.0]}[shape.axis]
        start = (np.asarray(pos) - 0.5 * length * np.asarray(direction)).tolist()
        return rr.Capsules3D(lengths=[length], radii=[radius], translations=[start], rotation_axis_angles=[rotation],
                             colors=[color])
    return rr.Cylinders3D(lengths=[length], radii=[radius], centers=[pos], rotation_axis_angles=[rotation],
                          colors=[color], fill_mode="solid")


class RerunRecorder:
    """Feeds rollouts into one rerun recording saved to ``path`` (see the module docstring).

    :func:`~decap_diff.deploy.loop.run_rollouts` calls ``begin``, ``log_step`` every control period and ``end``
    per rollout; call :meth:`finish` after the last.

    Args:
        path: Destination ``.rrd`` file (parent folders are created).
        info: Text of ``world/info`` (what was run).
        application: rerun application id.
        recording_id: rerun recording id.
        path_every: Re-log the base path every this many control steps.
    """

    def __init__(self, path: str | Path, info: str = "", application: str = "decap_diff", recording_id: str = "",
                 path_every: int = 10) -> None:
        self.path = Path(path)
        self.info = info
        self.application = application
        self.recording_id = recording_id or self.path.stem
        self.path_every = path_every
        self.stream: Any = None
        self.ground_logged = False
        self.joint_names: list[str] = []
        self.base_path: list[list[float]] = []
        self.step = 0

    def _open(self) -> None:
        import rerun as rr

        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.stream = rr.RecordingStream(self.application, recording_id=self.recording_id)
        self.stream.save(self.path)
        self.stream.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        self.stream.log("world/info", rr.TextDocument(self.info), static=True)

    def begin(self, sim, controller: str, schedule: Sequence[CommandSegment], seed: int) -> None:
        """Log the ground (once), one rollout's static link shapes and its seed and command schedule."""
        import rerun as rr

        if self.stream is None:
            self._open()
        stream, terrain, spec = self.stream, sim.terrain, sim.spec
        if not self.ground_logged:
            x0, y0, x1, y1 = terrain.bounds
            stream.log("world/ground", rr.Boxes3D(centers=[[0.5 * (x0 + x1), 0.5 * (y0 + y1), -0.005]],
                                                  half_sizes=[[0.5 * (x1 - x0), 0.5 * (y1 - y0), 0.005]],
                                                  colors=[GROUND_COLOR], fill_mode="solid"), static=True)
            centers, half_extents = terrain.boxes(depth=0.01)
            if len(centers):
                stream.log("world/terrain", rr.Boxes3D(centers=centers, half_sizes=half_extents, colors=[BOX_COLOR],
                                                       fill_mode="solid"), static=True)
            self.ground_logged = True
        for link in spec.links:
            color = FOOT_COLOR if link.name in spec.feet else LINK_COLOR
            for k, shape in enumerate(link.shapes):
                stream.log(f"world/{controller}/robot/{link.name}/shape_{k}", shape_archetype(shape, color),
                           static=True)
        ground = "custom" if terrain.cfg is None else (f"{terrain.cfg.kind} level {terrain.cfg.roughness} seed "
                                                       f"{terrain.cfg.seed}")
        commands = "; ".join(f"{s.name} {s.start:.1f}-{s.end:.1f} s {s.command}" for s in schedule)
        stream.log(f"world/{controller}/info", rr.TextDocument(f"seed {seed}\nrobot {spec.name}\nterrain {ground}\n"
                                                               f"commands {commands}"), static=True)
        self.joint_names = list(sim.joint_names)
        self.base_path, self.step = [], 0

    def log_step(self, sim, controller: str, step) -> None:
        """Log one control period of world 0 (a :class:`decap_diff.deploy.loop.StepSample`)."""
        import rerun as rr

        stream = self.stream
        stream.set_time("time", duration=float(step.time))
        names, poses = sim.body_poses(0)
        for name, pose in zip(names, poses, strict=True):
            stream.log(f"world/{controller}/robot/{name}",
                       rr.Transform3D(translation=pose[:3], quaternion=rr.Quaternion(xyzw=pose[3:7])))
        self.base_path.append([float(v) for v in step.base_position])
        if self.step % self.path_every == 0:
            stream.log(f"world/{controller}/base_path", rr.LineStrips3D([self.base_path], colors=[PATH_COLOR]))
        self.step += 1
        for joint, tau in zip(self.joint_names, step.torque, strict=True):
            stream.log(f"{controller}/torques/{joint}", rr.Scalars(float(tau)))
        measured = (step.lin_vel[0], step.lin_vel[1], step.ang_vel[2])
        for key, cmd, value in zip(("vx", "vy", "wz"), step.command, measured, strict=True):
            stream.log(f"{controller}/commands/{key}", rr.Scalars(float(cmd)))
            stream.log(f"{controller}/velocity/{key}", rr.Scalars(float(value)))
        stream.log(f"{controller}/attitude/roll", rr.Scalars(float(step.rpy[0])))
        stream.log(f"{controller}/attitude/pitch", rr.Scalars(float(step.rpy[1])))
        pd_abs = float(np.abs(np.asarray(step.torque) - step.feedforward).sum())
        ff_abs = float(np.abs(step.feedforward).sum())
        stream.log(f"{controller}/prior/weight", rr.Scalars(float(step.pd_weight)))
        stream.log(f"{controller}/prior/pd_share", rr.Scalars(pd_abs / max(pd_abs + ff_abs, 1e-9)))

    def end(self, controller: str) -> None:
        """Log a rollout's whole base path."""
        import rerun as rr

        if self.stream is not None and self.base_path:
            self.stream.log(f"world/{controller}/base_path", rr.LineStrips3D([self.base_path], colors=[PATH_COLOR]))

    def finish(self) -> None:
        """Flush and close the file."""
        if self.stream is not None:
            self.stream.flush()
            self.stream.disconnect()
            self.stream = None


class Recorders:
    """Several recorders fed as one (a rerun file, a video and a live viewer at once)."""

    def __init__(self, recorders: Sequence) -> None:
        self.recorders = list(recorders)

    def begin(self, sim, controller: str, schedule: Sequence[CommandSegment], seed: int) -> None:
        for recorder in self.recorders:
            recorder.begin(sim, controller, schedule, seed)

    def log_step(self, sim, controller: str, step) -> None:
        for recorder in self.recorders:
            recorder.log_step(sim, controller, step)

    def end(self, controller: str) -> None:
        for recorder in self.recorders:
            recorder.end(controller)

    def finish(self) -> None:
        """Finish every recorder, also when one of them fails (the first failure is raised after)."""
        failure = None
        for recorder in self.recorders:
            try:
                recorder.finish()
            except Exception as exc:  # noqa: BLE001 (re-raised below)
                failure = failure or exc
        if failure is not None:
            raise failure
