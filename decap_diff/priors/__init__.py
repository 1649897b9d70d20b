"""DecAP action priors: the PD prior torque and the schedules of its weight w(t).

Depends on torch and the standard library only (never on ``decap_diff.sim``, Warp or Newton): gradients for the
learnable schedule are computed by the trainer and handed over.
"""

from __future__ import annotations

from decap_diff.priors.prior import Prior
from decap_diff.priors.schedules import (
    SCHEDULE_NAMES,
    AdaptiveSchedule,
    ConstantSchedule,
    ExponentialSchedule,
    LearnableSchedule,
    LinearSchedule,
    NoneSchedule,
    Schedule,
    ScheduleCfg,
    make_schedule,
)

__all__ = [
    "SCHEDULE_NAMES",
    "AdaptiveSchedule",
    "ConstantSchedule",
    "ExponentialSchedule",
    "LearnableSchedule",
    "LinearSchedule",
    "NoneSchedule",
    "Prior",
    "Schedule",
    "ScheduleCfg",
    "make_schedule",
]
