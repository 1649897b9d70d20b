"""Gait quality (``decap_diff.quality``): the gait figures against hand-worked contact sequences, and the quality
card of a tiny bundle on CPU.

The bundle is the play tests' tiny Go1 bundle (two random actors, weights x 0.1; ``test_play._bundle``) with a
training config whose command range the card must read. Under it the position network holds the PD near the
default pose (it stands), the torque network's random torques throw the robot over within a second.
"""

from __future__ import annotations

import logging
import math

import numpy as np
import pytest
from test_play import _bundle, obs_layout  # noqa: F401  (the play tests' tiny bundle and the env's layout)

from decap_diff.quality import CARD_KEYS, foot_figures, format_card, lowest_foot_clearance, quality_card, runs_of

TRAINED_VX = 0.6
"""Largest |v_x| of the tiny bundle's training command range [m/s]."""


def test_gait_figures_by_hand():
    contact = np.array([1, 1, 0, 0, 0, 1, 1, 1, 0, 1], dtype=bool)
    assert runs_of(contact) == [(0, 2, True), (2, 5, False), (5, 8, True), (8, 9, False), (9, 10, True)]
    assert runs_of(np.zeros(0, dtype=bool)) == []
    height = np.array([0.02, 0.02, 0.05, 0.09, 0.04, 0.02, 0.02, 0.02, 0.03, 0.02])
    figures = foot_figures(contact, height, dt=0.1, foot_radius=0.02)
    assert figures["duty_factor"] == pytest.approx(0.6)
    assert figures["stance_s"] == pytest.approx(0.3)  # the one complete stance, steps 5-7
    assert figures["swing_s"] == pytest.approx(0.2)  # swings of 0.3 and 0.1 s
    assert figures["clearance_m"] == pytest.approx(((0.09 - 0.02) + (0.03 - 0.02)) / 2)
    assert figures["touchdowns_per_s"] == pytest.approx(2.0)  # at steps 5 and 9, in 1 s
    always = foot_figures(np.ones(10, dtype=bool), height, dt=0.1, foot_radius=0.02)
    assert always["duty_factor"] == 1.0 and always["touchdowns_per_s"] == 0.0 and np.isnan(always["swing_s"])


def test_lowest_foot_clearance_by_hand():
    nan = float("nan")

    def row(**clearance):
        return {"feet": {foot: {"clearance_m": c} for foot, c in clearance.items()}}

    feet = ("FL", "FR")
    # FL: (0.06 + 0.04) / 2 = 0.05; FR: 0.01 (its second world completed no swing and is skipped) -> 0.01
    rows = [row(FL=0.06, FR=0.01), row(FL=0.04, FR=nan), {"fell": True, "fall_time_s": 1.0}]
    assert lowest_foot_clearance(rows, feet) == pytest.approx(0.01)
    # a foot that completed no swing in any world did not step: 0
    assert lowest_foot_clearance([row(FL=0.06, FR=nan)], feet) == 0.0
    assert lowest_foot_clearance([{"fell": True, "fall_time_s": 0.5}], feet) is None


def test_card_line():
    card = {"base_height_m": 0.2712, "foot_clearance_m": 0.0518, "lowest_foot_clearance_m": 0.0052,
            "duty_factor": 0.614, "vx_mps": 0.389, "cmd_vx_mps": 0.4, "falls_per_world": 0.0}
    assert format_card(card) == ("base 0.27 m, clearance 0.052 m (lowest foot 0.005 m), duty 0.61, "
                                 "vx 0.39/0.40 m/s, falls 0.00/world")
    fallen = {**card, "base_height_m": None, "foot_clearance_m": None, "lowest_foot_clearance_m": None,
              "duty_factor": None, "vx_mps": None, "falls_per_world": 1.0}
    assert format_card(fallen) == ("base - m, clearance - m (lowest foot - m), duty -, vx -/0.40 m/s, "
                                   "falls 1.00/world")
    older = {k: v for k, v in card.items() if k != "lowest_foot_clearance_m"}  # a summary.json of before the figure
    assert format_card(older) == "base 0.27 m, clearance 0.052 m, duty 0.61, vx 0.39/0.40 m/s, falls 0.00/world"


@pytest.fixture(scope="module")
def trained_bundle(obs_layout):  # noqa: F811
    bundle = _bundle(obs_layout)
    bundle.config = {"env": {"commands": {"lin_vel_x": [-TRAINED_VX, TRAINED_VX], "lin_vel_y": [-0.3, 0.3],
                                          "ang_vel_z": [-0.5, 0.5]}}}
    return bundle


@pytest.mark.parametrize("controller", ["position", "torque"])
def test_quality_card_of_a_tiny_bundle(trained_bundle, controller):
    card = quality_card(trained_bundle, controller, device="cpu", settle_s=0.2, measure_s=1.0)
    assert set(CARD_KEYS) <= set(card)
    assert card["worlds"] == 2  # the CPU default
    assert card["cmd_vx_mps"] == pytest.approx(0.8 * TRAINED_VX)
    assert 0.0 <= card["falls_per_world"] <= 1.0
    assert card["falls_per_world"] * card["worlds"] == pytest.approx(round(card["falls_per_world"] * card["worlds"]))
    gait = [card[k] for k in ("base_height_m", "duty_factor", "vx_mps")]
    if card["falls_per_world"] == 1.0:  # every world fell: nothing to measure
        assert gait == [None, None, None] and card["foot_clearance_m"] is None
        assert card["lowest_foot_clearance_m"] is None
    else:
        assert all(v is not None and math.isfinite(v) for v in gait), card
        assert 0.0 <= card["duty_factor"] <= 1.0
        assert card["lowest_foot_clearance_m"] >= 0.0
    if controller == "position":  # the PD near the default pose stands (measured: base 0.27 m, duty 1.0)
        assert card["falls_per_world"] == 0.0 and 0.2 < card["base_height_m"] < 0.35, card


def test_quality_card_refuses_what_it_cannot_measure(trained_bundle):
    from decap_diff.play import PlayError

    torque_only = _bundle(trained_bundle.obs_layout)
    del torque_only.networks["position"]
    with pytest.raises(PlayError, match="need networks"):
        quality_card(torque_only, "position", device="cpu")
    with pytest.raises(ValueError, match="measure_s > 0"):
        quality_card(trained_bundle, "torque", device="cpu", measure_s=0.0)


def test_a_failing_card_is_a_warning_not_a_lost_run(tmp_path, caplog):
    from decap_diff.train import quality_cards

    with caplog.at_level(logging.WARNING, logger="decap_diff.train"):
        cards = quality_cards(tmp_path / "missing.pt", "cpu")
    assert list(cards) == ["error"] and "missing.pt" in cards["error"]
    assert "quality card" in caplog.text
