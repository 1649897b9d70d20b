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
