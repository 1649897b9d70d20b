"""The rollout step (decap_diff.policies.rollout) and the env step's phases it captures (decap_diff.sim.env).

On the CPU: the phased step gives main's step (before the split, written out below as ``MainStepEnv``) bit for bit
over PPO iterations; its device phases read nothing from the host and rebind only what they declare. On a GPU
(skipped elsewhere): the rollout replayed as CUDA graphs gives the eager rollout bit for bit.
"""

from __future__ import annotations

import contextlib
from dataclasses import replace

import numpy as np
import pytest
import torch

from decap_diff.conf.schema import PPOCfg
from decap_diff.distributed import DistInfo
from decap_diff.sim.env import ActionMode, LeggedEnv
from decap_diff.sim.randomization import RandomizationCfg, pushes, uniform

PPO_CFG = PPOCfg(num_steps_per_env=6, num_mini_batches=2, num_learning_epochs=2)
ITERATIONS = 3

# Every random draw and host decision of the step, at small sizes: pushes every 3 policy steps, observation noise,
# motor strength and gain factors drawn at resets, a per-joint-group schedule that decays within the test.
RANDOMIZED = RandomizationCfg(motor_strength=(0.9, 1.1), kp_factor=(0.9, 1.1), kd_factor=(0.9, 1.1),
                              push_interval_s=0.06, push_max_vel=0.5,
                              obs_noise={"joint_pos_rel": 0.01, "joint_vel": 1.5, "projected_gravity": 0.05})
CASES = {
    # DecAP torques with a reference and a per-group learnable schedule (G = 3, deadline in the test's steps)
    "decap": dict(action_mode="decap_torque", reference=True, randomization=RANDOMIZED),
    # position actions without a reference: commands resampled every 5 steps, episodes of 10 steps (time-outs)
    "position": dict(action_mode="position", reference=False, randomization=RandomizationCfg(),
                     episode_length_s=0.2, resample_s=0.1),
}


class MainStepEnv(LeggedEnv):
    """The env step of main at 4142353, before it was split into phases: ``step`` and the four methods the split
    changed, as they were. The reference the phased step must reproduce bit for bit."""

    def step(self, actions: torch.Tensor):
        bad = ~torch.isfinite(actions).all(dim=1, keepdim=True)
        self.nonfinite_action_count += bad.sum()
        clean = torch.where(bad, torch.zeros_like(actions), actions)
        self.actions.copy_(torch.clamp(clean, -self.cfg.action_clip, self.cfg.action_clip))
        self._apply_action()
        self._simulate()
        self.global_step += 1
        self.episode_length_buf += 1
        self._update_frame()
        self._check_terminations()
        self._compute_rewards()
        self._accumulate_diagnostics()
        self.last_actions.copy_(self.actions)
        self.last_joint_vel.copy_(self.frame.joint_vel)
        if self.auto_reset:
            self._reset_worlds(self.reset_buf)
        self._push()
        if self.cfg.commands.resample_s > 0 and self.reference is None:
            period = max(1, int(round(self.cfg.commands.resample_s / self.sim_cfg.control_dt)))
            self._resample_commands((self.episode_length_buf % period == 0) & (self.episode_length_buf > 0))
        self._update_frame()
        self._compute_observations()
        extras = {"time_outs": self.time_out_buf.clone(), "log": {}}
        return self.get_observations(), self.rew_buf.clone(), self.reset_buf.clone(), extras

    def _apply_action(self) -> None:
        a = self.actions
        if self.mode is ActionMode.POSITION:
            self.tau_ff.zero_()
            torch.add(self.default_joint_pos, a, alpha=self.cfg.position_action_scale, out=self.q_target)
            self.pd_weight.fill_(1.0)
            return
        torch.mul(a, self.cfg.torque_action_scale, out=self.tau_ff)
        if self.mode is ActionMode.DECAP_TORQUE:
            self.q_target.copy_(self.reference_at(self.ref_q))
            self._write_prior_weight()
        else:
            self.pd_weight.zero_()

    def _write_prior_weight(self) -> None:
        w = self.schedule.weight(self.global_step)
        if isinstance(w, torch.Tensor) and w.numel() > 1:
            if getattr(self, "_group_index", None) is None or len(self._group_index) != w.numel():
                groups = self.joint_groups(w.numel())
                self._group_index = [torch.as_tensor(np.flatnonzero(groups == g), device=self.torch_device)
                                     for g in range(w.numel())]
            for index, value in zip(self._group_index, w.tolist(), strict=True):
                self.pd_weight.index_fill_(0, index, float(value))
        else:
            self.pd_weight.fill_(float(w))

    def _accumulate_diagnostics(self) -> None:
        self._prior_abs += self.joint_torque_pd.abs().mean()
        self._policy_abs += self.tau_ff.abs().mean()
        f = self.frame
        self._velocity_error += torch.stack([
            torch.linalg.vector_norm(f.commands[:, :2] - f.base_lin_vel_b[:, :2], dim=1).mean(),
            (f.commands[:, 2] - f.base_ang_vel_b[:, 2]).abs().mean()])
        self._metric_steps += 1
        if self.reference is not None:
            self._tracking_sq += torch.mean((self.frame.joint_pos - self.frame.ref_joint_pos) ** 2)
            self._tracking_steps += 1

    def _push(self) -> None:
        import newton

        r = self.cfg.randomization
        if not pushes(r):
            return
        interval = max(1, int(round(r.push_interval_s / self.sim_cfg.control_dt)))
        if self.global_step % interval:
            return
        v = r.push_max_vel
        self.joint_qd[:, :2] = uniform(-v, v, (self.num_envs, 2), self.generator, self.torch_device)
        newton.eval_fk(self.model, self.state_0.joint_q, self.state_0.joint_qd, self.state_0)


def _make(case: str, device: str = "cpu", worlds: int = 2, cls=LeggedEnv, seed: int = 7):
    """A freshly seeded Go1 env of one of :data:`CASES`."""
    import warp as wp

    wp.config.log_level = wp.LOG_WARNING
    from decap_diff.imitation import standing_reference
    from decap_diff.priors import LearnableSchedule
    from decap_diff.robots import get_spec
    from decap_diff.sim.env import CommandCfg, EnvCfg
    from decap_diff.sim.model import SimCfg

    c = CASES[case]
    sim = SimCfg(device=device, world_count=worlds)
    cfg = EnvCfg(robot="go1", action_mode=c["action_mode"], randomization=c["randomization"],
                 episode_length_s=c.get("episode_length_s", 20.0),
                 commands=replace(CommandCfg(), resample_s=c.get("resample_s", 10.0)))
    reference = schedule = None
    if c["reference"]:
        reference = standing_reference(get_spec("go1"), steps=50, dt=sim.control_dt, trajectories=2)
        schedule = LearnableSchedule(deadline_step=ITERATIONS * PPO_CFG.num_steps_per_env, group_count=3)
        schedule.set_knot_weights(torch.stack([torch.linspace(0.9, 0.05, 7), torch.linspace(0.6, 0.02, 7),
                                               torch.linspace(0.3, 0.011, 7)]))  # a curve per group
    return cls(cfg, sim, reference=reference, schedule=schedule, seed=seed)


def _main_rollout(env, alg, obs):
    """main's ``collect_rollout`` at 4142353, with the step's outputs recorded."""
    records = []
    with torch.inference_mode():
        for _ in range(alg.storage.num_transitions_per_env):
            actions = alg.act(obs)
            obs, rewards, dones, extras = env.step(actions)
            records.append(_record(env, obs, rewards, dones, extras))
            alg.process_env_step(obs, rewards, dones, extras)
        alg.compute_returns(obs)
    return obs, records


def _phased_rollout(env, alg, obs, step):
    """This branch's ``collect_rollout`` (through a :class:`RolloutStep`), with the step's outputs recorded."""
    records = []
    with torch.inference_mode():
        for _ in range(alg.storage.num_transitions_per_env):
            out = step(obs)
            obs = out[0]
            records.append(_record(env, *out))
        alg.compute_returns(obs)
    return obs, records


def _record(env, obs, rewards, dones, extras) -> dict:
    return {"policy": obs["policy"].clone(), "critic": obs["critic"].clone(), "rewards": rewards.clone(),
            "dones": dones.clone(), "time_outs": extras["time_outs"].clone(), "pd_weight": env.pd_weight.clone(),
            "joint_q": env.joint_q.clone()}


def _train(env, rollout, iterations: int = ITERATIONS) -> dict:
    """``iterations`` PPO iterations: per-step records, per-iteration episode statistics, the final networks."""
    from decap_diff.policies.ppo import build_ppo, build_rollout

    alg = build_ppo(env, PPO_CFG, seed=3)
    step = None if rollout == "main" else build_rollout(env, alg, rollout)
    obs = env.get_observations()
    alg.train_mode()
    records, stats = [], []
    for _ in range(iterations):
        if step is None:
            obs, steps = _main_rollout(env, alg, obs)
        else:
            obs, steps = _phased_rollout(env, alg, obs, step)
        records += steps
        alg.update()
        stats.append(env.pop_episode_stats())
    params = [p.detach().clone() for p in (*alg.actor.parameters(), *alg.critic.parameters())]
    return {"records": records, "stats": stats, "params": params, "global_step": env.global_step,
            "last_step": env.schedule.last_step if env.schedule is not None else None, "step": step}


def _assert_same_runs(got: dict, expected: dict, atol: float = 0.0) -> None:
    """Every step's observations, rewards, dones, prior weights and states, the statistics, networks: bit for bit,
    or with ``atol`` > 0 each float within ``atol`` of the other (dones and step counters still exactly)."""

    def check(a: torch.Tensor, b: torch.Tensor, what: str) -> None:
        diff = (a.double() - b.double()).abs().max().item() if a.numel() else 0.0
        exact = atol == 0.0 or not a.is_floating_point()
        assert (torch.equal(a, b) if exact else diff <= atol), f"{what} differs (largest difference {diff:.3g})"

    assert len(got["records"]) == len(expected["records"])
    for index, (a, b) in enumerate(zip(got["records"], expected["records"], strict=True)):
        for key in b:
            check(a[key], b[key], f"step {index}: {key}")
    for index, (a, b) in enumerate(zip(got["stats"], expected["stats"], strict=True)):
        assert a.keys() == b.keys()
        for key in b:
            check(torch.as_tensor(a[key], dtype=torch.float64), torch.as_tensor(b[key], dtype=torch.float64),
                  f"iteration {index}: {key}")
    for index, (p, q) in enumerate(zip(got["params"], expected["params"], strict=True)):
        check(p, q, f"parameter {index}")
    assert (got["global_step"], got["last_step"]) == (expected["global_step"], expected["last_step"])


# --- the phased eager step against main's step (CPU) ----------------------------------------------------------------


@pytest.mark.parametrize("case", list(CASES))
def test_phased_step_matches_main_bit_for_bit(case):
    main = _train(_make(case, cls=MainStepEnv), "main")
    phased = _train(_make(case), "eager")
    _assert_same_runs(phased, main)
    if case == "decap":
        weights = torch.stack([r["pd_weight"] for r in main["records"]])
        assert len(torch.unique(weights[:, 0])) > 10  # the weight changed at every step, so its path was exercised
        assert not torch.equal(weights[:, 0], weights[:, 2])  # and per joint group
        assert not torch.equal(main["records"][0]["policy"], main["records"][-1]["policy"])


# --- what a capture needs of the device phases (CPU) ----------------------------------------------------------------

_HOST_READS = ("item", "tolist", "numpy", "cpu", "__bool__", "__float__", "__int__", "__index__")


@contextlib.contextmanager
def _no_host_reads():
    """Make every tensor-to-host read raise (a captured graph would freeze or fail on it)."""
    saved = {name: getattr(torch.Tensor, name) for name in _HOST_READS}

    def refuse(name):
        def read(self, *args, **kwargs):
            raise AssertionError(f"Tensor.{name} inside a device phase of the step")
        return read

    for name in _HOST_READS:
        setattr(torch.Tensor, name, refuse(name))
    try:
        yield
    finally:
        for name, method in saved.items():
            setattr(torch.Tensor, name, method)


def _tensor_bindings(env) -> dict:
    """Every tensor the env holds, by attribute (and key, for dicts of tensors)."""
    out = {}
    for name, value in vars(env).items():
        if isinstance(value, torch.Tensor):
            out[name] = value
        elif isinstance(value, dict):
            out.update({f"{name}[{key}]": v for key, v in value.items() if isinstance(v, torch.Tensor)})
    return out


@pytest.mark.parametrize("case", list(CASES))
def test_device_phases_read_nothing_and_rebind_only_their_outputs(case):
    env = _make(case)
    gen = torch.Generator().manual_seed(0)
    env.step(torch.randn(env.num_envs, env.num_actions, generator=gen))  # lazily built state exists from here on
    for _ in range(4):  # with a push among them
        actions = torch.randn(env.num_envs, env.num_actions, generator=gen)
        start = env.global_step
        before = _tensor_bindings(env)
        env.begin_step()
        with _no_host_reads():
            env.apply_actions(actions)
        env.simulate()
        env.count_step()
        after_count = (env.global_step, env._metric_steps, env._tracking_steps)
        with _no_host_reads():
            env.finish_step()
        after = _tensor_bindings(env)
        # the device phases left the host counters alone
        assert (env.global_step, env._metric_steps, env._tracking_steps) == after_count
        assert after_count[0] == start + 1
        rebound = {name for name in after if name not in before or after[name] is not before[name]}
        assert rebound <= set(LeggedEnv.STEP_REBOUND), rebound - set(LeggedEnv.STEP_REBOUND)
        assert set(before) <= set(after)


_TORCH_HOST_READS = ("aten::item", "aten::_local_scalar_dense", "aten::is_nonzero", "aten::nonzero",
                     "aten::masked_select", "aten::unique", "aten::_unique2")
"""Torch operators that read the device on the host, or size their output by the data: a capture fails on them."""


def _torch_host_reads(run) -> dict[str, int]:
    """The :data:`_TORCH_HOST_READS` operators that ``run()`` dispatches, nested ones included (torch profiler)."""
    from torch.profiler import ProfilerActivity, profile

    with profile(activities=[ProfilerActivity.CPU]) as prof:
        run()
    return {e.key: e.count for e in prof.key_averages() if e.key in _TORCH_HOST_READS}


@pytest.mark.parametrize("case", list(CASES))
def test_captured_phases_dispatch_no_host_reads_inside_torch(case):
    """What the two graphs capture (the act under the capture's sampler, the action write; the env's finish) reaches
    no torch operator that reads the device on the host. ``_no_host_reads`` sees Python's reads only; this sees
    those inside torch's own operators, as ``torch.normal``'s ``std >= 0`` check, which failed the first capture on a
    GPU (2026-12-24)."""
    from decap_diff.policies.ppo import build_ppo
    from decap_diff.policies.rollout import capturable_sampling

    assert _torch_host_reads(lambda: torch.nonzero(torch.ones(3))) == {"aten::nonzero": 1}  # the check sees them
    env = _make(case)
    alg = build_ppo(env, PPO_CFG, seed=3)
    obs = env.get_observations()
    for _ in range(2):
        obs = env.step(alg.act(obs))[0]
    env.begin_step()

    def act():  # as RolloutStep._capture records it
        with capturable_sampling():
            env.apply_actions(alg.act(obs))

    assert _torch_host_reads(act) == {}
    env.simulate()
    env.count_step()
    assert _torch_host_reads(env.finish_step) == {}


def test_regular_step_names_the_push_steps():
    env = _make("decap")  # pushes every 3 steps
    assert pushes(env.cfg.randomization)
    flags = []
    for _ in range(6):
        flags.append(env.regular_step())
        env.step(torch.zeros(env.num_envs, env.num_actions))
    assert flags == [True, True, False, True, True, False]  # the steps that bring the global step to 3 and 6
    env.auto_reset = False
    assert not env.regular_step()
    env.auto_reset = True


def test_rollout_mode_resolution():
    from decap_diff.policies.ppo import resolve_rollout

    cpu, cuda = torch.device("cpu"), torch.device("cuda", 0)
    assert resolve_rollout("auto", cpu) == "eager"
    assert resolve_rollout("auto", cuda) == "graph"
    assert resolve_rollout("auto", cuda, DistInfo(rank=0, world_size=2)) == "eager"  # under torchrun
    assert resolve_rollout("graph", cpu) == "graph"  # what RolloutStep turns into an eager step on a CPU
    assert resolve_rollout("eager", cuda) == "eager"


def test_graph_rollout_on_a_cpu_runs_eagerly(decap_env):
    from decap_diff.policies.ppo import build_ppo, build_rollout, collect_rollout

    alg = build_ppo(decap_env, PPOCfg(num_steps_per_env=2), seed=0)
    step = build_rollout(decap_env, alg, "graph")
    assert not step.graph
    collect_rollout(decap_env, alg, decap_env.get_observations(), step)
    assert not step.captured


# --- the captured rollout against the eager one (GPU) ---------------------------------------------------------------


def _deterministic(env):
    """MuJoCo-Warp's deterministic mode (stable contact and constraint order, order-invariant atomics): without it
    two eager GPU runs of the same seed may already differ in the last bits, which contact dynamics and PPO grow."""
    from mujoco_warp import DeterminismType

    env.solver.mjw_model.opt.deterministic = int(DeterminismType.ALL)  # before the first step captures the physics
    return env


GRAPH_ATOL = 1e-4
"""How far a replayed rollout may end from the eager one on a GPU (observations, rewards, states, statistics and
networks after :data:`ITERATIONS` iterations; dones and counters exactly). The same kernels run on the same inputs,
but not bit for bit: on an H200 (2026-12-24) step 1's observation already differed by 2.0e-7, float rounding
(where it enters was not isolated; cuBLAS may pick another algorithm for the actor's products inside a capture).
A stale buffer, a skipped copy or a shifted random stream moves these values by 1e-2 or more."""


@pytest.mark.skipif(not torch.cuda.is_available(), reason="CUDA graphs need a CUDA device")
@pytest.mark.parametrize("case", list(CASES))
def test_graph_rollout_matches_eager(case):
    """Replayed CUDA graphs give the eager rollout to :data:`GRAPH_ATOL`: same kernels on the same inputs, the same
    Philox offsets (pushes every 3 steps run eagerly between replays, on the same generators)."""
    eager = _train(_deterministic(_make(case, device="cuda", worlds=4)), "eager")
    graph = _train(_deterministic(_make(case, device="cuda", worlds=4)), "graph")
    step, steps = graph["step"], ITERATIONS * PPO_CFG.num_steps_per_env
    assert step.captured and not eager["step"].captured
    replays = int(step.replays)  # counted by the captured graph itself, so these steps did replay it
    assert replays > 0 and replays + step.eager_steps == steps, (replays, step.eager_steps)
    _assert_same_runs(graph, eager, atol=GRAPH_ATOL)


def test_bench_times_both_rollouts_in_one_run(tmp_path):
    import json

    from decap_diff import bench

    path = tmp_path / "bench.json"
    assert bench.main(["train", "--device", "cpu", "--worlds", "2", "--steps", "1", "--rollout", "eager,graph",
                       "--json", str(path)]) == 0
    result = json.loads(path.read_text())
    assert set(result["rollouts"]) == {"eager", "graph", "graph_over_eager"}
    for mode in ("eager", "graph"):
        figures = result["rollouts"][mode]
        assert figures["policy_steps_per_s"] > 0 and figures["ratio"] > 0
        assert not figures["rollout_graph"]  # a CPU steps eagerly
    assert result["rollout"] == "eager" and result["ratio"] == result["rollouts"]["eager"]["ratio"]
    with pytest.raises(SystemExit):
        bench.main(["train", "--rollout", "eager,cuda"])


@pytest.mark.parametrize("sample_shape", [(), (3,)])
def test_capturable_sampling_draws_what_normal_sample_draws(sample_shape):
    """The act capture's sampler (no host-side ``std >= 0`` check) gives ``Normal.sample``'s numbers from the same
    generator state, leaves the generator where ``Normal.sample`` leaves it, and is undone after the block."""
    from torch.distributions import Normal

    from decap_diff.policies.rollout import capturable_normal_sample, capturable_sampling

    gen = torch.Generator().manual_seed(1)
    loc, scale = torch.randn(64, 12, generator=gen), torch.rand(12, generator=gen) + 0.1  # rsl-rl-lib's shapes
    torch.manual_seed(3)
    expected, expected_next = Normal(loc, scale).sample(sample_shape), torch.rand(5)
    torch.manual_seed(3)
    with capturable_sampling():
        got = Normal(loc, scale).sample(sample_shape)
    assert got.shape == (*sample_shape, 64, 12)
    assert torch.equal(got, expected)
    assert torch.equal(torch.rand(5), expected_next)
    assert Normal.sample is not capturable_normal_sample
    assert not torch.equal(got[..., 0, :], got[..., 1, :])  # a real draw, not the mean
