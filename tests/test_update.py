"""The sync-free PPO update (decap_diff.policies.update) against rsl-rl-lib's own update on the same rollout."""

from __future__ import annotations

import copy

import pytest
import torch

from decap_diff.conf.schema import PPOCfg
from decap_diff.policies.update import LR_MAX, LR_MIN, SyncFreeUpdate, adaptive_learning_rate


@pytest.mark.parametrize(("lr", "kl", "expected"), [
    (1e-3, 0.03, 1e-3 / 1.5),  # KL above 2 x 0.01: the rate falls
    (1e-3, 0.004, 1.5e-3),  # KL under 0.01 / 2: it grows
    (1e-3, 0.01, 1e-3),  # in between: unchanged
    (1e-3, 0.0, 1e-3),  # KL of exactly 0 (a frozen policy) does not grow it
    (1.2e-5, 0.5, LR_MIN),  # floors and ceilings
    (9e-3, 1e-4, LR_MAX),
])
def test_adaptive_rate_matches_rsl_rule(lr, kl, expected):
    got = adaptive_learning_rate(torch.tensor(lr), torch.tensor(kl), desired_kl=0.01)
    assert float(got) == pytest.approx(expected, rel=1e-6)


def _rollout(env, alg) -> None:
    from decap_diff.policies.ppo import collect_rollout

    collect_rollout(env, alg, env.get_observations())


def test_sync_free_update_matches_rsl(position_env):
    from decap_diff.policies.ppo import build_ppo

    cfg = PPOCfg(num_steps_per_env=8, num_mini_batches=2, num_learning_epochs=3)
    plain = build_ppo(position_env, cfg, seed=3)
    _rollout(position_env, plain)
    fast = copy.deepcopy(plain)
    SyncFreeUpdate(fast)
    before = [p.detach().clone() for p in plain.actor.parameters()]
    torch.manual_seed(11)  # both updates draw their minibatch permutation from here
    plain_losses = plain.update()
    torch.manual_seed(11)
    fast_losses = fast.update()
    assert fast.learning_rate == pytest.approx(plain.learning_rate, rel=1e-6)
    assert plain.learning_rate != cfg.learning_rate  # the rule acted, so the comparison covers it
    for key in ("value", "surrogate", "entropy"):
        assert fast_losses[key] == pytest.approx(plain_losses[key], rel=1e-5, abs=1e-6)
    for name, (p, q) in enumerate(zip(plain.actor.parameters(), fast.actor.parameters(), strict=True)):
        assert torch.allclose(p, q, rtol=0, atol=1e-5), f"actor parameter {name}"
    # float32 rounding of Adam with a tensor rate: at most 3e-6 measured, where one step moves a weight ~3e-3
    for p, q in zip(plain.critic.parameters(), fast.critic.parameters(), strict=True):
        assert torch.allclose(p, q, rtol=0, atol=1e-5)
    moved = max(float((p.detach() - b).abs().max()) for p, b in zip(plain.actor.parameters(), before, strict=True))
    assert moved > 1e-3  # the update moved the networks 100x beyond that tolerance


def test_checkpoint_round_trip_keeps_a_plain_rate(position_env, tmp_path):
    """A checkpoint written after a sync-free update loads into rsl-rl-lib's PPO with a float rate, and back."""
    from decap_diff.policies.ppo import build_ppo, load_checkpoint, save_checkpoint

    cfg = PPOCfg(num_steps_per_env=4, num_mini_batches=1, num_learning_epochs=1)
    alg = build_ppo(position_env, cfg, seed=0)
    SyncFreeUpdate(alg)
    _rollout(position_env, alg)
    alg.update()
    save_checkpoint(tmp_path / "c.pt", alg, 1, position_env)
    state = load_checkpoint(tmp_path / "c.pt", position_env.spec)
    assert all(isinstance(g["lr"], float) for g in state["optimizer_state_dict"]["param_groups"])
    plain = build_ppo(position_env, cfg, seed=1)
    plain.load(state, None, strict=True)
    assert plain.learning_rate == pytest.approx(alg.learning_rate)
    again = build_ppo(position_env, cfg, seed=2)
    update = SyncFreeUpdate(again)
    again.load(state, None, strict=True)
    _rollout(position_env, again)
    again.update()  # re-binds the loaded rate to the device tensor
    assert all(g["lr"] is update.lr for g in again.optimizer.param_groups)


def test_a_diverged_update_stops_the_stage_and_keeps_the_last_checkpoint(position_env, tmp_path):
    """A non-finite loss, or parameters an update left non-finite, stop the stage with an error naming the iteration,
    before a checkpoint overwrites the last finite one."""
    from decap_diff.policies.ppo import TrainingDiverged, build_ppo, load_checkpoint, train_stage

    alg = build_ppo(position_env, PPOCfg(num_steps_per_env=2, num_mini_batches=1, num_learning_epochs=1), seed=0)
    update, updates = alg.update, []

    def nan_loss() -> dict:
        losses = update()
        updates.append(losses)
        if len(updates) == 3:
            losses["surrogate"] = float("nan")
        return losses

    alg.update = nan_loss
    with pytest.raises(TrainingDiverged, match=r"\[position\] PPO diverged at iteration 3: non-finite surrogate loss; "
                                               r".*checkpoint.pt still holds iteration 2: resume=true"):
        train_stage(position_env, alg, "position", 6, tmp_path, None, save_interval=2, log_interval=100)
    assert len(updates) == 3 and load_checkpoint(tmp_path / "checkpoint.pt")["iteration"] == 2

    def poisoned() -> dict:  # the losses of the update look fine; the parameters it leaves are not
        losses = update()
        next(alg.actor.parameters()).data[0] = float("nan")
        return losses

    alg.update = poisoned
    with pytest.raises(TrainingDiverged, match="iteration 3: non-finite network parameters; .* holds iteration 2"):
        train_stage(position_env, alg, "position", 6, tmp_path, None, start_iteration=2, save_interval=1,
                    log_interval=100)
    state = load_checkpoint(tmp_path / "checkpoint.pt")
    assert state["iteration"] == 2
    assert all(torch.isfinite(value).all() for value in state["actor_state_dict"].values())
