"""Tests of decap_diff.priors: the PD prior torque and the prior-weight schedules (CPU, no physics)."""

from __future__ import annotations

import io
import math

import pytest
import torch

from decap_diff.priors import (
    SCHEDULE_NAMES,
    AdaptiveSchedule,
    ConstantSchedule,
    ExponentialSchedule,
    LearnableSchedule,
    LinearSchedule,
    NoneSchedule,
    Prior,
    Schedule,
    ScheduleCfg,
    make_schedule,
)

STEPS_PER_ITERATION = 24


# --------------------------------------------------------------------------------------------------- Prior


def test_prior_torque_hand_computed() -> None:
    # kp 20, kd 0.5, q_ref 0.8, q 0.7, qd 2: 20 * 0.1 - 0.5 * 2 = 1.0 N·m.
    # Second joint: kp 10, kd 1, q_ref 0, q 0.2, qd -1: 10 * -0.2 + 1 = -1.0 N·m.
    prior = Prior([20.0, 10.0], [0.5, 1.0])
    q_ref = torch.tensor([[0.8, 0.0], [0.8, 0.0]])
    q = torch.tensor([[0.7, 0.2], [0.8, 0.0]])
    qd = torch.tensor([[2.0, -1.0], [0.0, 0.0]])
    expected = torch.tensor([[1.0, -1.0], [0.0, 0.0]])
    torch.testing.assert_close(prior.torque(q_ref, q, qd), expected)
    torch.testing.assert_close(prior(q_ref, q, qd), expected)


def test_prior_out_tensor_is_filled_in_place() -> None:
    prior = Prior.uniform(20.0, 0.5, 3)
    q_ref = torch.full((4, 3), 0.8)
    q = torch.full((4, 3), 0.7)
    qd = torch.full((4, 3), 2.0)
    out = torch.empty(4, 3)
    result = prior.torque(q_ref, q, qd, out=out)
    assert result is out
    torch.testing.assert_close(out, torch.ones(4, 3))
    # out may alias q (documented): the result must not change.
    q_alias = q.clone()
    prior.torque(q_ref, q_alias, qd, out=q_alias)
    torch.testing.assert_close(q_alias, torch.ones(4, 3))


def test_prior_validates_gains() -> None:
    with pytest.raises(ValueError, match="same length"):
        Prior([1.0, 2.0], [0.1])
    with pytest.raises(ValueError, match="non-negative"):
        Prior([-1.0], [0.1])
    with pytest.raises(ValueError, match="1-D"):
        Prior([[1.0]], [[0.1]])
    assert Prior([1.0, 2.0, 3.0], [0.0, 0.0, 0.0]).dof_count == 3


def test_prior_state_round_trip() -> None:
    prior = Prior([100.0, 200.0], [3.0, 6.0])
    buffer = io.BytesIO()
    torch.save(prior.state_dict(), buffer)
    buffer.seek(0)
    restored = Prior.from_state_dict(torch.load(buffer, weights_only=True))
    torch.testing.assert_close(restored.kp, prior.kp, rtol=0, atol=0)
    torch.testing.assert_close(restored.kd, prior.kd, rtol=0, atol=0)


# ------------------------------------------------------------------------------------- Schedule helpers


def _decaying_schedules() -> list[Schedule]:
    return [
        ExponentialSchedule(),
        LinearSchedule(0, 24000),
        LinearSchedule(1000, 5000),
        AdaptiveSchedule(),
        LearnableSchedule(),
        LearnableSchedule(group_count=3, knot_count=4),
        make_schedule(ScheduleCfg(name="learnable")),
    ]


def _observe_mixed(schedule: AdaptiveSchedule, iterations: int) -> None:
    """Feeds errors that alternate between low and high every 50 iterations."""
    for iteration in range(1, iterations + 1):
        error = 0.05 if (iteration // 50) % 2 == 0 else 0.3
        schedule.observe(iteration * STEPS_PER_ITERATION, error)


def _as_list(weight: float | torch.Tensor) -> list[float]:
    return weight.tolist() if isinstance(weight, torch.Tensor) else [weight]


def _assert_non_increasing(schedule: Schedule, steps: range) -> None:
    previous = _as_list(schedule.weight(steps[0]))
    for step in steps[1:]:
        current = _as_list(schedule.weight(step))
        for before, now in zip(previous, current, strict=True):
            assert now <= before, f"{schedule!r} increases at step {step}: {before} -> {now}"
            assert 0.0 <= now <= 1.0
        previous = current


@pytest.mark.parametrize("schedule", _decaying_schedules(), ids=repr)
def test_decaying_schedule_starts_at_one(schedule: Schedule) -> None:
    assert _as_list(schedule.weight(0)) == [1.0] * schedule.group_count


@pytest.mark.parametrize("schedule", _decaying_schedules(), ids=repr)
def test_decaying_schedule_is_non_increasing(schedule: Schedule) -> None:
    _assert_non_increasing(schedule, range(0, 40000, 7))
    assert max(_as_list(schedule.weight(40000))) < 0.1


def test_schedules_return_python_floats() -> None:
    for schedule in (
        ExponentialSchedule(),
        LinearSchedule(),
        ConstantSchedule(0.3),
        NoneSchedule(),
        AdaptiveSchedule(),
        LearnableSchedule(),
    ):
        assert type(schedule.weight(1234)) is float


def test_schedules_reject_bad_steps() -> None:
    schedule = ExponentialSchedule()
    with pytest.raises(ValueError, match="non-negative"):
        schedule.weight(-1)
    with pytest.raises(TypeError):
        schedule.weight(1.5)  # type: ignore[arg-type]


# ---------------------------------------------------------------------------------- Simple schedules


def test_exponential_hand_computed() -> None:
    schedule = ExponentialSchedule(gamma=0.99, k=100)
    # Iteration 100 at 24 steps per iteration: t = 2400, w = 0.99^24.
    assert schedule.weight(100 * STEPS_PER_ITERATION) == pytest.approx(0.7857, abs=5e-5)
    # Iteration 1000: t = 24000, w = 0.99^240.
    assert schedule.weight(1000 * STEPS_PER_ITERATION) == pytest.approx(0.0896, abs=5e-5)
    assert schedule.half_life == pytest.approx(100 * math.log(2) / -math.log(0.99))


def test_exponential_half_life() -> None:
    # gamma 0.5 per k = 1000 steps: half-life 1000 steps, quarter at 2000.
    schedule = ExponentialSchedule(gamma=0.5, k=1000)
    assert schedule.half_life == pytest.approx(1000.0)
    assert schedule.weight(1000) == pytest.approx(0.5)
    assert schedule.weight(2000) == pytest.approx(0.25)
    assert schedule.weight(500) == pytest.approx(math.sqrt(0.5))


def test_linear_hand_computed() -> None:
    schedule = LinearSchedule(start_step=1000, end_step=3000)
    # (3000 - t) / 2000 between the two steps, 1 before, 0 after.
    assert schedule.weight(0) == 1.0
    assert schedule.weight(1000) == 1.0
    assert schedule.weight(1500) == pytest.approx(0.75)
    assert schedule.weight(2000) == pytest.approx(0.5)
    assert schedule.weight(2999) == pytest.approx(0.0005)
    assert schedule.weight(3000) == 0.0
    assert schedule.weight(10**6) == 0.0
    with pytest.raises(ValueError, match="greater than start_step"):
        LinearSchedule(start_step=10, end_step=10)


def test_none_is_exactly_zero_and_constant_is_constant() -> None:
    none = NoneSchedule()
    assert all(none.weight(step) == 0.0 for step in (0, 1, 24, 2400, 10**7))
    assert none.log_scalars() == {"weight": 0.0}
    constant = ConstantSchedule(0.25)
    assert all(constant.weight(step) == 0.25 for step in (0, 1, 24, 2400, 10**7))
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        ConstantSchedule(1.5)


# ----------------------------------------------------------------------------------------- Adaptive


def test_adaptive_holds_while_error_is_high() -> None:
    schedule = AdaptiveSchedule(error_threshold=0.1, deadline_step=24000, force_fraction=0.5)
    for iteration in range(1, 200):
        schedule.observe(iteration * STEPS_PER_ITERATION, 0.5)
        assert schedule.weight(iteration * STEPS_PER_ITERATION + 10) == 1.0
    assert not schedule.decaying
    # The envelope starts at 0.5 * deadline = 12000 steps; before it nothing decays.
    assert schedule.weight(12000) == 1.0
    assert schedule.log_scalars(12000)["tracking_error"] == 0.5


def test_adaptive_nan_error_holds() -> None:
    schedule = AdaptiveSchedule()
    schedule.observe(24, float("nan"))
    assert schedule.weight(2400) == 1.0


def test_adaptive_decays_while_error_is_low() -> None:
    gamma, k = 0.99, 100.0
    schedule = AdaptiveSchedule(gamma=gamma, k=k, error_threshold=0.1, deadline_step=100000)
    schedule.observe(240, 0.5)  # high: hold from step 240 on
    assert schedule.weight(480) == 1.0
    schedule.observe(480, 0.05)  # low: decay like the exponential from step 480 on
    assert schedule.decaying
    assert schedule.weight(480 + 2400) == pytest.approx(gamma**24)
    schedule.observe(2880, 0.2)  # high again: hold at the reached weight
    assert schedule.weight(2880) == pytest.approx(gamma**24)
    assert schedule.weight(5000) == pytest.approx(gamma**24)
    # Weights of past steps are answered from the history, unchanged by later observations.
    assert schedule.weight(480 + 1200) == pytest.approx(gamma**12)
    with pytest.raises(ValueError, match="step order"):
        schedule.observe(100, 0.05)


@pytest.mark.parametrize("error", [0.05, 0.5])
def test_adaptive_meets_deadline(error: float) -> None:
    deadline = 12000
    schedule = AdaptiveSchedule(deadline_step=deadline, final_weight=0.01, force_fraction=0.5)
    for iteration in range(1, 1000):
        schedule.observe(iteration * STEPS_PER_ITERATION, error)
    assert schedule.weight(deadline) <= 0.01
    assert schedule.weight(deadline + 2400) < 0.01
    _assert_non_increasing(schedule, range(0, 30000, 5))


def test_adaptive_mixed_errors_are_monotone() -> None:
    schedule = AdaptiveSchedule()
    _observe_mixed(schedule, 1000)
    _assert_non_increasing(schedule, range(0, 30000, 3))
    assert schedule.weight(schedule.deadline_step) <= schedule.final_weight


# ---------------------------------------------------------------------------------------- Learnable


def _assert_learnable_constraints(schedule: LearnableSchedule) -> None:
    assert _as_list(schedule.weight(0)) == [1.0] * schedule.group_count
    assert all(w <= schedule.final_weight for w in _as_list(schedule.weight(schedule.deadline_step)))
    _assert_non_increasing(schedule, range(0, schedule.deadline_step + 2000, 11))


def test_learnable_zero_theta_is_log_linear() -> None:
    schedule = LearnableSchedule(deadline_step=24000, final_weight=0.01, knot_count=8)
    for step in (0, 1000, 5000, 12000, 17777, 24000, 36000):
        assert schedule.weight(step) == pytest.approx(0.01 ** (step / 24000), rel=1e-12)


def test_learnable_gradient_is_non_zero_and_matches_finite_differences() -> None:
    schedule = LearnableSchedule(knot_count=4)
    with torch.no_grad():
        schedule.theta.copy_(torch.tensor([[0.3, -0.2, 0.1, 0.5]], dtype=torch.float64))
    step = 9000  # segment 1 of 4 (deadline 24000)
    schedule.weight_tensor(step).sum().backward()
    grad = schedule.theta.grad.clone()
    assert grad.abs().sum() > 0
    eps = 1e-6
    for i in range(4):
        with torch.no_grad():
            schedule.theta[0, i] += eps
            plus = schedule.weight_tensor(step).item()
            schedule.theta[0, i] -= 2 * eps
            minus = schedule.weight_tensor(step).item()
            schedule.theta[0, i] += eps
        assert grad[0, i].item() == pytest.approx((plus - minus) / (2 * eps), rel=1e-5, abs=1e-10)


def test_learnable_gradient_is_zero_after_deadline() -> None:
    schedule = LearnableSchedule(deadline_step=2400)
    schedule.weight_tensor(5000).sum().backward()
    assert schedule.theta.grad.abs().sum() == 0


def test_learnable_penalty_lowers_weight_within_constraints() -> None:
    schedule = LearnableSchedule(weight_penalty=0.05)
    step = 6000
    before = schedule.weight(step)
    schedule.update_from_gradient(step, 0.0)
    assert schedule.weight(step) < before
    assert schedule.last_grad_norm > 0
    assert schedule.update_count == 1
    _assert_learnable_constraints(schedule)


def test_learnable_strong_tracking_gradient_raises_weight_within_constraints() -> None:
    schedule = LearnableSchedule(weight_penalty=0.05)
    step = 6000
    before = schedule.weight(step)
    # More prior would cut the tracking error a lot: dL/dw = -1 outweighs the penalty 0.05.
    for _ in range(5):
        schedule.update_from_gradient(step, -1.0)
    assert schedule.weight(step) > before
    _assert_learnable_constraints(schedule)


def test_learnable_groups_move_independently() -> None:
    schedule = LearnableSchedule(group_count=3, knot_count=4, weight_penalty=0.1)
    step = 10000
    before = schedule.weight(step)
    assert isinstance(before, torch.Tensor) and before.shape == (3,)
    assert schedule.weight_tensor(step).shape == (3,)
    # Group 0 needs the prior (weight up), group 1 does not (down), group 2 sits on the balance (no change).
    schedule.update_from_gradient(step, [-1.0, 0.0, -0.1])  # float64: -0.1 + 0.1 == 0
    after = schedule.weight(step)
    assert after[0] > before[0]
    assert after[1] < before[1]
    assert after[2] == before[2]
    _assert_learnable_constraints(schedule)
    with pytest.raises(ValueError, match="shape"):
        schedule.update_from_gradient(step, [1.0, 2.0])


def test_learnable_skips_non_finite_gradients() -> None:
    schedule = LearnableSchedule()
    theta = schedule.theta.detach().clone()
    schedule.update_from_gradient(2400, float("nan"))
    assert schedule.skipped_count == 1 and schedule.update_count == 0
    assert torch.equal(schedule.theta.detach(), theta)


def test_learnable_many_updates_keep_constraints() -> None:
    schedule = LearnableSchedule(group_count=2, knot_count=6, lr=0.2)
    generator = torch.Generator().manual_seed(0)
    for iteration in range(1, 300):
        step = iteration * STEPS_PER_ITERATION * 3
        schedule.update_from_gradient(step, torch.randn(2, generator=generator))
    _assert_learnable_constraints(schedule)


def test_learnable_exponential_init_follows_paper_curve() -> None:
    cfg = ScheduleCfg(name="learnable", learnable_init="exponential", deadline_step=24000, knot_count=8)
    schedule = make_schedule(cfg)
    # Interior knots at t = 3000 i: the paper's 0.99^(t / 100); the deadline knot: final_weight.
    for i in range(1, 8):
        assert schedule.weight(3000 * i) == pytest.approx(0.99 ** (30 * i), rel=1e-9)
    assert schedule.weight(24000) <= 0.01


# -------------------------------------------------------------------------------------- State, logs


def _exercised_schedules() -> list[Schedule]:
    """Schedules with non-default parameters and, where they have any, non-trivial internal state."""
    adaptive = AdaptiveSchedule(gamma=0.98, k=50, error_threshold=0.2, deadline_step=20000, force_fraction=0.3)
    _observe_mixed(adaptive, 300)
    learnable = LearnableSchedule(deadline_step=10000, knot_count=5, group_count=2, lr=0.1, weight_penalty=0.2)
    for step in (240, 480, 720):
        learnable.update_from_gradient(step, [-0.5, 0.1])
    return [
        ExponentialSchedule(0.95, 30),
        LinearSchedule(100, 900),
        ConstantSchedule(0.4),
        NoneSchedule(),
        adaptive,
        learnable,
    ]


def _default_like(schedule: Schedule) -> Schedule:
    return type(schedule)()


def _save_load(state: dict) -> dict:
    buffer = io.BytesIO()
    torch.save(state, buffer)
    buffer.seek(0)
    return torch.load(buffer, weights_only=True)


@pytest.mark.parametrize("schedule", _exercised_schedules(), ids=repr)
def test_state_round_trip_is_exact(schedule: Schedule) -> None:
    schedule.weight(777)
    restored = _default_like(schedule)
    restored.load_state_dict(_save_load(schedule.state_dict()))
    assert restored.last_step == 777
    for step in range(0, 30000, 37):
        assert _as_list(restored.weight(step)) == _as_list(schedule.weight(step))
    assert restored.log_scalars(777) == schedule.log_scalars(777)


def test_learnable_round_trip_continues_identically() -> None:
    original = LearnableSchedule(group_count=2, lr=0.1)
    for step in (24, 48, 72):
        original.update_from_gradient(step, [-0.3, 0.2])
    restored = LearnableSchedule(group_count=2, lr=0.1)
    restored.load_state_dict(_save_load(original.state_dict()))
    # Adam moments are restored too: the next updates match bit for bit.
    for step in (96, 120):
        original.update_from_gradient(step, [0.4, -0.7])
        restored.update_from_gradient(step, [0.4, -0.7])
    assert torch.equal(original.theta.detach(), restored.theta.detach())


def test_state_dict_is_a_snapshot() -> None:
    schedule = LearnableSchedule()
    schedule.update_from_gradient(24, 0.0)
    state = schedule.state_dict()
    theta = state["theta"].clone()
    schedule.update_from_gradient(48, 0.0)
    assert torch.equal(state["theta"], theta)
    adaptive = AdaptiveSchedule()
    adaptive.observe(24, 0.0)
    state = adaptive.state_dict()
    adaptive.observe(48, 0.0)
    assert len(state["history"]) == 1


def test_load_state_of_another_schedule_raises() -> None:
    with pytest.raises(ValueError, match="'linear'"):
        ExponentialSchedule().load_state_dict(LinearSchedule().state_dict())


def test_log_scalars() -> None:
    exponential = ExponentialSchedule()
    exponential.weight(2400)
    assert exponential.log_scalars() == {"weight": exponential.weight(2400)}
    learnable = LearnableSchedule(group_count=2, knot_count=3)
    learnable.update_from_gradient(2400, [-0.2, 0.3])
    scalars = learnable.log_scalars()
    assert scalars["grad_norm"] == learnable.last_grad_norm > 0
    assert scalars["dloss_dw/g1"] == pytest.approx(0.3)
    assert {"weight", "weight/g0", "weight/g1", "theta/g1/k2", "knot_weight/g0/k3"} <= set(scalars)
    assert all(type(value) is float for value in scalars.values())
    adaptive = AdaptiveSchedule()
    adaptive.observe(24, 0.01)
    assert {"weight", "envelope", "decaying", "tracking_error"} <= set(adaptive.log_scalars())


# ------------------------------------------------------------------------------------------ Factory


@pytest.mark.parametrize(
    ("name", "kind"),
    [
        ("exponential", ExponentialSchedule),
        ("linear", LinearSchedule),
        ("constant", ConstantSchedule),
        ("none", NoneSchedule),
        ("adaptive", AdaptiveSchedule),
        ("learnable", LearnableSchedule),
    ],
)
def test_factory_builds_each_schedule(name: str, kind: type) -> None:
    schedule = make_schedule(ScheduleCfg(name=name))
    assert type(schedule) is kind and schedule.name == name


def test_factory_default_is_the_paper_schedule() -> None:
    schedule = make_schedule(ScheduleCfg())
    assert isinstance(schedule, ExponentialSchedule)
    assert (schedule.gamma, schedule.k) == (0.99, 100.0)
    cfg = ScheduleCfg(name="linear", start_step=10, end_step=20)
    assert make_schedule(cfg).weight(15) == pytest.approx(0.5)


def test_factory_unknown_name_lists_valid_names() -> None:
    with pytest.raises(ValueError) as info:
        make_schedule(ScheduleCfg(name="cosine"))
    message = str(info.value)
    assert "cosine" in message
    assert "exponential, linear, constant, none, adaptive, learnable" in message
    assert SCHEDULE_NAMES == ("exponential", "linear", "constant", "none", "adaptive", "learnable")
    with pytest.raises(ValueError, match="loglinear"):
        make_schedule(ScheduleCfg(name="learnable", learnable_init="cosine"))


def test_schedule_cfg_is_a_structured_config() -> None:
    omegaconf = pytest.importorskip("omegaconf")
    cfg = omegaconf.OmegaConf.structured(ScheduleCfg)
    cfg = omegaconf.OmegaConf.merge(cfg, omegaconf.OmegaConf.from_dotlist(["name=adaptive", "deadline_step=4800"]))
    schedule = make_schedule(cfg)
    assert isinstance(schedule, AdaptiveSchedule) and schedule.deadline_step == 4800


def test_torque_law_torch_and_numpy_match_the_warp_kernel():
    """The one torque law: the Warp function the env and the differentiable rollout launch, and its torch/NumPy form."""
    import numpy as np
    import warp as wp

    from decap_diff.priors.prior import applied_torque
    from decap_diff.sim.kernels import applied_torque as wp_applied_torque
    from decap_diff.sim.kernels import pd_torque

    @wp.kernel
    def law(tau_ff: wp.array[float], q_t: wp.array[float], q: wp.array[float], qd: wp.array[float],
            kp: wp.array[float], kd: wp.array[float], w: wp.array[float], k: wp.array[float], lim: wp.array[float],
            out: wp.array[float]):
        i = wp.tid()
        out[i] = wp_applied_torque(tau_ff[i], pd_torque(q_t[i], q[i], qd[i], kp[i], kd[i]), w[i], k[i], lim[i])

    rng = np.random.default_rng(0)
    n = 64
    args = {"tau_ff": rng.uniform(-30, 30, n), "q_t": rng.uniform(-1, 1, n), "q": rng.uniform(-1, 1, n),
            "qd": rng.uniform(-20, 20, n), "kp": rng.uniform(0, 40, n), "kd": rng.uniform(0, 2, n),
            "w": rng.uniform(0, 1, n), "k": rng.uniform(0.8, 1.2, n), "lim": rng.uniform(10, 35, n)}
    arrays = {name: wp.array(v.astype(np.float32), dtype=float, device="cpu") for name, v in args.items()}
    out = wp.zeros(n, dtype=float, device="cpu")
    wp.launch(law, dim=n, inputs=list(arrays.values()), outputs=[out], device="cpu")
    a = {name: v.astype(np.float32) for name, v in args.items()}
    pd = a["kp"] * (a["q_t"] - a["q"]) - a["kd"] * a["qd"]
    expected = applied_torque(a["tau_ff"], pd, a["w"], a["lim"], a["k"])
    np.testing.assert_allclose(out.numpy(), expected, rtol=1e-5, atol=1e-4)
    assert np.any(np.abs(expected) == a["lim"])  # some inputs hit the clamp, so both branches are compared
    t = {name: torch.as_tensor(v) for name, v in a.items()}
    prior = Prior(t["kp"], t["kd"])  # per-joint gains of 64 "joints"
    torch_out = applied_torque(t["tau_ff"], prior.torque(t["q_t"][None], t["q"][None], t["qd"][None])[0], t["w"],
                               t["lim"], t["k"])
    np.testing.assert_allclose(torch_out.numpy(), out.numpy(), rtol=1e-5, atol=1e-4)


# --------------------------------------------------------------------------------------------------- LearnableGains

GROUPS = [0, 1, 2, 0, 1, 2]  # two legs of hip, thigh, calf


def _gains(**kwargs):
    from decap_diff.priors.gains import LearnableGains

    return LearnableGains([20.0] * 6, [0.5] * 6, GROUPS, **kwargs)


def test_learnable_gains_start_at_the_nominal_ones() -> None:
    kp, kd = _gains().gains()
    assert kp.tolist() == [20.0] * 6 and kd.tolist() == [0.5] * 6


def test_learnable_gains_stiffness_step_by_hand() -> None:
    # dL/dKp = 0.01 at both hips: dL/da_hip = 2 x 20 x 0.01 = 0.4, step lr x 0.4 = 0.04 down, then the mean of a
    # (-0.04 / 3) is taken out: a = (-0.08 / 3, 0.04 / 3, 0.04 / 3). Kd follows Kp (b = 0, the ratio is kept).
    gains = _gains(lr=0.1)
    gains.update_from_gradient([0.01, 0, 0, 0.01, 0, 0], [0.0] * 6)
    a = torch.tensor([-0.08 / 3, 0.04 / 3, 0.04 / 3], dtype=torch.float64)
    torch.testing.assert_close(gains.theta[0], a)
    assert gains.theta[1].tolist() == [0.0, 0.0, 0.0]
    kp, kd = gains.gains()
    torch.testing.assert_close(kp, 20.0 * torch.exp(a[GROUPS]))
    torch.testing.assert_close(kd / kp, torch.full((6,), 0.025, dtype=torch.float64))
    assert math.prod(kp[:3].tolist()) == pytest.approx(20.0**3)  # the geometric mean stays the nominal one


def test_learnable_gains_damping_step_by_hand() -> None:
    # dL/dKd = 1 at both calves: Kd dL/dKd = 0.5 per calf, so dL/db_calf = dL/da_calf = 1.0; lr 0.1 gives 0.1 = the
    # max_step, so b_calf = -0.1 and a = (0.1, 0.1, -0.2) / 3 after centring.
    gains = _gains(lr=0.1, max_step=0.1)
    gains.update_from_gradient([0.0] * 6, [0, 0, 1.0, 0, 0, 1.0])
    torch.testing.assert_close(gains.theta[1], torch.tensor([0.0, 0.0, -0.1], dtype=torch.float64))
    torch.testing.assert_close(gains.theta[0], torch.tensor([0.1, 0.1, -0.2], dtype=torch.float64) / 3)
    # max_step caps a step: a gradient 100x larger moves no further
    capped = _gains(lr=0.1, max_step=0.1)
    capped.update_from_gradient([0.0] * 6, [0, 0, 100.0, 0, 0, 100.0])
    torch.testing.assert_close(capped.theta, gains.theta)


def test_learnable_gains_stay_in_their_box_at_a_fixed_geometric_mean() -> None:
    from decap_diff.priors.gains import _centred_in_box

    # by hand: (3, 0, 0) into mean 0 and |a| <= log 2: (log 2, -log 2 / 2, -log 2 / 2)
    limit = math.log(2.0)
    torch.testing.assert_close(_centred_in_box(torch.tensor([3.0, 0.0, 0.0], dtype=torch.float64), limit),
                               torch.tensor([limit, -limit / 2, -limit / 2], dtype=torch.float64))
    gains = _gains(lr=1.0, max_step=0.5, bound=2.0)
    for _ in range(20):  # push the hip stiffer and every joint more damped, far past the box
        gains.update_from_gradient([-1.0, 0, 0, -1.0, 0, 0], [-0.1] * 6)
    kp, kd = gains.gains()
    assert float(gains.theta.abs().max()) <= limit + 1e-12
    assert float(gains.theta[0].sum()) == pytest.approx(0.0, abs=1e-12)
    assert kp[0] == pytest.approx(40.0) and float((kd / kp / 0.025).max()) == pytest.approx(2.0)


def test_learnable_gains_skip_a_non_finite_gradient_and_round_trip() -> None:
    gains = _gains()
    gains.update_from_gradient([0.01] * 6, [0.1, 0, 0, 0, 0, 0])
    gains.update_from_gradient([float("nan")] * 6, [0.0] * 6)
    assert (gains.update_count, gains.skipped_count) == (1, 1)
    buffer = io.BytesIO()
    torch.save(gains.state_dict(), buffer)
    buffer.seek(0)
    copy = _gains()
    copy.load_state_dict(torch.load(buffer, weights_only=True))
    torch.testing.assert_close(copy.theta, gains.theta)
    assert (copy.update_count, copy.skipped_count) == (1, 1)
    from decap_diff.priors.gains import LearnableGains

    other = LearnableGains([25.0] * 6, [0.5] * 6, GROUPS)
    with pytest.raises(ValueError, match="kp0"):
        other.load_state_dict(gains.state_dict())
    with pytest.raises(ValueError, match="each with a joint"):
        LearnableGains([20.0] * 6, [0.5] * 6, [0, 2, 2, 0, 2, 2])
