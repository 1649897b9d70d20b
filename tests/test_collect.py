"""Imitation-data collection (``decap_diff.train.collect``) in process, with a stand-in position policy."""

from __future__ import annotations

import torch


def test_collection_as_long_as_an_episode_records_no_reset(tmp_path):
    # On the GPU the collection is one episode long (1000 steps). The time-out reset of the last step used to land
    # in the data: base height 0.340 m (the spawn) against 0.26 one step earlier, q_ref = the default pose. Here an
    # episode of 1 s (50 steps) is collected whole, with a policy that holds the default pose under the PD.
    from decap_diff.conf.schema import Config
    from decap_diff.train import collect, resolve_scale

    cfg = Config()
    cfg.sim.device = "cpu"
    cfg.env.robot = "go1"
    cfg.env.episode_length_s = 1.0
    cfg.train.collect.lin_vel_x, cfg.train.collect.lin_vel_y, cfg.train.collect.ang_vel_z = [0.0], [0.0], [0.0]
    scale = resolve_scale(cfg)
    assert scale.collect_steps == 50  # one whole episode

    data = collect(cfg, scale, tmp_path, actor=lambda obs: torch.zeros(obs["policy"].shape[0], 12))
    height = data.base_height[0]
    assert data.length == 50 and data.meta["fell"] == 0
    assert abs(height[-1] - height[-2]) < 0.005, height[-5:]
    assert height[-1] < 0.33  # standing under the PD, not re-spawned at 0.34 m
    assert abs(data.q_ref[0, -1] - data.q_ref[0, -2]).max() < 0.02


def test_collection_can_switch_commands_within_a_trajectory(tmp_path):
    # 3 forward speeds, a switch every 0.2 s (10 steps), 30 steps: shift = 3 // 3 + 1 = 2, so trajectory 0 follows
    # grid entries 0, 2, 1 (0.0, 0.4, 0.2 m/s) and trajectory 1 entries 1, 0, 2; the recorded per-step command is
    # the one each step was taken under.
    import numpy as np

    from decap_diff.conf.schema import Config
    from decap_diff.train import collect, resolve_scale

    cfg = Config()
    cfg.sim.device = "cpu"
    cfg.env.robot = "go1"
    grid = cfg.train.collect
    grid.lin_vel_x, grid.lin_vel_y, grid.ang_vel_z = [0.0, 0.2, 0.4], [0.0], [0.0]
    cfg.train.collect.steps, cfg.train.collect.switch_s = 30, 0.2
    data = collect(cfg, resolve_scale(cfg), tmp_path, actor=lambda obs: torch.zeros(obs["policy"].shape[0], 12))
    vx = data.cmd_lin_vel[..., 0]
    np.testing.assert_allclose(vx[0], np.repeat([0.0, 0.4, 0.2], 10), atol=1e-6)
    np.testing.assert_allclose(vx[1], np.repeat([0.2, 0.0, 0.4], 10), atol=1e-6)
    assert data.meta["switch_s"] == 0.2 and np.all(data.cmd_ang_vel == 0.0)
