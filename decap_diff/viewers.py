"""Newton's own viewers for ``python -m decap_diff.play``: a headless MP4 (``--video``) and live viewers
(``--viewer viser|gl``).

Both are recorders of the deployment loop (the interface of :class:`decap_diff.deploy.recording.RerunRecorder`:
``begin``, ``log_step``, ``end``, ``finish``) and show world 0 of each controller, one controller after the other.

- ``--video FILE.mp4``: :class:`newton.viewer.ViewerGL` headless (an EGL context, e.g. Mesa's software renderer
  on a machine without a display), a camera that follows the base, frames encoded by imageio's ffmpeg. Needs the
  ``viewer`` extra (pyglet, imageio, imageio-ffmpeg) and a system EGL library; without one it stops with a message
  that says so (``--rerun`` needs neither).
- ``--viewer viser``: :class:`newton.viewer.ViewerViser`, a web page (``http://localhost:PORT``), paced to real time.
- ``--viewer gl``: :class:`newton.viewer.ViewerGL` in a window (needs a display), paced to real time.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np

VIEWERS = ("none", "viser", "gl")
"""Values of ``play --viewer``."""

EXTRA = "pip install -e '.[viewer]'"


class ViewerUnavailable(RuntimeError):
    """A viewer that cannot start on this machine; the message says why and what works instead."""


def _import_pyglet(headless: bool):
    """pyglet, set up for an EGL context when ``headless``; torch's triton first (imported after pyglet's GL
    libraries, it crashes the process on import)."""
    try:
        import triton  # noqa: F401
    except ImportError:
        pass
    try:
        import pyglet
    except ImportError as exc:
        raise ViewerUnavailable(f"Newton's GL viewer needs pyglet: {EXTRA}") from exc
    if headless:
        pyglet.options["headless"] = True
    return pyglet


class _NewtonRecorder:
    """Shows world 0 of a :class:`decap_diff.play.NewtonSimulator` in a Newton viewer, one controller at a time."""

    def __init__(self, viewer, every: int = 1) -> None:
        self.viewer, self.every = viewer, max(1, every)
        self.model = None
        self.steps = 0

    def begin(self, sim, controller: str, schedule, seed: int) -> None:
        if sim.env.model is not self.model:
            self.model = sim.env.model
            self.viewer.set_model(self.model)
            self.viewer.set_visible_worlds([0])
        self.steps = 0

    def log_step(self, sim, controller: str, step) -> None:
        self.steps += 1
        if (self.steps - 1) % self.every:
            return
        self._frame(sim, float(step.time), np.asarray(step.base_position, dtype=float))

    def _frame(self, sim, t: float, base: np.ndarray) -> None:
        self.viewer.begin_frame(t)
        self.viewer.log_state(sim.env.state_0)
        self.viewer.end_frame()

    def end(self, controller: str) -> None:
        pass

    def finish(self) -> None:
        self.viewer.close()


class VideoRecorder(_NewtonRecorder):
    """An MP4 of world 0 of every controller, rendered headless, the camera following the base.

    Args:
        path: The video file (``.mp4``).
        control_dt: The policy period [s] (the loop logs one step per period).
        fps: Frames per second (the nearest divisor of the control rate is used).
        size: Width and height [px].
    """

    def __init__(self, path: str | Path, control_dt: float, fps: float = 25.0, size: tuple[int, int] = (640, 360)):
        _import_pyglet(headless=True)
        try:
            import imageio.v2 as imageio
        except ImportError as exc:
            raise ViewerUnavailable(f"--video needs imageio and imageio-ffmpeg: {EXTRA}") from exc
        import newton.viewer

        try:
            viewer = newton.viewer.ViewerGL(width=size[0], height=size[1], headless=True)
        except Exception as exc:  # pyglet raises its own types for a missing EGL / GL context
            raise ViewerUnavailable(f"--video: no headless OpenGL renderer on this machine ({type(exc).__name__}: "
                                    f"{exc}); it needs an EGL library (e.g. Mesa's libEGL). --rerun FILE.rrd needs "
                                    "none") from exc
        every = max(1, round(1.0 / (fps * control_dt)))
        super().__init__(viewer, every)
        self.path = Path(path)
        self.fps = 1.0 / (every * control_dt)
        self.writer = imageio.get_writer(str(self.path), format="FFMPEG", fps=self.fps, macro_block_size=1)
        self.frames = 0

    def _frame(self, sim, t: float, base: np.ndarray) -> None:
        # behind and above the base, looking along +x at it: 1.4 m back, 0.9 m to the side, 0.7 m up
        offset = np.array([-1.4, -0.9, 0.7])
        yaw = math.degrees(math.atan2(-offset[1], -offset[0]))
        pitch = -math.degrees(math.atan2(offset[2], math.hypot(offset[0], offset[1])))
        import warp as wp

        self.viewer.set_camera(wp.vec3(*(base + offset)), pitch, yaw)
        super()._frame(sim, t, base)
        self.writer.append_data(self.viewer.get_frame().numpy())
        self.frames += 1

    def finish(self) -> None:
        self.writer.close()
        super().finish()


class LiveRecorder(_NewtonRecorder):
    """A live Newton viewer (viser or a GL window), paced so that simulated time runs at wall-clock speed.

    Args:
        kind: ``viser`` or ``gl``.
        control_dt: The policy period [s].
        port: The viser server's port.
    """

    def __init__(self, kind: str, control_dt: float, port: int = 8080) -> None:
        import newton.viewer

        if kind == "viser":
            try:
                viewer = newton.viewer.ViewerViser(port=port, verbose=False)
            except ImportError as exc:
                raise ViewerUnavailable(f"--viewer viser needs viser: {EXTRA}") from exc
            print(f"viser viewer: open http://localhost:{port}", flush=True)
        elif kind == "gl":
            _import_pyglet(headless=False)
            try:
                viewer = newton.viewer.ViewerGL()
            except Exception as exc:
                raise ViewerUnavailable(f"--viewer gl: no window could be opened ({type(exc).__name__}: {exc}); on "
                                        "a machine without a display use --viewer viser, --video or --rerun") from exc
        else:
            raise ValueError(f"viewer {kind!r}: valid: {', '.join(VIEWERS[1:])}")
        super().__init__(viewer)
        self.control_dt = control_dt
        self.started = 0.0

    def begin(self, sim, controller: str, schedule, seed: int) -> None:
        super().begin(sim, controller, schedule, seed)
        self.started = time.perf_counter()

    def _frame(self, sim, t: float, base: np.ndarray) -> None:
        ahead = t - (time.perf_counter() - self.started)
        if ahead > 0:
            time.sleep(ahead)
        super()._frame(sim, t, base)
