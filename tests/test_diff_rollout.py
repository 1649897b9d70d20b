"""The public differentiable rollout with a user loss per world (decap_diff.sim.diff.DiffRollout.rollout), CPU.

Every gradient is checked per world against central differences of the same float32 forward, on a tiny case: 2 Go1
worlds dropped 2 cm onto the ground at 0.5 m/s (the feet land about 30 ms into the 50 ms rollout). A standing start
makes a poorer reference: its feet stick and slip, and the loss has kinks a difference step straddles.
"""

from __future__ import annotations

import numpy as np
import pytest

from decap_diff.robots import get_spec
from decap_diff.sim.diff import DiffCfg, DiffRollout, drop_scenario

TOLERANCE = 0.05


@pytest.fixture(scope="module")
def rollout():
    import warp as wp

    wp.config.log_level = wp.LOG_WARNING
    return DiffRollout(get_spec("go1"), DiffCfg(device="cpu", world_count=2, steps=100, control_substeps=40))


@pytest.fixture(scope="module")
def start(rollout):
    s = drop_scenario(rollout, seed=1, settle_seconds=0.3)
    return {"joint_q": s["joint_q"], "joint_qd": s["joint_qd"], "q_ref": s["q_ref"]}


def _final_height_kernel():
    import warp as wp

    @wp.kernel
    def final_height(step: int, joint_q: wp.array2d[float], joint_qd: wp.array2d[float],
                     body_q: wp.array2d[wp.transform], last: int, start: wp.array2d[float], loss: wp.array[float]):
        # After the last step, 100 x the base's height change [m] plus 10 x two feet's (bodies 4 and 16); kept small
        # against float32 round-off by subtracting the start heights ``start`` (W, 2)
        w = wp.tid()
        if step == last:
            feet = wp.transform_get_translation(body_q[w, 4])[2] + wp.transform_get_translation(body_q[w, 16])[2]
            loss[w] += 100.0 * (joint_q[w, 2] - start[w, 0]) + 10.0 * (feet - start[w, 1])

    return final_height


def _central(rollout, params, loss_fn, name, world, direction, eps, **kwargs):
    """Central difference of every world's loss when ``params[name]`` moves by ``eps * direction``."""
    plus, minus = dict(params), dict(params)
    plus[name] = params[name] + eps * direction
    minus[name] = params[name] - eps * direction
    return (rollout.rollout(plus, loss_fn, **kwargs)[0] - rollout.rollout(minus, loss_fn, **kwargs)[0]) / (2 * eps)


def test_builtin_loss_per_world_is_the_tracking_loss_and_splits_by_world(rollout, start):
    weight = np.array([[0.5], [0.8]])  # per world
    loss, grads = rollout.rollout(dict(start, weight=weight), wrt=("weight", "kp"))
    total = rollout.loss(start["joint_q"], start["joint_qd"], start["q_ref"], None, weight)
    assert loss.shape == (2,) and grads["weight"].shape == (2, 1) and grads["kp"].shape == (2, 12)
    assert loss.mean() == pytest.approx(total, rel=1e-5)
    for w in range(2):
        step = np.zeros_like(weight)
        step[w] = 1.0
        finite = _central(rollout, dict(start, weight=weight), None, "weight", w, step, 0.02)
        assert finite[1 - w] == 0.0  # another world's weight does not move this world's loss
        assert grads["weight"][w, 0] == pytest.approx(finite[w], rel=TOLERANCE)


def test_warp_kernel_loss_gradients_per_world(rollout, start):
    spec = rollout.spec
    kernel = _final_height_kernel()
    masses = rollout.model.body_mass.numpy()[: rollout.body_count].astype(np.float64)
    params = dict(start, weight=0.5, body_mass=np.stack([masses, 1.1 * masses]),
                  kp=spec.per_joint(spec.prior_kp), contact_ke=np.array([2.0e4, 1.5e4]))
    wrt = ("body_mass", "kp", "contact_ke", "joint_armature", "tau_policy", "joint_qd")
    params["joint_armature"] = np.full(12, 0.01)
    params["tau_policy"] = np.zeros((2, 12))
    import warp as wp

    rollout.rollout(params, kernel, loss_inputs=[0, wp.zeros((2, 2), dtype=float)])  # the start heights
    body_z = np.array([[t[2] for t in pose] for pose in rollout.states[0].body_q.numpy().reshape(2, -1, 7)])
    heights = np.stack([start["joint_q"][:, 2], body_z[:, 4] + body_z[:, 16]], axis=1)
    kwargs = {"loss_inputs": [rollout.cfg.steps, wp.array(heights, dtype=float)]}
    loss, grads = rollout.rollout(params, kernel, wrt=wrt, **kwargs)
    assert loss.shape == (2,) and np.all(loss < 0)  # both bases fell
    rng = np.random.default_rng(0)
    for name, eps in (("body_mass", 0.02), ("kp", 0.5), ("contact_ke", 200.0), ("joint_armature", 2e-4),
                      ("tau_policy", 0.2), ("joint_qd", 0.02)):
        value = np.asarray(params[name], dtype=np.float64)
        if name in ("kp", "joint_armature"):  # shared: row w of the gradient is d(loss_w)/d(value)
            direction = rng.standard_normal(value.shape)
            finite = _central(rollout, params, kernel, name, None, direction, eps, **kwargs)
            for w in range(2):
                assert grads[name][w] @ direction == pytest.approx(finite[w], rel=TOLERANCE), (name, w)
            continue
        for w in range(2):  # per world: only world w's entries move
            direction = np.zeros(value.shape)
            if name == "tau_policy":
                direction[w] = rng.standard_normal(12)
            elif name == "body_mass":  # relative: the feet weigh 66 g
                direction[w] = value[w] * rng.standard_normal(value.shape[1])
            else:
                direction[w] = rng.standard_normal(value.shape[1:]) if value.ndim > 1 else 1.0
            finite = _central(rollout, params, kernel, name, w, direction, eps, **kwargs)
            tape = float(np.sum(grads[name] * direction))
            assert tape == pytest.approx(finite[w], rel=TOLERANCE), (name, w, tape, finite)
            assert abs(finite[1 - w]) < 1e-6 * max(abs(finite[w]), 1e-12) + 1e-9, (name, finite)


def test_trajectory_loss_in_torch_gradients_per_world(rollout, start):
    import torch

    def foot_speed_and_pitch(trajectory):
        # per world: the mean squared foot speed over the rollout plus 10 x the squared final pitch (quaternion y)
        feet = trajectory.body_qd[:, :, [4, 8, 12, 16], :3]
        return (feet**2).sum(-1).mean(dim=(0, 2)).double() + 10.0 * trajectory.joint_q[-1, :, 4].double() ** 2

    # In the air (lifted 0.3 m): the feet's impact on landing makes foot speeds rough in the inputs, and a difference
    # step straddles it; the kernel test above covers contact.
    joint_q = start["joint_q"].copy()
    joint_q[:, 2] += 0.3
    params = dict(start, joint_q=joint_q, weight=0.5, tau_offset=np.array([np.full(12, 0.3), np.full(12, -0.3)]))
    loss, grads = rollout.rollout(params, foot_speed_and_pitch, wrt=("tau_offset", "joint_q"))
    assert isinstance(loss, np.ndarray) and loss.shape == (2,)
    rng = np.random.default_rng(1)
    for name, eps in (("tau_offset", 0.01), ("joint_q", 1e-3)):
        for w in range(2):
            direction = np.zeros(np.shape(params[name]))
            direction[w, -12:] = rng.standard_normal(12)
            finite = _central(rollout, params, foot_speed_and_pitch, name, w, direction, eps)
            assert float(np.sum(grads[name] * direction)) == pytest.approx(finite[w], rel=TOLERANCE), (name, w)
    with pytest.raises(ValueError, match="shape"):
        rollout.rollout(params, lambda trajectory: torch.zeros(3))


def test_rollout_refuses_unknown_names_and_restores_the_figures(rollout, start):
    with pytest.raises(ValueError, match="unknown parameters"):
        rollout.rollout(dict(start, stiffness=1.0))
    with pytest.raises(ValueError, match="body_mass"):
        rollout.rollout(dict(start, body_mass=np.zeros(rollout.body_count)))
    before = rollout.loss(start["joint_q"], start["joint_qd"], start["q_ref"], None, 0.5)
    rollout.rollout(dict(start, contact_ke=5e3, joint_damping=0.2))
    assert rollout.loss(start["joint_q"], start["joint_qd"], start["q_ref"], None, 0.5) != before  # set for one call
    rollout.rollout(dict(start))
    assert rollout.loss(start["joint_q"], start["joint_qd"], start["q_ref"], None, 0.5) == before


def test_torch_rollout_backpropagates_per_world_gradients(rollout, start):
    import torch

    from decap_diff.sim.diff import torch_rollout

    spec = rollout.spec
    kp = torch.as_tensor(spec.per_joint(spec.prior_kp))
    scale = torch.tensor([[1.0], [0.8]], dtype=torch.float64, requires_grad=True)  # a per-world stiffness scale
    ke = torch.tensor(1.5e4, dtype=torch.float64, requires_grad=True)  # one contact stiffness for both worlds
    tau = torch.zeros(12, dtype=torch.float64, requires_grad=True)  # one torque for every world and policy step
    params = dict(start, weight=0.5, kp=scale * kp, contact_ke=ke, tau_policy=tau)
    loss = torch_rollout(rollout, params)
    coefficients = torch.tensor([1.0, -2.0], dtype=torch.float64)
    (loss @ coefficients).backward()
    plain = dict(start, weight=0.5, kp=(scale * kp).detach().numpy(), contact_ke=1.5e4, tau_policy=np.zeros(12))
    reference, grads = rollout.rollout(plain, wrt=("kp", "contact_ke", "tau_policy"))
    np.testing.assert_allclose(loss.detach().numpy(), reference, rtol=0, atol=0)
    c = coefficients.numpy()
    np.testing.assert_allclose(scale.grad.numpy()[:, 0], c * (grads["kp"] @ kp.numpy()), rtol=1e-6)
    assert float(ke.grad) == pytest.approx(float(c @ grads["contact_ke"]), rel=1e-6)
    np.testing.assert_allclose(tau.grad.numpy(), np.einsum("w,swj->j", c, grads["tau_policy"]), rtol=1e-6)
