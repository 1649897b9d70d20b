"""PPO stage runner: rsl-rl-lib's PPO on a :class:`~decap_diff.sim.env.LeggedEnv`, with the loop written out.

rsl-rl-lib's ``OnPolicyRunner`` hides the loop this library needs to open: the prior weight is read at every env
step, schedules take feedback between iterations, progress has an ETA, checkpoints are atomic and resumable, and
no host sync happens inside a rollout (its NaN check reads every step back; the env resets non-finite worlds
itself and counts them), whose policy steps can replay CUDA graphs (:mod:`decap_diff.policies.rollout`).
"""

from __future__ import annotations

import logging
import math
import os
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import torch

from decap_diff.atomic import atomic_write
from decap_diff.conf.schema import PPOCfg
from decap_diff.distributed import SINGLE, DistInfo, state_digest

log = logging.getLogger(__name__)

CHECKPOINT_FORMAT = "decap_diff.ppo_checkpoint"


def rsl_config(cfg: PPOCfg, dist: DistInfo = SINGLE) -> dict:
    """The rsl-rl-lib runner config of the paper's actor-critic: [512, 256, 128] ELU, Gaussian actions; under
    torchrun its ``multi_gpu`` entry makes PPO average gradients (and the adaptive rate's KL) over the ranks."""
    return {
        "num_steps_per_env": cfg.num_steps_per_env,
        "obs_groups": {"actor": ["policy"], "critic": ["critic"]},
        "algorithm": {
            "class_name": "PPO",
            "num_learning_epochs": cfg.num_learning_epochs,
            "num_mini_batches": cfg.num_mini_batches,
            "clip_param": cfg.clip_param,
            "gamma": cfg.gamma,
            "lam": cfg.lam,
            "value_loss_coef": cfg.value_loss_coef,
            "entropy_coef": cfg.entropy_coef,
            "learning_rate": cfg.learning_rate,
            "max_grad_norm": cfg.max_grad_norm,
            "schedule": cfg.schedule,
            "desired_kl": cfg.desired_kl,
        },
        "actor": {
            "class_name": "MLPModel",
            "hidden_dims": list(cfg.actor_hidden_dims),
            "activation": cfg.activation,
            "obs_normalization": False,
            "distribution_cfg": {"class_name": "GaussianDistribution", "init_std": cfg.init_noise_std},
        },
        "critic": {
            "class_name": "MLPModel",
            "hidden_dims": list(cfg.critic_hidden_dims),
            "activation": cfg.activation,
            "obs_normalization": False,
        },
        "multi_gpu": dist.multi_gpu_cfg(),
    }


def resolve_update(update: str, device: torch.device, dist: DistInfo = SINGLE) -> str:
    """``train.ppo.update`` as it runs: ``auto`` is ``graph`` on one CUDA device, else ``rsl``."""
    if update != "auto":
        return update
    return "graph" if device.type == "cuda" and not dist.enabled else "rsl"


def resolve_rollout(rollout: str, device: torch.device, dist: DistInfo = SINGLE) -> str:
    """``train.rollout`` as it runs: ``auto`` is ``graph`` on one CUDA device, else ``eager``."""
    if rollout != "auto":
        return rollout
    return "graph" if device.type == "cuda" and not dist.enabled else "eager"


def build_rollout(env, alg, rollout: str = "auto", dist: DistInfo = SINGLE):
    """The rollout's policy step for ``env`` and ``alg`` (:class:`~decap_diff.policies.rollout.RolloutStep`),
    captured as CUDA graphs when ``rollout`` resolves to ``graph``."""
    from decap_diff.policies.rollout import RolloutStep

    return RolloutStep(env, alg, graph=resolve_rollout(rollout, env.torch_device, dist) == "graph")


def build_ppo(env, cfg: PPOCfg, seed: int, dist: DistInfo = SINGLE):
    """rsl-rl-lib's PPO for ``env``: networks and the action sampling that follows seeded by ``seed`` (pass
    ``train.seed + rank`` under torchrun); with several ranks, rank 0's networks are broadcast to all."""
    from rsl_rl.algorithms import PPO

    torch.manual_seed(seed)
    if cfg.tf32 and torch.cuda.is_available():
        torch.backends.cuda.matmul.allow_tf32 = True
        torch.backends.cudnn.allow_tf32 = True
    quiet = open(os.devnull, "w")  # rsl-rl prints the networks; keep the console for progress
    stdout, sys.stdout = sys.stdout, quiet
    try:
        alg = PPO.construct_algorithm(env.get_observations(), env, rsl_config(cfg, dist), str(env.torch_device))
    finally:
        sys.stdout = stdout
        quiet.close()
    if dist.enabled:
        alg.broadcast_parameters()
    update = resolve_update(cfg.update, env.torch_device, dist)
    if update != "rsl":
        from decap_diff.policies.update import SyncFreeUpdate

        SyncFreeUpdate(alg, graph=update == "graph")
    return alg


def save_checkpoint(path: Path, alg, iteration: int, env, extra: dict | None = None) -> None:
    """Atomically write a resumable checkpoint (temp file + rename)."""
    from decap_diff.robots.spec import spec_digest

    saved = alg.save()
    for group in saved.get("optimizer_state_dict", {}).get("param_groups", []):
        # the sync-free update keeps the rate in a device tensor; checkpoints hold rsl-rl-lib's plain float
        if isinstance(group.get("lr"), torch.Tensor):
            group["lr"], group["capturable"] = float(group["lr"]), False
    state = {
        "format": CHECKPOINT_FORMAT,
        "robot": env.spec.name,
        "spec_digest": spec_digest(env.spec),
        "iteration": iteration,
        "global_step": env.global_step,
        "learning_rate": float(alg.learning_rate),
        **saved,
        "schedule": env.schedule.state_dict() if env.schedule is not None else None,
        "prior_gains": env.prior_gains.state_dict() if env.prior_gains is not None else None,
        **(extra or {}),
    }
    with atomic_write(path) as file:
        torch.save(state, file)


class CheckpointError(ValueError):
    """A checkpoint file is missing, unreadable, not this library's, or of another robot."""


def load_checkpoint(path: Path, spec=None) -> dict:
    """Read a checkpoint written by :func:`save_checkpoint`, with a clear error for anything else.

    Args:
        path: The checkpoint.
        spec: If given, the robot (``RobotSpec``) the checkpoint must belong to: its name and figures (digest) must
            match; checkpoints written before they carried the robot are accepted with a warning.
    """
    if not Path(path).is_file():
        raise CheckpointError(f"{path}: no such file")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises several unrelated types for corrupt files, some with pages of advice
        first = (str(exc).strip().splitlines() or [""])[0].split(". ")[0]  # its first sentence
        raise CheckpointError(f"{path}: not a readable checkpoint ({type(exc).__name__}: {first[:120]})") from exc
    if not isinstance(state, dict) or state.get("format") != CHECKPOINT_FORMAT:
        raise CheckpointError(f"{path}: not a decap_diff PPO checkpoint")
    if spec is not None:
        from decap_diff.robots.spec import spec_digest

        if "robot" not in state:
            log.warning("%s: written before checkpoints named their robot; assuming %s", path, spec.name)
        elif state["robot"] != spec.name:
            raise CheckpointError(f"{path}: a checkpoint of robot {state['robot']!r}, but this run is for "
                                  f"{spec.name!r}")
        elif state.get("spec_digest") != spec_digest(spec):
            raise CheckpointError(f"{path}: robot {spec.name!r} of the checkpoint had other figures (spec digest "
                                  f"{state.get('spec_digest')}, now {spec_digest(spec)}): the robot model changed "
                                  "since")
    return state


class TrainingDiverged(RuntimeError):
    """A PPO update gave non-finite losses or network parameters: the stage stops before it checkpoints them."""


def _diverged(name: str, iteration: int, what: str, checkpoint: Path, saved: int | None) -> TrainingDiverged:
    kept = (f"{checkpoint} still holds iteration {saved}: resume=true continues from it (a lower "
            "train.ppo.learning_rate or train.ppo.max_grad_norm may keep it finite)" if saved is not None
            else "no checkpoint was written yet")
    return TrainingDiverged(f"[{name}] PPO diverged at iteration {iteration}: {what}; the stage stops, and {kept}")


def _finite_parameters(alg) -> bool:
    """Whether every actor and critic parameter is finite (one reduction and host read)."""
    params = [*alg.actor.parameters(), *alg.critic.parameters()]
    return bool(torch.stack([torch.isfinite(p).all() for p in params]).all())


@dataclass
class StageResult:
    """What a finished PPO stage reports (for ``summary.json``); ``param_digests`` holds the
    :func:`~decap_diff.distributed.state_digest` of the final actor and critic per rank, equal when
    ``params_in_sync``."""

    iterations: int
    wall_s: float
    fps: float
    mean_reward: float | None  # rolling mean over the last EPISODE_WINDOW finished episodes; None if none finished
    mean_episode_length: float | None
    last_stats: dict
    param_digests: list[str] = field(default_factory=list)
    params_in_sync: bool = True
    resumed_wall_s: float = 0.0  # training-loop seconds of the segments before a resume (included in wall_s)


EPISODE_WINDOW = 100
"""Finished episodes the rolling means cover (rsl_rl's ``Train/mean_reward`` window)."""


class EpisodeWindow:
    """Rolling means of episode reward and length over the last ``size`` finished episodes.

    The env reports per iteration the mean over the episodes that ended in it and their count (one host read), not
    each episode, so the window holds per-iteration (mean, count) entries and weighs them by count; the oldest
    entry counts only with the episodes that still fit. Without it the per-iteration figure swings between the
    time-outs (all worlds end together every episode length) and the few early falls in between.
    """

    def __init__(self, size: int = EPISODE_WINDOW) -> None:
        self.size = size
        self._entries: list[tuple[float, float, float]] = []  # (reward mean, length mean, episodes), oldest first

    def add(self, reward: float, length: float, count: float) -> None:
        """One iteration's finished episodes: their mean reward, mean length [steps] and number (> 0)."""
        if count <= 0:
            return
        self._entries.append((reward, length, count))
        while sum(c for _, _, c in self._entries[1:]) >= self.size:  # the oldest no longer counts at all
            self._entries.pop(0)

    def means(self) -> tuple[float | None, float | None]:
        """(mean reward, mean length) over the last ``size`` episodes, or (None, None) before any ended."""
        need, reward, length, total = float(self.size), 0.0, 0.0, 0.0
        for r, n, c in reversed(self._entries):
            weight = min(c, need - total)
            if weight <= 0:
                break
            reward, length, total = reward + r * weight, length + n * weight, total + weight
        return (reward / total, length / total) if total > 0 else (None, None)


def collect_rollout(env, alg, obs, step=None):
    """One PPO rollout: ``num_steps_per_env`` steps of ``env`` into ``alg``'s storage, then the returns (GAE), with
    no autograd; returns the last observations.

    Args:
        step: The policy step (:func:`build_rollout`, which may replay CUDA graphs); ``None`` runs it eagerly.
    """
    if step is None:
        from decap_diff.policies.rollout import RolloutStep

        step = RolloutStep(env, alg)
    with torch.inference_mode():
        for _ in range(alg.storage.num_transitions_per_env):
            obs = step(obs)[0]
        alg.compute_returns(obs)
    return obs


def keep_history(out_dir: Path, iteration: int, keep: int) -> None:
    """Link ``checkpoint.pt`` as ``model_<iteration>.pt`` and delete all but the newest ``keep`` of those."""
    if keep == 0:
        return
    latest, named = out_dir / "checkpoint.pt", out_dir / f"model_{iteration}.pt"
    named.unlink(missing_ok=True)
    try:
        os.link(latest, named)  # checkpoint.pt is replaced (not rewritten) by the next save: the link keeps this one
    except OSError:  # a file system without hard links
        import shutil

        shutil.copy2(latest, named)
    if keep > 0:
        history = sorted(out_dir.glob("model_*.pt"), key=lambda p: int(p.stem.split("_")[1]))
        for old in history[:-keep]:
            old.unlink(missing_ok=True)


def _format_eta(seconds: float) -> str:
    if not math.isfinite(seconds):
        return "?"
    m, s = divmod(int(seconds), 60)
    h, m = divmod(m, 60)
    return f"{h}h{m:02d}m" if h else f"{m}m{s:02d}s"


def train_stage(env, alg, name: str, iterations: int, out_dir: Path, writer, *, start_iteration: int = 0,
                save_interval: int = 50, log_interval: int = 10, keep_checkpoints: int = 5,
                between_iterations: Callable[[int, dict], dict] | None = None, dist: DistInfo = SINGLE,
                resumed_wall_s: float = 0.0, rollout=None) -> StageResult:
    """Run PPO for ``iterations`` iterations, logging to ``writer`` and checkpointing into ``out_dir``.

    Args:
        env: The environment (its ``schedule``, if any, is read at every step through ``env.global_step``).
        alg: rsl-rl-lib PPO built for ``env``.
        name: Stage name for logs (``position``, ``torque``).
        iterations: Total iterations of the stage (including those before ``start_iteration``).
        out_dir: Stage directory: ``checkpoint.pt`` (latest, what ``resume`` reads) and the history
            ``model_<iteration>.pt`` (rsl_rl's names; hard links to the same files, no second write) are kept there.
        writer: The stage's TensorBoard ``SummaryWriter`` (or None); tags carry no stage prefix.
        start_iteration: First iteration to run (resume).
        save_interval: Iterations between checkpoints.
        log_interval: Iterations between progress lines.
        keep_checkpoints: ``model_<iteration>.pt`` files kept (the newest); 0 keeps none, -1 all.
        between_iterations: Called after each update with (iteration, stats); returns extra scalars to log
            (schedule feedback hooks live there).
        dist: This process's place in a torchrun job: the statistics are the job's (reduced over the ranks), the
            FPS the whole job's, and only rank 0 writes checkpoints and prints.
        resumed_wall_s: Training-loop seconds already spent before ``start_iteration`` (a resumed run's earlier
            segments, from the checkpoint): the stage's ``wall_s`` and the checkpoints count them too.
        rollout: The rollout's policy step (:func:`build_rollout`); ``None`` runs it eagerly.
    """
    if dist.is_main:
        out_dir.mkdir(parents=True, exist_ok=True)
    steps = alg.storage.num_transitions_per_env
    obs = env.get_observations()
    alg.train_mode()
    stage_start = time.time()
    episodes = EpisodeWindow()
    stats: dict = {}
    fps_sum, fps_count = 0.0, 0
    warm_start = None  # end of this segment's first iteration: the ETA leaves out its compile and capture time
    saved = start_iteration or None  # the iteration checkpoint.pt holds
    for it in range(start_iteration, iterations):
        t0 = time.time()
        obs = collect_rollout(env, alg, obs, rollout)
        t1 = time.time()
        losses = alg.update()
        t2 = time.time()
        bad = sorted(key for key, value in losses.items() if isinstance(value, float) and not math.isfinite(value))
        if bad:  # the networks are garbage from here on: stop before a checkpoint overwrites the last good one
            raise _diverged(name, it + 1, f"non-finite {', '.join(bad)} loss", out_dir / "checkpoint.pt", saved)
        stats = dist.reduce_stats(env.pop_episode_stats())
        if between_iterations is not None:
            stats.update(between_iterations(it, stats))
        fps = steps * env.num_envs * dist.world_size / max(t2 - t0, 1e-9)
        fps_sum, fps_count = fps_sum + fps, fps_count + 1
        episode_reward = sum(v for k, v in stats.items() if k.startswith("Episode_Reward/"))
        if stats.get("Episode/finished", 0) > 0:
            episodes.add(episode_reward, stats["Episode/length"], stats["Episode/finished"])
        mean_reward, mean_length = episodes.means()
        if writer is not None:
            # rsl_rl's tags (Train/, Policy/, Perf/, Loss/), the writer being the stage's own run (tb/<stage>/);
            # Episode_Reward/<term> are the per-iteration means over the episodes that ended in it, and
            # Episode_Termination/<cause> the episodes that ended so, as Isaac Lab logs them
            for key, value in stats.items():
                writer.add_scalar(key, value, it)
            for key, value in losses.items():
                writer.add_scalar(f"Loss/{key}", value, it)
            writer.add_scalar("Loss/learning_rate", alg.learning_rate, it)
            writer.add_scalar("Perf/total_fps", fps, it)
            writer.add_scalar("Perf/collection_time", t1 - t0, it)
            writer.add_scalar("Perf/learning_time", t2 - t1, it)
            writer.add_scalar("Policy/mean_std", float(alg.actor.output_std.detach().mean()), it)
            if mean_reward is not None:
                writer.add_scalar("Train/mean_reward", mean_reward, it)
                writer.add_scalar("Train/mean_episode_length", mean_length, it)
        done = it + 1
        if not dist.is_main:
            continue
        if done % save_interval == 0 or done == iterations:
            if not _finite_parameters(alg):
                raise _diverged(name, done, "non-finite network parameters", out_dir / "checkpoint.pt", saved)
            save_checkpoint(out_dir / "checkpoint.pt", alg, done, env,
                            {"stage_wall_s": resumed_wall_s + time.time() - stage_start})
            keep_history(out_dir, done, keep_checkpoints)
            saved = done
        if warm_start is None:
            warm_start = time.time()
        if done % log_interval == 0 or done == iterations or it == start_iteration:
            warm = done - start_iteration - 1  # iterations timed after the first
            eta = (time.time() - warm_start) / warm * (iterations - done) if warm > 0 else math.nan
            extra = f" | w {stats['Prior/weight']:.3f}" if "Prior/weight" in stats else ""
            if "Imitation/joint_rmse" in stats:
                extra += f" | q rmse {stats['Imitation/joint_rmse']:.3f}"
            if mean_reward is not None:  # rolling over the last EPISODE_WINDOW episodes
                shown = f"reward {mean_reward:.3f} | ep len {mean_length:.0f}"
            else:  # no episode has ended yet: there is no episode figure to show
                shown = "reward - | ep len -"
            print(f"[{name}] it {done}/{iterations} | {fps / 1e3:.1f}k steps/s | {shown}{extra} "
                  f"| ETA {_format_eta(eta)}", flush=True)
    digests = dist.gather_objects(state_digest(alg._raw_actor.state_dict(), alg._raw_critic.state_dict()))
    if len(set(digests)) > 1 and dist.is_main:
        log.warning("[%s] the ranks ended with different networks: %s", name, digests)
    final_reward, final_length = episodes.means()
    return StageResult(
        iterations=iterations,
        wall_s=resumed_wall_s + time.time() - stage_start,
        fps=fps_sum / max(fps_count, 1),
        mean_reward=final_reward,
        mean_episode_length=final_length,
        last_stats=stats,
        param_digests=digests,
        params_in_sync=len(set(digests)) == 1,
        resumed_wall_s=resumed_wall_s,
    )
