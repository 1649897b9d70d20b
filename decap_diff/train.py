"""``python -m decap_diff.train robot=go1``: position policy -> imitation data -> DecAP torque policy -> bundle.

Stages (``stage=position|collect|torque|all``; each starts from the previous one's outputs in the run directory,
or from paths given by ``position_policy=`` and ``imitation=``):

1. ``position``: PPO on the position action mode with the paper's task rewards.
2. ``collect``: deterministic rollouts of the position policy over a grid of commands -> ``imitation.npz``.
3. ``torque``: PPO on ``decap_torque`` with imitation + task rewards and the prior schedule (``prior=none``: the
   imitation-only baseline with identical rewards), then a prior-free evaluation.

The run directory (``hydra.run.dir``) ends with ``policy.pt`` (+ ONNX), ``summary.json``, TensorBoard logs and
per-stage checkpoints; ``resume=true hydra.run.dir=DIR`` continues a killed run (and refuses a directory that holds
no run). A resume restores the networks, the optimizer, the learning rate, the global step (so the prior weight)
and the schedule's state; it does not restore the worlds' states or the random generators (the worlds start from a
reset, the generators from ``train.seed``), so a resumed run follows another sample path than an uninterrupted one
and ends with slightly different weights. Two runs never write into one directory at once (``.lock``).

With CUDA the defaults are the paper's scale (4096 worlds, 1000 iterations per stage); without, a CPU-sized run
that finishes in minutes.
"""

from __future__ import annotations

import json
import logging
import os
import subprocess
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from decap_diff.conf.schema import Config
from decap_diff.distributed import SINGLE, DistInfo

log = logging.getLogger("decap_diff.train")

REPO = Path(__file__).resolve().parents[1]
CPU_WORLDS, CPU_ITERATIONS, CPU_COLLECT_STEPS, CPU_SAVE_INTERVAL = 16, 50, 150, 10
GPU_WORLDS, GPU_ITERATIONS, GPU_SAVE_INTERVAL = 4096, 1000, 50


class RunDirError(RuntimeError):
    """The run directory cannot take this run: nothing to resume there, another robot's run, or another run holds
    it."""


@dataclass
class Scale:
    """The resolved size of a run (after machine defaults); under torchrun ``device`` and ``world_count`` are this
    rank's (see :mod:`decap_diff.distributed`)."""

    device: str
    device_name: str
    world_count: int
    iterations: int
    collect_steps: int
    cpu_sized: bool
    save_interval: int
    dist: DistInfo = SINGLE


def resolve_scale(cfg: Config, dist: DistInfo = SINGLE) -> Scale:
    """Fill machine defaults: the paper's scale with CUDA, a small one on a CPU."""
    from decap_diff.sim.model import device_name

    device = dist.device(cfg.sim.device)
    cuda = device.startswith("cuda")
    worlds = cfg.sim.world_count if cfg.sim.world_count > 0 else (GPU_WORLDS if cuda else CPU_WORLDS)
    iterations = cfg.train.iterations if cfg.train.iterations >= 0 else (GPU_ITERATIONS if cuda else CPU_ITERATIONS)
    episode_steps = int(round(cfg.env.episode_length_s / cfg.sim.control_dt))
    steps = cfg.train.collect.steps if cfg.train.collect.steps > 0 else (episode_steps if cuda else CPU_COLLECT_STEPS)
    name = device_name(device)
    save = cfg.train.save_interval if cfg.train.save_interval > 0 else GPU_SAVE_INTERVAL if cuda else CPU_SAVE_INTERVAL
    return Scale(device, name, worlds, iterations, min(steps, episode_steps), not cuda, save, dist)


def git_commit() -> str:
    """The commit of the code being run, with ``+dirty`` when tracked files differ from it.

    ``DECAP_DIFF_COMMIT``, when set, is taken as it is: a copy of the working tree (as a GPU machine receives it)
    may carry a stale ``.git`` whose HEAD is not the code that runs. Outside a git checkout and without it:
    ``unknown``.
    """

    def git(*args: str) -> str | None:
        try:
            out = subprocess.run(["git", *args], cwd=REPO, capture_output=True, text=True, timeout=5)
        except (OSError, subprocess.SubprocessError):
            return None
        return out.stdout.strip() if out.returncode == 0 else None

    given = os.environ.get("DECAP_DIFF_COMMIT", "").strip()
    if given:
        return given
    commit = git("rev-parse", "--verify", "HEAD")
    if not commit:
        return "unknown"
    return commit + ("+dirty" if git("status", "--porcelain", "--untracked-files=no") else "")


def _sim_cfg(cfg: Config, scale: Scale, world_count: int | None = None):
    from dataclasses import replace

    return replace(cfg.sim, device=scale.device, world_count=world_count or scale.world_count)


def _env_cfg(cfg: Config, mode: str, randomized: bool = True):
    """The run's env settings in action mode ``mode``; ``randomized=False`` drops the domain randomization (the
    imitation data and the prior-free evaluation are recorded on the nominal robot), as does a stage that
    ``env.randomization.stages`` leaves out."""
    from dataclasses import replace

    from decap_diff.sim.randomization import RandomizationCfg

    stage = "position" if mode == "position" else "torque"
    randomized = randomized and stage in cfg.env.randomization.stages
    return replace(cfg.env, action_mode=mode, **({} if randomized else {"randomization": RandomizationCfg()}))


def _writer(run_dir: Path, stage: str):
    """TensorBoard writer of one stage: ``tb/<stage>/`` is a run of its own, tagged as rsl_rl tags."""
    from torch.utils.tensorboard import SummaryWriter

    return SummaryWriter(log_dir=str(run_dir / "tb" / stage))


def _write_json(path: Path, data: dict) -> None:
    from decap_diff.atomic import atomic_write

    with atomic_write(path) as file:
        file.write(json.dumps(data, indent=2, default=str).encode())


# --- stages ---------------------------------------------------------------------------------------------------------


def _ppo_stage(cfg: Config, scale: Scale, run_dir: Path, name: str, env, make_hook=None) -> dict:
    """Build PPO for ``env``, resume it if asked, train, and record the result; ``make_hook(alg)`` gives the
    between-iteration hook."""
    from decap_diff.policies.ppo import build_ppo, build_rollout, load_checkpoint, train_stage

    stage_dir = run_dir / name
    alg = build_ppo(env, cfg.train.ppo, cfg.train.seed + scale.dist.rank, scale.dist)
    rollout = build_rollout(env, alg, cfg.train.rollout, scale.dist)
    hook = make_hook(alg) if make_hook is not None else None
    start, resumed_wall_s = 0, 0.0
    checkpoint = stage_dir / "checkpoint.pt"
    if cfg.resume and checkpoint.exists():
        state = load_checkpoint(checkpoint, env.spec)
        alg.load(state, None, strict=True)
        alg.learning_rate = state["learning_rate"]
        env.global_step = state["global_step"]
        if env.schedule is not None and state.get("schedule") is not None:
            env.schedule.load_state_dict(state["schedule"])
        if env.prior_gains is not None and state.get("prior_gains") is not None:
            env.prior_gains.load_state_dict(state["prior_gains"])
            _apply_prior_gains(env)
        start = state["iteration"]
        resumed_wall_s = float(state.get("stage_wall_s", 0.0))
        print(f"[{name}] resuming from iteration {start} ({checkpoint})", flush=True)
    elif cfg.resume:
        print(f"[{name}] resume=true: no checkpoint at {checkpoint}; this stage starts from iteration 0", flush=True)
    writer = _writer(run_dir, name) if scale.dist.is_main else None
    try:
        result = train_stage(env, alg, name, scale.iterations, stage_dir, writer, start_iteration=start,
                             save_interval=scale.save_interval, log_interval=cfg.train.log_interval,
                             keep_checkpoints=cfg.train.keep_checkpoints, between_iterations=hook, dist=scale.dist,
                             resumed_wall_s=resumed_wall_s, rollout=rollout)
    finally:
        if writer is not None:
            writer.close()
    record = {k: v for k, v in asdict(result).items() if k != "last_stats"}
    record["final_stats"] = result.last_stats
    if scale.dist.is_main:
        _write_json(stage_dir / "result.json", record)
    return {"alg": alg, "record": record}


def _position_checkpoint(cfg: Config, run_dir: Path) -> Path:
    """The position stage's checkpoint: ``position_policy=`` if given, else this run's."""
    return Path(cfg.position_policy) if cfg.position_policy else run_dir / "position" / "checkpoint.pt"


def _load_position_alg(cfg: Config, path: Path, env):
    """PPO for the position-mode ``env`` with the actor of the checkpoint at ``path`` (checked against the robot)."""
    from decap_diff.policies.ppo import build_ppo, load_checkpoint

    alg = build_ppo(env, cfg.train.ppo, cfg.train.seed)
    alg.load(load_checkpoint(path, env.spec), {"actor": True, "critic": False, "optimizer": False, "iteration": False,
                                               "rnd": False}, strict=True)
    return alg


def _load_position_actor(cfg: Config, scale: Scale, run_dir: Path, env):
    """The trained position policy (rsl-rl MLPModel) from this run or ``position_policy=``."""
    path = _position_checkpoint(cfg, run_dir)
    if not path.exists():
        from decap_diff.policies.ppo import CheckpointError

        raise CheckpointError(f"no position policy at {path}: run stage=position first or pass position_policy=")
    alg = _load_position_alg(cfg, path, env)
    alg.eval_mode()
    return alg.actor


def collect(cfg: Config, scale: Scale, run_dir: Path, actor=None):
    """Roll the position policy out deterministically, one world per command, and save ``imitation.npz``.

    With ``train.collect.switch_s`` > 0 each world moves on through the grid every ``switch_s`` seconds (segment s
    of world i: grid entry (i + s x shift) mod n, shift about a third of the grid so that consecutive commands
    differ in more than one component); the per-step commands are recorded with the states.
    """
    from dataclasses import replace

    from decap_diff.imitation import ImitationData, save_imitation
    from decap_diff.sim.env import LeggedEnv

    grid = np.array(np.meshgrid(cfg.train.collect.lin_vel_x, cfg.train.collect.lin_vel_y,
                                cfg.train.collect.ang_vel_z, indexing="ij")).reshape(3, -1).T
    T = scale.collect_steps
    # The episode is made one step longer than the collection, so that no time-out reset lands inside it: a reset
    # at the last step would record the re-spawned robot (the default pose at spawn height) as the reference.
    env_cfg = replace(_env_cfg(cfg, "position", randomized=False), reset_joint_scale=(1.0, 1.0), reset_base_vel=0.0,
                      commands=replace(cfg.env.commands, resample_s=0.0),
                      episode_length_s=(T + 1) * cfg.sim.control_dt)
    env = LeggedEnv(env_cfg, _sim_cfg(cfg, scale, len(grid)), seed=cfg.train.seed)
    if actor is None:
        actor = _load_position_actor(cfg, scale, run_dir, env)
    n = len(grid)
    period = round(cfg.train.collect.switch_s / cfg.sim.control_dt) if cfg.train.collect.switch_s > 0 else 0
    shift = max(1, n // 3 + 1) if n > 1 else 0
    segment_grid = [torch.as_tensor(np.roll(grid, -s * shift, axis=0), dtype=torch.float32, device=env.torch_device)
                    for s in range(T // period + 1 if period else 1)]
    env.set_commands(segment_grid[0])
    records = {k: [] for k in ("q", "h", "ee", "fz", "cmd")}
    fell = torch.zeros(env.num_envs, dtype=torch.bool, device=env.torch_device)
    obs = env.get_observations()
    with torch.inference_mode():
        for t in range(T):
            if period and t > 0 and t % period == 0:
                env.set_commands(segment_grid[t // period])
                obs = env.get_observations()
            records["cmd"].append(env.commands.clone())  # the command this step was taken under
            obs, _, dones, extras = env.step(actor(obs))
            fell |= dones & ~extras["time_outs"]
            f = env.frame
            records["q"].append(f.joint_pos.clone())
            records["h"].append(f.base_height.clone())
            records["ee"].append(f.foot_pos_b.clone())
            records["fz"].append(f.foot_height.clone())
    keep = (~fell).cpu().numpy()
    if not keep.any():
        log.warning("the position policy fell in every collection rollout; the data is kept but is poor "
                    "(train the position stage longer)")
        keep[:] = True
    stack = {k: torch.stack(v, dim=1).cpu().numpy()[keep] for k, v in records.items()}
    commands = grid[keep]
    data = ImitationData(
        q_ref=stack["q"], base_height=stack["h"], ee_pos_body=stack["ee"], foot_height=stack["fz"],
        cmd_lin_vel=stack["cmd"][..., :2], cmd_ang_vel=stack["cmd"][..., 2],
        meta={"robot": env.spec.name, "joint_names": env.spec.joint_names, "foot_names": list(env.spec.feet),
              "dt": env.sim_cfg.control_dt, "source_policy": str(_position_checkpoint(cfg, run_dir)),
              "seed": cfg.train.seed, "commands": commands.tolist(), "fell": int(fell.sum()),
              "switch_s": cfg.train.collect.switch_s},
    )
    path = save_imitation(data, run_dir / "imitation.npz")
    print(f"[collect] {data.trajectory_count} trajectories x {T} steps ({int(fell.sum())} of {len(grid)} fell) "
          f"-> {path}", flush=True)
    return data


def _learnable_gains(cfg: Config, env):
    """The prior's learnable gains (``train.learnable.gains``): one group per joint position within a leg."""
    from decap_diff.priors.gains import LearnableGains

    spec, learnable = env.spec, cfg.train.learnable
    return LearnableGains(spec.per_joint(spec.prior_kp), spec.per_joint(spec.prior_kd),
                          env.joint_groups(env.num_actions // len(spec.feet)), lr=learnable.gain_lr,
                          bound=learnable.gain_bound, max_step=learnable.gain_max_step)


def _apply_prior_gains(env) -> None:
    """The env's prior takes the learnable gains' current values (every world; randomized factors still apply)."""
    kp, kd = env.prior_gains.gains()
    env.set_pd_gains(kp.numpy(), kd.numpy())


def _schedule_hook(env, alg, cfg: Config, dist: DistInfo = SINGLE, evaluate=None):
    """Between-iteration feedback for the schedule: adaptive gets the tracking error, learnable its gradient
    (under torchrun: the job's tracking error; the learnable schedule steps on rank 0, which broadcasts it).
    ``evaluate(actor)``, if given, runs after the iterations listed in ``train.eval_at`` (on rank 0)."""
    from decap_diff.priors import AdaptiveSchedule, LearnableSchedule

    schedule = env.schedule
    updater = None

    def hook(it: int, stats: dict) -> dict:
        nonlocal updater
        extra = {"Prior/weight": env.prior_weight, "Prior/step": float(env.global_step)}
        if evaluate is not None and it + 1 in cfg.train.eval_at and dist.is_main:
            alg.eval_mode()
            extra.update({f"Eval/{k}": float(v) for k, v in evaluate(it + 1, alg.actor).items()})
            alg.train_mode()
        if isinstance(schedule, AdaptiveSchedule) and "Imitation/joint_rmse" in stats:
            schedule.observe(env.global_step, stats["Imitation/joint_rmse"])
        if isinstance(schedule, LearnableSchedule) and (it + 1) % cfg.train.learnable.interval == 0:
            from decap_diff.learnable import ScheduleUpdater

            if updater is None and dist.is_main:
                updater = ScheduleUpdater(env, cfg.train.learnable)
            if dist.is_main:
                extra.update(updater.update(alg.actor, schedule, env.prior_gains))
            dist.broadcast_state(schedule)
            if env.prior_gains is not None:
                dist.broadcast_state(env.prior_gains)
                _apply_prior_gains(env)
        extra.update({f"Prior/{k}": float(v) for k, v in schedule.log_scalars(env.global_step).items()})
        if env.prior_gains is not None:
            extra.update({f"Prior/gains/{k}": v for k, v in env.prior_gains.log_scalars().items()})
        return extra

    return hook


def evaluate_without_prior(cfg: Config, scale: Scale, actor, reference, steps: int) -> dict:
    """Run the torque policy with the prior removed (as deployed): reward per step, fall rate, joint RMSE."""
    from dataclasses import replace

    from decap_diff.sim.env import LeggedEnv

    worlds = min(scale.world_count, 256)
    env_cfg = replace(_env_cfg(cfg, "torque", randomized=False), reset_joint_scale=(1.0, 1.0), reset_base_vel=0.0)
    env = LeggedEnv(env_cfg, _sim_cfg(cfg, scale, worlds), reference=reference, seed=cfg.train.seed + 1)
    obs = env.get_observations()
    falls = torch.zeros((), device=env.torch_device)
    reward = torch.zeros((), device=env.torch_device)
    with torch.inference_mode():
        for _ in range(steps):
            obs, rew, dones, extras = env.step(actor(obs))
            falls += (dones & ~extras["time_outs"]).sum()
            reward += rew.mean()
    stats = env.pop_episode_stats()
    result = {
        "worlds": worlds,
        "steps": steps,
        "falls_per_world": float(falls) / worlds,
        "reward_per_step": float(reward) / steps,
        "joint_rmse": stats.get("Imitation/joint_rmse", float("nan")),
    }
    print(f"[eval] prior removed: {result['falls_per_world']:.2f} falls/world over {steps} steps, "
          f"reward/step {result['reward_per_step']:.4f}, joint RMSE {result['joint_rmse']:.3f} rad", flush=True)
    return result


def _prior_gains(env) -> tuple[list[float], list[float]]:
    """The prior's gains at the end of the torque stage: the learned ones if ``train.learnable.gains``, else the
    robot's (Kp [N·m/rad], Kd [N·m·s/rad], policy joint order)."""
    if env.prior_gains is not None:
        return tuple(g.tolist() for g in env.prior_gains.gains())
    return env.spec.per_joint(env.spec.prior_kp).tolist(), env.spec.per_joint(env.spec.prior_kd).tolist()


def export(cfg: Config, run_dir: Path, position_alg, torque_alg, env) -> Path:
    """Write ``policy.pt`` (both networks, deployment gains, prior) and per network the files of ``train.exports``
    (ONNX, TorchScript, ``torch.export``: :mod:`decap_diff.policies.export`). Without a torque stage
    (``torque_alg`` None, ``env`` the position stage's) ``position/policy.pt`` instead: the position network alone,
    no prior and no export files, for the position policy's quality card and rollouts."""
    from omegaconf import OmegaConf

    from decap_diff.policies.bundle import (
        Gains,
        NetworkSpec,
        ObsTerm,
        PolicyBundle,
        PriorSpec,
        save_bundle,
    )
    from decap_diff.policies.export import export_files
    from decap_diff.policies.rsl import extract_actor

    spec = env.spec
    networks = {}
    if position_alg is not None:
        arch, sd = extract_actor(position_alg.actor)
        networks["position"] = NetworkSpec(arch, sd, "position", cfg.env.position_action_scale,
                                           Gains(spec.per_joint(spec.kp).tolist(), spec.per_joint(spec.kd).tolist()))
    if torque_alg is not None:
        arch, sd = extract_actor(torque_alg.actor)
        networks["torque"] = NetworkSpec(arch, sd, "torque", cfg.env.torque_action_scale)
    schedule = env.schedule
    prior = None if torque_alg is None else PriorSpec(
        schedule.name, env.prior_weight, *_prior_gains(env), env.global_step,
        # the optimizer's moments are training state (kept in the checkpoint), not deployment
        {k: v for k, v in schedule.state_dict().items() if k != "optimizer"})
    bundle = PolicyBundle(
        robot=spec.name,
        joint_names=spec.joint_names,
        default_joint_pos=spec.per_joint(spec.default_joint_pos).tolist(),
        control_dt=env.sim_cfg.control_dt,
        sim_dt=env.sim_cfg.dt,
        obs_layout=[ObsTerm(**term) for term in env.observation_layout()],
        obs_clip=cfg.env.obs_clip,
        action_clip=cfg.env.action_clip,
        torque_limits=[j.effort for j in spec.actuated_joints],
        networks=networks,
        deployment_gains=Gains(spec.per_joint(spec.deploy_kp).tolist(), spec.per_joint(spec.deploy_kd).tolist()),
        prior=prior,
        config=OmegaConf.to_container(OmegaConf.structured(cfg), resolve=True),
        git_commit=git_commit(),
    )
    if torque_alg is None:
        return save_bundle(bundle, run_dir / "position" / "policy.pt")
    path = save_bundle(bundle, run_dir / "policy.pt")
    # the exports are conveniences, the bundle is the artifact: a failed one is a warning
    export_files(bundle, run_dir, cfg.train.exports,
                 on_error=lambda kind, name, exc: log.warning("%s export of %s failed: %s", kind, name, exc))
    return path


# --- the pipeline --------------------------------------------------------------------------------------------------


def run(cfg: Config, run_dir: Path) -> dict:
    """Run the configured stages in ``run_dir``; returns the summary (also written to ``summary.json``)."""
    from decap_diff import distributed
    from decap_diff.conf.schema import validate
    from decap_diff.robots import get_spec

    validate(cfg)  # every range check before anything is built
    spec = get_spec(cfg.env.robot)
    dist = distributed.init()  # one process unless started by torchrun; then only rank 0 writes
    scale = resolve_scale(cfg, dist)
    run_dir = dist.broadcast_object(run_dir)
    if dist.is_main:
        run_dir.mkdir(parents=True, exist_ok=True)
        if cfg.resume and not (run_dir / "config.yaml").exists():
            raise RunDirError(f"resume=true, but {run_dir} holds no run (no config.yaml): check hydra.run.dir, "
                              "or leave resume out to start a new run there")
        if cfg.resume:
            _check_resumed_config(cfg, run_dir)
        check_writable(run_dir, *(run_dir / name for name in ("position", "torque") if (run_dir / name).is_dir()))
        lock = _lock_run_dir(run_dir)
    wandb_run = _start_wandb(cfg, run_dir) if dist.is_main and cfg.train.logger == "wandb" else None
    try:
        return _run_stages(cfg, run_dir, spec, dist, scale)
    finally:
        if wandb_run is not None:
            wandb_run.finish()
            import wandb

            wandb.tensorboard.unpatch()
        if dist.is_main:
            lock.close()  # releases the flock


def _flat(tree, prefix: str = "") -> dict:
    """A nested mapping as ``{"a.b.c": leaf}``."""
    if not isinstance(tree, dict):
        return {prefix: tree}
    out = {}
    for key, value in tree.items():
        out.update(_flat(value, f"{prefix}.{key}" if prefix else str(key)))
    return out


def _check_resumed_config(cfg: Config, run_dir: Path) -> None:
    """Refuse to resume another robot's run; name the settings that differ from the run's ``config.yaml``."""
    import yaml
    from omegaconf import OmegaConf

    before = _flat(yaml.safe_load((run_dir / "config.yaml").read_text()) or {})
    now = _flat(OmegaConf.to_container(OmegaConf.structured(cfg), resolve=True))
    if before.get("env.robot", cfg.env.robot) != cfg.env.robot:
        raise RunDirError(f"resume=true, but {run_dir} holds a run of robot {before['env.robot']!r}, not "
                          f"{cfg.env.robot!r}: resume it with robot={before['env.robot']}, or choose another "
                          "hydra.run.dir")
    changed = [f"{key} {before.get(key)!r} -> {now.get(key)!r}" for key in sorted(set(before) | set(now))
               if key != "resume" and before.get(key) != now.get(key)]
    if changed:
        print(f"resume=true: {len(changed)} setting(s) differ from {run_dir / 'config.yaml'}: {'; '.join(changed)}",
              flush=True)


def _start_wandb(cfg: Config, run_dir: Path):
    """A Weights & Biases run that mirrors the run's TensorBoard logs (``train.logger=wandb``), resumed with the
    run: its id is kept in ``<run dir>/wandb_id``."""
    try:
        import wandb
    except ImportError as exc:
        raise ImportError("train.logger=wandb needs the wandb package: pip install -e '.[wandb]' "
                          "(or train.logger=tensorboard)") from exc
    import uuid

    from omegaconf import OmegaConf

    id_path = run_dir / "wandb_id"
    run_id = id_path.read_text().strip() if cfg.resume and id_path.exists() else uuid.uuid4().hex[:8]
    id_path.write_text(run_id + "\n")
    # the stages' TensorBoard runs (tb/<stage>/) become wandb's <stage>/<tag> keys; no copies of the event files
    wandb.tensorboard.patch(root_logdir=str(run_dir / "tb"), save=False)
    return wandb.init(project=cfg.train.wandb_project, name=run_dir.name, id=run_id, resume="allow",
                      dir=str(run_dir), mode=cfg.train.wandb_mode,
                      config=OmegaConf.to_container(OmegaConf.structured(cfg), resolve=True))


def _run_stages(cfg: Config, run_dir: Path, spec, dist, scale: Scale) -> dict:
    """The body of :func:`run`, with the run directory locked."""
    from decap_diff.imitation import load_reference
    from decap_diff.priors import make_schedule
    from decap_diff.sim.env import LeggedEnv

    summary_path = run_dir / "summary.json"
    summary = json.loads(summary_path.read_text()) if (cfg.resume and summary_path.exists()) else {}
    summary = dist.broadcast_object(summary)  # every rank skips what rank 0 sees as done
    summary.update({"world_size": dist.world_size,
                    "effective_batch": scale.world_count * cfg.train.ppo.num_steps_per_env * dist.world_size})
    summary.update({"robot": spec.name, "device": scale.device_name, "world_count": scale.world_count,
                    "iterations_per_stage": scale.iterations, "git_commit": git_commit(), "prior": cfg.prior.name,
                    "stages": summary.get("stages", {})})
    if scale.cpu_sized:
        # On small CPU machines torch's default thread pool contends with Warp's kernels: one thread measured
        # 40x faster PPO updates than two on the 2-core reference machine.
        torch.set_num_threads(1)
        print(f"CPU-sized run: {scale.world_count} worlds x {scale.iterations} iterations per stage "
              f"(no CUDA device found). The paper's scale needs a GPU: sim.world_count=4096 train.iterations=1000.",
              flush=True)
    from omegaconf import OmegaConf

    if dist.is_main:
        (run_dir / "config.yaml").write_text(OmegaConf.to_yaml(OmegaConf.structured(cfg), resolve=True))
    torch.manual_seed(cfg.train.seed + dist.rank)
    stages = ("position", "collect", "torque") if cfg.stage == "all" else (cfg.stage,)
    position_alg = None
    if "position" in stages:
        done = run_dir / "position" / "result.json"
        env = None
        if cfg.resume and done.exists() and "position" in summary["stages"]:
            print("[position] already finished; skipping", flush=True)
        else:
            t0 = time.time()
            env = LeggedEnv(_env_cfg(cfg, "position"), _sim_cfg(cfg, scale), seed=cfg.train.seed + dist.rank)
            out = _ppo_stage(cfg, scale, run_dir, "position", env)
            position_alg = out["alg"]
            # wall_s: this segment (setup included) plus the training time of the segments before a resume
            summary["stages"]["position"] = {**out["record"],
                                             "wall_s": time.time() - t0 + out["record"]["resumed_wall_s"]}
            if dist.is_main:
                _write_json(summary_path, summary)
        # a position-only run ends with its policy's card (also when resumed after the training ended without it)
        if dist.is_main and cfg.stage == "position" and cfg.train.quality and "quality" not in summary:
            summary["quality"] = _position_card(cfg, scale, run_dir, position_alg, env)
            _write_json(summary_path, summary)
        del env
    if "collect" in stages:
        if cfg.resume and (run_dir / "imitation.npz").exists() and "collect" in summary["stages"]:
            print("[collect] imitation.npz exists; skipping", flush=True)
        elif dist.is_main:
            t0 = time.time()
            data = collect(cfg, scale, run_dir, position_alg.actor if position_alg is not None else None)
            summary["stages"]["collect"] = {"wall_s": time.time() - t0, "trajectories": data.trajectory_count,
                                            "steps": data.length, "fell": data.meta["fell"]}
            _write_json(summary_path, summary)
        dist.barrier()  # the other ranks wait for rank 0's imitation.npz
    if "torque" in stages:
        t0 = time.time()
        imitation_path = Path(cfg.imitation) if cfg.imitation else run_dir / "imitation.npz"
        if not imitation_path.exists() and not cfg.imitation:
            from decap_diff.imitation import ImitationDataError

            raise ImitationDataError(f"stage=torque needs imitation data, and {imitation_path} does not exist: pass "
                                     "imitation=FILE (.npz, or the authors' .csv) or run stage=collect here first")
        reference = load_reference(imitation_path, spec, cfg.sim.control_dt)
        schedule = make_schedule(cfg.prior)
        env = LeggedEnv(_env_cfg(cfg, "decap_torque"), _sim_cfg(cfg, scale), reference=reference,
                        schedule=schedule, seed=cfg.train.seed + dist.rank)
        if cfg.train.learnable.gains:
            env.prior_gains = _learnable_gains(cfg, env)
        evals_path = run_dir / "torque" / "eval_at.json"  # kept across a resume
        evals = json.loads(evals_path.read_text()) if cfg.resume and evals_path.exists() else {}

        def evaluate_at(iteration: int, actor) -> dict:
            print(f"[eval] after torque iteration {iteration}", flush=True)
            evals[str(iteration)] = evaluate_without_prior(cfg, scale, actor, reference,
                                                           min(cfg.train.eval_steps, reference.length))
            _write_json(evals_path, evals)
            return {k: v for k, v in evals[str(iteration)].items() if k in ("falls_per_world", "joint_rmse")}

        out = _ppo_stage(cfg, scale, run_dir, "torque", env,
                         make_hook=lambda alg: _schedule_hook(env, alg, cfg, dist,
                                                              evaluate_at if cfg.train.eval_steps > 0 else None))
        torque_alg = out["alg"]
        record = {**out["record"], "wall_s": time.time() - t0 + out["record"]["resumed_wall_s"],
                  "final_prior_weight": env.prior_weight,
                  "imitation_joint_rmse": out["record"]["final_stats"].get("Imitation/joint_rmse")}
        if evals:
            record["eval_without_prior_at"] = evals
        if dist.is_main and cfg.train.eval_steps > 0:
            torque_alg.eval_mode()
            record["eval_without_prior"] = evaluate_without_prior(cfg, scale, torque_alg.actor, reference,
                                                                  min(cfg.train.eval_steps, reference.length))
        if dist.is_main and position_alg is None:
            position_alg = _position_alg_for_export(cfg, scale, run_dir, env)
        record["policy"] = str(export(cfg, run_dir, position_alg, torque_alg, env)) if dist.is_main else ""
        if scale.iterations == 0 and dist.is_main:
            summary["untrained"] = True
            log.warning("train.iterations=0: %s holds UNTRAINED networks (random initial weights)",
                        record["policy"])
            print(f"WARNING: train.iterations=0: {record['policy']} holds UNTRAINED networks (random initial "
                  "weights); do not deploy it", flush=True)
        summary["stages"]["torque"] = record
        summary["policy"] = record["policy"]
        summary["imitation"] = str(imitation_path)
        summary.pop("quality", None)  # a resumed run's cards described the previous policy
        if dist.is_main and cfg.train.quality:
            _write_json(summary_path, summary)  # the trained policy's record first: the cards take a while
            summary["quality"] = quality_cards(Path(record["policy"]), scale.device, cfg.train.seed)
    summary["wall_s_total"] = sum(s.get("wall_s", 0.0) for s in summary["stages"].values())
    if dist.is_main:
        _write_json(summary_path, summary)
        _print_summary(summary)
        if scale.cpu_sized and "policy" in summary:
            print(smoke_test_verdict(summary, cfg.train.ppo.num_mini_batches), flush=True)
    return summary


def smoke_test_verdict(summary: dict, mini_batches: int) -> str:
    """What a CPU-sized run shows, and the commands that go further (printed after its summary)."""
    card = (summary.get("quality") or {}).get("torque") or {}
    falls = card.get("falls_per_world")
    walked = card.get("vx_mps")
    measured = (f" (torque policy in the quality card: {falls:.2f} falls per world, {walked:.2f} m/s for "
                f"{card.get('cmd_vx_mps', 0):.2f})" if falls is not None and walked is not None else "")
    policy, batch = summary["policy"], summary.get("effective_batch", 0)
    return (
        f"smoke test: a CPU-sized run checks the pipeline end to end; it does not train a walking policy{measured}.\n"
        f"  Why: a PPO iteration here holds {batch} samples; its {mini_batches} minibatches of {batch // mini_batches} "
        "move the policy past twice the desired KL\n  at almost every step, which drives the adaptive learning rate "
        "to its 1e-5 floor (at 16 worlds: within the first update).\n"
        "  For a walking policy run the same command on a CUDA GPU (4096 worlds x 1000 iterations per stage).\n"
        f"  Next: python -m decap_diff.play {policy}    # Newton rollout, rerun recording\n"
        f"        python verify/drake_rollout.py {policy}    # Drake sim-to-sim report"
    )


def quality_cards(policy: Path, device: str, seed: int = 0) -> dict:
    """The gait quality cards of an exported bundle (:func:`decap_diff.quality.quality_card`).

    Args:
        policy: The bundle (``policy.pt``).
        device: Device of the card's worlds.
        seed: Seed of their spawn noise.

    Returns:
        ``{"position": card or None (no position network), "torque": card}``; ``{"error": message}`` when a card
        fails (logged as a warning: the card is a diagnostic, the policy is already saved).
    """
    from decap_diff.policies.bundle import load_bundle
    from decap_diff.quality import quality_card

    try:
        bundle = load_bundle(policy)
        return {name: quality_card(bundle, name, device=device, seed=seed) if name in bundle.networks else None
                for name in ("position", "torque")}
    except Exception as exc:  # any failure of the diagnostic must leave the trained policy and its summary intact
        log.warning("quality card of %s failed: %s: %s", policy, type(exc).__name__, exc, exc_info=True)
        return {"error": f"{type(exc).__name__}: {exc}"}


def check_writable(*folders: Path) -> None:
    """Write and remove a probe file in each folder; raise ``PermissionError`` naming the first that refuses.

    Called before training, so that a read-only run or stage directory fails at once instead of at the first
    checkpoint, after the compute is spent.
    """
    import tempfile

    for folder in folders:
        try:
            with tempfile.NamedTemporaryFile(dir=folder, prefix=".write_probe"):
                pass
        except OSError as err:
            raise PermissionError(f"{folder}: cannot write there ({err.strerror or err}); the run needs its run "
                                  "directory and stage directories writable (hydra.run.dir=...)") from None


def _lock_run_dir(run_dir: Path):
    """Take an exclusive lock on ``run_dir/.lock`` so that two runs never write into one directory at once.

    The lock is an ``flock`` on an open file: it goes with the file's closing or the process's end, so a killed run
    leaves no stale lock behind. Returns the open file; close it to release the lock.
    """
    import fcntl

    handle = open(run_dir / ".lock", "a+")
    try:
        fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        handle.seek(0)
        owner = handle.read().strip() or "another process"
        handle.close()
        raise RunDirError(f"{run_dir} is in use by another run ({owner}); wait for it or choose another "
                          "hydra.run.dir") from None
    handle.seek(0)
    handle.truncate()
    handle.write(f"pid {os.getpid()}\n")
    handle.flush()
    return handle


def _position_alg_for_export(cfg: Config, scale: Scale, run_dir: Path, env):
    """Rebuild the position stage's PPO from its checkpoint (for a torque-only run), or None if there is none."""
    from dataclasses import replace

    from decap_diff.sim.env import LeggedEnv

    path = _position_checkpoint(cfg, run_dir)
    if not path.exists():
        return None
    pos_env = LeggedEnv(_env_cfg(cfg, "position"), replace(env.sim_cfg, world_count=2), seed=cfg.train.seed)
    return _load_position_alg(cfg, path, pos_env)


def _position_card(cfg: Config, scale: Scale, run_dir: Path, position_alg, env) -> dict:
    """``{"position": card}`` of a position-only run: its network alone as ``position/policy.pt`` and that bundle's
    quality card; ``position_alg`` and ``env`` (the stage's) rebuilt from its checkpoint when None."""
    from dataclasses import replace

    from decap_diff.sim.env import LeggedEnv

    if position_alg is None:
        env = LeggedEnv(_env_cfg(cfg, "position"), replace(_sim_cfg(cfg, scale), world_count=2), seed=cfg.train.seed)
        position_alg = _load_position_alg(cfg, _position_checkpoint(cfg, run_dir), env)
    cards = quality_cards(export(cfg, run_dir, position_alg, None, env), scale.device, cfg.train.seed)
    return {name: card for name, card in cards.items() if name != "torque"}


def _print_summary(summary: dict) -> None:
    lines = [f"summary ({summary['robot']}, {summary['device']}, {summary['world_count']} worlds):"]
    for name, s in summary["stages"].items():
        parts = [f"{s.get('wall_s', 0):.0f} s"]
        if "fps" in s:
            parts.append(f"{s['fps'] / 1e3:.1f}k steps/s")
        if s.get("mean_reward") is not None:
            parts.append(f"reward {s['mean_reward']:.3f}")
        elif "mean_reward" in s:
            parts.append("no episode finished")
        if s.get("imitation_joint_rmse") is not None:
            parts.append(f"joint RMSE {s['imitation_joint_rmse']:.3f} rad")
        if "final_prior_weight" in s:
            parts.append(f"final w {s['final_prior_weight']:.3f}")
        lines.append(f"  {name}: " + ", ".join(parts))
    if "policy" in summary:
        lines.append(f"  policy: {summary['policy']}")
    from decap_diff.quality import format_card

    for name, card in (summary.get("quality") or {}).items():
        if name == "error":
            lines.append(f"  quality: failed ({card})")
        else:
            lines.append(f"  quality {name}: " + (format_card(card) if card is not None else f"no {name} network"))
    print("\n".join(lines), flush=True)


def main() -> None:
    """Hydra entry point."""
    import hydra
    import warp as wp
    from hydra.core.hydra_config import HydraConfig
    from omegaconf import OmegaConf

    from decap_diff import distributed
    from decap_diff.conf.schema import ConfigError, register
    from decap_diff.imitation import ImitationDataError
    from decap_diff.policies.ppo import CheckpointError, TrainingDiverged
    from decap_diff.robots.spec import SpecError
    from decap_diff.sim.model import DeviceError

    # errors that name their cause: bad input (a config value, a device, a file named on the command line, the run
    # directory) and a diverged PPO update
    named_errors = (ConfigError, DeviceError, SpecError, ImitationDataError, CheckpointError, RunDirError,
                    PermissionError, TrainingDiverged)
    wp.config.log_level = wp.LOG_WARNING  # no line per loaded kernel module
    register()

    @hydra.main(version_base="1.3", config_path="conf", config_name="config")
    def _app(raw) -> None:
        cfg: Config = OmegaConf.to_object(raw)
        try:
            run(cfg, Path(HydraConfig.get().runtime.output_dir))
        except named_errors as err:  # one line naming it, not a traceback (what ran is kept on disk)
            print(f"error: {err}", file=sys.stderr, flush=True)
            raise SystemExit(1 if isinstance(err, TrainingDiverged) else 2) from None

    dist = distributed.init()  # torchrun: join the job before Hydra, so that every rank gets the same run dir
    try:
        sys.argv.extend(distributed.hydra_overrides(dist, sys.argv[1:]))
        distributed.silence_stdout(dist)
        _app()
        dist.barrier()  # the other ranks stay until rank 0 has evaluated and exported (not after a failure)
    finally:
        distributed.shutdown()


if __name__ == "__main__":
    main()
