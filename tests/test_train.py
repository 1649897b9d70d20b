"""``python -m decap_diff.train`` as a user runs it: subprocesses with tiny budgets on CPU.

One finished ``stage=all`` run is shared by the artifact tests (module fixture); resume and config errors run
their own processes.
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

REPO = Path(__file__).resolve().parents[1]
TINY = ["sim.device=cpu", "sim.world_count=2", "train.ppo.num_steps_per_env=4"]
TIMEOUT_S = 300


def _env() -> dict:
    # Unbuffered, so a killed run's log is complete up to the kill; Hydra's short error messages (no traceback).
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    env.pop("HYDRA_FULL_ERROR", None)
    return env


def _command(run_dir: Path, *overrides: str) -> list[str]:
    return [sys.executable, "-m", "decap_diff.train", *TINY, *overrides, f"hydra.run.dir={run_dir}"]


def _train(run_dir: Path, *overrides: str) -> subprocess.CompletedProcess:
    return subprocess.run(_command(run_dir, *overrides), cwd=REPO, env=_env(), capture_output=True, text=True,
                          timeout=TIMEOUT_S)


def _log(result) -> str:
    return (f"exit {result.returncode}\n--- stdout (tail)\n{result.stdout[-4000:]}\n"
            f"--- stderr (tail)\n{result.stderr[-4000:]}")


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory) -> Path:
    """One whole pipeline: 2 worlds, 2 PPO iterations per stage, 10 collection steps, 5 evaluation steps."""
    folder = tmp_path_factory.mktemp("train") / "run"
    result = _train(folder, "stage=all", "train.iterations=2", "train.collect.steps=10", "train.eval_steps=5",
                    "train.eval_at=[1]")
    assert result.returncode == 0, _log(result)
    return folder


@pytest.fixture(scope="module")
def summary(run_dir) -> dict:
    return json.loads((run_dir / "summary.json").read_text())


def test_run_directory_holds_every_artifact(run_dir):
    for name in ("policy.pt", "policy_torque.onnx", "policy_position.onnx", "imitation.npz", "summary.json",
                 "config.yaml", "position/checkpoint.pt", "torque/checkpoint.pt"):
        assert (run_dir / name).is_file(), name
    assert list((run_dir / "tb" / "torque").glob("events.out.tfevents.*"))


def test_summary_has_the_documented_keys(summary, run_dir):
    assert summary["device"] == "cpu"
    assert summary["world_count"] == 2
    assert re.fullmatch(r"[0-9a-f]{40}(\+dirty)?|unknown", summary["git_commit"])
    assert Path(summary["policy"]) == run_dir / "policy.pt"
    assert Path(summary["imitation"]) == run_dir / "imitation.npz"
    for stage in ("position", "torque"):
        record = summary["stages"][stage]
        for key in ("wall_s", "iterations", "fps", "mean_reward", "mean_episode_length"):
            assert key in record, (stage, key)
        assert record["iterations"] == 2
        assert record["wall_s"] > 0 and record["fps"] > 0
    torque = summary["stages"]["torque"]
    assert 0.0 <= torque["imitation_joint_rmse"] < 1.0
    # exponential schedule, 2 iterations x 4 steps = 8 policy steps: w = 0.99^(8/100)
    assert torque["final_prior_weight"] == pytest.approx(0.99 ** (8 / 100), rel=1e-6)
    assert summary["stages"]["collect"]["steps"] == 10
    # train.eval_at=[1]: the prior-free evaluation after the first torque iteration too, as after the last
    for evaluation in (torque["eval_without_prior_at"]["1"], torque["eval_without_prior"]):
        assert (evaluation["worlds"], evaluation["steps"]) == (2, 5)
        assert evaluation["falls_per_world"] in (0.0, 0.5, 1.0, 1.5, 2.0, 2.5)  # falls of 2 worlds in 5 steps
    assert json.loads((run_dir / "torque" / "eval_at.json").read_text()) == torque["eval_without_prior_at"]
    from decap_diff.quality import CARD_KEYS

    assert set(summary["quality"]) == {"position", "torque"}, summary["quality"]  # both cards, no "error"
    for card in summary["quality"].values():
        assert set(CARD_KEYS) <= set(card) and card["worlds"] == 2
        assert 0.0 <= card["falls_per_world"] <= 1.0


def test_config_yaml_is_the_resolved_config(run_dir):
    from omegaconf import OmegaConf

    cfg = OmegaConf.load(run_dir / "config.yaml")
    assert cfg.stage == "all" and cfg.train.iterations == 2 and cfg.sim.world_count == 2
    assert cfg.env.robot == "go1" and cfg.train.ppo.num_steps_per_env == 4


def test_tensorboard_logs_rewards_prior_and_fps(run_dir):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    runs = {}
    for stage in ("position", "torque"):  # one TensorBoard run per stage, rsl_rl's tag names
        runs[stage] = EventAccumulator(str(run_dir / "tb" / stage))
        runs[stage].Reload()
    expected = {
        "position": ("Episode_Reward/track_lin_vel_xy_exp", "Perf/total_fps", "Episode_Termination/time_out",
                     "Metrics/error_vel_xy"),
        "torque": ("Episode_Reward/imitation_joint_pos_exp", "Prior/weight", "Prior/share_of_torque",
                   "Perf/total_fps", "Policy/mean_std", "Loss/learning_rate", "Perf/collection_time",
                   "Perf/learning_time", "Metrics/error_vel_yaw", "Episode_Termination/contact",
                   "Eval/falls_per_world"),
    }
    for stage, tags in expected.items():
        present = set(runs[stage].Tags()["scalars"])
        for tag in tags:
            assert tag in present, (stage, tag)
    assert len(runs["torque"].Scalars("Prior/weight")) == 2  # every iteration


def test_imitation_data_loads(run_dir, go1_spec):
    from decap_diff.imitation import load_imitation

    data = load_imitation(run_dir / "imitation.npz", "go1", go1_spec.joint_names, list(go1_spec.feet))
    assert data.length == 10
    assert data.q_ref.shape[1:] == (10, 12)
    assert data.trajectory_count + data.meta["fell"] == 45  # the default 5 x 3 x 3 command grid


def test_bundle_loads_with_both_networks(run_dir, go1_spec):
    from decap_diff.policies.bundle import load_bundle

    bundle = load_bundle(run_dir / "policy.pt", robot="go1")
    assert bundle.robot == "go1"
    assert bundle.joint_names == go1_spec.joint_names
    assert set(bundle.networks) == {"position", "torque"}
    assert bundle.obs_dim == 42
    assert bundle.prior is not None and bundle.prior.schedule == "exponential"


def _mlp_by_hand(state_dict: dict, obs: torch.Tensor) -> torch.Tensor:
    """The checkpoint's actor MLP applied layer by layer: Linear, ELU, ..., Linear."""
    layers = sorted({int(k.split(".")[1]) for k in state_dict if k.startswith("mlp.")})
    x = obs
    for i, index in enumerate(layers):
        x = x @ state_dict[f"mlp.{index}.weight"].T + state_dict[f"mlp.{index}.bias"]
        if i < len(layers) - 1:
            x = torch.nn.functional.elu(x)
    return x


@pytest.mark.parametrize("network", ["torque", "position"])
def test_bundle_actor_reproduces_training_actor_and_onnx(run_dir, network):
    import onnxruntime

    from decap_diff.policies.bundle import load_bundle
    from decap_diff.policies.ppo import load_checkpoint

    obs = torch.randn(5, 42, generator=torch.Generator().manual_seed(0))
    actor = load_bundle(run_dir / "policy.pt").actor(network)
    with torch.no_grad():
        bundle_out = actor(obs)
    checkpoint = load_checkpoint(run_dir / network / "checkpoint.pt")
    assert checkpoint["iteration"] == 2
    torch.testing.assert_close(bundle_out, _mlp_by_hand(checkpoint["actor_state_dict"], obs), rtol=1e-5, atol=1e-5)
    session = onnxruntime.InferenceSession(str(run_dir / f"policy_{network}.onnx"))
    (onnx_out,) = session.run(None, {session.get_inputs()[0].name: obs.numpy()})
    np.testing.assert_allclose(onnx_out, bundle_out.numpy(), rtol=1e-4, atol=1e-5)


def test_learned_prior_gains_train_resume_and_export(run_dir, tmp_path, go1_spec):
    # prior=learnable with train.learnable.gains: every iteration's update moves the gains; the checkpoint keeps
    # them, a resume carries on from them, and the bundle records the learned gains, not the robot's.
    from decap_diff.policies.bundle import load_bundle
    from decap_diff.policies.ppo import load_checkpoint

    folder = tmp_path / "gains"
    stage = ["stage=torque", f"position_policy={run_dir / 'position' / 'checkpoint.pt'}",
             f"imitation={run_dir / 'imitation.npz'}", "prior=learnable", "train.learnable.gains=true",
             "train.learnable.interval=1", "train.learnable.worlds=2", "train.learnable.horizon_s=0.04",
             "train.eval_steps=0", "train.quality=false", "train.save_interval=1", "train.exports=[]"]
    result = _train(folder, *stage, "train.iterations=1")
    assert result.returncode == 0, _log(result)
    first = load_checkpoint(folder / "torque" / "checkpoint.pt")["prior_gains"]
    assert first["update_count"] == 1 and float(first["theta"].abs().max()) > 0
    result = _train(folder, *stage, "train.iterations=2", "resume=true")
    assert result.returncode == 0, _log(result)
    assert "[torque] resuming from iteration 1" in result.stdout, _log(result)
    state = load_checkpoint(folder / "torque" / "checkpoint.pt")["prior_gains"]
    assert state["update_count"] == 2 and not torch.equal(state["theta"], first["theta"])
    from decap_diff.priors.gains import LearnableGains

    gains = LearnableGains(go1_spec.per_joint(go1_spec.prior_kp), go1_spec.per_joint(go1_spec.prior_kd),
                           [0, 1, 2] * 4)
    gains.load_state_dict(state)
    prior = load_bundle(folder / "policy.pt").prior
    kp, kd = gains.gains()
    np.testing.assert_allclose(prior.kp, kp.numpy(), rtol=1e-12)
    np.testing.assert_allclose(prior.kd, kd.numpy(), rtol=1e-12)
    assert not np.allclose(prior.kp, go1_spec.per_joint(go1_spec.prior_kp))
    assert not list(folder.glob("policy_*"))  # train.exports=[]: the bundle alone


def test_a_position_only_run_ends_with_its_policys_quality_card(tmp_path):
    """stage=position writes the position network alone as position/policy.pt (no prior) and its quality card, the
    figures a position-stage A/B compares, without a torque stage; resumed without its card (a kill while the card
    was made), it makes the card from the checkpoint."""
    from decap_diff.policies.bundle import load_bundle

    folder = tmp_path / "run"
    summary_path = folder / "summary.json"
    for resume in (False, True):
        result = _train(folder, "stage=position", "train.iterations=2", "train.exports=[]", f"resume={resume}")
        assert result.returncode == 0, _log(result)
        assert ("[position] already finished; skipping" in result.stdout) == resume
        bundle = load_bundle(folder / "position" / "policy.pt", robot="go1")
        assert set(bundle.networks) == {"position"} and bundle.prior is None
        summary = json.loads(summary_path.read_text())
        assert set(summary["quality"]) == {"position"}, summary["quality"]
        card = summary["quality"]["position"]
        assert card["worlds"] == 2 and "lowest_foot_clearance_m" in card
        assert "quality position: base" in result.stdout and not (folder / "policy.pt").exists()
        (folder / "position" / "policy.pt").unlink()
        summary_path.write_text(json.dumps({k: v for k, v in summary.items() if k != "quality"}))


# --- resume -----------------------------------------------------------------------------------------------------------


def test_resume_after_a_kill(tmp_path):
    folder = tmp_path / "run"
    checkpoint = folder / "position" / "checkpoint.pt"
    iterations = ["stage=position", "train.iterations=8", "train.save_interval=2", "train.log_interval=1",
                  "train.quality=false", "train.exports=[]"]
    with open(tmp_path / "first.log", "w") as log:
        proc = subprocess.Popen(_command(folder, *iterations), cwd=REPO, env=_env(), stdout=log,
                                stderr=subprocess.STDOUT)
        try:
            deadline = time.time() + TIMEOUT_S
            while not checkpoint.exists() and proc.poll() is None and time.time() < deadline:
                time.sleep(0.02)
            os.kill(proc.pid, signal.SIGKILL)  # no chance to clean up: the run must be resumable from disk
        finally:
            proc.wait(timeout=60)
    first = (tmp_path / "first.log").read_text()
    assert proc.returncode == -signal.SIGKILL, f"the run ended before it could be killed:\n{first[-3000:]}"
    assert checkpoint.exists(), first[-3000:]
    assert not (folder / "position" / "result.json").exists()

    result = _train(folder, *iterations, "resume=true")
    assert result.returncode == 0, _log(result)
    resumed = re.search(r"\[position\] resuming from iteration (\d+)", result.stdout)
    assert resumed, _log(result)
    assert int(resumed.group(1)) >= 2 and int(resumed.group(1)) % 2 == 0
    assert "[position] it 8/8" in result.stdout
    assert f"[position] it {int(resumed.group(1)) + 1}/8" in result.stdout  # carried on, did not restart
    assert "[position] it 1/8" not in result.stdout
    summary = json.loads((folder / "summary.json").read_text())
    assert summary["stages"]["position"]["iterations"] == 8
    from decap_diff.policies.ppo import load_checkpoint

    assert load_checkpoint(checkpoint)["iteration"] == 8


# --- config errors ----------------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("override", "messages"),
    [
        ("robot=go7", ["Could not find 'robot/go7'", "Available options in 'robot'", "go1_decap"]),
        ("train.iteratons=2", ["Could not override 'train.iteratons'", "Key 'iteratons' not in 'TrainCfg'"]),
        ("stage=bogus", ["stage='bogus': valid: position, collect, torque, all"]),
        # checked before any env is built: today's -0.005 trained 1-step episodes and exited 0
        ("sim.dt=-0.005", ["invalid configuration", "sim.dt=-0.005: must be > 0"]),
        ("train.learnable.gains=true", ["train.learnable.gains=True", "needs prior=learnable (not exponential)"]),
        # a mistyped run dir or a run that never started: stop, do not start from iteration 1
        ("resume=true", ["error: resume=true, but", "holds no run (no config.yaml)"]),
        # a torque stage in a fresh run dir has no imitation data of its own
        ("stage=torque", ["error: stage=torque needs imitation data", "pass imitation=FILE"]),
        ("sim.device=gpu", ["error: device 'gpu': expected cpu, cuda or cuda:N"]),
    ],
)
def test_config_errors_name_the_bad_option(tmp_path, override, messages):
    result = _train(tmp_path / "run", override)
    assert result.returncode != 0, _log(result)
    output = result.stdout + result.stderr
    assert "Traceback" not in output, _log(result)  # one line naming the problem, from Hydra or from the run
    for message in messages:
        assert message in output, _log(result)
    assert not (tmp_path / "run" / "summary.json").exists()
    assert not list((tmp_path / "run").glob("*/checkpoint.pt"))


def test_an_untrained_export_says_so_loudly(tmp_path):
    folder = tmp_path / "run"
    result = _train(folder, "stage=all", "train.iterations=0", "train.collect.steps=5", "train.eval_steps=0",
                    "train.quality=false", "train.exports=[]")
    assert result.returncode == 0, _log(result)
    assert "WARNING: train.iterations=0" in result.stdout and "UNTRAINED" in result.stdout, _log(result)
    assert json.loads((folder / "summary.json").read_text())["untrained"] is True


def test_wandb_logger_mirrors_the_tensorboard_tags_offline(tmp_path):
    pytest.importorskip("wandb")  # the dev extra installs it
    folder = tmp_path / "run"
    result = _train(folder, "stage=position", "train.iterations=2", "train.quality=false", "train.exports=[]",
                    "train.logger=wandb")
    assert result.returncode == 0, _log(result)
    run_id = (folder / "wandb_id").read_text().strip()
    records = list((folder / "wandb").glob(f"offline-run-*-{run_id}/run-{run_id}.wandb"))
    assert len(records) == 1, list((folder / "wandb").glob("*"))
    data = records[0].read_bytes()
    for tag in (b"position/Perf/total_fps", b"position/Loss/learning_rate",
                b"position/Episode_Reward/track_lin_vel_xy_exp"):
        assert tag in data, tag
    assert b"go1" in data  # the run's config travels with it
