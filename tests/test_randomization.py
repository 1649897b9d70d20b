"""Domain randomization and observation noise (decap_diff.sim.randomization): each changes what it should, only that."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from decap_diff.sim.randomization import RandomizationCfg, check, is_identity


def _env(randomization: RandomizationCfg, action_mode: str = "torque", world_count: int = 3):
    from conftest import _quiet_warp

    _quiet_warp()
    from decap_diff.sim.env import EnvCfg, LeggedEnv
    from decap_diff.sim.model import SimCfg

    cfg = EnvCfg(robot="go1", action_mode=action_mode, randomization=randomization)
    return LeggedEnv(cfg, SimCfg(device="cpu", world_count=world_count), seed=4)


RANDOMIZED = RandomizationCfg(friction=(0.5, 1.25), added_base_mass=(-1.0, 3.0), motor_strength=(0.5, 0.5),
                              kp_factor=(2.0, 2.0), kd_factor=(0.5, 1.5), push_interval_s=0.02, push_max_vel=1.2,
                              obs_noise={"joint_vel": 1.5, "projected_gravity": 0.05})


@pytest.fixture(scope="module")
def randomized():
    return _env(RANDOMIZED)


def test_default_is_identity_and_draws_nothing(torque_env, go1_spec):
    assert is_identity(RandomizationCfg())
    env = torque_env
    np.testing.assert_array_equal(env.motor_strength.numpy(), 1.0)
    kp = go1_spec.per_joint(go1_spec.prior_kp)
    np.testing.assert_allclose(env.kp.numpy(), np.broadcast_to(kp, env.kp.shape))
    assert not hasattr(env, "friction") and not hasattr(env, "added_base_mass")
    mu = env.solver.mjw_model.geom_friction.numpy()[..., 0]
    np.testing.assert_array_equal(mu, go1_spec.friction)


def test_friction_per_world_on_every_geom(randomized):
    env = randomized
    friction = env.friction.numpy()
    assert np.all((friction >= 0.5) & (friction <= 1.25)) and len(set(friction.round(6))) == env.num_envs
    geom = env.solver.mjw_model.geom_friction.numpy()
    np.testing.assert_allclose(geom[..., 0], np.broadcast_to(friction[:, None], geom.shape[:2]))
    np.testing.assert_allclose(geom[..., 1:], 0 * geom[..., 1:] + geom[0, 0, 1:])  # torsional, rolling untouched


def test_added_mass_on_the_base_only(randomized, torque_env):
    env, plain = randomized, torque_env
    added = env.added_base_mass.numpy()
    assert np.all((added >= -1.0) & (added <= 3.0))
    # MuJoCo body 0 is the world; Newton's body b of a world is MuJoCo's b + 1
    mass, nominal = env.solver.mjw_model.body_mass.numpy(), plain.solver.mjw_model.body_mass.numpy()[0]
    base = env.layout.base_body + 1
    np.testing.assert_allclose(mass[:, base], nominal[base] + added, rtol=1e-6)
    others = [b for b in range(mass.shape[1]) if b != base]
    np.testing.assert_allclose(mass[:, others], np.broadcast_to(nominal[others], (env.num_envs, len(others))))


def test_motor_strength_scales_the_torque_and_gains_are_factored(randomized, go1_spec):
    env = randomized
    np.testing.assert_allclose(env.kp.numpy(), 2.0 * np.broadcast_to(go1_spec.per_joint(go1_spec.prior_kp),
                                                                     env.kp.shape), rtol=1e-6)
    kd_factor = env.kd.numpy() / go1_spec.per_joint(go1_spec.prior_kd)
    assert np.all((kd_factor >= 0.5 - 1e-6) & (kd_factor <= 1.5 + 1e-6)) and kd_factor.std() > 0
    actions = torch.full((env.num_envs, env.num_actions), 0.25)  # 2 N·m of policy torque, far below every limit
    env.step(actions)
    np.testing.assert_allclose(env.joint_torque.numpy(), 0.5 * 0.25 * env.cfg.torque_action_scale, rtol=1e-6)


def test_push_sets_base_planar_velocity_only(randomized):
    env = randomized
    env.step(torch.zeros(env.num_envs, env.num_actions))  # settle so the push is visible against the state
    before = env.joint_qd.clone()
    env.global_step = 0  # a push step (interval 1 control step here)
    env._push()
    after = env.joint_qd
    assert torch.all(after[:, :2].abs() <= 1.2) and not torch.equal(after[:, :2], before[:, :2])
    torch.testing.assert_close(after[:, 2:], before[:, 2:], rtol=0, atol=0)
    base = env.layout.base_body
    # forward kinematics ran: the base body's velocity now carries the pushed planar velocity
    assert torch.allclose(env.body_qd[:, base, :2], after[:, :2], atol=1e-5)


def test_noise_on_the_policy_observation_only(randomized):
    env = randomized
    env.step(torch.zeros(env.num_envs, env.num_actions))
    clean = env._observation(env.cfg.policy_obs)
    noisy = env.obs_policy
    layout, start = {}, 0
    for term in env.observation_layout():
        layout[term["name"]] = slice(start, start + term["dim"])
        start += term["dim"]
    diff = (noisy - clean).abs()
    assert torch.all(diff[:, layout["joint_vel"]] <= 1.5 * 0.05 + 1e-6)  # amplitude x the term's scale 0.05
    assert diff[:, layout["joint_vel"]].max() > 0.01
    assert torch.all(diff[:, layout["projected_gravity"]] <= 0.05 + 1e-6)
    for name in ("commands", "joint_pos_rel", "last_action"):
        assert torch.equal(diff[:, layout[name]], torch.zeros_like(diff[:, layout[name]])), name
    torch.testing.assert_close(env.obs_critic, env._observation(env.cfg.critic_obs), rtol=0, atol=0)


def test_bad_ranges_are_named():
    problems = check(RandomizationCfg(friction=(1.0, 0.5), motor_strength=(-1.0, 1.0),
                                      obs_noise={"base_height": 0.1}), ["joint_vel"])
    text = "; ".join(problems)
    assert "friction" in text and "motor_strength" in text and "base_height" in text
    with pytest.raises(ValueError, match="friction"):
        _env(RandomizationCfg(friction=(1.0, 0.5)), world_count=1)
