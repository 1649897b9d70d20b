"""Rollout outcomes (decap_diff.metrics): ok, fell, collapsed, stalled, policy_nonfinite, on rollouts built by hand."""

from __future__ import annotations

import numpy as np
import pytest

from decap_diff.metrics import OUTCOMES, RolloutSamples, aggregate, rollout_metrics

DT = 0.02  # control period [s]
NOMINAL = 0.28  # Go1's nominal base height [m]


def _rollout(seconds: float, speed: float, command: float, height) -> RolloutSamples:
    """A base moving along x at ``speed`` [m/s] under a forward command ``command`` [m/s], swaying 5 mm sideways at
    each step, with base height ``height(t)`` [m]; 12 joints and 4 feet of zeros."""
    samples = RolloutSamples()
    for k in range(int(round(seconds / DT))):
        t = (k + 1) * DT
        sway = 0.005 * (-1) ** k
        samples.time.append(t)
        samples.rpy.append(np.zeros(3))
        samples.lin_vel.append(np.array([speed, 0.0, 0.0]))
        samples.ang_vel.append(np.zeros(3))
        samples.command.append(np.array([command, 0.0, 0.0]))
        samples.torque.append(np.zeros(12))
        samples.joint_vel.append(np.zeros(12))
        samples.feet.append(np.ones(4))
        samples.height.append(float(height(t)))
        samples.position.append(np.array([speed * t, sway, height(t)]))
    return samples


def _metrics(samples, fall_reason=None):
    return rollout_metrics(samples, np.full(12, 23.7), ["FL", "FR", "RL", "RR"], fall_reason,
                           None if fall_reason is None else (samples.time or [0.0])[-1], 10.0, NOMINAL)


def test_a_walking_rollout_is_ok_and_its_travel_ignores_sway():
    m = _metrics(_rollout(10.0, 0.4, 0.4, lambda t: 0.27))
    assert m["outcome"] == "ok"
    # 0.4 m/s for 10 s: 4 m travelled (the 5 mm sway at every step would add 5 m if it were counted) and commanded
    # 0.4 x (10 - 0.02) s over the sample intervals
    assert m["travel"] == pytest.approx(4.0, abs=0.02)
    assert m["commanded_travel"] == pytest.approx(0.4 * 9.98, rel=1e-6)


def test_standing_stuck_under_a_walking_command_stalls():
    m = _metrics(_rollout(10.0, 0.05, 0.4, lambda t: 0.27))  # 0.5 m of the 4 m asked for: 12.5 % < 25 %
    assert m["outcome"] == "stalled" and not m["fell"]
    assert _metrics(_rollout(10.0, 0.12, 0.4, lambda t: 0.27))["outcome"] == "ok"  # 1.2 m: 30 %


def test_standing_at_a_zero_command_is_not_stalled():
    assert _metrics(_rollout(10.0, 0.0, 0.0, lambda t: 0.27))["outcome"] == "ok"


def test_a_crouch_that_does_not_fall_collapses():
    # 0.17 m, the wrong-joint-order crouch: under 0.65 x 0.28 = 0.182 m for the whole rollout, walking on
    m = _metrics(_rollout(10.0, 0.4, 0.4, lambda t: 0.17))
    assert m["outcome"] == "collapsed" and m["collapsed_s"] == pytest.approx(10.0)
    # a dip of 0.3 s under the height is not a collapse
    dip = _metrics(_rollout(10.0, 0.4, 0.4, lambda t: 0.15 if 2.0 < t < 2.31 else 0.27))
    assert dip["outcome"] == "ok" and dip["collapsed_s"] == pytest.approx(0.3, abs=DT / 2)


def test_falls_take_precedence_and_nonfinite_is_its_own_outcome():
    crouched = _rollout(3.0, 0.0, 0.4, lambda t: 0.1)
    assert _metrics(crouched, "contact:trunk")["outcome"] == "fell"
    assert _metrics(crouched, "policy_nonfinite")["outcome"] == "policy_nonfinite"
    assert _metrics(RolloutSamples(), "policy_nonfinite")["outcome"] == "policy_nonfinite"  # no sample at all


def test_aggregates_count_outcomes():
    records = [{"controller": "torque", "level": 1, "metrics": _metrics(_rollout(5.0, v, 0.4, lambda t: 0.27))}
               for v in (0.4, 0.4, 0.01)]
    (row,) = aggregate(records)
    assert row["outcomes"] == {**dict.fromkeys(OUTCOMES, 0), "ok": 2, "stalled": 1}
