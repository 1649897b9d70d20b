"""Drake verification: the twin's figures, standing under the assisted PD, rollouts, reports, determinism, bad input.

Bundles are built here from tiny randomly initialised (or zeroed) actors; the joint order is legged_gym's
(FR, FL, RR, RL), unlike the spec's (FL, FR, RL, RR), so every test also exercises the by-name joint mapping.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from decap_diff.commands import training_command_range
from decap_diff.deploy.controllers import Controller
from decap_diff.deploy.policy import load_policy
from decap_diff.policies.bundle import BundleError, Gains, NetworkSpec, ObsTerm, PolicyBundle, save_bundle
from decap_diff.policies.networks import build_actor
from decap_diff.robots import get_spec
from decap_diff.robots.spec import link_poses, whole_body_com
from verify.drake_rollout import main
from verify.rollout import (
    RolloutCfg,
    build_rollout_plant,
    command_schedule,
    read_robot_state,
    rollout_terrain,
    run_rollout,
)

ROOT = Path(__file__).resolve().parents[1]
JOINTS = [f"{leg}_{part}_joint" for leg in ("FR", "FL", "RR", "RL") for part in ("hip", "thigh", "calf")]
LAYOUT = [
    ObsTerm("projected_gravity", 3, 1.0, 100.0),
    ObsTerm("commands", 3, [2.0, 2.0, 0.25], 100.0),
    ObsTerm("joint_pos_rel", 12, 1.0, 100.0),
    ObsTerm("joint_vel", 12, 0.05, 100.0),
    ObsTerm("last_action", 12, 1.0, 100.0),
]
OBS_DIM = 42
TORQUE_SCALE = 5.0


def _arch(hidden: list[int] | None = None) -> dict:
    return {"type": "mlp", "input_dim": OBS_DIM, "output_dim": 12, "hidden_dims": hidden or [16, 16],
            "activation": "elu", "obs_normalization": False}


def _bundle(*, zero: bool = False, torque_bias: np.ndarray | None = None, deployment: str = "deploy",
            robot: str = "go1", joints: list[str] | None = None, seed: int = 0) -> PolicyBundle:
    """A go1 bundle from small actors: random (weights x 0.1, so the robot stands still-ish) or zeroed.

    ``torque_bias`` [N·m] makes the torque network output that constant torque (zeroed weights); ``deployment`` picks
    the assisted PD gains: the spec's ``deploy`` gains or its position-policy gains (``kp``).
    """
    spec = get_spec("go1")
    torch.manual_seed(seed)
    torque, position = build_actor(_arch()), build_actor(_arch())
    for actor in (torque, position):
        for parameter in actor.parameters():
            parameter.data.mul_(0.0 if zero or torque_bias is not None else 0.1)
    if torque_bias is not None:
        torque.mlp[-1].bias.data = torch.as_tensor(np.asarray(torque_bias) / TORQUE_SCALE, dtype=torch.float32)
    if deployment == "deploy":
        gains = Gains([spec.deploy_kp[n] for n in JOINTS], [spec.deploy_kd[n] for n in JOINTS])
    else:
        gains = Gains([spec.kp[n] for n in JOINTS], [spec.kd[n] for n in JOINTS])
    effort = {j.name: j.effort for j in spec.actuated_joints}
    return PolicyBundle(
        robot=robot,
        joint_names=list(joints or JOINTS),
        default_joint_pos=[spec.default_joint_pos[n] for n in JOINTS],
        control_dt=0.02,
        sim_dt=0.005,
        obs_layout=list(LAYOUT),
        obs_clip=100.0,
        action_clip=100.0,
        torque_limits=[effort[n] for n in JOINTS],
        networks={
            "torque": NetworkSpec(_arch(), torque.state_dict(), "torque", TORQUE_SCALE),
            "position": NetworkSpec(_arch(), position.state_dict(), "position", 0.25,
                                    Gains([spec.kp[n] for n in JOINTS], [spec.kd[n] for n in JOINTS])),
        },
        deployment_gains=gains,
    )


@pytest.fixture(scope="module")
def bundle_dir(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("bundles")
    save_bundle(_bundle(), folder / "small.pt")
    save_bundle(_bundle(zero=True, deployment="kp"), folder / "zero.pt")
    return folder


@pytest.fixture(scope="module")
def small(bundle_dir):
    torch.set_num_threads(1)
    return load_policy(bundle_dir / "small.pt")


# --- the twin against the spec ------------------------------------------------------------------------------------


def _subtree(spec, link: str) -> list[str]:
    children = {link}
    grew = True
    while grew:
        grew = False
        for joint in spec.joints:
            if joint.parent in children and joint.child not in children:
                children.add(joint.child)
                grew = True
    return sorted(children)


@pytest.mark.parametrize("name", ["go1", "go1_decap"])
def test_twin_mass_com_and_gravity_torques_match_spec(name):
    """Total mass, COM and the joint torques holding the default pose against gravity, Drake vs the spec's figures."""
    from verify.drake_plant import build_twin, set_standing_state

    spec = get_spec(name)
    twin = build_twin(spec, ground=False)
    plant = twin.plant
    context = twin.diagram.CreateDefaultContext()
    set_standing_state(twin, spec, context, height=0.0)  # base at the origin, default pose, contact-free
    plant_context = plant.GetMyMutableContextFromRoot(context)
    assert plant.CalcTotalMass(plant_context) == pytest.approx(spec.total_mass, rel=1e-12)
    np.testing.assert_allclose(plant.CalcCenterOfMassPositionInWorld(plant_context),
                               whole_body_com(spec, spec.default_joint_pos), atol=1e-12)

    # Direct: gravity's torque on each joint's outboard links about the joint axis, from the spec's kinematics.
    poses = link_poses(spec, spec.default_joint_pos)
    gravity = np.array([0.0, 0.0, -9.81])
    expected = []
    for joint in spec.actuated_joints:
        rotation, origin = poses[joint.child]
        axis = rotation @ np.asarray(joint.axis)
        torque = 0.0
        for link_name in _subtree(spec, joint.child):
            link = spec.link(link_name)
            rot, pos = poses[link_name]
            com = pos + rot @ np.asarray(link.inertial.com)
            torque += axis @ np.cross(com - origin, link.inertial.mass * gravity)
        expected.append(torque)
    drake = plant.CalcGravityGeneralizedForces(plant_context)[twin.v_index]
    np.testing.assert_allclose(drake, expected, atol=1e-9)
    assert np.abs(expected).max() > 0.1  # a meaningful comparison (the calves' torque is about 0.2-0.3 N·m)


# --- state conventions ----------------------------------------------------------------------------------------


def test_robot_state_reads_drake_floating_base_conventions(small):
    """Base pose/velocity via the plant equal the raw layout q = [qw qx qy qz x y z], v = [ω_W, v_W]."""
    from pydrake.math import RigidTransform, RollPitchYaw

    built = build_rollout_plant(small, Controller(small, "position"), rollout_terrain(0, 0, RolloutCfg()), 0.002)
    plant = built.twin.plant
    context = plant.CreateDefaultContext()
    base = plant.GetBodyByName(built.spec.base, built.twin.robot)
    rpy = np.array([0.1, -0.2, 0.7])
    plant.SetFreeBodyPose(context, base, RigidTransform(RollPitchYaw(rpy), [0.3, -0.1, 0.4]))
    rng = np.random.default_rng(0)
    q = plant.GetPositions(context)
    q[built.q_index] = rng.uniform(-0.3, 0.3, 12)
    plant.SetPositions(context, q)
    v = rng.normal(size=plant.num_velocities())
    plant.SetVelocities(context, v)
    state = read_robot_state(plant, context, base, built.q_index, built.v_index)

    start = base.floating_positions_start()
    wxyz, xyz = q[start:start + 4], q[start + 4:start + 7]
    omega_w, vel_w = v[base.floating_velocities_start_in_v():][:3], v[base.floating_velocities_start_in_v():][3:6]
    np.testing.assert_allclose(state.base_quaternion * np.sign(state.base_quaternion[0] * wxyz[0]), wxyz, atol=1e-12)
    np.testing.assert_allclose(state.base_position, xyz, atol=1e-12)
    rotation = RollPitchYaw(rpy).ToRotationMatrix().matrix()
    np.testing.assert_allclose(state.base_ang_vel, rotation.T @ omega_w, atol=1e-12)
    np.testing.assert_allclose(state.base_lin_vel, rotation.T @ vel_w, atol=1e-12)
    np.testing.assert_allclose(state.roll_pitch_yaw, rpy, atol=1e-12)
    np.testing.assert_allclose(state.projected_gravity, rotation.T @ [0, 0, -1], atol=1e-12)
    # Policy order: FR_hip first, whose plant index is that of the spec's second leg.
    np.testing.assert_allclose(state.joint_pos[0], q[plant.GetJointByName("FR_hip_joint").position_start()])


def test_command_schedule_is_seeded_and_in_range():
    a, b, c = command_schedule(3, 8.0), command_schedule(3, 8.0), command_schedule(4, 8.0)
    assert a == b and a != c
    assert [s.name for s in a] == ["forward", "lateral", "turn", "stop"]
    assert a[0].start == 0.0 and a[-1].end == 8.0
    for segment in a + c:
        assert np.hypot(*segment.command[:2]) <= 0.5 + 1e-12 and abs(segment.command[2]) <= 0.5 + 1e-12
    assert a[0].command[0] > 0.29 and a[-1].command == (0.0, 0.0, 0.0)
    assert abs(a[1].command[1]) <= 0.25  # the default lateral range: the imitation grid's ±0.25 m/s


def test_training_command_range_comes_from_the_bundle_config():
    config = {"env": {"commands": {"lin_vel_x": [-0.8, 0.6], "lin_vel_y": [-0.5, 0.5], "ang_vel_z": [-1.0, 1.0]}},
              "train": {"collect": {"lin_vel_x": [-0.5, 0.0, 0.5], "lin_vel_y": [0.0, 0.25], "ang_vel_z": [0.5]}}}
    assert training_command_range(config, torque=False) == (0.8, 0.5, 1.0)
    assert training_command_range(config, torque=True) == (0.5, 0.25, 0.5)
    assert training_command_range({}, torque=True) is None


# --- standing -------------------------------------------------------------------------------------------------


class _ContactProbe:
    """A rollout recorder that sums the ground's vertical force on the robot and the quasi-static joint torques."""

    def begin(self, sim, controller, schedule, seed) -> None:
        self.plant, self.world = sim.plant, sim.plant.world_body().index()
        self.force_z, self.height, self.torque, self.static_torque = [], [], [], []

    def log_step(self, sim, controller, step) -> None:
        from pydrake.multibody.tree import JacobianWrtVariable

        plant, plant_context, state, torque = self.plant, sim.plant_context, step, step.torque
        results = plant.get_contact_results_output_port().Eval(plant_context)
        force_z, generalized = 0.0, np.zeros(plant.num_velocities())
        for i in range(results.num_point_pair_contacts()):
            info = results.point_pair_contact_info(i)
            # contact_force() acts on body B; flip it when the robot is body A.
            body, sign = ((info.bodyB_index(), 1.0) if info.bodyA_index() == self.world
                          else (info.bodyA_index(), -1.0))
            force = sign * np.asarray(info.contact_force())
            force_z += force[2]
            frame = plant.get_body(body).body_frame()
            point = plant.EvalBodyPoseInWorld(plant_context, plant.get_body(body)).inverse() @ info.contact_point()
            jacobian = plant.CalcJacobianTranslationalVelocity(plant_context, JacobianWrtVariable.kV, frame, point,
                                                               plant.world_frame(), plant.world_frame())
            generalized += jacobian.T @ force
        # Static balance M v̇ = τ_g + u + Σ Jᵀf = 0 gives the actuation that holds the robot: u = −τ_g − Σ Jᵀf.
        self.static_torque.append(-(plant.CalcGravityGeneralizedForces(plant_context) + generalized))
        self.force_z.append(force_z)
        self.height.append(state.base_position[2])
        self.torque.append(torque)

    def end(self, controller) -> None:
        pass


def _stand(policy, seconds: float = 2.0) -> tuple[_ContactProbe, dict, object]:
    probe = _ContactProbe()
    result = run_rollout(policy, "assisted", 0, 0, RolloutCfg(duration=seconds), recorder=probe)
    built = build_rollout_plant(policy, Controller(policy, "assisted"), rollout_terrain(0, 0, RolloutCfg()), 0.002)
    return probe, result.metrics, built


def test_assisted_pd_stands_and_contact_forces_carry_the_weight(bundle_dir):
    """Zero torque output + the assisted PD: upright for 2 s; the ground carries the weight; torques are static.

    With the spec's deployment gains (kp 5) and no feed-forward the Go1 sinks onto its calves (base at about
    0.10 m: 5 N·m/rad cannot hold the ~5 N·m knee load), so this stand uses the position gains as deployment gains.
    The measured joint torques (Drake's net actuation, policy order) must equal the static balance
    u = −τ_g − Σ Jᵀf computed from the contact forces at the plant's velocity indices.
    """
    spec = get_spec("go1")
    weight = spec.total_mass * 9.81
    policy = load_policy(bundle_dir / "zero.pt")
    probe, metrics, built = _stand(policy)
    assert not metrics["fell"], metrics
    settled = slice(-25, None)  # the last 0.5 s
    assert np.mean(probe.force_z[settled]) == pytest.approx(weight, rel=0.05)
    assert abs(probe.force_z[-1] - weight) <= 0.05 * weight
    assert np.mean(probe.height[settled]) > 0.25
    torque = np.mean(probe.torque[settled], axis=0)
    static = np.mean(probe.static_torque[settled], axis=0)[built.v_index]
    np.testing.assert_allclose(torque, static, atol=0.05)  # measured 5e-3 N·m
    assert min(metrics["foot_contact_fraction"].values()) >= 0.95  # the spawn drop (2 cm) is the rest



def test_feedforward_torques_reach_the_named_joints(tmp_path):
    """A distinct constant torque per joint (policy order) comes back as Drake's net actuation, joint by joint."""
    spec = get_spec("go1")
    effort = np.array([{j.name: j.effort for j in spec.actuated_joints}[n] for n in JOINTS])
    wanted = np.linspace(-3.0, 3.0, 12)
    wanted[0] = 50.0  # beyond the 23.7 N·m hip limit: Drake clamps it
    save_bundle(_bundle(torque_bias=wanted), tmp_path / "feedforward.pt")
    policy = load_policy(tmp_path / "feedforward.pt")
    probe = _ContactProbe()
    run_rollout(policy, "torque", 0, 0, RolloutCfg(duration=0.04), recorder=probe)  # in the air (2 cm drop)
    assert probe.force_z[0] == 0.0
    np.testing.assert_allclose(probe.torque[0], np.clip(wanted, -effort, effort), rtol=1e-6)


def test_torque_controller_stands_with_a_pd_written_as_a_torque_network(tmp_path):
    """A torque network that computes τ = −Kp·q_rel − Kd·q̇ from its observation stands without Drake's PD.

    The observation must put each joint's position and velocity where the layout says and the torque must reach
    the same joint: a wrong joint mapping anywhere makes this PD push the wrong joints and the robot fall.
    """
    kp, kd, offset = 20.0, 0.3, 50.0  # the offset keeps the ELU layers in their linear range
    bundle = _bundle(zero=True)
    actor = build_actor(_arch([24, 24]))
    start_q, start_qd = 6, 18  # joint_pos_rel and joint_vel (scale 0.05) in LAYOUT
    with torch.no_grad():
        first = torch.zeros(24, OBS_DIM)
        first[:12, start_q:start_q + 12] = torch.eye(12)
        first[12:, start_qd:start_qd + 12] = torch.eye(12)
        actor.mlp[0].weight.copy_(first)
        actor.mlp[0].bias.fill_(offset)
        actor.mlp[2].weight.copy_(torch.eye(24))
        actor.mlp[2].bias.zero_()
        gains = torch.cat([torch.full((12,), -kp), torch.full((12,), -kd / 0.05)]) / TORQUE_SCALE
        actor.mlp[4].weight.copy_(torch.cat([torch.diag(gains[:12]), torch.diag(gains[12:])], dim=1))
        actor.mlp[4].bias.fill_(-offset * float(gains[0] + gains[12]))
    bundle.networks["torque"] = NetworkSpec(_arch([24, 24]), actor.state_dict(), "torque", TORQUE_SCALE)
    save_bundle(bundle, tmp_path / "pd_torque.pt")
    metrics = run_rollout(load_policy(tmp_path / "pd_torque.pt"), "torque", 1, 0, RolloutCfg(duration=2.0)).metrics
    assert not metrics["fell"], metrics
    assert metrics["base_height_mean"] > 0.2 and metrics["pitch_max"] < 0.2


def _crouch_bundle(thigh: float, calf: float, rate: float = 0.05) -> PolicyBundle:
    """A position network that eases from the default pose into a crouch (``thigh``, ``calf`` [rad] added on every
    leg): a_t = (1 − rate)·a_{t−1} + rate·a_crouch, read from its own ``last_action`` (ELU kept linear by an offset),
    so the drop from the spawn height does not slam the trunk down."""
    bundle = _bundle(zero=True)
    crouch = np.array([{"hip": 0.0, "thigh": thigh, "calf": calf}[n.split("_")[1]] for n in JOINTS]) / 0.25
    arch, offset, start = _arch([12, 12]), 50.0, OBS_DIM - 12  # last_action is the last term of LAYOUT
    actor = build_actor(arch)
    with torch.no_grad():
        first = torch.zeros(12, OBS_DIM)
        first[:, start:] = torch.eye(12)
        actor.mlp[0].weight.copy_(first)
        actor.mlp[0].bias.fill_(offset)
        actor.mlp[2].weight.copy_(torch.eye(12))
        actor.mlp[2].bias.zero_()
        actor.mlp[4].weight.copy_((1.0 - rate) * torch.eye(12))
        actor.mlp[4].bias.copy_(torch.as_tensor(rate * crouch - (1.0 - rate) * offset, dtype=torch.float32))
    bundle.networks["position"] = NetworkSpec(arch, actor.state_dict(), "position", 0.25,
                                              bundle.networks["position"].pd_gains)
    return bundle


def test_a_low_stance_is_no_fall_but_the_trunk_on_the_ground_is(tmp_path):
    """Crouching (thighs +0.6, calves −0.8 rad) the Go1 stands upright with its base at 0.11-0.12 m: no fall.

    The trained env never ends an episode on base height (only termination-link contact and tilt), and the
    go1_decap H100 position policy walks upright with its base at 0.08-0.12 m. The old default threshold, 0.4 x
    the spawn height (0.136 m), called every rollout of that policy a fall, in Drake and Newton alike; the default is
    now the height where the level trunk box reaches the ground (its half height, 0.057 m). A deeper crouch that
    puts the trunk on the ground is still a fall.
    """
    spec = get_spec("go1")
    save_bundle(_crouch_bundle(0.6, -0.8), tmp_path / "crouch.pt")
    metrics = run_rollout(load_policy(tmp_path / "crouch.pt"), "position", 0, 0, RolloutCfg(duration=2.0)).metrics
    assert not metrics["fell"], metrics
    assert RolloutCfg().base_height_threshold(spec) == pytest.approx(0.114 / 2)
    assert 0.08 < metrics["base_height_min"] < 0.4 * spec.spawn_height  # measured 0.111 m
    assert metrics["pitch_max"] < 0.2  # 0.12 rad
    save_bundle(_crouch_bundle(1.0, -1.2), tmp_path / "flat_out.pt")
    metrics = run_rollout(load_policy(tmp_path / "flat_out.pt"), "position", 0, 0, RolloutCfg(duration=2.0)).metrics
    assert metrics["fell"] and metrics["fall_reason"] == "contact:trunk", metrics


def test_the_twin_takes_the_training_armature_floor(tmp_path):
    """A bundle trained with ``sim.min_armature`` (go1_decap's 0.005 kg·m² floor) gets the same floor in Drake:
    reflected inertia max(spec armature, floor) per joint, as Newton's model builder applies it."""
    spec = get_spec("go1")
    armature = {j.name: j.armature for j in spec.actuated_joints}
    for floor in (0.005, None):
        bundle = _bundle(zero=True)
        bundle.config = {} if floor is None else {"sim": {"min_armature": floor}}
        save_bundle(bundle, tmp_path / "armature.pt")
        policy = load_policy(tmp_path / "armature.pt")
        twin = build_rollout_plant(policy, Controller(policy, "position"), None, 0.002).twin
        for name in JOINTS:
            joint = twin.plant.GetJointByName(name, twin.robot)
            actuator = next(twin.plant.get_joint_actuator(i) for i in twin.plant.GetJointActuatorIndices()
                            if twin.plant.get_joint_actuator(i).joint().index() == joint.index())
            want = armature[name] if floor is None else max(armature[name], floor)
            assert actuator.default_reflected_inertia() == pytest.approx(want, rel=1e-12), name
        assert policy.summary["min_armature"] == (floor or 0.0)  # recorded in report.json


# --- rollouts, reports, determinism ---------------------------------------------------------------------------


def test_rollout_is_deterministic_and_levels_differ(small):
    cfg = RolloutCfg(duration=1.0)
    first = run_rollout(small, "position", 1, 5, cfg)
    second = run_rollout(small, "position", 1, 5, cfg)
    assert first.metrics == second.metrics
    assert first.terrain["digest"] == second.terrain["digest"]
    rough = rollout_terrain(2, 5, cfg)
    assert rough.max_height > 0 and rollout_terrain(0, 5, cfg).is_flat
    assert rough.spawn_height(0.0, 0.0) == 0.0  # spawn patch is flat


def test_cli_writes_every_report_file_in_parallel_and_matches_in_process(bundle_dir, small, tmp_path):
    out = tmp_path / "report"
    rrd = tmp_path / "rollout.rrd"
    command = [sys.executable, str(ROOT / "verify" / "drake_rollout.py"), str(bundle_dir / "small.pt"), "--out",
               str(out), "--duration", "1", "--seeds", "2", "--levels", "0,1", "--jobs", "2", "--rerun", str(rrd)]
    run = subprocess.run(command, capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert run.returncode == 0, run.stderr
    for name in ("report.json", "report.md", "fall_rate.png", "attitude.png"):
        assert (out / name).stat().st_size > 0, name
    assert rrd.stat().st_size > 1000
    report = json.loads((out / "report.json").read_text())
    assert report["format"] == "decap_diff.drake_report"
    assert len(report["records"]) == 3 * 2 * 2
    assert {(a["controller"], a["level"]) for a in report["aggregates"]} == {
        (c, lvl) for c in ("position", "torque", "assisted") for lvl in (0, 1)}
    for aggregate in report["aggregates"]:
        for key in ("fall_rate", "lin_vel_error_rms_mean", "roll_rms_mean", "pitch_rms_mean", "torque_abs_mean_mean",
                    "torque_max_max", "torque_limit_fraction_mean", "power_mean_mean"):
            assert key in aggregate
    assert set(report["terrains"]) == {f"level{lvl}_seed{s}" for lvl in (0, 1) for s in (0, 1)}
    assert report["terrains"]["level1_seed0"]["max_height"] > 0
    assert report["policy"]["robot"] == "go1" and report["policy"]["joint_names"] == JOINTS
    assert {t["controller"] for t in report["traces"]} == {"position", "torque", "assisted"}
    assert "| position | 1 |" in (out / "report.md").read_text()
    # Determinism across processes: a rollout of the parallel sweep equals the same rollout here.
    record = next(r for r in report["records"] if (r["controller"], r["level"], r["seed"]) == ("position", 1, 1))
    here = run_rollout(small, "position", 1, 1, RolloutCfg(duration=1.0))
    assert record["metrics"] == json.loads(json.dumps(here.metrics))


def _onnx_from_actor(actor, path: Path) -> None:
    """A hand-built ONNX graph (Gemm/Elu) of a plain-torch MLP actor: a network from 'another framework'."""
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    nodes, inits, x = [], [], "obs"
    linears = [m for m in actor.mlp if isinstance(m, torch.nn.Linear)]
    for i, layer in enumerate(linears):
        inits += [numpy_helper.from_array(layer.weight.detach().numpy(), f"w{i}"),
                  numpy_helper.from_array(layer.bias.detach().numpy(), f"b{i}")]
        y = f"h{i}" if i < len(linears) - 1 else "actions"
        nodes.append(helper.make_node("Gemm", [x, f"w{i}", f"b{i}"], [y + ("_lin" if y != "actions" else "")],
                                      transB=1))
        if y != "actions":
            nodes.append(helper.make_node("Elu", [y + "_lin"], [y], alpha=1.0))
        x = y
    graph = helper.make_graph(nodes, "mlp", [helper.make_tensor_value_info("obs", TensorProto.FLOAT, ["N", OBS_DIM])],
                              [helper.make_tensor_value_info("actions", TensorProto.FLOAT, ["N", 12])], inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 18)])
    onnx.checker.check_model(model)
    onnx.save(model, path)


def _sidecar(action_type: str, layout=LAYOUT, **extra) -> dict:
    spec = get_spec("go1")
    side = {"robot": "go1", "joint_names": JOINTS, "default_joint_pos": {n: spec.default_joint_pos[n] for n in JOINTS},
            "control_dt": 0.02, "obs_layout": [t.to_dict() for t in layout], "obs_clip": 100.0, "action_clip": 100.0,
            "action": {"type": action_type, "scale": 0.25}}
    if action_type == "position":
        side["pd_gains"] = {"kp": 20.0, "kd": 0.5}
    side.update(extra)
    return side


def test_foreign_onnx_and_torchscript_run_like_the_bundle(bundle_dir, small, tmp_path):
    import yaml

    from decap_diff.policies.bundle import load_bundle

    actor = load_bundle(bundle_dir / "small.pt").actor("position")
    _onnx_from_actor(actor, tmp_path / "policy.onnx")
    (tmp_path / "policy.yaml").write_text(yaml.safe_dump(_sidecar("position")))
    torch.jit.trace(actor, torch.zeros(1, OBS_DIM)).save(str(tmp_path / "policy.ts"))
    (tmp_path / "policy.json").write_text(json.dumps(_sidecar("position")))
    cfg = RolloutCfg(duration=1.0)
    reference = run_rollout(small, "position", 1, 0, cfg).metrics
    # TorchScript is code: refused unless trusted (its __setstate__ runs on load), named with the safe way out
    with pytest.raises(BundleError, match="TorchScript network is code.*--trust-torchscript.*ONNX"):
        load_policy(tmp_path / "policy.ts", tmp_path / "policy.json")
    for network, sidecar in (("policy.onnx", "policy.yaml"), ("policy.ts", "policy.json")):
        foreign = load_policy(tmp_path / network, tmp_path / sidecar, trust_torchscript=True)
        assert sorted(foreign.networks) == ["position"]
        metrics = run_rollout(foreign, "position", 1, 0, cfg).metrics
        assert metrics["fell"] == reference["fell"]
        for key in ("roll_rms", "pitch_rms", "lin_vel_error_rms", "torque_abs_mean"):
            assert metrics[key] == pytest.approx(reference[key], rel=1e-3, abs=1e-5), (network, key)
    # Through the CLI: a position-only policy runs the position controller alone.
    out = tmp_path / "foreign_report"
    code = main([str(tmp_path / "policy.onnx"), "--sidecar", str(tmp_path / "policy.yaml"), "--out", str(out),
                 "--duration", "0.4", "--seeds", "1", "--levels", "0", "--jobs", "1", "-q"])
    assert code == 0
    report = json.loads((out / "report.json").read_text())
    assert report["settings"]["controllers"] == ["position"] and report["policy"]["origin"] == "foreign"


# --- bad input ------------------------------------------------------------------------------------------------


def _raw_bundle(path: Path, edit) -> Path:
    raw = _bundle().to_dict()
    edit(raw)
    torch.save(raw, path)
    return path


def _cli_error(args: list[str], capsys) -> str:
    code = main([*args, "--duration", "0.1", "--seeds", "1", "--levels", "0", "--jobs", "1", "--out",
                 "/nonexistent/never-written"])
    captured = capsys.readouterr()
    assert code == 2, captured
    assert captured.err.startswith("error: "), captured.err
    assert "Traceback" not in captured.err
    return captured.err


def test_bad_inputs_stop_before_simulating_with_a_named_problem(bundle_dir, tmp_path, capsys):
    unknown_robot = tmp_path / "robot.pt"
    save_bundle(_bundle(robot="go7"), unknown_robot)
    assert "unknown robot 'go7'" in _cli_error([str(unknown_robot)], capsys)

    renamed = [n.replace("FL_calf", "FL_knee") for n in JOINTS]
    bad_joints = tmp_path / "joints.pt"
    save_bundle(_bundle(joints=renamed), bad_joints)
    assert "FL_knee_joint" in _cli_error([str(bad_joints)], capsys)

    def widen(raw):
        raw["obs_layout"][3]["dim"] = 13  # joint_vel: 13 entries for a 42-input network

    message = _cli_error([str(_raw_bundle(tmp_path / "obs.pt", widen))], capsys)
    assert "input_dim" in message and "43" in message

    corrupt = tmp_path / "corrupt.pt"
    corrupt.write_bytes(b"\x00not a torch archive" * 10)
    assert "not a torch.save archive" in _cli_error([str(corrupt)], capsys)

    truncated = tmp_path / "truncated.pt"
    truncated.write_bytes((bundle_dir / "small.pt").read_bytes()[:2000])
    assert "truncated.pt" in _cli_error([str(truncated)], capsys)

    not_bundle = tmp_path / "weights.pt"
    torch.save({"weights": torch.zeros(3)}, not_bundle)
    assert "not a policy bundle" in _cli_error([str(not_bundle)], capsys)

    def rename_term(raw):
        raw["obs_layout"][0]["name"] = "height_scan"

    assert "height_scan" in _cli_error([str(_raw_bundle(tmp_path / "term.pt", rename_term))], capsys)

    from decap_diff.policies.bundle import load_bundle

    _onnx_from_actor(load_bundle(bundle_dir / "small.pt").actor("position"), tmp_path / "p.onnx")
    wide = [*LAYOUT, ObsTerm("base_lin_vel", 3, 2.0, None)]
    (tmp_path / "wide.json").write_text(json.dumps(_sidecar("position", layout=wide)))
    message = _cli_error([str(tmp_path / "p.onnx"), "--sidecar", str(tmp_path / "wide.json")], capsys)
    assert "size 45" in message
    assert "sidecar" in _cli_error([str(tmp_path / "p.onnx")], capsys)
    (tmp_path / "norobot.json").write_text(json.dumps(_sidecar("position", robot="cheetah")))
    assert "unknown robot 'cheetah'" in _cli_error([str(tmp_path / "p.onnx"), "--sidecar",
                                                    str(tmp_path / "norobot.json")], capsys)
    (tmp_path / "ok.json").write_text(json.dumps(_sidecar("position")))
    message = _cli_error([str(tmp_path / "p.onnx"), "--sidecar", str(tmp_path / "ok.json"), "--controllers",
                          "assisted"], capsys)
    assert "'assisted' needs network(s) ['torque']" in message
    assert "unknown controller 'pd'" in _cli_error([str(bundle_dir / "small.pt"), "--controllers", "pd"], capsys)


def test_bad_joint_names_exit_2_from_the_command_line(tmp_path):
    renamed = [n.replace("RR_hip", "RR_abduct") for n in JOINTS]
    path = tmp_path / "joints.pt"
    save_bundle(_bundle(joints=renamed), path)
    run = subprocess.run([sys.executable, str(ROOT / "verify" / "drake_rollout.py"), str(path), "--out",
                          str(tmp_path / "out")], capture_output=True, text=True, timeout=120)
    assert run.returncode == 2
    assert run.stderr.startswith("error: ") and "RR_abduct_joint" in run.stderr and "Traceback" not in run.stderr
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize(("name", "text", "message"), [
    # JSON's Infinity used to end in an OverflowError deep inside the parser
    ("policy.json", '{"control_dt": Infinity}', "non-finite number Infinity"),
    # a kilobyte of nested aliases ('billion laughs') expanded into a 94.5 MB report.json
    ("policy.yaml", "a: &a [x, x, x, x, x, x, x, x, x]\nb: &b [*a, *a, *a, *a, *a, *a, *a, *a, *a]\n"
                    "notes: [*b, *b, *b, *b, *b, *b, *b, *b, *b]\n", "aliases"),
])
def test_hostile_sidecars_are_one_line_errors(tmp_path, name, text, message):
    from decap_diff.deploy.sidecar import read_sidecar as _read_sidecar

    path = tmp_path / name
    path.write_text(text)
    with pytest.raises(BundleError, match=message) as info:
        _read_sidecar(path)
    assert str(path) in str(info.value) and "\n" not in str(info.value)  # one line


def test_an_oversized_sidecar_is_refused(tmp_path):
    from decap_diff.deploy.sidecar import SIDECAR_MAX_BYTES
    from decap_diff.deploy.sidecar import read_sidecar as _read_sidecar

    path = tmp_path / "policy.yaml"
    path.write_text("notes: " + "x" * SIDECAR_MAX_BYTES)
    with pytest.raises(BundleError, match="a sidecar is at most"):
        _read_sidecar(path)


def test_a_network_that_outputs_nan_ends_its_rollout_not_the_sweep(small):
    # After 10 good steps the torque network returns NaN: the rollout ends there with reason policy_nonfinite.
    import dataclasses

    network = small.networks["torque"]
    calls = {"n": 0}

    def forward(obs):
        calls["n"] += 1
        out = network.forward(obs)
        return out * np.nan if calls["n"] > 10 else out

    broken = dataclasses.replace(small, networks={**small.networks,
                                                  "torque": dataclasses.replace(network, forward=forward)})
    metrics = run_rollout(broken, "torque", 0, 0, RolloutCfg(duration=1.0)).metrics
    assert metrics["fell"] and metrics["fall_reason"] == "policy_nonfinite"
    assert metrics["fall_time"] == pytest.approx(10 * small.control_dt)


def test_a_network_that_never_returns_is_refused_at_load(small, monkeypatch):
    import dataclasses
    import threading

    import decap_diff.deploy.policy as vp

    release = threading.Event()
    network = small.networks["torque"]
    stuck = dataclasses.replace(network, forward=lambda obs: (release.wait(5.0), network.forward(obs))[1])
    monkeypatch.setattr(vp, "PROBE_TIMEOUT_S", 0.2)
    try:
        with pytest.raises(vp.PolicyError, match="did not return within 0.2 s"):
            vp.check_policy(dataclasses.replace(small, networks={**small.networks, "torque": stuck}))
    finally:
        release.set()


def test_a_network_given_the_wrong_joint_order_is_not_ok(tmp_path):
    """The trained Go1 position network as a foreign ONNX file: with the right joint order in its sidecar it walks
    (outcome ok); with the joints listed by type (all hips, all thighs, all calves) instead of by leg, the same
    network drives the wrong joints and the rollout is not ok, though a fall count alone may miss it."""
    import yaml

    from decap_diff.policies.bundle import load_bundle
    from decap_diff.policies.export import export_onnx

    bundle = load_bundle(Path(__file__).parent.parent / "experiments/results/go1_h100_switch/robust/policy.pt")
    export_onnx(bundle, "position", tmp_path / "position.onnx")
    network = bundle.network("position")
    names = list(bundle.joint_names)
    by_type = [n for part in ("hip", "thigh", "calf") for n in names if n.endswith(f"_{part}_joint")]
    assert by_type != names
    spec = get_spec("go1")

    def sidecar(joint_names):
        return {"robot": "go1", "joint_names": joint_names,
                "default_joint_pos": {n: spec.default_joint_pos[n] for n in joint_names},
                "control_dt": bundle.control_dt, "obs_layout": [t.to_dict() for t in bundle.obs_layout],
                "obs_clip": bundle.obs_clip, "action_clip": bundle.action_clip,
                "action": {"type": "position", "scale": 0.25},
                "pd_gains": {"kp": list(network.pd_gains.kp), "kd": list(network.pd_gains.kd)},
                "command_range": [0.5, 0.25, 0.5]}

    cfg = RolloutCfg(duration=4.0, constant_command=(0.4, 0.0, 0.0))
    outcomes = {}
    for label, joint_names in (("right", names), ("by_type", by_type)):
        (tmp_path / f"{label}.yaml").write_text(yaml.safe_dump(sidecar(joint_names)))
        policy = load_policy(tmp_path / "position.onnx", tmp_path / f"{label}.yaml")
        outcomes[label] = run_rollout(policy, "position", 0, 0, cfg).metrics["outcome"]
    assert outcomes["right"] == "ok" and outcomes["by_type"] != "ok", outcomes
