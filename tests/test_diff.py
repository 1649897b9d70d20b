"""Differentiable rollouts (decap_diff.sim.diff): tape vs finite differences, signs, invariants, refusals (CPU)."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from decap_diff.robots import get_spec
from decap_diff.sim.diff import (
    PARAMETERS,
    DiffCfg,
    DiffRollout,
    check_solver,
    gradient_check,
    groups_by_name,
    main,
    standing_scenario,
)

WEIGHT = 0.5  # mid-decay prior weight, where the learnable schedule needs dL/dw
TOLERANCE = 0.05  # relative error of tape vs central differences


@pytest.fixture(scope="module")
def spec():
    return get_spec("go1")


@pytest.fixture(scope="module")
def rollout(spec):
    """2 Go1 worlds on a plane, 200 steps of 0.5 ms (0.1 s), one scalar prior weight."""
    return DiffRollout(spec, DiffCfg(device="cpu", world_count=2))


@pytest.fixture(scope="module")
def scenario(rollout):
    """Standing on its feet after 0.5 s under the full prior; reference = settled pose ± 0.1 rad, no policy torque."""
    return standing_scenario(rollout, seed=0, settle_seconds=0.5)


@pytest.fixture(scope="module")
def check(rollout, scenario):
    return gradient_check(rollout, scenario, weights=WEIGHT, wrt=PARAMETERS)


def test_scenario_is_standing(scenario):
    base_height = scenario["joint_q"][:, 2]
    assert np.all((base_height > 0.22) & (base_height < 0.33)), base_height
    quaternion_xy = scenario["joint_q"][:, 3:5]  # roll/pitch components of the base quaternion (xyzw)
    assert np.abs(quaternion_xy).max() < 0.05


def test_tape_matches_central_differences(check):
    errors = {name: entry["rel_error"] for name, entry in check["params"].items()}
    assert max(errors.values()) <= TOLERANCE, json.dumps(check["params"], indent=1)


def test_more_prior_means_less_tracking_error(check):
    # Zero policy torque and a reference away from the pose: a stronger prior pulls harder towards it, so dL/dw < 0.
    (dloss_dw,) = check["params"]["weight"]["tape"]
    assert dloss_dw < 0.0
    assert abs(dloss_dw) > 1e-2 * check["loss"]  # not a silent zero


def test_tile_gemm_gives_the_default_paths_loss_and_gradients(spec, rollout, scenario, check):
    """Featherstone's inertia matrix and factor through Warp's tile API (``DiffCfg.tile_gemm``) change only float
    round-off, in the loss and every gradient, as long as each step has its private copy of the tile path's scratch
    too; without those copies the backward pass reads later steps' matrices and the gradients move by percents."""
    loss, grads = DiffRollout(spec, replace(rollout.cfg, tile_gemm=True)).loss_and_grad(
        weights=WEIGHT, wrt=PARAMETERS, **scenario)
    assert loss == pytest.approx(check["loss"], rel=1e-5)
    for name in PARAMETERS:
        tape = np.asarray(check["params"][name]["tape"])
        assert np.max(np.abs(grads[name] - tape)) <= 1e-4 * np.max(np.abs(tape)), name
    shared = DiffRollout(spec, replace(rollout.cfg, tile_gemm=True, private_mass_matrix=False))
    _, shared_grads = shared.loss_and_grad(weights=WEIGHT, wrt=PARAMETERS, **scenario)
    off = max(float(np.max(np.abs(shared_grads[n] - np.asarray(check["params"][n]["tape"])))
                    / np.max(np.abs(np.asarray(check["params"][n]["tape"])))) for n in PARAMETERS)
    assert off > 1e-3, off


def test_repeated_calls_are_identical(rollout, scenario, check):
    assert check["repeatable"]
    other = dict(scenario, q_ref=scenario["q_ref"] + 0.05, tau_policy=np.ones_like(scenario["tau_policy"]))
    loss_other, grads_other = rollout.loss_and_grad(weights=0.9, wrt=PARAMETERS, **other)
    loss, grads = rollout.loss_and_grad(weights=WEIGHT, wrt=PARAMETERS, **scenario)
    assert loss != loss_other
    assert loss == check["loss"]
    for name in PARAMETERS:
        np.testing.assert_array_equal(grads[name], np.asarray(check["params"][name]["tape"]), err_msg=name)


def test_group_gradients_sum_to_single_weight_gradient(spec, rollout, scenario, check):
    groups = groups_by_name(spec.joint_names, ("hip", "thigh", "calf"))
    assert groups.tolist() == [0, 1, 2] * 4
    grouped = DiffRollout(spec, rollout.cfg, joint_group=groups)
    assert grouped.group_count == 3
    per_group = gradient_check(grouped, scenario, weights=[WEIGHT] * 3, wrt=("weight",))
    assert per_group["loss"] == pytest.approx(check["loss"], rel=1e-6)  # same forward: equal weights
    tape = np.asarray(per_group["params"]["weight"]["tape"])
    assert np.all(tape != 0.0)
    (single,) = check["params"]["weight"]["tape"]
    assert tape.sum() == pytest.approx(single, rel=1e-4)  # chain rule: d/dw L(w, w, w) = sum_g dL/dw_g
    assert per_group["params"]["weight"]["rel_error"] <= TOLERANCE, per_group["params"]["weight"]


def test_per_policy_step_inputs_and_torch(rollout, scenario):
    import torch

    held = rollout.loss(weights=WEIGHT, **scenario)
    segments = rollout.cfg.segment_count
    assert segments == 5  # 200 physics steps of 40 per 0.02 s policy step
    sequence = dict(scenario, q_ref=np.broadcast_to(scenario["q_ref"], (segments, *scenario["q_ref"].shape)))
    assert rollout.loss(weights=WEIGHT, **sequence) == held
    as_torch = {name: torch.as_tensor(value) for name, value in scenario.items()}
    assert rollout.loss(weights=torch.tensor(WEIGHT), **as_torch) == held
    # A reference that moves away after the first policy step tracks worse than the held one.
    moving = sequence["q_ref"].copy()
    moving[1:] += 0.2
    assert rollout.loss(weights=WEIGHT, **dict(scenario, q_ref=moving)) > held


def test_mujoco_is_refused(spec):
    with pytest.raises(ValueError, match="zero gradients"):
        check_solver("mujoco")
    with pytest.raises(ValueError, match="mujoco.*zero gradients.*featherstone"):
        DiffRollout(spec, DiffCfg(device="cpu", solver="mujoco"))
    with pytest.raises(ValueError, match="unknown solver 'xyz'.*featherstone"):
        DiffCfg(solver="xyz").validate()


def test_bad_settings_and_inputs_are_named(spec, rollout, scenario):
    with pytest.raises(ValueError, match="dt must lie in"):
        DiffCfg(dt=0.002).validate()
    with pytest.raises(ValueError, match="joint_group"):
        DiffRollout(spec, DiffCfg(device="cpu"), joint_group=[0, 2] * 6)  # group 1 unused
    with pytest.raises(ValueError, match="cannot differentiate.*'stiffness'"):
        rollout.loss_and_grad(wrt=("stiffness",), **scenario)
    with pytest.raises(ValueError, match="weight must be a scalar or have shape \\(1,\\)"):
        rollout.loss(weights=[0.5, 0.5], **scenario)
    with pytest.raises(ValueError, match="q_ref per policy step must have shape \\(5, 2, 12\\)"):
        rollout.loss(**dict(scenario, q_ref=np.zeros((3, 2, 12))))
    with pytest.raises(ValueError, match="joint_q must have shape \\(2, 19\\)"):
        rollout.loss(**dict(scenario, joint_q=np.zeros((3, 19))))
    with pytest.raises(ValueError, match="non-finite"):
        rollout.loss(**dict(scenario, q_ref=np.full((2, 12), np.nan)))


def test_check_command_writes_json(tmp_path, capsys):
    path = tmp_path / "check.json"
    code = main(["--check", "--device", "cpu", "--steps", "40", "--settle", "0.3", "--wrt", "weight",
                 "--json", str(path)])
    report = json.loads(path.read_text())
    assert json.loads(capsys.readouterr().out) == report
    assert code == 0 and report["passed"]
    assert report["steps"] == 40 and report["worlds"] == 2 and report["config"]["dt"] == 0.0005
    assert report["params"]["weight"]["rel_error"] <= TOLERANCE
    assert set(report["timing_s"]) == {"forward", "backward", "total", "forward_untaped"}


def test_loss_is_the_documented_mean(spec, rollout, scenario):
    # L = mean_{k,w,j} (q[k+1] - q_ref)² + height_weight * mean_{k,w} (z[k+1] - h_ref)², recomputed from the states.
    with_height = DiffRollout(spec, DiffCfg(device="cpu", world_count=2, height_weight=4.0))
    height_ref = scenario["joint_q"][:, 2] + 0.01
    loss, grads = with_height.loss_and_grad(weights=WEIGHT, height_ref=height_ref, **scenario)
    trajectory = with_height.joint_q_trajectory()[1:]
    joints = np.mean((trajectory[:, :, 7:] - scenario["q_ref"]) ** 2)
    height = np.mean((trajectory[:, :, 2] - height_ref) ** 2)
    assert height > 0.0
    assert loss == pytest.approx(joints + 4.0 * height, rel=1e-4)
    assert rollout.loss(weights=WEIGHT, **scenario) == pytest.approx(joints, rel=1e-4)
    assert np.isfinite(grads["weight"]).all()


def test_torch_autograd_bridge_chains_through_the_rollout(rollout, scenario):
    """rollout_loss backpropagates the tape's gradients into torch parameters upstream of the prior's."""
    import torch

    from decap_diff.sim.diff import rollout_loss

    s = scenario
    theta = torch.zeros(1, dtype=torch.float64, requires_grad=True)  # w = sigmoid(theta) = 0.5
    gain = torch.ones((), dtype=torch.float64, requires_grad=True)  # kp = gain * the spec's prior kp
    kp_spec = torch.as_tensor(rollout.spec.per_joint(rollout.spec.prior_kp), dtype=torch.float64)
    loss = rollout_loss(rollout, s["joint_q"], s["joint_qd"], s["q_ref"], s["tau_policy"],
                        weights=torch.sigmoid(theta), kp=gain * kp_spec)
    loss.backward()
    reference, grads = rollout.loss_and_grad(s["joint_q"], s["joint_qd"], s["q_ref"], s["tau_policy"], 0.5,
                                             kp=kp_spec.numpy(), wrt=("weight", "kp"))
    assert float(loss.detach()) == pytest.approx(reference, rel=1e-6)
    # chain rule: d sigmoid / d theta = 0.25 at 0; dkp_j / dgain = kp_j
    assert float(theta.grad) == pytest.approx(0.25 * grads["weight"][0], rel=1e-6)
    assert float(gain.grad) == pytest.approx(float(np.dot(grads["kp"], kp_spec.numpy())), rel=1e-6)
    assert grads["weight"][0] != 0


def test_gradient_of_the_policy_torque_sequence(rollout, scenario):
    """dL/dτ_policy (S, W, J) against a central difference along a random direction of the whole sequence."""
    s = scenario
    segments = rollout.cfg.segment_count
    tau = np.broadcast_to(s["tau_policy"], (segments, *s["tau_policy"].shape)).copy()
    _, grads = rollout.loss_and_grad(s["joint_q"], s["joint_qd"], s["q_ref"], tau, WEIGHT, wrt=("tau_policy",))
    gradient = grads["tau_policy"]
    assert gradient.shape == tau.shape and np.abs(gradient).max() > 0
    # a direction mostly along the gradient (a random one changes the loss below float32 resolution), perturbed
    noise = np.random.default_rng(3).normal(size=tau.shape)
    direction = gradient / np.linalg.norm(gradient) + 0.5 * noise / np.linalg.norm(noise)
    direction /= np.linalg.norm(direction)
    eps = 0.2  # N·m along a unit direction over all policy steps, worlds and joints
    plus = rollout.loss(s["joint_q"], s["joint_qd"], s["q_ref"], tau + eps * direction, WEIGHT)
    minus = rollout.loss(s["joint_q"], s["joint_qd"], s["q_ref"], tau - eps * direction, WEIGHT)
    finite = (plus - minus) / (2 * eps)
    assert float(np.sum(gradient * direction)) == pytest.approx(finite, rel=0.05)


def test_random_directions_match_central_differences(spec):
    # Representative subset of `python -m decap_diff.sim.diff --check --random-directions` (the committed table is
    # experiments/diff/results/gradient_check_random_cpu.json): the calibrated Go1 twin as the schedule updater
    # steps it, dropped onto the ground over 0.05 s, every parameter, input and contact figure along a seeded random
    # direction against the check's reference (difference ladder, or the tape's integral where the ladder is rough).
    from decap_diff.sim.diff import drop_scenario, random_direction_check
    from decap_diff.sim.sysid import calibrated_twin_cfg

    rollout = DiffRollout(spec, calibrated_twin_cfg("go1", 0.05, world_count=2))
    assert rollout.cfg.torque_hold == 10 and rollout.cfg.contact_ke != DiffCfg().contact_ke
    check = random_direction_check(rollout, drop_scenario(rollout), weights=WEIGHT)
    errors = {name: round(entry["rel_error"], 4) for name, entry in check["params"].items()}
    assert check["passed"], errors
    assert max(errors.values()) <= TOLERANCE, errors
    assert rollout.cfg.contact_ke == calibrated_twin_cfg("go1", 0.05).contact_ke  # the differences put it back


def contact_wrench(depth: float, v_normal: float, v_slide: float, kd: float, law: str = "penalty",
                   solimp=None) -> np.ndarray:
    """The wrench ``penalty_contact_kernel`` puts on a sphere foot (radius 2 cm, centre of mass at its centre)
    ``depth`` into the ground, moving at (v_slide, 0, v_normal): ke 2e4 N/m, ``kd``, kf 500 N·s/m, mu 1, damping depth
    2 mm; both shapes carry the figures (the kernel takes their mean). Capacity 2, count 1: the second thread must do
    nothing."""
    import warp as wp

    from decap_diff.sim.diff import CONTACT_LAWS, NO_IMPEDANCE_RAMP, penalty_contact_kernel, vec5

    def array(values, dtype):
        return wp.array(values, dtype=dtype, device="cpu")

    body_f = wp.zeros(1, dtype=wp.spatial_vector, device="cpu")
    wp.launch(penalty_contact_kernel, dim=2, device="cpu", outputs=[body_f], inputs=[
        array([wp.transform((0.0, 0.0, 0.02 - depth), wp.quat_identity())], wp.transform),
        array([wp.spatial_vector(v_slide, 0.0, v_normal, 0.0, 0.0, 0.0)], wp.spatial_vector),
        array([(0.0, 0.0, 0.0)], wp.vec3),
        array([2e4, 2e4], float), array([kd, kd], float), array([500.0, 500.0], float),
        array([1.0, 1.0], float), array([0, -1], int),
        array([1], int), array([(0.0, 0.0, 0.0)] * 2, wp.vec3), array([(0.0, 0.0, 0.0)] * 2, wp.vec3),
        array([(0.0, 0.0, -1.0)] * 2, wp.vec3),  # from the foot (shape 0) to the ground (shape 1)
        array([0, 0], int), array([-1, -1], int), array([0.02, 0.02], float), array([0.0, 0.0], float), 0.002,
        CONTACT_LAWS.index(law), vec5(*(solimp or NO_IMPEDANCE_RAMP)),
    ])
    return body_f.numpy()[0]


def assert_push(wrench: np.ndarray, force_x: float, force_z: float) -> None:
    np.testing.assert_allclose(wrench[:3], [force_x, 0.0, force_z], atol=1e-3)
    # torque about the centre of mass: the contact point 2 cm below the sphere's centre, (0, 0, -0.02) x force
    np.testing.assert_allclose(wrench[3:], [0.0, -0.02 * force_x, 0.0], atol=1e-4)


@pytest.mark.parametrize(("depth", "v_normal", "v_slide", "force_x", "force_z"), [
    (0.002, -0.1, 0.01, -5.0, 50.0),  # pressing in: spring 40 N + damper 10 N; sticking: kf * 0.01 m/s = 5 N
    (0.002, 0.1, 0.01, -5.0, 30.0),  # lifting off: the damper subtracts (Newton's compression-only one gave 40 N)
    (0.002, 0.5, 0.01, 0.0, 0.0),  # lifting fast: 40 - 50 N would pull; the contact lets go
    (0.002, -0.1, 1.0, -50.0, 50.0),  # sliding: kf * 1 m/s = 500 N is past mu * 50 N
    (0.0005, -1.0, 0.0, 0.0, 35.0),  # touching down: spring 10 N + a quarter of the damper's 100 N (0.5 of 2 mm)
    (0.004, -0.1, 0.0, 0.0, 100.0),  # deeper: spring 80 N + twice the damper's 10 N
])
def test_contact_kernel_by_hand(depth, v_normal, v_slide, force_x, force_z):
    # The "penalty" law: kd 100 N·s/m at 2 mm, in proportion to the depth.
    assert_push(contact_wrench(depth, v_normal, v_slide, kd=100.0), force_x, force_z)


RAMP = (0.9, 0.95, 0.001, 0.5, 2.0)  # the training simulator's solimp


@pytest.mark.parametrize(("depth", "v_normal", "v_slide", "solimp", "force_x", "force_z"), [
    (0.002, 0.0, 0.0, None, 0.0, 40.0),  # four edges of 5000 N/m x 2 mm = 10 N each, their tangents cancel
    (0.002, -0.1, 0.0, None, 0.0, 80.0),  # pressing in: each edge's damper adds 100 x 0.1 = 10 N
    (0.002, 0.0, 0.01, None, -2.0, 40.0),  # creeping along x: edges (-1, 0, 1) 11 N and (1, 0, 1) 9 N
    (0.002, 0.0, 1.0, None, -110.0, 130.0),  # sliding: edge (1, 0, 1) lets go, (-1, 0, 1) pushes 10 + 100 N
    (0.002, 0.5, 0.0, None, 0.0, 0.0),  # lifting fast: every edge would pull; the contact lets go
    (0.001, -0.1, 0.0, None, 0.0, 40.0),  # half into the damper's 2 mm onset: 5 N spring + 50 x 0.1 N per edge
    (0.0005, 0.0, 0.0, RAMP, 0.0, 6.3204),  # halfway up the ramp d = 0.925: 2e4 x 0.5 mm x 0.632040
    (0.0015, 0.0, 0.0, RAMP, 0.0, 30.0),  # past the ramp's 1 mm: full impedance, 2e4 x 1.5 mm
])
def test_pyramid_contact_by_hand(depth, v_normal, v_slide, solimp, force_x, force_z):
    # The "pyramid" law: ke 2e4 N/m and kd 400 N·s/m over the four edges n ± t_i (5000 N/m and 100 N·s/m each), mu 1,
    # normal +z, so t_1 = y and t_2 = n x t_1 = -x. Creeping at v_x: the edge n + t_2 = (-1, 0, 1) sees v_e = -v_x,
    # n - t_2 = (1, 0, 1) sees +v_x: a friction of 2 x 100 x v_x = mu² kd / 2 x v_x (kf is not read). On the ramp,
    # MuJoCo's d(x = 0.5 = mid) = 0.9 + 0.05 x 0.5²/0.5 = 0.925 scales the spring by (0.925² / 0.075) / (0.95² / 0.05)
    # = 11.40833 / 18.05 = 0.632040.
    assert_push(contact_wrench(depth, v_normal, v_slide, kd=400.0, law="pyramid", solimp=solimp), force_x, force_z)


def test_pose_gradients_through_contact_forces(spec):
    # Featherstone stores the contact wrench's solve-frame form over its input inside each step, and the backward
    # pass replayed it with that value. Before DiffRollout._step restored the public wrench, the start angles'
    # gradient of the calibrated twin standing for 0.1 s was 6.7 % off along this direction (0.8 % after), and
    # 9-17 % along the full check's; in the air it was right.
    from decap_diff.sim.diff import random_direction_check
    from decap_diff.sim.sysid import calibrated_twin_cfg

    rollout = DiffRollout(spec, calibrated_twin_cfg("go1", 0.1, world_count=2))
    check = random_direction_check(rollout, standing_scenario(rollout), weights=WEIGHT, wrt=("joint_q", "joint_qd"))
    assert check["passed"], {name: entry["rel_error"] for name, entry in check["params"].items()}


def test_closed_loop_policy_gradient_reaches_the_actor(rollout, scenario):
    """A torch policy called at each policy step inside the rollout: its parameter gets dL/dtau chained through
    every torque it produced. Here the torque depends on the parameter only (tau_s = theta * c_s), so the closed loop
    is an open loop with that sequence and central differences of L(theta) check the chained gradient."""
    import torch

    from decap_diff.sim.diff import rollout_loss

    s = scenario
    segments = rollout.cfg.segment_count  # 5 policy steps in 0.1 s
    # torques mostly along the tape's dL/dtau (a random pattern changes the loss below float32 resolution)
    _, grads = rollout.loss_and_grad(s["joint_q"], s["joint_qd"], s["q_ref"], None, WEIGHT, wrt=("tau_policy",))
    along = grads["tau_policy"] / np.abs(grads["tau_policy"]).max()
    pattern = torch.as_tensor(2.0 * along + 0.2 * np.random.default_rng(4).normal(0.0, 1.0, along.shape))
    theta = torch.tensor(1.0, dtype=torch.float64, requires_grad=True)
    calls = []

    def policy(segment, joint_q, joint_qd):
        calls.append(segment)
        assert joint_q.shape == (2, 19) and joint_qd.shape == (2, 18)
        return theta * pattern[segment]

    loss = rollout_loss(rollout, s["joint_q"], s["joint_qd"], s["q_ref"], theta * pattern[0], weights=WEIGHT,
                        policy=policy)
    loss.backward()
    assert calls == list(range(1, segments))
    np.testing.assert_allclose(rollout.policy_torques(), pattern.numpy(), rtol=1e-6, atol=1e-6)
    eps = 0.05

    def open_loop(value):
        return rollout.loss(s["joint_q"], s["joint_qd"], s["q_ref"], value * pattern.numpy(), WEIGHT)

    assert float(loss.detach()) == pytest.approx(open_loop(1.0), rel=1e-6)
    finite = (open_loop(1.0 + eps) - open_loop(1.0 - eps)) / (2 * eps)
    assert float(theta.grad) == pytest.approx(finite, rel=0.05)


def test_closed_loop_reads_device_tensors_and_equals_its_open_loop_replay(rollout, scenario):
    """The closed-loop policy gets torch copies of the twin's state on the rollout's device (no host round trip),
    and the rollout with the torques it produced equals, bit for bit, the open-loop rollout of that sequence."""
    import torch

    s = scenario
    seen = []

    def policy(segment, joint_q, joint_qd):
        seen.append((type(joint_q), joint_q.dtype, str(joint_q.device), tuple(joint_qd.shape)))
        joint_q[:] = 0.0  # a copy: the twin's state must not change
        return 0.5 * joint_qd[:, 6:] - 0.1 * segment

    loss, grads = rollout.loss_and_grad(s["joint_q"], s["joint_qd"], s["q_ref"], None, WEIGHT,
                                        wrt=("weight", "tau_policy"), policy=policy)
    assert seen == [(torch.Tensor, torch.float32, "cpu", (2, 18))] * (rollout.cfg.segment_count - 1)
    torques = rollout.policy_torques()
    replay, replay_grads = rollout.loss_and_grad(s["joint_q"], s["joint_qd"], s["q_ref"], torques, WEIGHT,
                                                 wrt=("weight", "tau_policy"))
    assert replay == loss
    np.testing.assert_array_equal(replay_grads["weight"], grads["weight"])
    np.testing.assert_array_equal(replay_grads["tau_policy"], grads["tau_policy"])
    with pytest.raises(ValueError, match="shape"):
        rollout.loss(s["joint_q"], s["joint_qd"], s["q_ref"], None, WEIGHT, policy=lambda k, q, qd: q)


def _cuda_available() -> bool:
    import warp as wp

    return wp.is_cuda_available()


REPLAY_RTOL = 1e-5
"""How far a replayed differentiable rollout's loss and gradients may lie from an eager call's where two eager calls
agree bit for bit, relative to the largest entry: float rounding, 50x the 1.75e-7 first measured (H200)."""


@pytest.mark.skipif(not _cuda_available(), reason="CUDA graphs need a CUDA device")
def test_graph_replay_equals_eager_calls(spec):
    """On CUDA the second call of each kind captures its forward and backward pass, and replays give what eager
    calls give, for new inputs each time, with the closed-loop policy acting between the policy steps' graphs."""
    import torch

    rollouts = {mode: DiffRollout(spec, DiffCfg(device="cuda", world_count=4, steps=100, graph=mode == "graph"))
                for mode in ("eager", "graph")}
    joint_q, joint_qd = rollouts["eager"].settle(0.3)
    rng = np.random.default_rng(0)
    S = rollouts["eager"].cfg.segment_count
    q_ref = spec.per_joint(spec.default_joint_pos) + rng.uniform(-0.1, 0.1, (S, 4, 12))
    masses = rollouts["eager"].model.body_mass.numpy().reshape(4, -1).copy()  # on the CPU numpy() is a view

    def policy(segment, q, qd):
        return -0.3 * qd[:, 6:] + 0.2 * torch.sin(q[:, 7:]) + 0.05 * segment

    def calls(rollout):
        rollout.set_figures(contact_ke=DiffCfg.contact_ke)
        out = []
        for weight in (0.5, 0.7, 0.2):
            loss, grads = rollout.loss_and_grad(joint_q, joint_qd, q_ref, None, weight, policy=policy,
                                                wrt=("weight", "kp", "tau_policy", "joint_q"))
            out.append(("loss_and_grad", rollout.last_replayed, loss, grads))
        for weight in (0.0, 0.1, 0.3):
            loss = rollout.loss(joint_q, joint_qd, q_ref, None, weight, policy=policy)  # then read last_replayed
            out.append(("loss", rollout.last_replayed, loss, {}))
        for mass_scale in (1.0, 1.1, 0.9):
            loss, grads = rollout.rollout({"joint_q": joint_q, "joint_qd": joint_qd, "q_ref": q_ref, "weight": 0.4,
                                           "body_mass": masses * mass_scale}, wrt=("weight", "body_mass"))
            out.append(("rollout", rollout.last_replayed, loss, grads))
        rollout.set_figures(contact_ke=3.0e4)  # drops the graphs: scalar figures are frozen into them
        loss, grads = rollout.loss_and_grad(joint_q, joint_qd, q_ref, None, 0.5, policy=policy, wrt=("weight",))
        out.append(("after set_figures", rollout.last_replayed, loss, grads))
        return out

    eager, graph = calls(rollouts["eager"]), calls(rollouts["graph"])
    assert [replayed for _, replayed, _, _ in eager] == [False] * 10
    assert [replayed for _, replayed, _, _ in graph] == [False, True, True] * 3 + [False]
    # Featherstone accumulates forces with float atomics: the replay must lie within ten times the spread of two
    # eager runs, or within REPLAY_RTOL of the value's scale where they agree bit for bit (on an H200, 2026-12-24,
    # the graph path's loss then differed by 1.75e-7 relative: float rounding)
    again = calls(rollouts["eager"])
    for (kind, _, loss, grads), (_, _, graph_loss, graph_grads), (_, _, loss2, grads2) in zip(eager, graph, again,
                                                                                           strict=True):
        assert np.all(np.isfinite(loss)), kind
        for name, value, replayed, repeated in [("loss", loss, graph_loss, loss2)] + [
                (name, grads[name], graph_grads[name], grads2[name]) for name in grads]:
            value, replayed, repeated = (np.asarray(x, np.float64) for x in (value, replayed, repeated))
            spread = float(np.max(np.abs(repeated - value)))
            bound = max(10.0 * spread, REPLAY_RTOL * float(np.max(np.abs(value))))
            assert float(np.max(np.abs(replayed - value))) <= bound, (kind, name, spread, bound)


def test_bench_learnable_writes_each_path_as_it_is_measured(tmp_path, capsys):
    """``bench learnable`` writes its JSON after each path (eager, tile, graph), so that a run cut short by a time
    limit keeps what it measured; on a CPU the graph path steps eagerly and its dL/dw equals the eager one."""
    import json

    from decap_diff import bench

    path = tmp_path / "learnable.json"
    assert bench.main(["learnable", "--device", "cpu", "--worlds", "2", "--steps", "3", "--twin-worlds", "0",
                       "--json", str(path)]) == 0
    progress = [line for line in capsys.readouterr().err.splitlines() if line.startswith("bench learnable:")]
    assert progress == ["bench learnable: eager measured", "bench learnable: eager, tile measured",
                        "bench learnable: eager, tile, graph, max_rel_grad_diff, bit_identical measured"]
    result = json.loads(path.read_text())
    assert "complete" not in result  # the final write replaces the partial ones
    figures = result["learnable"]
    assert figures["eager"]["worlds"] == 2 and len(figures["eager"]["dL_dw"]) == 3
    assert figures["bit_identical"] and figures["max_rel_grad_diff"] == 0.0 and not figures["graph"]["replayed"]
    assert figures["tile"]["max_rel_grad_diff"] < 1e-3
