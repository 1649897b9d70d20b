"""The rolling episode means of the PPO stage logs (decap_diff.policies.ppo.EpisodeWindow), worked out by hand."""

from __future__ import annotations

import pytest

from decap_diff.policies.ppo import EpisodeWindow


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
