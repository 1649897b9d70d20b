"""The calibrated twin (decap_diff.sim.sysid): training-simulator rollouts, comparison, fit, config (CPU)."""

from __future__ import annotations

import numpy as np
import pytest
import yaml

from decap_diff.robots import get_spec
from decap_diff.sim.model import SimCfg, initial_joint_q
from decap_diff.sim.sysid import (
    BOUNDS,
    CONFIG_BEGIN,
    Comparison,
    Scenario,
    TrainingSimRollout,
    fit,
    training_states,
    training_step_figures,
    write_config,
)

HORIZON = 0.04  # [s]: 8 training steps, 80 twin steps


@pytest.fixture(scope="module")
def spec():
    return get_spec("go1")


@pytest.fixture(scope="module")
def sim(spec):
    import warp as wp

    wp.config.log_level = wp.LOG_WARNING
    return TrainingSimRollout(spec, SimCfg(device="cpu", world_count=2))


@pytest.fixture(scope="module")
def twin(spec, sim):
    from decap_diff.sim.diff import DiffCfg, DiffRollout

    step = training_step_figures(sim.sim_cfg, 0.0005)
    return DiffRollout(spec, DiffCfg(device="cpu", world_count=2, steps=int(round(HORIZON / 0.0005)), **step))


def test_training_states_stand_and_repeat(sim):
    first = training_states(sim, seed=3, horizon_s=HORIZON, settle_s=0.2)
    again = training_states(sim, seed=3, horizon_s=HORIZON, settle_s=0.2)
    np.testing.assert_array_equal(first.joint_q, again.joint_q)
    assert np.all((first.joint_q[:, 2] > 0.2) & (first.joint_q[:, 2] < 0.35))  # on its feet
    assert first.q_ref.shape == first.tau_policy.shape == (2, 2, 12)  # 8 steps of 5 ms = 2 policy steps


def test_step_matched_twin_follows_the_training_simulator_in_the_air(spec, sim, twin):
    # No contact: joint dynamics alone. Torque held over the 5 ms step, the half-step lead and MuJoCo's 0.2 N·m joint
    # friction bring the twin within a few mrad (measured 0.002-0.004 rad over 0.1 s); without them 0.006-0.02.
    rng = np.random.default_rng(0)
    default_pose = spec.per_joint(spec.default_joint_pos)
    air = Scenario(joint_q=np.tile(initial_joint_q(spec, 1.0), (2, 1)), joint_qd=np.zeros((2, 18)),
                   q_ref=default_pose + rng.uniform(-0.1, 0.1, (2, 2, 12)), tau_policy=rng.normal(0, 2.0, (2, 2, 12)))
    comparison = Comparison(twin, sim, air)
    twin.set_figures(joint_friction=0.2, friction_velocity=0.05)
    assert comparison.joint_rmse(0.5) < 0.004
    ratio = comparison.gradient_ratio(0.5)["ratio"]
    assert 0.8 < ratio < 1.25, ratio


def test_set_prior_gains_changes_the_prior_and_restores(spec, sim):
    # In the air, under the full prior alone, towards a reference 0.1 rad off: twice the stiffness ends closer to it;
    # the nominal gains back give the same trajectory bit for bit.
    from decap_diff.sim.model import FREE_COORDS

    default_pose = spec.per_joint(spec.default_joint_pos)
    start, still = np.tile(initial_joint_q(spec, 1.0), (2, 1)), np.zeros((2, 18))
    q_ref, tau = np.broadcast_to(default_pose + 0.1, (2, 2, 12)), np.zeros((2, 2, 12))

    def error(kp, kd):
        sim.set_prior_gains(kp, kd)
        q = sim.rollout(start, still, q_ref, tau, 1.0, 8)
        return np.abs(q[-1, :, FREE_COORDS:] - q_ref[-1]).mean(), q

    kp, kd = spec.per_joint(spec.prior_kp), spec.per_joint(spec.prior_kd)
    nominal, first = error(kp, kd)
    stiff, _ = error(2 * kp, kd)
    _, second = error(kp, kd)
    assert stiff < 0.9 * nominal
    np.testing.assert_array_equal(first, second)


def test_set_contact_softens_the_ground_and_restores(sim):
    # MuJoCo's soft contact holds a foot of effective mass m like a spring of about m d k / (1 - d), k = 1/(d tc)²:
    # four times softer at twice the time constant, so the base sits lower on softer ground (measured: 2.5 mm lower
    # at 0.04 s than at 0.01 s after 40 ms from the same states).
    s = training_states(sim, seed=3, horizon_s=HORIZON, settle_s=0.2)

    def final_height() -> np.ndarray:
        return sim.rollout(s.joint_q, s.joint_qd, s.q_ref, np.zeros_like(s.tau_policy), 1.0, 8)[-1, :, 2]

    reference = final_height()
    before = sim.set_contact(time_constant=0.01)
    try:
        assert before["time_constant"] == pytest.approx(0.02) and before["impedance"] == pytest.approx((0.9, 0.95))
        stiff = final_height()
        sim.set_contact(time_constant=0.04, impedance=0.9)
        soft = final_height()
    finally:
        sim.set_contact(**before)
    assert np.all(stiff - soft > 1e-3), (stiff, soft)
    np.testing.assert_array_equal(final_height(), reference)  # the training settings are back


def test_pyramid_contact_figures_are_mujocos_own_rows(sim):
    # The derived figures against the constraint rows MuJoCo-Warp builds for a standing Go1 (feet ~2 mm in, past
    # the 1 mm impedance ramp): each pyramidal edge row has D = d / ((1 - d) w) with d = 0.95, a spring D k d and
    # a damper D b (k = 1 / (0.95 x 0.02)² = 2770 s⁻², b = 2 / (0.95 x 0.02) = 105.3 s⁻¹); four such rows make
    # contact_ke and contact_kd.
    from mujoco_warp._src.types import ConstraintType

    s = training_states(sim, seed=3, horizon_s=HORIZON, settle_s=0.2)
    sim.rollout(s.joint_q, s.joint_qd, s.q_ref, np.zeros_like(s.tau_policy), 1.0, 2)
    figures = sim.pyramid_contact_figures()
    efc, nefc = sim.env.solver.mjw_data.efc, sim.env.solver.mjw_data.nefc.numpy()
    kind, pos, D = efc.type.numpy(), efc.pos.numpy(), efc.D.numpy()
    rows = [D[w, i] for w in range(sim.world_count) for i in range(nefc[w])
            if kind[w, i] == int(ConstraintType.CONTACT_PYRAMIDAL) and pos[w, i] < -0.0011]
    assert len(rows) >= 4 * sim.world_count  # four edges per foot in contact
    k, b = 1.0 / (0.95 * 0.02) ** 2, 2.0 / (0.95 * 0.02)
    np.testing.assert_allclose(4.0 * np.asarray(rows) * k * 0.95, figures["contact_ke"], rtol=0.01)
    np.testing.assert_allclose(4.0 * np.asarray(rows) * b, figures["contact_kd"], rtol=0.01)
    assert figures["contact_mu"] == 1.0 and figures["contact_impedance"] == pytest.approx([0.9, 0.95, 0.001, 0.5, 2])


def test_finer_holds_the_torque_over_the_training_step(sim):
    # 5 ms training steps at 0.5 ms: ten fine steps per training step, forty per 20 ms policy step
    fine = sim.finer(0.0005)
    assert (fine.dt, fine.torque_hold, fine.sim_cfg.decimation) == (0.0005, 10, 40)
    assert fine.sim_cfg.world_count == sim.world_count and fine.sim_cfg.min_armature == sim.sim_cfg.min_armature
    with pytest.raises(ValueError, match="divide the training step"):
        sim.finer(0.003)


def test_comparison_refuses_a_twin_sampled_off_the_training_step(spec, sim):
    from decap_diff.sim.diff import DiffCfg, DiffRollout

    twin = DiffRollout(spec, DiffCfg(device="cpu", world_count=2, steps=20))
    with pytest.raises(ValueError, match="loss_every"):
        Comparison(twin, sim, training_states(sim, seed=0, horizon_s=0.01, settle_s=0.02))


def test_fit_finds_the_minimum_of_a_bowl():
    target = {"contact_ke": 5.0e4, "joint_friction": 0.2}
    low, high = BOUNDS["contact_ke"]

    def objective(figures):
        return (np.log(figures["contact_ke"] / target["contact_ke"]) / np.log(high / low)) ** 2 + (
            figures["joint_friction"] - target["joint_friction"]) ** 2

    best, history = fit(objective, {"contact_ke": 2.0e4, "joint_friction": 0.0}, names=tuple(target),
                        max_evaluations=80)
    assert abs(np.log(best["contact_ke"] / target["contact_ke"])) < 0.1
    assert abs(best["joint_friction"] - 0.2) < 0.02
    assert history[0][1] > objective(best)


def test_write_config_adds_then_replaces_the_block(tmp_path):
    path = tmp_path / "robot.yaml"
    path.write_text("# @package _global_\nenv:\n  robot: go1\n")
    write_config(path, {"contact_ke": 1.0e4}, "first")
    second = {"contact_ke": 3.0e4, "joint_friction": 0.2, "contact_law": "pyramid",
              "contact_impedance": [0.9, 0.95, 0.001, 0.5, 2.0]}
    write_config(path, second, "second")
    text = path.read_text()
    assert text.count(CONFIG_BEGIN) == 1 and "first" not in text
    assert yaml.safe_load(text) == {"env": {"robot": "go1"}, "train": {"learnable": {"twin": second}}}
    third = {"contact_ke": 2.0e4, "contact_law": "penalty", "contact_impedance": None}  # a penalty fit's law
    write_config(path, third, "third")
    assert yaml.safe_load(path.read_text())["train"]["learnable"]["twin"] == third
    path.write_text("env:\n  robot: go1\ntrain:\n  iterations: 3\n")
    with pytest.raises(ValueError, match="train"):
        write_config(path, {"contact_ke": 1.0e4}, "refused")


def test_set_figures_refuses_unknown_names_and_bad_values(twin):
    with pytest.raises(ValueError, match="cannot set"):
        twin.set_figures(contact_stiffness=1.0)
    with pytest.raises(ValueError, match="joint_friction"):
        twin.set_figures(joint_friction=-1.0)
    with pytest.raises(ValueError, match="contact_law must be one of penalty, pyramid"):
        twin.set_figures(contact_law="soft")
    with pytest.raises(ValueError, match="contact_impedance must be MuJoCo's solimp"):
        twin.set_figures(contact_law="pyramid", contact_impedance=(0.9, 0.95))
    assert twin.cfg.contact_law == "penalty"  # a refused change leaves the twin as it was


@pytest.mark.parametrize("robot", ["go1", "go1_decap"])
def test_robot_configs_carry_the_fitted_twin(robot):
    # The figures the committed fit found (experiments/sysid/results/<robot>_cpu.json) reach train.learnable.twin.
    import json

    from decap_diff.paths import PACKAGE_ROOT
    from decap_diff.sim.sysid import FITTED, _compose

    report = json.loads((PACKAGE_ROOT.parent / "experiments" / "sysid" / "results" / f"{robot}_cpu.json").read_text())
    twin = _compose([f"robot={robot}"]).train.learnable.twin
    figures = report["after"]["figures"]
    for name in FITTED:
        assert getattr(twin, name) == pytest.approx(figures[name], rel=1e-5), name
    assert twin.contact_law == figures.get("contact_law", "penalty")
    assert twin.contact_impedance == (None if figures.get("contact_impedance") is None
                                      else pytest.approx(figures["contact_impedance"], rel=1e-5))
    assert twin.match_training_step


def test_drake_reference_flies_like_the_twin_and_round_trips_newton_states(spec):
    """The Drake reference takes Newton's state layout (free-joint linear velocity at the base's centre of mass) and
    at the twin's step follows the twin in the air: both integrate the same rigid-body dynamics (measured 7e-7 m of
    base position and 2e-6 rad over 0.05 s; without the centre-of-mass conversion the base is 6.7e-4 m off)."""
    from decap_diff.sim.diff import DiffCfg, DiffRollout
    from verify.drake_sysid import DrakeRollout

    drake = DrakeRollout(spec, SimCfg(device="cpu", world_count=2, dt=0.0005, decimation=40))
    rng = np.random.default_rng(0)
    joint_q = np.tile(initial_joint_q(spec, 1.0), (2, 1))
    joint_qd = np.concatenate([np.tile([0.3, -0.2, 0.5], (2, 1)), rng.normal(0, 1, (2, 3)), rng.normal(0, 1, (2, 12))],
                              axis=1)
    drake.set_state(joint_q[0], joint_qd[0])
    for value, read in zip((joint_q[0], joint_qd[0]), drake.state(), strict=True):
        np.testing.assert_allclose(read, value, atol=1e-12)
    q_ref = np.broadcast_to(spec.per_joint(spec.default_joint_pos), (3, 2, 12))
    tau = rng.normal(0, 1.0, (3, 2, 12))
    twin = DiffRollout(spec, DiffCfg(device="cpu", world_count=2, steps=100))
    twin.loss(joint_q, joint_qd, q_ref, tau, 0.5)
    flown = drake.rollout(joint_q, joint_qd, q_ref, tau, 0.5, 100)
    expected = twin.joint_q_trajectory()
    assert np.abs(flown[-1, :, :3] - joint_q[:, :3]).max() > 0.01  # the base flew
    assert np.abs(flown[:, :, :3] - expected[:, :, :3]).max() < 1e-5
    assert np.abs(flown[:, :, 7:] - expected[:, :, 7:]).max() < 1e-4
    np.testing.assert_array_equal(drake.final_state()[0], flown[-1])


def test_sysid_refuses_writing_a_drake_fit_into_the_training_config(capsys):
    from decap_diff.sim.sysid import main

    with pytest.raises(SystemExit):
        main(["robot=go1", "--reference", "drake", "--write-config"])
    assert "must match the training simulator" in capsys.readouterr().err


@pytest.mark.parametrize(("override", "message"), [("robot=go7", "Could not find 'robot/go7'"),
                                                   ("sim.dtt=0.01", "Could not override 'sim.dtt'")])
def test_sysid_names_a_bad_override_without_a_traceback(capsys, override, message):
    from decap_diff.sim.sysid import main

    with pytest.raises(SystemExit) as exited:
        main([override])
    assert exited.value.code == 2
    err = capsys.readouterr().err
    assert f"error: overrides {override}: " in err and message in err
