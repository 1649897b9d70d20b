"""Newton's viewers in play (decap_diff.viewers): a headless MP4 of a trained policy walking (CPU, EGL), the viser
page, and clear refusals where a viewer cannot start."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import urllib.request
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
POLICY = ROOT / "experiments" / "results" / "go1_h100_switch" / "robust" / "policy.pt"


def _egl_or_skip(folder: Path):
    from decap_diff.viewers import VideoRecorder, ViewerUnavailable

    try:
        VideoRecorder(folder / "probe.mp4", control_dt=0.02).finish()
    except ViewerUnavailable as error:
        if "no headless OpenGL renderer" in str(error):
            pytest.skip(str(error))  # a machine without EGL: the error says so, which is the behaviour
        raise


def test_play_writes_a_video_of_a_walking_policy_that_follows_the_robot(tmp_path):
    pytest.importorskip("pyglet")
    imageio = pytest.importorskip("imageio.v2")
    _egl_or_skip(tmp_path)
    video, report = tmp_path / "go1.mp4", tmp_path / "play.json"
    result = subprocess.run([sys.executable, "-m", "decap_diff.play", str(POLICY), "--controllers", "torque",
                             "--duration", "2", "--commands", "constant:0.4,0,0", "--device", "cpu",
                             "--video", str(video), "--json", str(report)],
                            capture_output=True, text=True, cwd=ROOT, timeout=600)
    assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-2000:]
    assert f"video: {video}" in result.stdout
    assert json.loads(report.read_text())["records"][0]["metrics"]["outcome"] == "ok"
    frames = np.stack(list(imageio.get_reader(str(video), format="ffmpeg").iter_data()))
    assert frames.shape == (50, 360, 640, 3)  # 2 s at 25 frames/s (every second control step), 640 x 360
    # the robot is what changes: the camera follows the base, so the ground's checkers slide and the legs swing
    changed = np.abs(frames[1:].astype(int) - frames[:-1].astype(int)).max(axis=-1) > 16
    assert changed.mean() > 0.005
    # and it stays in view: what changes lies about the centre of the frame
    ys, xs = np.nonzero(changed.any(axis=0))
    assert abs(np.median(xs) - 320) < 160 and abs(np.median(ys) - 180) < 120


def test_viser_serves_the_rollout_on_its_port():
    pytest.importorskip("viser")
    from decap_diff.play import PlayCfg, run_controller
    from decap_diff.policies.bundle import load_bundle
    from decap_diff.viewers import LiveRecorder

    with socket.socket() as s:
        s.bind(("", 0))
        port = s.getsockname()[1]
    recorder = LiveRecorder("viser", control_dt=0.02, port=port)
    try:
        run = run_controller(load_bundle(POLICY), "torque", PlayCfg(duration=0.2, device="cpu"), recorder)
        page = urllib.request.urlopen(f"http://localhost:{port}", timeout=10)
        assert page.status == 200 and b"<html" in page.read().lower()
    finally:
        recorder.finish()
    assert run.timing["loop_wall_s"] >= 0.19  # paced to real time: 0.2 s simulated


@pytest.mark.skipif(bool(os.environ.get("DISPLAY")), reason="a display exists: the window would open")
def test_a_gl_window_without_a_display_is_refused_clearly():
    pytest.importorskip("pyglet")
    result = subprocess.run([sys.executable, "-m", "decap_diff.play", str(POLICY), "--controllers", "torque",
                             "--duration", "0.1", "--device", "cpu", "--viewer", "gl"],
                            capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert result.returncode == 2, result.stdout[-2000:] + result.stderr[-2000:]
    assert "--viewer gl: no window could be opened" in result.stderr
    assert "use --viewer viser, --video or --rerun" in result.stderr
