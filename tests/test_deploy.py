"""The deployment layer (decap_diff.deploy) on both simulators: one controller, one policy and one command through the
same loop in Newton and Drake; controllers on NumPy and torch batches; schedule files; foreign networks in Newton.

Policies are built here: zeroed Go1 actors (the position controller then holds the default pose with the training
PD), listed in legged_gym's joint order (FR, FL, RR, RL), unlike the spec's (FL, FR, RL, RR), so both backends' by-name
joint mapping is exercised.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml

from decap_diff.deploy.controllers import Controller
from decap_diff.deploy.loop import run_rollouts
from decap_diff.deploy.policy import from_bundle, load_policy
from decap_diff.policies.bundle import Gains, NetworkSpec, ObsTerm, PolicyBundle, save_bundle
from decap_diff.policies.networks import build_actor
from decap_diff.robots import get_spec

SPEC = get_spec("go1")
JOINTS = [f"{leg}_{part}_joint" for leg in ("FR", "FL", "RR", "RL") for part in ("hip", "thigh", "calf")]
LAYOUT = [
    ObsTerm("projected_gravity", 3, 1.0, 100.0),
    ObsTerm("commands", 3, [2.0, 2.0, 0.25], 100.0),
    ObsTerm("joint_pos_rel", 12, 1.0, 100.0),
    ObsTerm("joint_vel", 12, 0.05, 100.0),
    ObsTerm("last_action", 12, 1.0, 100.0),
]
ARCH = {"type": "mlp", "input_dim": 42, "output_dim": 12, "hidden_dims": [16, 16], "activation": "elu",
        "obs_normalization": False}


def _quiet_warp() -> None:
    import warp as wp

    wp.config.quiet = True
    wp.config.log_level = wp.LOG_WARNING


def _bundle(scale: float = 0.0, seed: int = 0) -> PolicyBundle:
    """Two Go1 actors, weights x ``scale`` (0: zero outputs), the spec's gains, legged_gym's joint order."""
    torch.manual_seed(seed)
    actors = {name: build_actor(ARCH) for name in ("torque", "position")}
    for actor in actors.values():
        for parameter in actor.parameters():
            parameter.data.mul_(scale)
    per = {name: [table[n] for n in JOINTS] for name, table in (("kp", SPEC.kp), ("kd", SPEC.kd),
                                                                  ("dkp", SPEC.deploy_kp), ("dkd", SPEC.deploy_kd))}
    effort = {j.name: j.effort for j in SPEC.actuated_joints}
    return PolicyBundle(
        robot="go1", joint_names=list(JOINTS), default_joint_pos=[SPEC.default_joint_pos[n] for n in JOINTS],
        control_dt=0.02, sim_dt=0.005, obs_layout=list(LAYOUT), obs_clip=100.0, action_clip=100.0,
        torque_limits=[effort[n] for n in JOINTS],
        networks={"torque": NetworkSpec(ARCH, actors["torque"].state_dict(), "torque", 8.0),
                  "position": NetworkSpec(ARCH, actors["position"].state_dict(), "position", 0.25,
                                          Gains(per["kp"], per["kd"]))},
        deployment_gains=Gains(per["dkp"], per["dkd"]),
    )


def _both(policy, controller: Controller, duration: float):
    """The same controller through the same loop on flat ground in Newton (2 worlds) and in Drake (1 world)."""
    from decap_diff.play import PlayCfg, build_simulator
    from decap_diff.terrain import TerrainCfg, generate
    from verify.rollout import DrakeSimulator

    _quiet_warp()
    newton, _ = build_simulator(policy, controller.kind.value, PlayCfg(duration=duration, worlds=2, device="cpu"))
    drake = DrakeSimulator(policy, controller, generate(TerrainCfg(kind="flat", size=(4.0, 4.0))), 0.002)
    return newton, drake


def test_one_controller_policy_and_command_run_through_both_backends_in_the_same_loop():
    """The position controller of a zeroed network (q* = default, the training PD) under the constant command
    (0.3, 0, 0): the one ``run_rollouts`` drives Newton (torch batches) and Drake (NumPy) alike; both stand for 1 s at
    the same height (outcome ``stalled``: the command asked to walk), and the controller saw the command and the
    simulators' terms in its observation."""
    policy = from_bundle(_bundle(), "zero.pt")
    controller = Controller(policy, "position")
    command = (0.3, 0.0, 0.0)
    from decap_diff.commands import constant_schedule

    newton, drake = _both(policy, controller, 1.0)
    terms = {"newton": newton.observe(), "drake": drake.observe()}
    assert all(isinstance(v, torch.Tensor) for v in terms["newton"].values())
    assert all(isinstance(v, np.ndarray) for v in terms["drake"].values())
    for name in ("projected_gravity", "joint_pos_rel", "joint_vel"):  # the same spawn: upright, default pose, still
        np.testing.assert_allclose(terms["newton"][name].numpy()[0], terms["drake"][name][0], atol=1e-5)

    seen = []
    step = controller.step

    def spy(terms):
        seen.append(np.asarray(terms["commands"]).copy())
        return step(terms)

    controller.step = spy
    results = {}
    for name, sim in (("newton", newton), ("drake", drake)):
        schedules = [constant_schedule(1.0, command)] * sim.world_count
        results[name] = run_rollouts(sim, controller, schedules, 1.0, max_tilt=1.0, min_height=0.057)
    assert len(seen) == 2 * 50 and all(np.allclose(c, command) for c in seen)
    for name, worlds in results.items():
        for world in worlds:
            m = world.metrics
            # it stands where the command asks for 0.3 m of travel: not a fall, but stalled, in both
            assert not m["fell"] and m["outcome"] == "stalled" and m["samples"] == 50, (name, m)
            assert [list(c) for c in world.samples.command] == [list(command)] * 50
    newton_height = results["newton"][0].metrics["base_height_mean"]
    drake_height = results["drake"][0].metrics["base_height_mean"]
    assert 0.2 < drake_height < 0.35 and abs(newton_height - drake_height) < 0.02, (newton_height, drake_height)
    assert results["newton"][0].metrics == results["newton"][1].metrics  # two worlds, one seed-free command


def test_a_simulator_that_raises_ends_the_rollout_as_diverged_and_keeps_its_samples(caplog):
    """Drake's solver can throw on a blown-up state: the rollout ends there as a fall (``diverged``) with the samples
    before it, instead of the exception ending the whole sweep."""
    import logging

    from decap_diff.commands import constant_schedule

    policy = from_bundle(_bundle(), "zero.pt")
    controller = Controller(policy, "position")
    _, drake = _both(policy, controller, 1.0)
    advance, calls = drake.advance, []

    def failing() -> None:
        calls.append(1)
        if len(calls) == 11:
            raise RuntimeError("SAP solver failed to converge")
        advance()

    drake.advance = failing
    with caplog.at_level(logging.WARNING, logger="decap_diff.deploy.loop"):
        (world,) = run_rollouts(drake, controller, [constant_schedule(1.0, (0.3, 0.0, 0.0))], 1.0, max_tilt=1.0,
                                min_height=0.057)
    m = world.metrics
    assert m["fell"] and m["fall_reason"] == "diverged" and m["outcome"] == "fell"
    assert m["samples"] == 10 and m["fall_time"] == pytest.approx(10 * policy.control_dt)
    assert "SAP solver failed to converge" in caplog.text


def test_a_controller_answers_numpy_and_torch_batches_alike():
    """One step of the assisted controller on 3 worlds: NumPy float64 and torch float32 give the same τ_ff and q*
    (to float32 rounding), shape (3, 12), the kind of the terms; the torque controller holds the default pose."""
    policy = from_bundle(_bundle(scale=0.3, seed=2))
    rng = np.random.default_rng(0)
    terms = {"projected_gravity": rng.normal(size=(3, 3)), "commands": rng.normal(size=(3, 3)),
             "joint_pos_rel": rng.normal(size=(3, 12)), "joint_vel": rng.normal(size=(3, 12))}
    numpy_law, torch_law = Controller(policy, "assisted"), Controller(policy, "assisted")
    for _ in range(2):  # the second step reads each network's own last action
        a = numpy_law.step(terms)
        b = torch_law.step({k: torch.as_tensor(v, dtype=torch.float32) for k, v in terms.items()})
        assert isinstance(a.feedforward, np.ndarray) and isinstance(b.feedforward, torch.Tensor)
        assert a.feedforward.shape == a.target.shape == (3, 12)
        np.testing.assert_allclose(b.feedforward.numpy(), a.feedforward, rtol=1e-4, atol=1e-4)
        np.testing.assert_allclose(b.target.numpy(), a.target, rtol=1e-5, atol=1e-5)
    torque = Controller(policy, "torque").step(terms)
    np.testing.assert_allclose(torque.target, np.tile(policy.default_joint_pos, (3, 1)))
    assert np.all(a.finite())


# --- command schedule files -----------------------------------------------------------------------------------------


SCHEDULE = {"segments": [{"duration_s": 0.2, "vx": 0.3, "name": "walk"}, {"duration_s": 0.1, "vy": 0.1}]}
"""0.3 s of segments: a rollout of 0.4 s holds the last one to its end."""
EXPECTED = [("walk", 0.0, 0.2, [0.3, 0.0, 0.0]), ("segment1", 0.2, 0.4, [0.0, 0.1, 0.0])]


def _segments(record) -> list[tuple]:
    return [(s["name"], pytest.approx(s["start"]), pytest.approx(s["end"]), s["command"]) for s in record["commands"]]


def test_a_schedule_file_is_followed_in_newton_and_drake(tmp_path):
    from decap_diff.play import main as play
    from verify.drake_rollout import main as drake

    _quiet_warp()
    policy = tmp_path / "small.pt"
    save_bundle(_bundle(scale=0.1), policy)
    schedule = tmp_path / "schedule.yaml"
    schedule.write_text(yaml.safe_dump(SCHEDULE))
    common = ["--duration", "0.4", "--controllers", "torque", "--commands", str(schedule), "-q"]
    assert play([str(policy), "--device", "cpu", "--json", str(tmp_path / "play.json"), *common]) == 0
    assert drake([str(policy), "--levels", "0", "--seeds", "1", "--jobs", "1", "--out", str(tmp_path / "drake"),
                  *common]) == 0
    newton = json.loads((tmp_path / "play.json").read_text())
    report = json.loads((tmp_path / "drake" / "report.json").read_text())
    for record in (newton["records"][0], report["records"][0]):
        assert _segments(record) == EXPECTED
    assert "the schedule of --commands FILE" in (tmp_path / "drake" / "report.md").read_text()
    assert newton["settings"]["command_file"] == report["settings"]["command_file"]


@pytest.mark.parametrize(("text", "message"), [
    ("segments: [{duration_s: -1, vx: 0.2}]", "duration_s is -1, expected > 0"),
    ("- {duration_s: 1, speed: 0.2}", "segment 0 is"),
    ("- {duration_s: 1, vx: .nan}", "finite numbers"),
    ("[]", "non-empty list of segments"),
])
def test_bad_schedule_files_name_the_segment(tmp_path, text, message):
    from decap_diff.commands import load_schedule

    path = tmp_path / "schedule.yaml"
    path.write_text(text)
    with pytest.raises(ValueError, match=message):
        load_schedule(path)


def test_commands_option_takes_a_constant_or_a_file(tmp_path):
    from decap_diff.commands import parse_commands, rollout_schedule

    assert parse_commands("constant:0.4,0,0.1").constant == (0.4, 0.0, 0.1)
    path = tmp_path / "s.json"
    path.write_text(json.dumps(SCHEDULE["segments"]))
    option = parse_commands(str(path))
    assert option.constant is None and len(option.segments) == 2
    cut = rollout_schedule(0, 0.15, segments=option.segments)  # shorter than the file: cut at the rollout's end
    assert [(s.start, s.end) for s in cut] == [(0.0, 0.15)]
    with pytest.raises(ValueError, match="constant:VX,VY,WZ' or a schedule file"):
        parse_commands(str(tmp_path / "missing.yaml"))


# --- foreign networks in Newton ---------------------------------------------------------------------------------


def _onnx(actor, path: Path) -> None:
    """A hand-built ONNX graph (Gemm/Elu) of a plain-torch MLP actor: a network from 'another framework'."""
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    nodes, inits, x = [], [], "obs"
    linears = [m for m in actor.mlp if isinstance(m, torch.nn.Linear)]
    for i, layer in enumerate(linears):
        inits += [numpy_helper.from_array(layer.weight.detach().numpy(), f"w{i}"),
                  numpy_helper.from_array(layer.bias.detach().numpy(), f"b{i}")]
        last = i == len(linears) - 1
        nodes.append(helper.make_node("Gemm", [x, f"w{i}", f"b{i}"], ["actions" if last else f"z{i}"], transB=1))
        if not last:
            nodes.append(helper.make_node("Elu", [f"z{i}"], [f"h{i}"], alpha=1.0))
            x = f"h{i}"
    graph = helper.make_graph(nodes, "mlp", [helper.make_tensor_value_info("obs", TensorProto.FLOAT, ["N", 42])],
                              [helper.make_tensor_value_info("actions", TensorProto.FLOAT, ["N", 12])], inits)
    onnx.save(helper.make_model(graph, opset_imports=[helper.make_opsetid("", 18)]), path)


def _sidecar(joint_names=JOINTS) -> dict:
    return {"robot": "go1", "joint_names": list(joint_names),
            "default_joint_pos": {n: SPEC.default_joint_pos[n] for n in joint_names}, "control_dt": 0.02,
            "sim_dt": 0.005, "obs_layout": [t.to_dict() for t in LAYOUT], "obs_clip": 100.0, "action_clip": 100.0,
            "action": {"type": "position", "scale": 0.25},
            "pd_gains": {"kp": [SPEC.kp[n] for n in joint_names], "kd": [SPEC.kd[n] for n in joint_names]}}


def test_play_and_sim2sim_run_a_foreign_network_with_its_sidecar(tmp_path):
    """The bundle's position network as a hand-built ONNX file with a sidecar: ``play --sidecar`` runs it in Newton
    as the bundle runs it (the same figures, to float32 rounding), and ``verify/sim2sim.py --sidecar`` compares it in
    both simulators."""
    from decap_diff.play import main as play
    from decap_diff.policies.bundle import load_bundle
    from verify.sim2sim import main as sim2sim

    _quiet_warp()
    bundle_path = tmp_path / "small.pt"
    save_bundle(_bundle(scale=0.1, seed=3), bundle_path)
    _onnx(load_bundle(bundle_path).actor("position"), tmp_path / "position.onnx")
    (tmp_path / "position.yaml").write_text(yaml.safe_dump(_sidecar()))
    args = ["--device", "cpu", "--duration", "1", "--worlds", "2", "-q"]
    assert play([str(tmp_path / "position.onnx"), "--sidecar", str(tmp_path / "position.yaml"), "--json",
                 str(tmp_path / "foreign.json"), *args]) == 0
    assert play([str(bundle_path), "--controllers", "position", "--json", str(tmp_path / "bundle.json"), *args]) == 0
    foreign = json.loads((tmp_path / "foreign.json").read_text())
    own = json.loads((tmp_path / "bundle.json").read_text())
    assert foreign["policy"]["origin"] == "foreign" and foreign["settings"]["controllers"] == ["position"]
    for mine, theirs in zip(foreign["records"], own["records"], strict=True):
        assert mine["metrics"]["fell"] == theirs["metrics"]["fell"]
        for key in ("roll_rms", "pitch_rms", "lin_vel_error_rms", "torque_abs_mean", "base_height_mean"):
            assert mine["metrics"][key] == pytest.approx(theirs["metrics"][key], rel=1e-3, abs=1e-5), key

    out = tmp_path / "s2s"
    assert sim2sim([str(tmp_path / "position.onnx"), "--sidecar", str(tmp_path / "position.yaml"), "--seeds", "1",
                    "--duration", "0.5", "--out", str(out), "--device", "cpu", "--jobs", "1", "-q"]) == 0
    report = json.loads((out / "sim2sim.json").read_text())
    assert report["commands_match"] and report["policy"]["origin"] == "foreign"
    assert [row["controller"] for row in report["comparison"]] == ["position"]


def test_a_foreign_network_given_the_wrong_joint_order_is_not_ok_in_newton(tmp_path):
    """The trained Go1 position network as ONNX with a sidecar: with its joints listed by leg it walks in Newton
    (outcome ok); listed by type (all hips, thighs, calves) the same network drives the wrong joints and is not ok,
    as in Drake (``test_drake_verify.py``)."""
    from decap_diff.play import PlayCfg, run_controller
    from decap_diff.policies.bundle import load_bundle
    from decap_diff.policies.export import export_onnx

    _quiet_warp()
    torch.set_num_threads(1)
    bundle = load_bundle(Path(__file__).parent.parent / "experiments/results/go1_h100_switch/robust/policy.pt")
    export_onnx(bundle, "position", tmp_path / "position.onnx")
    network = bundle.network("position")
    names = list(bundle.joint_names)
    by_type = [n for part in ("hip", "thigh", "calf") for n in names if n.endswith(f"_{part}_joint")]
    outcomes = {}
    for label, joint_names in (("right", names), ("by_type", by_type)):
        sidecar = {**_sidecar(joint_names), "control_dt": bundle.control_dt, "sim_dt": bundle.sim_dt,
                   "obs_layout": [t.to_dict() for t in bundle.obs_layout], "obs_clip": bundle.obs_clip,
                   "action_clip": bundle.action_clip,
                   "pd_gains": {"kp": list(network.pd_gains.kp), "kd": list(network.pd_gains.kd)}}
        (tmp_path / f"{label}.yaml").write_text(yaml.safe_dump(sidecar))
        policy = load_policy(tmp_path / "position.onnx", tmp_path / f"{label}.yaml")
        cfg = PlayCfg(duration=4.0, device="cpu", constant_command=(0.4, 0.0, 0.0))
        outcomes[label] = run_controller(policy, "position", cfg).records[0]["metrics"]["outcome"]
    assert outcomes["right"] == "ok" and outcomes["by_type"] != "ok", outcomes
