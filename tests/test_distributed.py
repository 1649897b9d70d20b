"""Data-parallel training on CPU over gloo: two ranks, as ``torchrun --nproc_per_node=2`` starts them.

The PPO wiring (broadcast at build, averaged gradients, one learning rate, reduced statistics) is checked in two
ranks with a dummy environment, the whole pipeline in two ranks of ``decap_diff.train`` (default run directory,
then a resume), which must leave one set of files, written by rank 0; both launched by ``torch.distributed.run``.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

REPO = Path(__file__).resolve().parents[1]
# rank 0 alone writes the exports: two kinds show it (ONNX's first export in a process costs about 9 s here)
TINY = ["sim.device=cpu", "sim.world_count=2", "train.ppo.num_steps_per_env=4", "train.collect.steps=10",
        "train.eval_steps=5", "train.quality=false", "train.exports=[torchscript,program]"]
TIMEOUT_S = 300
WORLD_SIZE = 2


# --- PPO across two spawned ranks (no Newton) ----------------------------------------------------------------------


class _DummyEnv:
    """rsl-rl's view of an environment: random observations from a per-rank generator, reward -|a|²."""

    num_envs, num_actions, obs_dim = 8, 2, 3
    torch_device = torch.device("cpu")

    def __init__(self, seed: int) -> None:
        self.generator = torch.Generator().manual_seed(seed)
        self._draw()

    def _draw(self) -> None:
        self.obs = torch.randn(self.num_envs, self.obs_dim, generator=self.generator)

    def get_observations(self):
        from tensordict import TensorDict

        return TensorDict({"policy": self.obs, "critic": self.obs}, batch_size=[self.num_envs])

    def step(self, actions: torch.Tensor):
        self._draw()
        rewards = -(actions**2).sum(dim=1) + 0.1 * torch.randn(self.num_envs, generator=self.generator)
        return self.get_observations(), rewards, torch.zeros(self.num_envs, dtype=torch.bool), {}


def _train_dummy(alg, env, iterations: int = 2) -> None:
    from decap_diff.policies.ppo import collect_rollout

    obs = env.get_observations()
    alg.train_mode()
    for _ in range(iterations):
        obs = collect_rollout(env, alg, obs)
        alg.update()


def _ppo_worker(out_dir: str) -> None:
    """One rank of the PPO check (this file run as a script under ``torch.distributed.run``)."""
    rank = int(os.environ["RANK"])
    torch.set_num_threads(1)
    from decap_diff import distributed
    from decap_diff.conf.schema import PPOCfg
    from decap_diff.policies.ppo import build_ppo

    dist = distributed.init()
    try:
        # A tiny desired KL makes the adaptive rate fall at every minibatch: it must fall identically everywhere.
        cfg = PPOCfg(num_steps_per_env=4, num_learning_epochs=2, num_mini_batches=2, desired_kl=1e-6,
                     actor_hidden_dims=[16], critic_hidden_dims=[16], tf32=False)
        out = {}
        for name, placement in (("synced", dist), ("alone", distributed.SINGLE)):
            env = _DummyEnv(seed=100 + rank)
            alg = build_ppo(env, cfg, seed=rank, dist=placement)  # seeds differ per rank, as in train.py
            out[f"{name}_initial"] = distributed.state_digest(alg.actor.state_dict())
            _train_dummy(alg, env)
            out[f"{name}_final"] = distributed.state_digest(alg.actor.state_dict(), alg.critic.state_dict())
            out[f"{name}_lr"] = alg.learning_rate
        # Per-rank statistics as LeggedEnv.pop_episode_stats reports them.
        stats = [
            {"Episode_Reward/track": 1.0, "Episode/length": 10.0, "Episode/finished": 1.0,
             "Prior/share_of_torque": 0.2, "Sim/nonfinite_resets": 1.0, "Imitation/joint_rmse": 3.0},
            {"Episode_Reward/track": 4.0, "Episode/length": 20.0, "Episode/finished": 3.0,
             "Prior/share_of_torque": 0.4, "Sim/nonfinite_resets": 0.0, "Imitation/joint_rmse": 4.0},
        ][rank]
        out["stats"] = dist.reduce_stats(stats)
        out["device"] = dist.device("cpu")
        Path(out_dir, f"rank{rank}.json").write_text(json.dumps(out))
    finally:
        distributed.shutdown()


@pytest.fixture(scope="module")
def ranks(tmp_path_factory) -> list[dict]:
    # Launched as torchrun launches (fresh processes, one OpenMP thread), not forked or spawned from the pytest
    # process: spawned from a pytest process that had built Newton envs, both ranks sometimes aborted at start.
    out = tmp_path_factory.mktemp("ppo_ranks")
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", f"--nproc_per_node={WORLD_SIZE}",
           __file__, str(out)]
    result = subprocess.run(cmd, cwd=REPO, env=dict(os.environ, OMP_NUM_THREADS="1"), capture_output=True,
                            text=True, timeout=TIMEOUT_S)
    assert result.returncode == 0, _log(result)
    return [json.loads((out / f"rank{r}.json").read_text()) for r in range(WORLD_SIZE)]


def test_networks_start_and_stay_identical_across_ranks(ranks):
    first, second = ranks
    assert first["synced_initial"] == second["synced_initial"]  # broadcast from rank 0 at build
    assert first["synced_final"] == second["synced_final"]  # same averaged gradients, same steps
    # The control: the same seeds without the multi-GPU config start and end apart.
    assert first["alone_initial"] != second["alone_initial"]
    assert first["alone_final"] != second["alone_final"]


def test_adaptive_learning_rate_is_the_same_on_every_rank(ranks):
    first, second = ranks
    assert first["synced_lr"] == second["synced_lr"] < 1e-3  # it did adapt (fell from the initial 1e-3)


def test_episode_statistics_are_the_jobs(ranks):
    # Episode means weighted by episodes finished: (1·1 + 4·3) / 4 and (10·1 + 20·3) / 4; counts add up;
    # RMS errors combine as sqrt((3² + 4²) / 2); other diagnostics are the mean over ranks.
    expected = {"Episode_Reward/track": 3.25, "Episode/length": 17.5, "Episode/finished": 4.0,
                "Prior/share_of_torque": 0.3, "Sim/nonfinite_resets": 1.0, "Imitation/joint_rmse": 12.5**0.5}
    for rank in ranks:
        assert rank["stats"] == pytest.approx(expected)
        assert rank["device"] == "cpu"


def test_single_process_placement_is_a_no_op(monkeypatch):
    from decap_diff import distributed

    monkeypatch.delenv("WORLD_SIZE", raising=False)
    info = distributed.init()
    assert info == distributed.SINGLE and not torch.distributed.is_initialized()
    assert info.multi_gpu_cfg() is None and info.is_main
    stats = {"Episode/finished": 2.0}
    assert info.reduce_stats(stats) is stats and info.gather_objects(1) == [1] and info.broadcast_object(2) == 2
    assert distributed.hydra_overrides(info, ["robot=go1"]) == []


def test_placement_from_torchrun_variables(monkeypatch):
    from decap_diff import distributed

    monkeypatch.setenv("WORLD_SIZE", "2")
    monkeypatch.setenv("RANK", "1")
    monkeypatch.setenv("LOCAL_RANK", "1")
    info = distributed.from_env()
    assert info.multi_gpu_cfg() == {"global_rank": 1, "local_rank": 1, "world_size": 2} and not info.is_main
    assert info.device("cpu") == "cpu"
    with pytest.raises(ValueError, match="own GPU"):
        info.device("cuda:0")
    monkeypatch.setenv("RANK", "2")
    with pytest.raises(ValueError, match="WORLD_SIZE"):
        distributed.from_env()


# --- the pipeline under torch.distributed.run ----------------------------------------------------------------------


def _launch(cwd: Path, *overrides: str) -> subprocess.CompletedProcess:
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", f"--nproc_per_node={WORLD_SIZE}",
           "-m", "decap_diff.train", *TINY, *overrides]
    env = dict(os.environ, PYTHONUNBUFFERED="1", OMP_NUM_THREADS="1")
    env.pop("HYDRA_FULL_ERROR", None)
    return subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=TIMEOUT_S)


def _log(result) -> str:
    return (f"exit {result.returncode}\n--- stdout (tail)\n{result.stdout[-4000:]}\n"
            f"--- stderr (tail)\n{result.stderr[-4000:]}")


def _files(folder: Path) -> list[str]:
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*") if p.is_file())


def _checkpoint_digest(path: Path) -> str:
    from decap_diff.distributed import state_digest
    from decap_diff.policies.ppo import load_checkpoint

    state = load_checkpoint(path)
    return state_digest(state["actor_state_dict"], state["critic_state_dict"])


@pytest.fixture(scope="module")
def first_launch(tmp_path_factory) -> dict:
    """``stage=all``, 2 iterations per stage, Hydra's default run directory (under the launch's cwd)."""
    cwd = tmp_path_factory.mktemp("torchrun")
    result = _launch(cwd, "train.iterations=2")
    assert result.returncode == 0, _log(result)
    run_dirs = [p for p in (cwd / "runs" / "go1").iterdir()]
    assert len(run_dirs) == 1, run_dirs  # both ranks took rank 0's time stamp
    run_dir = run_dirs[0]
    return {"result": result, "run_dir": run_dir, "files": _files(run_dir),
            "summary": json.loads((run_dir / "summary.json").read_text()),
            "checkpoints": {s: _checkpoint_digest(run_dir / s / "checkpoint.pt") for s in ("position", "torque")}}


@pytest.fixture(scope="module")
def resumed_launch(first_launch) -> dict:
    """The same run resumed with one more iteration: position is done, collect skipped, torque goes 2 -> 3."""
    run_dir = first_launch["run_dir"]
    result = _launch(run_dir.parent, "train.iterations=3", "resume=true", "train.eval_steps=0",
                     f"hydra.run.dir={run_dir}")
    assert result.returncode == 0, _log(result)
    return {"result": result, "files": _files(run_dir), "summary": json.loads((run_dir / "summary.json").read_text()),
            "checkpoint": _checkpoint_digest(run_dir / "torque" / "checkpoint.pt")}


def test_only_rank_0_writes_the_run_directory(first_launch):
    files = first_launch["files"]
    for stage in ("position", "torque"):  # one TensorBoard file per stage, rank 0's
        assert len([f for f in files if f.startswith(f"tb/{stage}/events.out.tfevents.")]) == 1, files
    exports = [f"policy_{net}{suffix}" for net in ("position", "torque") for suffix in (".jit.pt", ".pt2")]
    assert [f for f in files if not f.startswith("tb/")] == sorted([
        ".hydra/config.yaml", ".hydra/hydra.yaml", ".hydra/overrides.yaml", ".lock", "config.yaml", "imitation.npz",
        "policy.pt", *exports, "position/checkpoint.pt", "position/model_2.pt", "position/result.json",
        "summary.json", "torque/checkpoint.pt", "torque/model_2.pt", "torque/result.json", "train.log"])
    stdout = first_launch["result"].stdout
    for line in ("[position] it 2/2", "[torque] it 2/2", "[collect] 45 trajectories", "[eval] prior removed"):
        assert stdout.count(line) == 1, line  # progress from rank 0 only; rank 0 alone collects and evaluates


def test_ranks_end_every_stage_with_the_checkpointed_networks(first_launch):
    summary = first_launch["summary"]
    for stage in ("position", "torque"):
        record = summary["stages"][stage]
        assert record["params_in_sync"] is True
        assert record["param_digests"] == [first_launch["checkpoints"][stage]] * WORLD_SIZE, stage


def test_summary_records_world_size_and_effective_batch(first_launch):
    summary = first_launch["summary"]
    assert summary["world_size"] == WORLD_SIZE
    assert summary["world_count"] == 2  # per rank
    assert summary["effective_batch"] == 2 * 4 * WORLD_SIZE  # worlds x steps per env x ranks, per iteration
    assert summary["stages"]["torque"]["iterations"] == 2


def test_resume_loads_the_same_checkpoint_on_every_rank(first_launch, resumed_launch):
    stdout = resumed_launch["result"].stdout
    assert stdout.count("[torque] resuming from iteration 2") == 1, stdout[-2000:]
    assert "[position] already finished" in stdout and "[collect] imitation.npz exists" in stdout
    record = resumed_launch["summary"]["stages"]["torque"]
    assert record["iterations"] == 3 and record["params_in_sync"] is True
    assert record["param_digests"] == [resumed_launch["checkpoint"]] * WORLD_SIZE
    assert resumed_launch["checkpoint"] != first_launch["checkpoints"]["torque"]  # it did train on
    # One more TensorBoard file (rank 0's second process) and the new checkpoint's history entry, nothing else new.
    new = sorted(set(resumed_launch["files"]) - set(first_launch["files"]))
    assert len(new) == 2 and new[0].startswith("tb/torque/events.out.tfevents.") and new[1] == "torque/model_3.pt", new


if __name__ == "__main__":  # a rank of the ``ranks`` fixture
    sys.path.insert(0, str(REPO))
    _ppo_worker(sys.argv[1])
