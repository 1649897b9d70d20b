"""The rolling episode means of the PPO stage logs (decap_diff.policies.ppo.EpisodeWindow), worked out by hand."""

from __future__ import annotations

import pytest

from decap_diff.atomic import atomic_write
from decap_diff.policies.ppo import EpisodeWindow, keep_history


def test_no_episode_no_mean():
    window = EpisodeWindow(100)
    window.add(5.0, 10.0, 0)  # an iteration in which nothing ended adds nothing
    assert window.means() == (None, None)


def test_means_weigh_iterations_by_their_episodes():
    # 10 episodes of mean reward 1 (length 100), then 30 of mean reward 3 (length 200):
    # reward (10 x 1 + 30 x 3) / 40 = 2.5, length (10 x 100 + 30 x 200) / 40 = 175.
    window = EpisodeWindow(100)
    window.add(1.0, 100.0, 10)
    window.add(3.0, 200.0, 30)
    assert window.means() == pytest.approx((2.5, 175.0))


def test_only_the_last_window_of_episodes_counts():
    # A time-out of 4096 worlds (mean 110) followed by 2 early falls (mean 5): the last 100 episodes are the 2 falls
    # and 98 of the time-outs: (2 x 5 + 98 x 110) / 100 = 107.9, not 5 (what a per-iteration figure shows).
    window = EpisodeWindow(100)
    window.add(-3.0, 30.0, 50)  # older than the last 100 episodes once the time-outs arrive: dropped
    window.add(110.0, 1000.0, 4096)
    window.add(5.0, 40.0, 2)
    reward, length = window.means()
    assert reward == pytest.approx(107.9) and length == pytest.approx((2 * 40 + 98 * 1000) / 100)
    assert len(window._entries) == 2


def test_checkpoint_history_keeps_the_newest(tmp_path):
    """model_<it>.pt are links to each saved checkpoint.pt; the oldest go once more than `keep` exist."""
    for iteration in (10, 20, 30, 40):
        with atomic_write(tmp_path / "checkpoint.pt") as file:  # as save_checkpoint writes: a new file each time
            file.write(str(iteration).encode())
        keep_history(tmp_path, iteration, keep=2)
    names = sorted(p.name for p in tmp_path.glob("model_*.pt"))
    assert names == ["model_30.pt", "model_40.pt"]
    assert (tmp_path / "model_30.pt").read_bytes() == b"30"  # the link kept the content of its own save
    keep_history(tmp_path, 50, keep=0)
    assert not (tmp_path / "model_50.pt").exists()
