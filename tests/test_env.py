"""The batched Newton environment (decap_diff.sim.env) on CPU with 2-3 Go1 worlds.

Shapes and dtypes, no NaN, the torque law per substep, clamping, partial resets, joint order, terminations,
graph vs plain loop, config errors, and rsl-rl-lib's ``VecEnv`` contract through a real ``OnPolicyRunner``.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch

from decap_diff.priors import Prior
from decap_diff.robots.spec import link_poses
from decap_diff.sim.env import EnvCfg, LeggedEnv
from decap_diff.sim.model import FREE_COORDS, FREE_DOFS, SimCfg

ENVS = ("position_env", "torque_env", "decap_env")


def _all(env) -> torch.Tensor:
    return torch.ones(env.num_envs, dtype=torch.bool, device=env.torch_device)


def _reset_all(env) -> None:
    """Every world back at spawn, observations refreshed, finished-episode stats discarded."""
    env._reset_worlds(_all(env))
    env._update_frame()
    env._compute_observations()
    env.pop_episode_stats()


def _place(env, world: int, base_pos, base_quat_xyzw, joint_pos=None) -> None:
    """Set one world's base pose (and joint angles), zero its velocities, and refresh its body poses."""
    q = env.joint_q[world]
    q[:3] = torch.tensor(base_pos)
    q[3:7] = torch.tensor(base_quat_xyzw)
    if joint_pos is not None:
        q[FREE_COORDS:] = joint_pos
    env.joint_qd[world] = 0.0
    mask = torch.zeros(env.num_envs, dtype=torch.bool)
    mask[world] = True
    env.reset_mask.copy_(mask)
    env._refresh_bodies()


def _obs_slice(env, name: str) -> slice:
    start = 0
    for term in env.observation_layout():
        if term["name"] == name:
            return slice(start, start + term["dim"])
        start += term["dim"]
    raise KeyError(name)


# --- shapes, dtypes, NaN -------------------------------------------------------------------------------------------


@pytest.mark.parametrize("env_name", ENVS)
def test_step_shapes_and_dtypes(env_name, request):
    env = request.getfixturevalue(env_name)
    W = env.num_envs
    obs, rewards, dones, extras = env.step(torch.zeros(W, env.num_actions))
    assert env.num_actions == 12
    assert obs.batch_size == torch.Size([W])
    assert obs["policy"].shape == (W, 42) and obs["policy"].dtype == torch.float32
    assert obs["critic"].shape == (W, 53) and obs["critic"].dtype == torch.float32
    assert rewards.shape == (W,) and rewards.dtype == torch.float32
    assert dones.shape == (W,) and dones.dtype == torch.bool
    assert extras["time_outs"].shape == (W,) and extras["time_outs"].dtype == torch.bool
    assert all(torch.isfinite(x).all() for x in (obs["policy"], obs["critic"], rewards))
    torch.testing.assert_close(env.get_observations()["policy"], obs["policy"])
    assert sum(term["dim"] for term in env.observation_layout()) == 42


def test_random_actions_stay_finite(position_env):
    env = position_env
    gen = torch.Generator().manual_seed(0)
    finite = torch.ones((), dtype=torch.bool)
    dones_seen = 0
    for _ in range(300):
        obs, rewards, dones, _ = env.step(torch.randn(env.num_envs, env.num_actions, generator=gen))
        finite &= torch.isfinite(obs["policy"]).all() & torch.isfinite(obs["critic"]).all()
        finite &= torch.isfinite(rewards).all() & torch.isfinite(env.joint_q).all() & torch.isfinite(env.joint_qd).all()
        dones_seen += int(dones.sum())
    assert bool(finite)
    stats = env.pop_episode_stats()
    assert stats["Sim/nonfinite_resets"] == 0
    assert all(math.isfinite(v) for v in stats.values()), stats


def test_time_out_sets_done_and_time_outs(position_env):
    env = position_env
    _reset_all(env)
    env.episode_length_buf[0] = env.max_episode_length - 1
    _, _, dones, extras = env.step(torch.zeros(env.num_envs, env.num_actions))
    assert env.max_episode_length == 1000  # 20 s at 50 Hz
    assert dones[0] and extras["time_outs"][0]
    assert not extras["time_outs"][1:].any()
    assert env.episode_length_buf[0] == 0  # reset


def test_reward_weights_are_the_table_times_control_dt(position_env, decap_env):
    from decap_diff.sim.terms import IMITATION_TERMS

    dt = 0.02  # 0.005 s x decimation 4
    task = EnvCfg().rewards
    assert position_env.reward_weights == pytest.approx({n: w * dt for n, w in task.items()})
    imitation = EnvCfg().imitation_rewards
    assert set(imitation) == set(IMITATION_TERMS)
    assert decap_env.reward_weights == pytest.approx({**{n: w * dt for n, w in task.items()},
                                                      **{n: w * dt for n, w in imitation.items()}})
    stats = decap_env.pop_episode_stats()
    assert {f"Episode_Reward/{n}" for n in decap_env.reward_weights} <= set(stats)
    assert {"Episode/length", "Episode/finished", "Prior/share_of_torque", "Sim/nonfinite_resets",
            "Imitation/joint_rmse"} <= set(stats)


def test_set_commands_reaches_the_observation(position_env):
    env = position_env
    _reset_all(env)
    commands = torch.tensor([[0.5, -0.25, 0.4], [0.0, 0.0, 0.0], [-0.5, 0.5, -0.5]])
    env.set_commands(commands)
    torch.testing.assert_close(env.frame.commands, commands)
    scale = torch.tensor([2.0, 2.0, 0.25])  # legged_gym: 2.0 on v_x, v_y; 0.25 on ω_z
    torch.testing.assert_close(env.obs_policy[:, _obs_slice(env, "commands")], commands * scale)
    _, _, dones, _ = env.step(torch.zeros(env.num_envs, env.num_actions))
    torch.testing.assert_close(env.commands[~dones], commands[~dones])  # kept until a reset or the 10 s resample
    _reset_all(env)


# --- the torque law --------------------------------------------------------------------------------------------------


def _one_substep(env) -> None:
    """One iteration of ``LeggedEnv._substeps``: the torque kernel, then the solver (same arguments)."""
    env._launch_torque()
    env.solver.step(env.state_0, env.state_1, env.control, None, env.sim_cfg.dt)
    env.state_0, env.state_1 = env.state_1, env.state_0


def test_decap_prior_recomputed_every_substep_policy_torque_held(decap_env, go1_spec):
    import warp as wp

    env = decap_env
    W, J = env.num_envs, env.num_actions
    gen = torch.Generator().manual_seed(1)
    for _ in range(5):  # move away from the reference so the prior has work to do
        env.step(0.5 * torch.randn(W, J, generator=gen))
    env.actions.copy_(0.5 * torch.randn(W, J, generator=gen))
    env._apply_action()
    tau_ff = env.tau_ff.clone()
    torch.testing.assert_close(tau_ff, env.actions * env.cfg.torque_action_scale)
    torch.testing.assert_close(env.pd_weight, torch.ones(J))  # ConstantSchedule(1.0)
    torch.testing.assert_close(env.q_target, env.reference_at(env.ref_q))

    prior = Prior(go1_spec.per_joint(go1_spec.prior_kp), go1_spec.per_joint(go1_spec.prior_kd))
    first_state = env.state_0
    pds = []
    for _ in range(env.sim_cfg.decimation):
        q = wp.to_torch(env.state_0.joint_q).view(W, -1)[:, FREE_COORDS:].clone()
        qd = wp.to_torch(env.state_0.joint_qd).view(W, -1)[:, FREE_DOFS:].clone()
        expected_pd = 1.0 * prior.torque(env.q_target, q, qd)
        _one_substep(env)
        torch.testing.assert_close(env.tau_ff, tau_ff, rtol=0, atol=0)  # held over the substeps
        torch.testing.assert_close(env.joint_torque_pd, expected_pd, rtol=1e-5, atol=1e-4)
        expected_tau = torch.clamp(tau_ff + env.joint_torque_pd, -env.effort_limit, env.effort_limit)
        torch.testing.assert_close(env.joint_torque, expected_tau, rtol=1e-6, atol=1e-5)
        joint_f = wp.to_torch(env.control.joint_f).view(W, -1)[:, FREE_DOFS:]
        torch.testing.assert_close(joint_f, env.joint_torque, rtol=0, atol=0)
        pds.append(env.joint_torque_pd.clone())
    assert env.state_0 is first_state  # even decimation: the torch views point at the live state again
    for before, after in zip(pds, pds[1:], strict=False):
        assert (after - before).abs().max() > 1e-3, "the PD part must follow the state within a policy step"
    _reset_all(env)


def test_huge_torque_actions_are_clamped_to_effort_limits(torque_env):
    env = torque_env
    signs = torch.tensor([1.0, -1.0] * 6)
    env.step(1e3 * signs.expand(env.num_envs, -1))
    expected = (signs * env.effort_limit).expand(env.num_envs, -1)
    torch.testing.assert_close(env.joint_torque, expected, rtol=0, atol=0)
    torch.testing.assert_close(env.frame.joint_torque, expected, rtol=0, atol=0)
    assert env.effort_limit.tolist() == pytest.approx([23.7, 23.7, 35.55] * 4)
    _reset_all(env)


def test_torque_mode_applies_scaled_action_without_pd(torque_env):
    env = torque_env
    actions = torch.linspace(-0.5, 0.5, env.num_actions).expand(env.num_envs, -1)
    env.step(actions)
    torch.testing.assert_close(env.joint_torque, actions * 8.0, rtol=0, atol=1e-6)  # τ = s·a, s = 8 N·m
    assert not env.joint_torque_pd.any()
    _reset_all(env)


# --- resets, joint order, terminations ---------------------------------------------------------------------------


def test_reset_of_one_world_leaves_the_others_bit_identical(position_env, go1_spec):
    env = position_env
    gen = torch.Generator().manual_seed(2)
    for _ in range(20):
        env.step(torch.randn(env.num_envs, env.num_actions, generator=gen))
    env.pop_episode_stats()
    before = {name: getattr(env, name).clone() for name in ("joint_q", "joint_qd", "body_q", "body_qd",
                                                             "episode_length_buf", "actions", "commands")}
    env.episode_length_buf.fill_(7)
    before["episode_length_buf"].fill_(7)
    mask = torch.tensor([False, True, False])
    env._reset_worlds(mask)
    for name, value in before.items():
        now = getattr(env, name)
        assert torch.equal(now[~mask], value[~mask]), name

    q, qd = env.joint_q[1], env.joint_qd[1]
    assert q[:3].tolist() == pytest.approx([0.0, 0.0, go1_spec.spawn_height])
    assert q[3:7].tolist() == [0.0, 0.0, 0.0, 1.0]
    # Joint angles: default pose scaled by U(0.5, 1.5) per joint, inside the joint limits.
    default = env.default_joint_pos
    low = torch.clamp(torch.minimum(0.5 * default, 1.5 * default), env.joint_lower, env.joint_upper)
    high = torch.clamp(torch.maximum(0.5 * default, 1.5 * default), env.joint_lower, env.joint_upper)
    joints = q[FREE_COORDS:]
    assert torch.all(joints >= low - 1e-6) and torch.all(joints <= high + 1e-6)
    assert not torch.equal(joints, default)  # randomized
    # Joint velocities zero; base velocity U(-0.5, 0.5) per axis.
    assert not qd[FREE_DOFS:].any()
    assert qd[:FREE_DOFS].abs().max() <= env.cfg.reset_base_vel
    assert env.episode_length_buf[1] == 0 and not env.actions[1].any() and not env.last_actions[1].any()
    # Body poses follow the new coordinates (forward kinematics of the reset world).
    base = env.layout.base_body
    torch.testing.assert_close(env.body_q[1, base, :3], q[:3])
    stats = env.pop_episode_stats()
    assert stats["Episode/finished"] == 1 and stats["Episode/length"] == 7
    _reset_all(env)


def test_joint_order_matches_the_spec(position_env, go1_spec):
    env = position_env
    assert env.layout.joint_names == go1_spec.joint_names
    assert env.num_actions == go1_spec.dof_count
    torch.testing.assert_close(env.default_joint_pos,
                               torch.tensor(go1_spec.per_joint(go1_spec.default_joint_pos), dtype=torch.float32))
    # A distinct offset per joint: the simulated feet must land where the spec's kinematics put them, which fails
    # for any permutation of joints (or feet) between the spec and the Newton model.
    offsets = {name: 0.02 * (i + 1) * (-1) ** i for i, name in enumerate(go1_spec.joint_names)}
    pose = {name: go1_spec.default_joint_pos[name] + offsets[name] for name in go1_spec.joint_names}
    joint_pos = torch.tensor([pose[n] for n in go1_spec.joint_names], dtype=torch.float32)
    _place(env, 0, (0.0, 0.0, 1.0), (0.0, 0.0, 0.0, 1.0), joint_pos)
    env._update_frame()
    poses = link_poses(go1_spec, pose)
    expected = torch.tensor(np.array([poses[f][1] for f in go1_spec.feet]), dtype=torch.float32)
    torch.testing.assert_close(env.frame.foot_pos_b[0], expected, rtol=0, atol=1e-5)
    _reset_all(env)


def test_joint_pos_rel_is_zero_at_the_default_pose(position_env):
    env = position_env
    env.joint_q[:, FREE_COORDS:] = env.default_joint_pos
    env._update_frame()
    env._compute_observations()
    assert not env.frame.joint_pos_rel.any()
    assert not env.obs_policy[:, _obs_slice(env, "joint_pos_rel")].any()
    _reset_all(env)


@pytest.mark.parametrize("max_tilt", [1.0, 4.0], ids=["tilt_and_contact", "contact_only"])
def test_upside_down_on_the_ground_terminates(position_env, go1_spec, monkeypatch, max_tilt):
    env = position_env
    monkeypatch.setattr(env.cfg, "max_tilt", max_tilt)  # 4 rad > π: only the trunk contact can terminate
    _reset_all(env)
    _place(env, 2, (0.0, 0.0, 0.05), (1.0, 0.0, 0.0, 0.0))  # 180° about x, trunk (0.114 m tall) in the ground
    _, _, dones, extras = env.step(torch.zeros(env.num_envs, env.num_actions))
    trunk = env.layout.body_names.index(go1_spec.base)
    assert env.body_contact[2, trunk] == 1.0
    assert dones.tolist() == [False, False, True]
    assert not extras["time_outs"].any()
    assert env.joint_q[2, 2].item() == pytest.approx(go1_spec.spawn_height)  # reset in the same step
    stats = env.pop_episode_stats()
    assert stats["Episode/finished"] == 1 and stats["Episode/length"] == 1
    _reset_all(env)


# --- graph vs plain loop ----------------------------------------------------------------------------------------------


def test_graph_and_plain_loop_are_bit_identical(env_factory):
    graph, plain = (env_factory("position", world_count=2, graph=g, seed=5) for g in (True, False))
    assert torch.equal(graph.joint_q, plain.joint_q)
    gen = torch.Generator().manual_seed(3)
    for _ in range(10):
        actions = torch.randn(2, 12, generator=gen)
        out_g, out_p = graph.step(actions), plain.step(actions)
        for name in ("joint_q", "joint_qd", "body_q", "body_qd", "obs_critic"):
            assert torch.equal(getattr(graph, name), getattr(plain, name)), name
        assert torch.equal(out_g[1], out_p[1]) and torch.equal(out_g[2], out_p[2])


# --- config errors ----------------------------------------------------------------------------------------------------

CPU2 = SimCfg(device="cpu", world_count=2)


def test_decap_torque_needs_a_reference():
    with pytest.raises(ValueError, match="decap_torque.*imitation data"):
        LeggedEnv(EnvCfg(action_mode="decap_torque"), CPU2)


def test_unknown_action_mode_is_named():
    with pytest.raises(ValueError, match="unknown action mode 'velocity'; valid: position, torque, decap_torque"):
        LeggedEnv(EnvCfg(action_mode="velocity"), CPU2)


def test_unknown_reward_term_is_named():
    rewards = {"track_lin_vel_xy_exp": 1.0, "feet_contact_forces": 1.0}
    with pytest.raises(ValueError, match="unknown reward term.*feet_contact_forces.*valid: track_lin_vel_xy_exp"):
        LeggedEnv(EnvCfg(rewards=rewards), CPU2)


def test_unknown_observation_term_is_named():
    with pytest.raises(ValueError, match="unknown observation term.*height_scan"):
        LeggedEnv(EnvCfg(critic_obs=["commands", "height_scan"]), CPU2)


def test_odd_decimation_is_refused():
    with pytest.raises(ValueError, match="decimation must be even"):
        LeggedEnv(EnvCfg(), SimCfg(device="cpu", world_count=2, decimation=3))


# --- rsl-rl-lib VecEnv contract -------------------------------------------------------------------------------------


def test_rsl_rl_on_policy_runner_learns_one_iteration(decap_env, tmp_path):
    from rsl_rl.env import VecEnv
    from rsl_rl.runners import OnPolicyRunner

    from decap_diff.conf.schema import PPOCfg
    from decap_diff.policies.ppo import rsl_config

    env = decap_env
    for attribute in VecEnv.__annotations__:  # num_envs, num_actions, max_episode_length, episode_length_buf, ...
        assert hasattr(env, attribute), attribute
    cfg = rsl_config(PPOCfg(num_steps_per_env=4, num_learning_epochs=1, num_mini_batches=1,
                            actor_hidden_dims=[32, 32], critic_hidden_dims=[32, 32]))
    cfg.update({"save_interval": 1, "logger": "tensorboard"})
    runner = OnPolicyRunner(env, cfg, log_dir=str(tmp_path), device="cpu")
    before = [p.detach().clone() for p in runner.alg.actor.parameters()]
    runner.learn(1)
    after = list(runner.alg.actor.parameters())
    assert any(not torch.equal(a, b) for a, b in zip(after, before, strict=True))
    assert all(torch.isfinite(p).all() for p in after)
    saved = torch.load(tmp_path / "model_0.pt", weights_only=False)
    assert {"actor_state_dict", "critic_state_dict"} <= set(saved)
    assert list(tmp_path.glob("events.out.tfevents.*"))
    _reset_all(env)


# --- shaping, solver state after a blow-up, rejected actions, solver-limit counting ---------------------------------


def _shaped_position_rewards() -> dict[str, float]:
    """The Hydra default's shaping weights (``conf/rewards/shaped.yaml``), the one place they are written."""
    import yaml

    from decap_diff.sim import env as env_module

    path = Path(env_module.__file__).resolve().parents[1] / "conf" / "rewards" / "shaped.yaml"
    return yaml.safe_load(path.read_text())["env"]["position_rewards"]


@pytest.fixture(scope="module")
def shaped_env():
    """Go1, position actions with the default shaping terms, a standing reference, imitation scale 5, 4 worlds."""
    from decap_diff.imitation import standing_reference
    from decap_diff.robots import get_spec
    sim = SimCfg(device="cpu", world_count=4)
    cfg = EnvCfg(robot="go1", action_mode="position", position_rewards=_shaped_position_rewards(),
                 imitation_scale=5.0)
    reference = standing_reference(get_spec("go1"), steps=50, dt=sim.control_dt, trajectories=1)
    return LeggedEnv(cfg, sim, reference=reference)


def test_shaping_terms_join_the_position_stage_and_imitation_scale_spares_the_height_penalty(shaped_env):
    dt = 0.02
    cfg = EnvCfg()
    # a term listed at weight 0 (as feet_clearance_l2 is until weighed) is not computed
    expected = {n: w * dt for n, w in {**cfg.rewards, **_shaped_position_rewards()}.items() if w != 0.0}
    assert {n for n, w in _shaped_position_rewards().items() if w == 0.0}.isdisjoint(shaped_env.reward_weights)
    # x5 on the three exponential imitation terms (the paper's scale study); the height penalty keeps -30
    expected.update({n: w * dt * (1.0 if n == "imitation_base_height_l2" else 5.0)
                     for n, w in cfg.imitation_rewards.items()})
    assert shaped_env.reward_weights == pytest.approx(expected)
    assert shaped_env.reward_weights["imitation_base_height_l2"] == pytest.approx(-30.0 * dt)
    # the shaping targets: Go1's nominal 0.28 m, soft limits at 0.9 of each joint's range about its middle
    targets = shaped_env.shaping_targets
    assert targets.base_height == pytest.approx(0.28)
    lo, hi = shaped_env.joint_lower, shaped_env.joint_upper
    torch.testing.assert_close(targets.joint_soft_upper - targets.joint_soft_lower, 0.9 * (hi - lo))


def test_shaping_terms_stay_out_of_torque_modes(decap_env):
    from decap_diff.sim.terms import SHAPING_TERMS

    assert not set(SHAPING_TERMS) & set(decap_env.reward_weights)


def test_air_time_is_measured_from_lift_off_to_touch_down():
    # The kernel the substep graph runs once per policy step, on hand-made contact flags (2 worlds, 2 bodies = the
    # feet, dt 0.02). Foot 0 of world 0: contact, 2 steps in the air, 3 in contact, air -> the touch-down step
    # reports 3 control periods (0.06 s) and keeps them as the last swing; the lift-off after the 3 contact samples
    # ends a stance of 4 periods (0.08 s: from the last air sample to the first); feet that stay on the ground
    # report nothing.
    import warp as wp

    from decap_diff.sim.kernels import foot_air_time_kernel

    def zeros():
        return wp.zeros((2, 2), dtype=float, device="cpu")

    air, contact_time, out, last_air, last_stance = zeros(), zeros(), zeros(), zeros(), zeros()
    last = wp.ones((2, 2), dtype=float, device="cpu")
    feet = wp.array([0, 1], dtype=wp.int32, device="cpu")
    reported, swings, stances, in_contact = [], [], [], []
    for foot0 in (1.0, 0.0, 0.0, 1.0, 1.0, 1.0, 0.0):
        contact = wp.array([[foot0, 1.0], [1.0, 1.0]], dtype=float, device="cpu")
        wp.launch(foot_air_time_kernel, dim=(2, 2), inputs=[contact, feet, 0.02],
                  outputs=[air, contact_time, last, out, last_air, last_stance], device="cpu")
        reported.append(out.numpy().copy())
        swings.append(float(last_air.numpy()[0, 0]))
        stances.append(float(last_stance.numpy()[0, 0]))
        in_contact.append(float(contact_time.numpy()[0, 0]))
    assert [float(r[0, 0]) for r in reported] == pytest.approx([0.0, 0.0, 0.0, 0.06, 0.0, 0.0, 0.0])
    assert all(float(np.abs(r).sum() - abs(r[0, 0])) == 0.0 for r in reported)
    assert swings == pytest.approx([0.0, 0.0, 0.0, 0.06, 0.06, 0.06, 0.06])
    # the first lift-off ends the spawn's stance (contact_time 0.02 after one sample, + 0.02); the second one 0.08
    assert stances == pytest.approx([0.0, 0.04, 0.04, 0.04, 0.04, 0.04, 0.08])
    assert in_contact == pytest.approx([0.02, 0.0, 0.0, 0.02, 0.04, 0.06, 0.0])
    assert air.numpy()[0, 0] == pytest.approx(0.02) and last.numpy()[0, 0] == 0.0
    # the feet that never left the ground: no swing or stance has ended
    assert float(np.abs(last_air.numpy()).sum() - swings[-1]) == 0.0
    assert float(np.abs(last_stance.numpy()).sum() - stances[-1]) == 0.0


def test_touchdown_air_time_reaches_the_frame(shaped_env):
    # In the env the same figure is a view the rewards read; a reset world starts on the ground with no air time.
    env = shaped_env
    env.step(torch.zeros(env.num_envs, env.num_actions))
    assert env.frame.foot_touchdown_air_time.data_ptr() == env.foot_touchdown_air_time.data_ptr()
    assert env.frame.foot_last_air_time.data_ptr() == env.foot_last_air_time.data_ptr()
    assert env.frame.foot_last_stance_time.data_ptr() == env.foot_last_stance_time.data_ptr()
    for times in (env.foot_air_time, env.foot_contact_time, env.foot_last_air_time, env.foot_last_stance_time):
        times.fill_(0.3)
    env._reset_worlds(torch.tensor([True, False, False, False]))
    assert bool((env.last_foot_contact[0] == 1.0).all())
    for times in (env.foot_air_time, env.foot_contact_time, env.foot_last_air_time, env.foot_last_stance_time):
        assert float(times[0].abs().sum()) == 0.0 and bool((times[1] == 0.3).all())


def test_a_blown_up_world_recovers_after_one_reset(shaped_env):
    # Before the solver's own state was reset with the world, MuJoCo-Warp's warm start stayed NaN and the world
    # blew up again on every step (30 resets in 30 steps).
    env = shaped_env
    env.pop_episode_stats()
    before = int(env.nonfinite_count)
    env.joint_qd[1, 10] = float("nan")
    resets = []
    for _ in range(30):
        _, rewards, dones, _ = env.step(torch.zeros(env.num_envs, env.num_actions))
        resets.append(bool(dones[1]))
        assert torch.isfinite(rewards).all()
    assert resets[0] and not any(resets[1:])
    assert int(env.nonfinite_count) - before == 1
    assert torch.isfinite(env.joint_q).all() and torch.isfinite(env.joint_qd).all()


def test_nonfinite_actions_are_counted_and_rejected(shaped_env):
    env = shaped_env
    before = int(env.nonfinite_action_count)
    actions = torch.full((env.num_envs, env.num_actions), 0.3)
    actions[2, 5] = float("nan")
    env.step(actions)
    assert int(env.nonfinite_action_count) - before == 1
    assert torch.equal(env.actions[2], torch.zeros(env.num_actions))  # rejected, not clamped to a limit
    assert torch.equal(env.actions[0], torch.full((env.num_actions,), 0.3))
    assert env.pop_episode_stats()["Sim/nonfinite_actions"] >= 1


def test_solver_limits_are_counted_not_printed(capfd):
    # One line-search iteration is far too few: MuJoCo-Warp would print a line per world and substep from inside
    # its kernels; the env turns the prints off, counts the world-steps and logs them once.
    env = LeggedEnv(EnvCfg(robot="go1", action_mode="torque"), SimCfg(device="cpu", world_count=2, ls_iterations=1))
    gen = torch.Generator().manual_seed(0)
    capfd.readouterr()
    for _ in range(20):
        env.step(torch.randn(2, env.num_actions, generator=gen))
    stats = env.pop_episode_stats()
    out, err = capfd.readouterr()
    assert stats["Sim/overflow_ls_iterations"] > 0
    assert "linesearch" not in out + err


# --- logged diagnostics --------------------------------------------------------------------------------------------


def test_termination_causes_and_velocity_error_are_logged(torque_env):
    from decap_diff.sim.env import TERMINATIONS

    env = torque_env
    _reset_all(env)
    env.step(torch.zeros(env.num_envs, env.num_actions))  # from the standing spawn nothing ends in one step
    f = env.frame  # no world reset, so the frame after the step is the one the step measured
    xy = torch.linalg.vector_norm(f.commands[:, :2] - f.base_lin_vel_b[:, :2], dim=1).mean()
    yaw = (f.commands[:, 2] - f.base_ang_vel_b[:, 2]).abs().mean()
    stats = env.pop_episode_stats()
    assert stats["Metrics/error_vel_xy"] == pytest.approx(float(xy), rel=1e-5) and float(xy) > 0
    assert stats["Metrics/error_vel_yaw"] == pytest.approx(float(yaw), rel=1e-5)
    assert all(stats[f"Episode_Termination/{name}"] == 0 for name in TERMINATIONS)
    env.episode_length_buf.fill_(env.max_episode_length - 1)  # the next step ends every episode by time-out
    env.step(torch.zeros(env.num_envs, env.num_actions))
    stats = env.pop_episode_stats()
    assert stats["Episode_Termination/time_out"] == env.num_envs
    assert stats["Episode_Termination/contact"] == stats["Episode_Termination/tilt"] == 0
    _reset_all(env)
