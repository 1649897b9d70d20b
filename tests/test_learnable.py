"""The learnable schedule trained through a differentiable rollout of the training state (decap_diff.learnable)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from decap_diff.conf.schema import LearnableUpdateCfg


@pytest.fixture(scope="module")
def updater_and_env():
    import warp as wp

    wp.config.log_level = wp.LOG_WARNING
    from decap_diff.imitation import standing_reference
    from decap_diff.learnable import ScheduleUpdater
    from decap_diff.priors import LearnableSchedule
    from decap_diff.robots import get_spec
    from decap_diff.sim.env import EnvCfg, LeggedEnv
    from decap_diff.sim.model import SimCfg

    spec = get_spec("go1")
    sim = SimCfg(device="cpu", world_count=2)
    reference = standing_reference(spec, steps=50, dt=sim.control_dt)
    # Reference 0.15 rad away from the default pose in the knees: without the prior the legs cannot track it.
    reference.q_ref[..., 2::3] -= 0.15
    schedule = LearnableSchedule(deadline_step=2400, weight_penalty=0.0)
    env = LeggedEnv(EnvCfg(robot="go1", action_mode="decap_torque"), sim, reference=reference, schedule=schedule)
    for _ in range(5):
        env.step(torch.zeros(2, 12))
    updater = ScheduleUpdater(env, LearnableUpdateCfg(worlds=2, horizon_s=0.04, dt=0.0005))
    return updater, env, schedule


def _zero_actor(obs):
    return torch.zeros(obs["policy"].shape[0], 12)


def test_update_receives_a_tracking_gradient_and_moves_the_curve(updater_and_env):
    updater, env, schedule = updater_and_env
    theta_before = schedule.theta.detach().clone()
    w_before = schedule.weight(env.global_step)
    scalars = updater.update(_zero_actor, schedule)
    # More prior pulls the knees toward the reference, so the tracking loss falls as w rises: dL/dw < 0.
    assert scalars["Learnable/dL_dw_g0"] < 0
    assert scalars["Learnable/loss"] > 0
    assert not np.allclose(schedule.theta.detach().numpy(), theta_before.numpy())
    # With no penalty on w, the update raises the weight at the current step.
    assert schedule.weight(env.global_step) > w_before


def test_constraints_hold_after_updates(updater_and_env):
    updater, env, schedule = updater_and_env
    for _ in range(2):
        updater.update(_zero_actor, schedule)
    steps = np.arange(0, schedule.deadline_step + 1, 100)
    weights = np.array([schedule.weight(int(s)) for s in steps])
    assert weights[0] == pytest.approx(1.0)
    assert np.all(np.diff(weights) <= 1e-12), "the learned curve must be non-increasing"
    assert weights[-1] <= schedule.final_weight + 1e-12


def test_the_step_follows_the_size_of_the_gradient():
    """Gradient descent, not Adam's sign test: constant gradients of -0.001 and -0.01 learn different curves, and
    the first step's size is proportional to (dL^/dw + weight_penalty)."""
    from decap_diff.priors import LearnableSchedule

    curves, first_steps = [], []
    for gradient in (-0.001, -0.01):
        schedule = LearnableSchedule(deadline_step=2400)  # the defaults: lr 0.5, weight_penalty 0.1
        theta = schedule.theta.detach().clone()
        for k in range(20):
            schedule.update_from_gradient(240 + 24 * k, gradient)
            if k == 0:
                first_steps.append(schedule.theta.detach() - theta)
        curves.append(np.array([schedule.weight(s) for s in range(0, 2401, 240)]))
    assert np.abs(curves[0] - curves[1]).max() > 1e-3
    ratio = first_steps[1].norm() / first_steps[0].norm()
    assert float(ratio) == pytest.approx((0.1 - 0.01) / (0.1 - 0.001), rel=1e-9)


def _updater(reference_offset: float):
    """A fresh Go1 decap env standing at its default pose, the reference ``reference_offset`` rad off in the knees,
    and a learnable schedule with the default objective, its curve starting as the paper's exponential."""
    from decap_diff.imitation import standing_reference
    from decap_diff.learnable import ScheduleUpdater
    from decap_diff.priors import ScheduleCfg, make_schedule
    from decap_diff.robots import get_spec
    from decap_diff.sim.env import EnvCfg, LeggedEnv
    from decap_diff.sim.model import SimCfg

    spec = get_spec("go1")
    sim = SimCfg(device="cpu", world_count=2)
    reference = standing_reference(spec, steps=50, dt=sim.control_dt)
    reference.q_ref[..., 2::3] -= reference_offset
    schedule = make_schedule(ScheduleCfg(name="learnable", learnable_init="exponential", deadline_step=2400))
    env = LeggedEnv(EnvCfg(robot="go1", action_mode="decap_torque"), sim, reference=reference, schedule=schedule)
    env.global_step = 600
    return ScheduleUpdater(env, LearnableUpdateCfg(worlds=2, horizon_s=0.04, dt=0.0005)), env, schedule


def test_the_weight_stays_up_where_the_policy_cannot_track_and_falls_where_it_can():
    from decap_diff.priors import ScheduleCfg, make_schedule

    exponential = make_schedule(ScheduleCfg(name="learnable", learnable_init="exponential", deadline_step=2400))
    step = 600
    # The policy applies no torque and the reference is 0.3 rad away: only the prior can pull the knees there.
    updater, env, schedule = _updater(0.3)
    for _ in range(3):
        scalars = updater.update(lambda obs: torch.zeros(obs["policy"].shape[0], 12), schedule)
    assert scalars["Learnable/dLrel_dw_g0"] < -0.1  # a unit of weight removes more than weight_penalty of the error
    assert schedule.weight(step) > exponential.weight(step)
    # A policy that holds the pose on its own: the robot settles under the full prior, the policy's torque is then
    # the prior's holding torque, and the reference the pose it holds. More prior adds little the policy does not
    # already do, and the weight penalty lets it go.
    from decap_diff.priors import ConstantSchedule

    updater, env, schedule = _updater(0.0)
    env.schedule = ConstantSchedule(1.0)
    for _ in range(50):
        env.step(torch.zeros(env.num_envs, 12))
    env.schedule = schedule
    held = env.joint_q[:, 7:].clone()
    holding = env.kp[0] * (env.reference_at(env.ref_q) - held) / env.cfg.torque_action_scale
    env.ref_q[:] = held.mean(dim=0)
    env.global_step = step
    for _ in range(3):
        scalars = updater.update(lambda obs: holding, schedule)
    assert -0.1 < scalars["Learnable/dLrel_dw_g0"] < 0  # measured -0.04
    assert schedule.weight(step) < exponential.weight(step)


def test_gains_learn_to_stiffen_the_joints_that_cannot_track(updater_and_env):
    # The knees' reference is 0.15 rad off and the other joints' is not: the same rollout's dL/dKp says more calf
    # stiffness tracks better, so the calf's share of the stiffness grows (at the fixed geometric mean).
    from decap_diff.priors.gains import LearnableGains

    updater, env, schedule = updater_and_env
    gains = LearnableGains(env.spec.per_joint(env.spec.prior_kp), env.spec.per_joint(env.spec.prior_kd),
                           env.joint_groups(3), lr=0.1)
    updater.update(_zero_actor, schedule, gains)
    a = gains.theta[0]
    assert gains.update_count == 1 and gains.last_grad[0, 2] < 0
    assert a[2] > 0 and a[2] > a[0] and a[2] > a[1]
    assert float(a.sum()) == pytest.approx(0.0, abs=1e-12)


def test_the_trainer_hook_hands_the_learned_gains_to_the_env(updater_and_env):
    from types import SimpleNamespace

    from decap_diff.conf.schema import Config
    from decap_diff.train import _learnable_gains, _schedule_hook

    _, env, schedule = updater_and_env
    cfg = Config()
    cfg.prior.name = "learnable"
    cfg.train.learnable = LearnableUpdateCfg(interval=1, worlds=2, horizon_s=0.04, gains=True)
    nominal = env.spec.per_joint(env.spec.prior_kp), env.spec.per_joint(env.spec.prior_kd)
    env.prior_gains = _learnable_gains(cfg, env)
    try:
        extra = _schedule_hook(env, SimpleNamespace(actor=_zero_actor), cfg)(0, {})
        assert env.prior_gains.update_count == 1
        kp, kd = env.prior_gains.gains()
        assert not np.allclose(kp.numpy(), nominal[0])
        np.testing.assert_allclose(env.kp.numpy(), np.broadcast_to(kp.numpy(), env.kp.shape), rtol=1e-6)
        np.testing.assert_allclose(env.kd.numpy(), np.broadcast_to(kd.numpy(), env.kd.shape), rtol=1e-6)
        assert extra["Prior/gains/kp_factor/g2"] == pytest.approx(float(kp[2] / nominal[0][2]))
    finally:
        env.prior_gains = None
        env.set_pd_gains(*nominal)


def test_the_horizon_is_capped(updater_and_env):
    from decap_diff.conf.schema import Config, ConfigError, validate
    from decap_diff.learnable import ScheduleUpdater

    _, env, _ = updater_and_env
    with pytest.raises(ValueError, match="horizon_s"):
        ScheduleUpdater(env, LearnableUpdateCfg(worlds=2, horizon_s=0.25))
    cfg = Config()
    cfg.train.learnable.horizon_s = 0.5
    with pytest.raises(ConfigError, match="horizon_s"):
        validate(cfg)


def test_closed_loop_update_acts_at_every_policy_step_on_the_twin_state(updater_and_env):
    # 0.04 s = 2 policy steps: the actor acts once on the env's observation, then at the second step of the taped
    # rollout and of the prior-free one on the twin's observation; its torque differs there (the state moved).
    updater, env, schedule = updater_and_env
    assert updater.cfg.closed_loop and updater.rollout.cfg.segment_count == 2
    calls = []

    def actor(obs):
        calls.append(obs["policy"].shape)
        return obs["policy"][:, 18:30]  # the scaled joint velocities as the action

    updater.update(actor, schedule)
    assert calls == [(2, 42)] * 3
    torques = updater.rollout.policy_torques()
    assert not np.allclose(torques[1], torques[0])


def test_projected_gravity_of_upright_and_rolled_bases():
    from decap_diff.learnable import projected_gravity

    half = 0.5**0.5
    quaternions = torch.tensor([[0.0, 0.0, 0.0, 1.0], [half, 0.0, 0.0, half]])  # upright; rolled +90° about x
    expected = torch.tensor([[0.0, 0.0, -1.0], [0.0, -1.0, 0.0]])  # rolled: world -z is the base's -y
    torch.testing.assert_close(projected_gravity(quaternions), expected, atol=1e-6, rtol=0)
