"""Shared test setup: one torch thread, quiet Warp, and the Newton environments built once per test session.

Building a ``LeggedEnv`` costs about 4-7 s on CPU (model build, solver setup, cached kernel loads), so every
configuration the tests need is built once here, with 2-3 worlds. Tests that change an environment's state
leave it valid (they step or reset it) and never rely on a pristine one; tests that need fresh, identically
seeded environments build their own.
"""

from __future__ import annotations

import pytest
import torch

# torch's default 2-thread pool contends with Warp's CPU kernels on the 2-core test machine (about 40x slower).
torch.set_num_threads(1)


def _quiet_warp() -> None:
    import warp as wp

    wp.config.log_level = wp.LOG_WARNING  # no "Module ... load" line per kernel module


@pytest.fixture(scope="session")
def go1_spec():
    from decap_diff.robots import get_spec

    return get_spec("go1")


def make_env(action_mode: str = "position", world_count: int = 2, graph: bool = True, seed: int = 0,
             with_reference: bool = False, prior_weight: float = 1.0):
    """A CPU Go1 ``LeggedEnv``; ``with_reference`` adds a standing reference and a constant prior schedule."""
    _quiet_warp()
    from decap_diff.imitation import standing_reference
    from decap_diff.priors import ConstantSchedule
    from decap_diff.robots import get_spec
    from decap_diff.sim.env import EnvCfg, LeggedEnv
    from decap_diff.sim.model import SimCfg

    sim = SimCfg(device="cpu", world_count=world_count, graph=graph)
    reference = schedule = None
    if with_reference:
        reference = standing_reference(get_spec("go1"), steps=50, dt=sim.control_dt, trajectories=2)
        schedule = ConstantSchedule(prior_weight)
    return LeggedEnv(EnvCfg(robot="go1", action_mode=action_mode), sim, reference=reference, schedule=schedule,
                     seed=seed)


@pytest.fixture(scope="session")
def env_factory():
    """:func:`make_env`, for tests that need their own freshly seeded environments."""
    return make_env


@pytest.fixture(scope="session")
def position_env():
    """Go1, position actions, 3 worlds (so a one-world reset leaves two others to compare)."""
    return make_env("position", world_count=3)


@pytest.fixture(scope="session")
def torque_env():
    """Go1, plain torque actions (no prior), 2 worlds."""
    return make_env("torque", world_count=2)


@pytest.fixture(scope="session")
def decap_env():
    """Go1, DecAP torque actions with a standing reference and a constant prior weight of 1, 2 worlds."""
    return make_env("decap_torque", world_count=2, with_reference=True, prior_weight=1.0)
