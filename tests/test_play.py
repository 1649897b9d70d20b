"""Newton player and the Newton-vs-Drake comparison: recordings, JSON metrics, the deployment torque laws, bad
bundles, and ``verify/sim2sim.py`` end to end.

Bundles are built here from tiny random (or zeroed, bias-only) actors on Go1, with the observation layout the env
itself reports (``LeggedEnv.observation_layout``). The torque-law bundle lists its joints in legged_gym's order
(FR, FL, RR, RL), unlike the spec's (FL, FR, RL, RR), so the by-name joint mapping is exercised too.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from decap_diff.policies.bundle import Gains, NetworkSpec, ObsTerm, PolicyBundle, save_bundle
from decap_diff.policies.networks import build_actor
from decap_diff.robots import get_spec

ROOT = Path(__file__).resolve().parents[1]
SPEC = get_spec("go1")
LEGGED_GYM_ORDER = [f"{leg}_{part}_joint" for leg in ("FR", "FL", "RR", "RL") for part in ("hip", "thigh", "calf")]
TORQUE_SCALE, POSITION_SCALE = 8.0, 0.25
METRIC_KEYS = {"fell", "fall_reason", "fall_time", "survival_time", "roll_rms", "roll_max", "pitch_rms", "pitch_max",
               "lin_vel_error_rms", "yaw_rate_error_rms", "torque_abs_mean", "torque_rms", "torque_max",
               "torque_limit_fraction", "power_mean", "foot_contact_fraction", "distance", "base_height_mean",
               "base_height_min", "samples", "outcome", "travel", "commanded_travel", "collapsed_s"}


def _quiet_warp() -> None:
    import warp as wp

    wp.config.log_level = wp.LOG_WARNING


@pytest.fixture(scope="module")
def obs_layout() -> list[ObsTerm]:
    """The env's own policy observation layout (a one-world Go1 env)."""
    _quiet_warp()
    torch.set_num_threads(1)
    from decap_diff.sim.env import EnvCfg, LeggedEnv
    from decap_diff.sim.model import SimCfg

    env = LeggedEnv(EnvCfg(robot="go1", action_mode="torque"), SimCfg(device="cpu", world_count=1))
    return [ObsTerm(**term) for term in env.observation_layout()]


def _bundle(layout: list[ObsTerm], *, joints: list[str] | None = None, torque_bias: np.ndarray | None = None,
            position_bias: np.ndarray | None = None, robot: str = "go1", seed: int = 0) -> PolicyBundle:
    """A Go1 bundle of two small actors: random (weights x 0.1) or, with biases, zero weights and those outputs.

    Biases are raw outputs a in the bundle's joint order (τ_ff = 8 a, q* = default + 0.25 a).
    """
    joints = list(joints or SPEC.joint_names)
    dim = sum(term.dim for term in layout)
    arch = {"type": "mlp", "input_dim": dim, "output_dim": len(joints), "hidden_dims": [16, 16],
            "activation": "elu", "obs_normalization": False}
    torch.manual_seed(seed)
    actors = {"torque": build_actor(arch), "position": build_actor(arch)}
    for name, bias in (("torque", torque_bias), ("position", position_bias)):
        for parameter in actors[name].parameters():
            parameter.data.mul_(0.1 if bias is None else 0.0)
        if bias is not None:
            actors[name].mlp[-1].bias.data = torch.as_tensor(bias, dtype=torch.float32)
    effort = {j.name: j.effort for j in SPEC.actuated_joints}
    per = {name: [table[n] for n in joints] for name, table in (("kp", SPEC.kp), ("kd", SPEC.kd),
                                                                  ("dkp", SPEC.deploy_kp), ("dkd", SPEC.deploy_kd))}
    return PolicyBundle(
        robot=robot,
        joint_names=joints,
        default_joint_pos=[SPEC.default_joint_pos[n] for n in joints],
        control_dt=0.02,
        sim_dt=0.005,
        obs_layout=list(layout),
        obs_clip=100.0,
        action_clip=100.0,
        torque_limits=[effort[n] for n in joints],
        networks={
            "torque": NetworkSpec(arch, actors["torque"].state_dict(), "torque", TORQUE_SCALE),
            "position": NetworkSpec(arch, actors["position"].state_dict(), "position", POSITION_SCALE,
                                    Gains(per["kp"], per["kd"])),
        },
        deployment_gains=Gains(per["dkp"], per["dkd"]),
    )


@pytest.fixture(scope="module")
def tiny_path(obs_layout, tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("play") / "tiny.pt"
    save_bundle(_bundle(obs_layout), path)
    return path


def _entities(rrd: Path) -> str:
    """``rerun rrd print`` of a recording (empty when the rerun CLI is not installed)."""
    exe = shutil.which("rerun", path=str(Path(sys.executable).parent)) or shutil.which("rerun")
    if exe is None:
        return ""
    return subprocess.run([exe, "rrd", "print", str(rrd)], capture_output=True, text=True, timeout=60).stdout


# --- the shared definitions ----------------------------------------------------------------------------------------


def test_roll_pitch_yaw_is_drakes_and_fall_reasons_are_ordered():
    from pydrake.math import RollPitchYaw

    from decap_diff.metrics import fall_reason, roll_pitch_yaw

    for rpy in ([0.1, -0.2, 0.3], [-0.9, 0.7, -2.5], [0.0, 0.0, 0.0]):
        w, x, y, z = RollPitchYaw(*rpy).ToQuaternion().wxyz()
        np.testing.assert_allclose(roll_pitch_yaw(np.array([x, y, z, w])), rpy, atol=1e-12)
    args = {"roll": 0.0, "pitch": 0.0, "height": 0.3, "max_tilt": 1.0, "min_height": 0.1}
    assert fall_reason(True, [], **args) is None
    assert fall_reason(False, ["trunk"], **args) == "diverged"
    assert fall_reason(True, ["FL_thigh", "trunk"], **{**args, "roll": 2.0}) == "contact:FL_thigh"
    assert fall_reason(True, [], **{**args, "pitch": -1.2, "height": 0.0}) == "attitude"
    assert fall_reason(True, [], **{**args, "height": 0.05}) == "height"


# --- the CLI ----------------------------------------------------------------------------------------------------


def test_play_writes_recording_and_json_with_the_drake_metrics(tiny_path, tmp_path, capsys):
    from decap_diff.play import main

    _quiet_warp()
    rrd, out = tmp_path / "play.rrd", tmp_path / "play.json"
    assert main([str(tiny_path), "--device", "cpu", "--duration", "0.4", "--worlds", "2", "--seed", "3",
                 "--rerun", str(rrd), "--json", str(out), "-q"]) == 0
    assert "assisted" in capsys.readouterr().out  # the summary table
    report = json.loads(out.read_text())
    assert report["format"] == "decap_diff.play" and report["simulator"] == "newton"
    assert report["settings"]["seeds"] == [3, 4]
    records = report["records"]
    assert [(r["controller"], r["seed"]) for r in records] == [(c, s) for c in ("position", "torque", "assisted")
                                                               for s in (3, 4)]
    from decap_diff.commands import command_schedule

    for record in records:
        assert set(record["metrics"]) == METRIC_KEYS
        assert record["level"] == 0
        segments = command_schedule(record["seed"], 0.4, report["settings"]["command_range"])
        assert [s["command"] for s in record["commands"]] == [list(s.command) for s in segments]
        if not record["metrics"]["fell"]:
            assert record["metrics"]["samples"] == 20 and record["metrics"]["survival_time"] == pytest.approx(0.4)
    assert {row["controller"] for row in report["aggregates"]} == {"position", "torque", "assisted"}
    assert all("fall_rate" in row and "lin_vel_error_rms_mean" in row for row in report["aggregates"])

    assert rrd.stat().st_size > 1000
    printed = _entities(rrd)
    if printed:
        for entity in ("/world/ground", "/world/assisted/robot/trunk", "/world/torque/robot/FL_calf/shape_0",
                       "/assisted/torques/FL_hip_joint", "/torque/prior/weight", "/position/velocity/vx",
                       "/position/commands/wz"):
            assert entity in printed, entity


def test_policy_observation_is_the_envs(obs_layout, tiny_path):
    from decap_diff.play import PlayCfg, build_env, policy_observation
    from decap_diff.policies.bundle import load_bundle

    bundle = load_bundle(tiny_path)
    env = build_env(bundle, "torque", PlayCfg(duration=0.1, worlds=2, device="cpu"))
    env.set_commands(torch.tensor([[0.4, 0.0, 0.1], [0.0, -0.2, 0.3]]))
    actor = bundle.actor("torque")
    for _ in range(3):
        obs = policy_observation(env, bundle)
        torch.testing.assert_close(obs, env.obs_policy)
        env.step(actor(obs))


def test_a_low_stance_is_no_fall_in_newton(obs_layout):
    """Crouching (thighs +0.6, calves −0.8 rad) the Go1 stands upright with its base near 0.11 m: no fall.

    The env it was trained in never ends an episode on base height; the go1_decap H100 position policy walks with
    its base at 0.08-0.12 m, which the old default (0.4 x spawn height, 0.136 m) called a fall at about 1 s in
    every rollout. The default threshold is now where the level trunk reaches the ground (0.057 m). The network
    eases into the crouch, a_t = (1 − r)·a_{t−1} + r·a_crouch from its own ``last_action`` (ELU kept linear by an
    offset), so the drop from the spawn height does not slam the trunk down.
    """
    from decap_diff.play import PlayCfg, run_controller

    _quiet_warp()
    rate, offset = 0.05, 50.0
    crouch = np.array([{"hip": 0.0, "thigh": 0.6, "calf": -0.8}[n.split("_")[1]] for n in SPEC.joint_names])
    bundle = _bundle(obs_layout)
    dim = sum(term.dim for term in obs_layout)
    start = sum(term.dim for term in obs_layout[:[term.name for term in obs_layout].index("last_action")])
    arch = {"type": "mlp", "input_dim": dim, "output_dim": 12, "hidden_dims": [12, 12], "activation": "elu",
            "obs_normalization": False}
    actor = build_actor(arch)
    with torch.no_grad():
        actor.mlp[0].weight.zero_()
        actor.mlp[0].weight[:, start:start + 12] = torch.eye(12)
        actor.mlp[0].bias.fill_(offset)
        actor.mlp[2].weight.copy_(torch.eye(12))
        actor.mlp[2].bias.zero_()
        actor.mlp[4].weight.copy_((1.0 - rate) * torch.eye(12))
        actor.mlp[4].bias.copy_(torch.as_tensor(rate * crouch / POSITION_SCALE - (1.0 - rate) * offset))
    bundle.networks["position"] = NetworkSpec(arch, actor.state_dict(), "position", POSITION_SCALE,
                                              bundle.networks["position"].pd_gains)
    metrics = run_controller(bundle, "position", PlayCfg(duration=2.0, device="cpu")).records[0]["metrics"]
    assert not metrics["fell"], metrics
    assert 0.08 < metrics["base_height_min"] < 0.4 * SPEC.spawn_height, metrics  # measured 0.111 m
    assert metrics["pitch_max"] < 0.2, metrics  # 0.13 rad


# --- the deployment torque laws -----------------------------------------------------------------------------------


def _frozen_step(state_in, state_out, control, contacts, dt) -> None:
    """A solver step that keeps the state, so every substep's torque comes from one known (q, q̇)."""
    import warp as wp

    wp.copy(state_out.joint_q, state_in.joint_q)
    wp.copy(state_out.joint_qd, state_in.joint_qd)
    wp.copy(state_out.body_q, state_in.body_q)
    wp.copy(state_out.body_qd, state_in.body_qd)


@pytest.mark.parametrize("controller", ["assisted", "position", "torque"])
def test_controller_applies_its_torque_law(obs_layout, controller):
    """τ = clamp(τ_ff + kp (q* − q) − kd q̇) with each controller's τ_ff, q* and gains, worked out by hand."""
    from decap_diff.play import PlayCfg, build_env, run_controller
    from decap_diff.sim.model import FREE_COORDS, FREE_DOFS

    rng = np.random.default_rng(1)
    a_torque = rng.uniform(-0.5, 0.5, 12)  # raw outputs, bundle (legged_gym) joint order
    a_position = rng.uniform(-0.5, 0.5, 12)
    bundle = _bundle(obs_layout, joints=LEGGED_GYM_ORDER, torque_bias=a_torque, position_bias=a_position)
    cfg = PlayCfg(duration=0.02, worlds=2, device="cpu", graph=False)  # one control step, eager substeps
    env = build_env(bundle, controller, cfg)
    env.solver.step = _frozen_step
    q = torch.as_tensor(SPEC.per_joint(SPEC.default_joint_pos) + rng.uniform(-0.3, 0.3, (2, 12)), dtype=torch.float32)
    qd = torch.as_tensor(rng.uniform(-2.0, 2.0, (2, 12)), dtype=torch.float32)
    env.joint_q[:, FREE_COORDS:] = q
    env.joint_qd[:, FREE_DOFS:] = qd

    run = run_controller(bundle, controller, cfg, env=env)

    # Hand computation in the bundle's joint order.
    to_bundle = [SPEC.joint_names.index(n) for n in LEGGED_GYM_ORDER]
    q_b, qd_b = q.numpy()[:, to_bundle], qd.numpy()[:, to_bundle]
    default = np.array([SPEC.default_joint_pos[n] for n in LEGGED_GYM_ORDER])
    target = default + POSITION_SCALE * a_position
    if controller == "assisted":
        kp, kd = [np.array([table[n] for n in LEGGED_GYM_ORDER]) for table in (SPEC.deploy_kp, SPEC.deploy_kd)]
        tau = TORQUE_SCALE * a_torque + kp * (target - q_b) - kd * qd_b
    elif controller == "position":
        kp, kd = [np.array([table[n] for n in LEGGED_GYM_ORDER]) for table in (SPEC.kp, SPEC.kd)]
        tau = kp * (target - q_b) - kd * qd_b
    else:
        tau = np.broadcast_to(TORQUE_SCALE * a_torque, (2, 12))
    limit = np.array([{j.name: j.effort for j in SPEC.actuated_joints}[n] for n in LEGGED_GYM_ORDER])
    expected = np.clip(tau, -limit, limit)
    applied = env.joint_torque.numpy()[:, to_bundle]
    np.testing.assert_allclose(applied, expected, rtol=1e-5, atol=1e-4)
    assert run.records[0]["metrics"]["samples"] == 1
    np.testing.assert_allclose(env.pd_weight.numpy(), 0.0 if controller == "torque" else 1.0)


# --- bad input ----------------------------------------------------------------------------------------------------


def _with_term(layout: list[ObsTerm], index: int, **changes) -> list[ObsTerm]:
    out = list(layout)
    term = out[index]
    out[index] = ObsTerm(**{**term.to_dict(), **changes})
    return out


def test_bundles_that_do_not_fit_the_env_fail_clearly(obs_layout, tmp_path, capsys):
    from decap_diff.play import PlayError, check_bundle, main

    names = [t.name for t in obs_layout]
    vel = names.index("joint_vel")
    cases = {
        "robot 'spot'": _bundle(obs_layout, robot="spot"),
        "no such observation term": _with_term(obs_layout, 0, name="height_scan"),
        "scale 1.0, the env's is 0.05": _with_term(obs_layout, vel, scale=1.0),
    }
    for expected, case in cases.items():
        bundle = case if isinstance(case, PolicyBundle) else _bundle(case)
        with pytest.raises(PlayError, match=expected):
            check_bundle(bundle, "case.pt")
    crouched = _bundle(obs_layout)
    crouched.default_joint_pos[1] += 0.2
    with pytest.raises(PlayError, match="default_joint_pos differs"):
        check_bundle(crouched)
    renamed = _bundle(obs_layout)
    renamed.joint_names = [n.replace("_joint", "") for n in SPEC.joint_names]
    with pytest.raises(PlayError, match="joint_names do not match robot 'go1'"):
        check_bundle(renamed)

    path = tmp_path / "bad.pt"
    save_bundle(_bundle(_with_term(obs_layout, vel, scale=1.0)), path)
    assert main([str(path), "--device", "cpu", "--duration", "0.1"]) == 2
    err = capsys.readouterr().err
    assert "error:" in err and "joint_vel" in err
    assert main([str(tmp_path / "missing.pt"), "--device", "cpu"]) == 2
    assert main([str(path), "--controller", "walk"]) == 2


# --- sim2sim -------------------------------------------------------------------------------------------------------


def test_verify_imports_no_warp():
    code = ("import sys, verify.sim2sim, verify.rollout, verify.report, decap_diff.metrics, decap_diff.commands; "
            "bad = [m for m in ('warp', 'newton', 'decap_diff.sim') if m in sys.modules]; "
            "sys.exit(f'imported {bad}' if bad else 0)")
    subprocess.run([sys.executable, "-c", code], cwd=ROOT, check=True, timeout=120)


def test_sim2sim_writes_its_files(tiny_path, tmp_path, monkeypatch, capsys):
    import verify.sim2sim
    from verify.sim2sim import main

    out = tmp_path / "s2s"
    argv = [str(tiny_path), "--seeds", "1", "--duration", "1", "--out", str(out), "--device", "cpu", "--jobs", "1",
            "-q"]
    assert main(argv) == 0
    for name in ("sim2sim.json", "sim2sim.md", "sim2sim.png", "newton.json", "newton.log"):
        assert (out / name).stat().st_size > 0, name
    assert not list(out.glob("*.new"))
    # a later run whose Newton side fails leaves the last report's files as they were
    kept = {name: (out / name).read_bytes() for name in ("newton.json", "newton.log", "sim2sim.json")}
    monkeypatch.setattr(verify.sim2sim, "newton_command",
                        lambda *args: [sys.executable, "-c", "print('no physics today'); raise SystemExit(3)"])
    assert main(argv) == 1
    assert "the last report in" in capsys.readouterr().err
    assert {name: (out / name).read_bytes() for name in kept} == kept
    assert "no physics today" in (out / "newton.log.new").read_text()
    report = json.loads((out / "sim2sim.json").read_text())
    assert report["commands_match"] is True
    rows = {row["controller"]: row for row in report["comparison"]}
    assert set(rows) == {"position", "torque", "assisted"}
    for row in rows.values():
        assert row["rollouts"] == {"drake": 1, "newton": 1} and row["paired_seeds"] == 1
        for sim in ("drake", "newton"):
            assert 0.0 <= row[sim]["fall_rate"] <= 1.0 and row[sim]["lin_vel_error_rms_mean"] is not None
        assert row["gap"]["fall_rate"] == pytest.approx(row["newton"]["fall_rate"] - row["drake"]["fall_rate"])
    assert {r["simulator"] for r in report["drake"]["records"]} == {"drake"}
    assert {r["simulator"] for r in report["newton"]["records"]} == {"newton"}
    text = (out / "sim2sim.md").read_text()
    assert "| fall rate [share] |" in text and "## assisted" in text


def test_play_on_rough_ground_names_its_terrain(tiny_path, tmp_path):
    """--terrain boards --level 1: the worlds stand on the seeded boards (the terrain digest of those settings), and
    the report says so."""
    from decap_diff.play import main
    from decap_diff.terrain import TerrainCfg, generate

    _quiet_warp()
    out = tmp_path / "rough.json"
    assert main([str(tiny_path), "--device", "cpu", "--duration", "0.2", "--controllers", "torque", "--terrain",
                 "boards", "--level", "1", "--terrain-size", "4", "--terrain-seed", "2", "--json", str(out),
                 "-q"]) == 0
    report = json.loads(out.read_text())
    assert report["settings"]["terrain_kind"] == "boards" and report["settings"]["level"] == 1
    (record,) = report["records"]
    expected = generate(TerrainCfg(kind="boards", roughness=1, size=(4.0, 4.0), seed=2))
    assert record["level"] == 1 and record["terrain"]["digest"] == expected.to_dict()["digest"]
    assert record["terrain"]["boxes"] > 0
    with pytest.raises(SystemExit):
        main([str(tiny_path), "--level", "-1"])


def test_play_holds_a_constant_command(tiny_path, tmp_path):
    """--commands constant:VX,VY,WZ, as in the Drake report: one segment over the whole rollout."""
    from decap_diff.play import main

    _quiet_warp()
    out = tmp_path / "constant.json"
    assert main([str(tiny_path), "--device", "cpu", "--duration", "0.2", "--controllers", "torque", "--commands",
                 "constant:0.3,0,0.1", "--json", str(out), "-q"]) == 0
    report = json.loads(out.read_text())
    assert report["settings"]["constant_command"] == [0.3, 0.0, 0.1]
    (record,) = report["records"]
    assert [s["command"] for s in record["commands"]] == [[0.3, 0.0, 0.1]]
    with pytest.raises(SystemExit):
        main([str(tiny_path), "--commands", "forward"])
