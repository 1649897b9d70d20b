"""``python -m decap_diff.bench physics|env|train|profile|update|packed|learnable``: measured throughput, JSON out.

``profile`` splits PPO iterations into phases (physics substeps, the env's torch side, actor, storage, returns,
update, statistics) with a device sync around each, and reports seconds per iteration of each phase beside the
unsynchronised iteration time measured in the same run (the syncs remove overlap, so the phases add up to more).
``update`` times one PPO update of each path (rsl-rl-lib's, sync-free, CUDA graph) on one stored rollout and
reports how far their networks end apart; ``learnable`` does the same for the learnable schedule's update
(differentiable rollouts eager and from CUDA graphs). ``train --rollout eager,graph`` times PPO iterations with
each rollout step (eager, or replayed CUDA graphs: ``decap_diff.policies.rollout``) in the same run. ``packed`` times
``decap_diff.train`` runs (the overrides after ``--``) alone and ``--runs`` of them side by side
(``decap_diff.sweep``), and how far the same seed ends apart.

Every mode also measures raw physics on the same model and world count in the same run (the substeps alone,
graph-captured, under fixed random torques) and reports ``ratio`` = measured / raw. Policy steps per second
count one step of every world (``world_count`` policy steps per env step).
"""

from __future__ import annotations

import argparse
import functools
import json
import sys
import time
from dataclasses import replace

from decap_diff.conf.schema import PPO_UPDATES, ROLLOUTS
from decap_diff.deploy.cli import non_negative_int, positive


def _rollouts(text: str) -> list[str]:
    """``--rollout``: one mode of :data:`ROLLOUTS` or several, comma-separated, each timed once."""
    modes = [m.strip() for m in text.split(",") if m.strip()]
    bad = [m for m in modes if m not in ROLLOUTS]
    if not modes or bad or len(set(modes)) != len(modes):
        raise argparse.ArgumentTypeError(f"{text!r}: one or more distinct of {', '.join(ROLLOUTS)}, comma-separated")
    return modes


def _sync(device) -> None:
    import warp as wp

    wp.synchronize_device(device)


def raw_physics(env, steps: int) -> float:
    """Policy steps/s of the substeps alone (torque kernel + solver + contacts) on ``env``'s model."""
    import torch

    gen = torch.Generator(device=env.torch_device).manual_seed(1)
    env.tau_ff.copy_(env.effort_limit * (2 * torch.rand(env.tau_ff.shape, device=env.torch_device,
                                                        generator=gen) - 1) * 0.3)
    env.pd_weight.zero_()
    env._simulate()  # warm-up (captures the graph on first use)
    _sync(env.model.device)
    t0 = time.perf_counter()
    for _ in range(steps):
        env._simulate()
    _sync(env.model.device)
    return steps * env.num_envs / (time.perf_counter() - t0)


def env_steps(env, steps: int) -> float:
    """Policy steps/s of the full env step under random actions."""
    import torch

    gen = torch.Generator(device=env.torch_device).manual_seed(2)
    actions = torch.randn(steps, env.num_envs, env.num_actions, device=env.torch_device, generator=gen)
    env.step(actions[0])
    _sync(env.model.device)
    t0 = time.perf_counter()
    for i in range(steps):
        env.step(actions[i])
    _sync(env.model.device)
    return steps * env.num_envs / (time.perf_counter() - t0)


def train_iterations(env, iterations: int, update: str = "rsl", rollout: str = "eager") -> dict:
    """Policy steps/s of full PPO iterations (rollout + update), after one warm-up iteration (which also captures
    the graphs of ``graph`` updates and rollouts)."""
    from decap_diff.conf.schema import PPOCfg
    from decap_diff.policies.ppo import build_ppo, build_rollout, train_stage

    alg = build_ppo(env, PPOCfg(update=update), seed=0)
    step = build_rollout(env, alg, rollout)
    import tempfile
    from pathlib import Path

    with tempfile.TemporaryDirectory() as tmp:
        train_stage(env, alg, "bench", 1, Path(tmp), None, log_interval=10**9, rollout=step)  # warm-up
        _sync(env.model.device)
        eager_before, t0 = step.eager_steps, time.perf_counter()
        result = train_stage(env, alg, "bench", iterations, Path(tmp), None, log_interval=10**9,
                             save_interval=10**9, rollout=step)
        _sync(env.model.device)
    elapsed = time.perf_counter() - t0
    steps = alg.storage.num_transitions_per_env * env.num_envs * iterations
    return {"policy_steps_per_s": steps / elapsed, "iteration_s": elapsed / iterations, "stage_fps_mean": result.fps,
            "rollout_graph": step.graph, "rollout_captured": step.captured,
            "eager_steps": step.eager_steps - eager_before}  # of the timed steps (all of them for eager)


def rollout_comparison(env, iterations: int, update: str, rollouts: list[str], raw: float) -> dict:
    """:func:`train_iterations` for each rollout mode in turn on ``env`` (every world reset before each), with each
    mode's ratio to raw physics and, when both ran, the graph rollout's speed-up over the eager one."""
    import torch

    out = {}
    for mode in rollouts:
        env._reset_worlds(torch.ones(env.num_envs, dtype=torch.bool, device=env.torch_device))
        env.pop_episode_stats()
        figures = train_iterations(env, iterations, update, mode)
        figures["ratio"] = figures["policy_steps_per_s"] / raw
        out[mode] = figures
    if "graph" in out and "eager" in out:
        out["graph_over_eager"] = out["graph"]["policy_steps_per_s"] / out["eager"]["policy_steps_per_s"]
    return out


PHASES = ("physics", "env_torch", "actor", "storage", "returns", "update", "stats")


def profile_iterations(env, iterations: int, update: str = "rsl") -> dict:
    """Seconds per PPO iteration of each phase (a device sync around each), after one warm-up iteration."""
    import torch

    from decap_diff.conf.schema import PPOCfg
    from decap_diff.policies.ppo import build_ppo

    alg = build_ppo(env, PPOCfg(update=update), seed=0)
    device = env.model.device
    seconds = dict.fromkeys(PHASES, 0.0)
    simulate = env._simulate

    def timed_simulate():
        _sync(device)
        t = time.perf_counter()
        simulate()
        _sync(device)
        seconds["physics"] += time.perf_counter() - t

    env._simulate = timed_simulate
    obs = env.get_observations()
    alg.train_mode()

    def phase(name, fn, *args):
        _sync(device)
        t = time.perf_counter()
        out = fn(*args)
        _sync(device)
        seconds[name] += time.perf_counter() - t
        return out

    try:
        for it in range(iterations + 1):
            if it == 1:  # the first iteration compiles and captures: not counted
                for name in seconds:
                    seconds[name] = 0.0
            with torch.inference_mode():
                for _ in range(alg.storage.num_transitions_per_env):
                    actions = phase("actor", alg.act, obs)
                    physics_before = seconds["physics"]
                    obs, rewards, dones, extras = phase("env_torch", env.step, actions)
                    seconds["env_torch"] -= seconds["physics"] - physics_before
                    phase("storage", alg.process_env_step, obs, rewards, dones, extras)
                phase("returns", alg.compute_returns, obs)
            phase("update", alg.update)
            phase("stats", env.pop_episode_stats)
    finally:
        env._simulate = simulate
    per_iteration = {name: value / iterations for name, value in seconds.items()}
    return {"phase_s_per_iteration": per_iteration, "phases_sum_s": sum(per_iteration.values())}


def update_comparison(env, repeats: int) -> dict:
    """Seconds per PPO update of each update path on one stored rollout, and how far their networks end apart.

    Every path starts from copies of the same networks and storage and draws the same minibatch permutations;
    ``max_param_diff`` is the largest parameter difference to rsl-rl-lib's update after ``repeats`` updates.
    """
    import copy

    import torch

    from decap_diff.conf.schema import PPOCfg
    from decap_diff.policies.ppo import build_ppo, collect_rollout
    from decap_diff.policies.update import SyncFreeUpdate

    base = build_ppo(env, PPOCfg(update="rsl"), seed=0)
    collect_rollout(env, base, env.get_observations())
    out, finals = {}, {}
    modes = [m for m in PPO_UPDATES if m != "auto"]
    for mode in modes:
        alg = copy.deepcopy(base)
        if mode != "rsl":
            SyncFreeUpdate(alg, graph=mode == "graph")
        times = []
        for i in range(repeats):
            torch.manual_seed(100 + i)
            _sync(env.model.device)
            t = time.perf_counter()
            alg.update()
            _sync(env.model.device)
            times.append(time.perf_counter() - t)
        finals[mode] = [p.detach().clone() for p in (*alg.actor.parameters(), *alg.critic.parameters())]
        out[mode] = {"first_update_s": times[0], "update_s": sum(times[1:]) / max(len(times) - 1, 1),
                     "learning_rate": alg.learning_rate}
    for mode in modes:
        out[mode]["max_param_diff"] = max(float((p - q).abs().max()) for p, q in zip(finals[mode], finals["rsl"],
                                                                                    strict=True))
    out["graph_vs_sync_free_max_param_diff"] = max(
        float((p - q).abs().max()) for p, q in zip(finals["graph"], finals["sync_free"], strict=True))
    return out


GPU_ACTIVITY_TOP = 12
"""Warp activities (kernels, graph launches, copies) listed by GPU time in :func:`gpu_activity`."""


def gpu_activity(device, run) -> dict | None:
    """GPU time of the Warp activities of ``run()``, from Warp's CUDA activity timing; ``None`` on a CPU.

    Returns ``wall_s`` (of ``run`` under timing, which adds events around every activity), ``gpu_s`` (their
    summed GPU time), ``activities`` (count) and ``top``: the :data:`GPU_ACTIVITY_TOP` names with the most GPU
    time, each with ``calls`` and ``s``. Where ``gpu_s`` is close to the wall time the GPU's work is what takes
    the time; where it is far below, the host (launches, Python, torch between them) does.
    """
    import warp as wp

    if not wp.get_device(device).is_cuda:
        return None
    wp.timing_begin(cuda_filter=wp.TIMING_ALL)
    start = time.perf_counter()
    try:
        run()
    finally:
        results = wp.timing_end()
    wall = time.perf_counter() - start
    by_name: dict[str, list] = {}
    for r in results:
        calls_ms = by_name.setdefault(r.name, [0, 0.0])
        calls_ms[0] += 1
        calls_ms[1] += r.elapsed
    top = sorted(by_name.items(), key=lambda item: -item[1][1])[:GPU_ACTIVITY_TOP]
    return {"wall_s": wall, "gpu_s": sum(r.elapsed for r in results) / 1000.0, "activities": len(results),
            "top": [{"name": name, "calls": calls, "s": ms / 1000.0} for name, (calls, ms) in top]}


def learnable_comparison(env, updates: int, wide_worlds: int = 0, report=None) -> dict:
    """Seconds per learnable-schedule update (``decap_diff.learnable.ScheduleUpdater``: a taped closed-loop
    rollout and a prior-free one), eager and replayed from CUDA graphs, and how far their gradients end apart.

    Both paths sample the same worlds from the same env state with the same (untrained) actor and a fresh schedule
    each; ``first_update_s`` of the first path includes compiling the rollout's kernels, ``second_update_s`` of the
    graph path capturing its graphs, ``update_s`` is the mean of the later ones. ``max_rel_grad_diff`` is
    the largest |graph - eager| / |eager| of dL/dw over the updates. On CUDA one more update of each path runs
    under Warp's activity timing (``gpu_activity``, :func:`gpu_activity`): whether the GPU's work or the host's
    is what an update waits for, and which kernels. ``tile`` times eager updates with Featherstone's inertia matrix
    through Warp's tile API (``LearnableUpdateCfg.tile_gemm``) the same way, with how far its dL/dw ends from the
    eager path's. With ``wide_worlds``, ``wide`` times eager updates of that many worlds (at most the env's): where
    one thread per world does serial work, more worlds cost little more time and average more of the gradient's
    noise. The paths run in the order eager, tile, graph, wide; ``report(out)``, if given, gets the figures so far
    after each one (a run cut short by a time limit keeps what it measured).
    """
    import numpy as np

    from decap_diff.conf.schema import LearnableUpdateCfg, PPOCfg
    from decap_diff.learnable import ScheduleUpdater
    from decap_diff.policies.ppo import build_ppo
    from decap_diff.priors import LearnableSchedule

    actor = build_ppo(env, PPOCfg(), seed=0).actor
    env.schedule = LearnableSchedule()
    worlds = min(LearnableUpdateCfg.worlds, env.num_envs)
    out, grads = {}, {}
    done = report or (lambda figures: None)

    def timed_updates(cfg: LearnableUpdateCfg, count: int) -> tuple[list[float], list[float], ScheduleUpdater, dict]:
        updater = ScheduleUpdater(env, cfg, seed=0)
        schedule = LearnableSchedule()
        times, dl_dw = [], []
        for _ in range(count):
            _sync(env.model.device)
            t = time.perf_counter()
            dl_dw.append(updater.update(actor, schedule)["Learnable/dL_dw_g0"])
            _sync(env.model.device)
            times.append(time.perf_counter() - t)
        activity = gpu_activity(env.model.device, functools.partial(updater.update, actor, schedule))
        return times, dl_dw, updater, activity

    def rel_diff(a, b) -> float:
        a, b = np.asarray(a), np.asarray(b[:len(a)])
        return float(np.max(np.abs(a - b) / np.maximum(np.abs(b), 1e-30)))

    for mode in ("eager", "tile", "graph"):
        cfg = LearnableUpdateCfg(worlds=worlds, graph=mode == "graph", tile_gemm=mode == "tile")
        times, grads[mode], updater, activity = timed_updates(cfg, updates)
        # the second update of the graph path captures its graphs: the steady figure starts at the third
        out[mode] = {"first_update_s": times[0], "second_update_s": times[1],
                     "update_s": sum(times[2:]) / max(len(times) - 2, 1),
                     "replayed": updater.rollout.last_replayed, "worlds": updater.cfg.worlds,
                     "physics_steps": updater.rollout.cfg.steps, "dL_dw": grads[mode],
                     "gpu_activity": activity}
        if mode != "eager":
            out[mode]["max_rel_grad_diff"] = rel_diff(grads[mode], grads["eager"])
        if mode == "graph":
            out["max_rel_grad_diff"] = out["graph"]["max_rel_grad_diff"]
            out["bit_identical"] = bool(np.array_equal(grads["graph"], grads["eager"]))
        done(out)
    if wide_worlds > 0:
        times, dl_dw, updater, activity = timed_updates(LearnableUpdateCfg(worlds=min(wide_worlds, env.num_envs)), 3)
        out["wide"] = {"worlds": updater.cfg.worlds, "first_update_s": times[0], "update_s": sum(times[1:]) / 2,
                       "dL_dw": dl_dw, "gpu_activity": activity}
        done(out)
    return out


def main(argv: list[str] | None = None) -> int:
    from decap_diff.deploy.cli import device

    parser = argparse.ArgumentParser(prog="python -m decap_diff.bench", description=__doc__.split("\n")[0],
                                     usage="%(prog)s MODE [options] [-- TRAIN_OVERRIDES (packed)]")
    parser.add_argument("mode", choices=("physics", "env", "train", "profile", "update", "packed", "learnable"))
    parser.add_argument("--robot", default="go1")
    parser.add_argument("--action-mode", default="decap_torque", choices=("position", "torque", "decap_torque"))
    parser.add_argument("--device", type=device, default="", help="cuda, cuda:N or cpu (default: CUDA when present)")
    parser.add_argument("--worlds", type=positive(int), default=4096)
    parser.add_argument("--steps", type=positive(int), default=200, help="env steps to time (iterations for train)")
    parser.add_argument("--iterations", type=positive(int), default=None,
                        help="MuJoCo-Warp solver iterations (default: SimCfg's)")
    parser.add_argument("--ls-iterations", type=positive(int), default=None,
                        help="MuJoCo-Warp line-search iterations (default: SimCfg's)")
    parser.add_argument("--update", default="auto", choices=PPO_UPDATES,
                        help="PPO update of train/profile (decap_diff.policies.update)")
    parser.add_argument("--rollout", default="auto", type=_rollouts,
                        help="train: the rollout's policy step, or several comma-separated to time each in this run "
                             f"(e.g. eager,graph); each of {', '.join(ROLLOUTS)} (decap_diff.policies.rollout); "
                             "profile always steps eagerly")
    parser.add_argument("--twin-worlds", type=non_negative_int, default=256,
                        help="learnable: also time updates of this many differentiable worlds (at most --worlds; "
                             "0 skips)")
    parser.add_argument("--json", default="", help="write the result here")
    parser.add_argument("--runs", type=positive(int), default=4, help="packed: runs side by side (4)")
    parser.add_argument("--root", default="runs/bench_packed", help="packed: folder of the timed runs")
    argv = list(sys.argv[1:] if argv is None else argv)
    # packed: what follows `--` are decap_diff.train overrides
    overrides = argv[argv.index("--") + 1:] if "--" in argv else []
    args = parser.parse_args(argv[:argv.index("--")] if "--" in argv else argv)
    if args.mode == "packed":
        return _packed(args, overrides)
    if overrides:
        parser.error(f"train overrides {overrides} are for the packed mode only")

    import torch
    import warp as wp

    wp.config.log_level = wp.LOG_WARNING

    from decap_diff.priors import ExponentialSchedule
    from decap_diff.sim.env import EnvCfg, LeggedEnv
    from decap_diff.sim.model import SimCfg, device_name, resolve_device

    device = resolve_device(args.device)
    if device == "cpu":
        torch.set_num_threads(1)  # see decap_diff.train: the thread pool contends with Warp on small machines
    sim = SimCfg(device=device, world_count=args.worlds)
    sim = replace(sim, **{k: v for k, v in (("iterations", args.iterations), ("ls_iterations", args.ls_iterations))
                          if v is not None})
    reference = schedule = None
    if args.action_mode == "decap_torque":
        from decap_diff.imitation import standing_reference
        from decap_diff.robots import get_spec

        reference = standing_reference(get_spec(args.robot), 1000, sim.control_dt)
        schedule = ExponentialSchedule()
    env = LeggedEnv(replace(EnvCfg(robot=args.robot), action_mode=args.action_mode), sim, reference=reference,
                    schedule=schedule)
    t_build = time.perf_counter()
    raw = raw_physics(env, args.steps)
    result = {
        "mode": args.mode,
        "robot": args.robot,
        "action_mode": args.action_mode,
        "device": device_name(device),
        "worlds": args.worlds,
        "decimation": sim.decimation,
        "dt": sim.dt,
        "iterations": sim.iterations,
        "ls_iterations": sim.ls_iterations,
        "steps": args.steps,
        "raw_policy_steps_per_s": raw,
    }
    if args.mode == "physics":
        result["policy_steps_per_s"] = raw
    elif args.mode == "env":
        env._reset_worlds(torch.ones(env.num_envs, dtype=torch.bool, device=env.torch_device))
        result["policy_steps_per_s"] = env_steps(env, args.steps)
    elif args.mode == "update":
        result["updates"] = update_comparison(env, max(2, args.steps))
        result["policy_steps_per_s"] = raw
    elif args.mode == "learnable":
        def partial(figures: dict) -> None:  # each path's figures reach --json as soon as they are measured
            print(f"bench learnable: {', '.join(figures)} measured", file=sys.stderr, flush=True)
            if args.json:
                _write(args.json, {**result, "learnable": figures, "complete": False})

        result["learnable"] = learnable_comparison(env, max(3, args.steps), args.twin_worlds, partial)
        result["policy_steps_per_s"] = raw
    else:
        env._reset_worlds(torch.ones(env.num_envs, dtype=torch.bool, device=env.torch_device))
        from decap_diff.policies.ppo import resolve_update

        result["update"] = resolve_update(args.update, env.torch_device)
        if args.mode == "profile":
            result.update(train_iterations(env, max(1, args.steps), args.update))
            result.update(profile_iterations(env, max(1, args.steps), args.update))
        else:  # the first rollout mode listed gives the top-level figures, every one its own entry
            result["rollouts"] = rollout_comparison(env, max(1, args.steps), args.update, args.rollout, raw)
            result["rollout"] = args.rollout[0]
            result.update({k: v for k, v in result["rollouts"][args.rollout[0]].items() if k != "ratio"})
    result["ratio"] = result["policy_steps_per_s"] / raw
    # share of the timed env steps' world-steps in which the solver hit a limit (raw physics steps are not counted)
    stats = env.pop_episode_stats()
    counted = max(env.global_step, 1) * env.num_envs
    result["solver_limit_share"] = {name: stats[f"Sim/overflow_{name}"] / counted for name in env.overflow_names}
    result["bench_s"] = time.perf_counter() - t_build
    from decap_diff.train import git_commit

    result["commit"] = git_commit()
    _emit(result, args.json)
    return 0


def _packed(args, overrides: list[str]) -> int:
    from pathlib import Path

    from decap_diff.sim.model import device_name, resolve_device
    from decap_diff.sweep import packed_benchmark
    from decap_diff.train import git_commit

    result = {"mode": "packed", "device": device_name(resolve_device("")), "commit": git_commit(),
              **packed_benchmark(Path(args.root), args.runs, overrides)}
    _emit(result, args.json)
    return 0


def _write(path: str, result: dict) -> None:
    with open(path, "w") as f:
        f.write(json.dumps(result, indent=2) + "\n")


def _emit(result: dict, path: str) -> None:
    print(json.dumps(result, indent=2))
    if path:
        _write(path, result)


if __name__ == "__main__":
    sys.exit(main())
