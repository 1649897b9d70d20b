"""Evaluation command schedules (decap_diff.commands) and the Drake sweep's constant-command option."""

from __future__ import annotations

import pytest

from decap_diff.commands import command_at, constant_schedule, parse_constant_command


def test_constant_command_is_held_for_the_whole_rollout():
    schedule = constant_schedule(10.0, (0.4, 0.0, -0.1))
    assert len(schedule) == 1 and schedule[0].start == 0.0 and schedule[0].end == 10.0
    for t in (0.0, 4.99, 9.99, 12.0):  # past the end the last command holds
        assert tuple(command_at(schedule, t)) == (0.4, 0.0, -0.1)


@pytest.mark.parametrize("text, expected", [("constant:0.4,0,0", (0.4, 0.0, 0.0)),
                                            ("constant:-0.2,0.1,0.5", (-0.2, 0.1, 0.5))])
def test_constant_command_parses(text, expected):
    assert parse_constant_command(text) == expected


@pytest.mark.parametrize("text", ["0.4,0,0", "constant:0.4,0", "constant:a,b,c", "constant:nan,0,0"])
def test_bad_constant_command_names_the_form(text):
    with pytest.raises(ValueError, match="constant:VX,VY,WZ"):
        parse_constant_command(text)


def test_terrain_covers_a_constant_command_walk():
    # 0.4 m/s for 10 s walks 4 m from the centre: side 2 x (1 + 4) = 10 m (whole 0.1 m cells, even count); the
    # seeded schedule spends a quarter of the time at full forward speed: 2 x (1 + 0.25 x 0.5 x 10) = 4.5 -> 4.6 m.
    rollout = pytest.importorskip("verify.rollout")
    assert rollout.RolloutCfg(constant_command=(0.4, 0.0, 0.0)).terrain_side() == pytest.approx(10.0)
    assert rollout.RolloutCfg().terrain_side() == pytest.approx(4.6)
