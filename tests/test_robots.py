"""Robot specs, the asset generator, and agreement of the Newton and Drake twins."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from decap_diff.robots import generate, get_spec, robot_names
from decap_diff.robots.spec import Inertial, SpecError, link_poses, matrix_to_rpy, rpy_to_matrix, whole_body_com

ROBOTS = robot_names()
# Published totals (robots.md §3.1: 13.0994 / 11.31 kg, both without the 1 g IMU); robots without one are checked
# for Newton/Drake agreement with their spec only.
EXPECTED_MASS = {"go1": 13.0994, "go1_decap": 11.3089}
# Newton computes in float32 (Drake in float64): through a chain of 6 joints its forward kinematics and mass matrix
# carry relative errors of about 1e-6 (Go1, 0.4 m legs: 3e-7 m, 4e-8 of 0.03 kg·m²; Cassie, 1 m legs: 1.4e-6 m,
# 3e-6 of 1 kg·m²), so the twins are compared to a tolerance relative to the robot's size.
FLOAT32_REL_POSITION = 4e-6  # x the largest base-to-foot distance of the pose
FLOAT32_REL_MASS_MATRIX = 1e-5  # x the largest entry of the joint-space mass matrix
# Robots that cannot stand on their PD gains alone from the spawn pose, in either simulator: for them the stand test
# checks that both simulators go through the same motion, not that it ends upright. cassie_decap: with the soles flat
# on the ground, the body above the toe joints is an inverted pendulum of m·g·l = 33.31 kg x 9.81 x 0.754 m (COM above
# the toe axes in DecAP's pose) = 247 N·m/rad, held only by the two toe joints' Kp 2 x 40 = 80 N·m/rad: statically
# unstable, so it pitches over (0.16 rad at 0.25 s, 0.73 at 1 s, 1.44 at 2 s, the same in both simulators). Standing
# is the policy's job (balance), as on the real robot.
PD_STAND_FALLS = {"cassie_decap"}


def _random_poses(spec, count: int, seed: int = 0) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    lower = np.array([j.lower for j in spec.actuated_joints])
    upper = np.array([j.upper for j in spec.actuated_joints])
    return [rng.uniform(lower, upper) for _ in range(count)]


@pytest.fixture(scope="module", params=ROBOTS)
def twins(request):
    """Newton (1 world, no ground) and Drake (no ground) models of one robot."""
    import newton

    from decap_diff.sim.model import SimCfg, build_model
    from verify.drake_plant import build_twin

    spec = get_spec(request.param)
    model, layout = build_model(spec, SimCfg(device="cpu", world_count=1))
    twin = build_twin(spec, ground=False)
    return spec, model, layout, twin, newton


def test_generated_assets_are_committed():
    assert generate.main(["--check"]) == 0


def test_asset_check_ignores_last_digit_noise_only():
    committed = '<inertia><ixx>0.0011453977412564573</ixx><izz>0.02326636747920005</izz></inertia> <pose>0 0 -0.00014'
    assert generate.same_asset(committed, committed.replace("564573", "564569").replace("920005", "9200047"))
    assert generate.same_asset(committed, committed.replace("-0.00014", "-0.00014000000000000001"))
    assert not generate.same_asset(committed, committed.replace("0.00114", "0.00115"))  # a changed figure
    assert not generate.same_asset(committed, committed.replace("izz", "iyy"))  # changed text
    assert not generate.same_asset(committed, committed + " 0")  # an added number
    assert not generate.same_asset(committed, committed.replace("0 0 -0.00014", "0 0 0.00014"))  # a flipped sign


def test_newton_loads_spec_figures(twins):
    spec, model, layout, _, _ = twins
    assert layout.body_count == len(spec.links)
    assert model.joint_dof_count == 6 + spec.dof_count
    assert model.body_mass.numpy().sum() == pytest.approx(spec.total_mass, rel=1e-6)
    if spec.name in EXPECTED_MASS:
        assert spec.total_mass == pytest.approx(EXPECTED_MASS[spec.name], abs=1e-4)
    dofs = slice(6, None)
    joints = spec.actuated_joints
    np.testing.assert_allclose(model.joint_effort_limit.numpy()[dofs], [j.effort for j in joints], rtol=1e-6)
    np.testing.assert_allclose(model.joint_velocity_limit.numpy()[dofs], [j.velocity for j in joints], rtol=1e-5)
    np.testing.assert_allclose(model.joint_limit_lower.numpy()[dofs], [j.lower for j in joints], atol=1e-6)
    np.testing.assert_allclose(model.joint_limit_upper.numpy()[dofs], [j.upper for j in joints], atol=1e-6)
    np.testing.assert_allclose(model.joint_armature.numpy()[dofs], [j.armature for j in joints], atol=1e-9)
    np.testing.assert_allclose(model.joint_friction.numpy()[dofs], [j.friction for j in joints], atol=1e-7)


def test_drake_loads_spec_figures(twins):
    spec, _, _, twin, _ = twins
    plant = twin.plant
    context = plant.CreateDefaultContext()
    assert plant.num_actuators() == spec.dof_count
    assert plant.num_velocities() == 6 + spec.dof_count
    assert plant.CalcTotalMass(context) == pytest.approx(spec.total_mass, rel=1e-9)
    for joint, index in zip(spec.actuated_joints, twin.actuator_index, strict=True):
        actuator = plant.get_joint_actuator(plant.GetJointActuatorIndices()[index])
        assert actuator.joint().name() == joint.name
        assert actuator.effort_limit() == pytest.approx(joint.effort)
        assert actuator.default_reflected_inertia() == pytest.approx(joint.armature)
        drake_joint = actuator.joint()
        assert drake_joint.position_lower_limits()[0] == pytest.approx(joint.lower)
        assert drake_joint.velocity_upper_limits()[0] == pytest.approx(joint.velocity)


def _newton_state(model, newton, q: np.ndarray):
    import warp as wp

    joint_q = np.concatenate([[0, 0, 0, 0, 0, 0, 1.0], q]).astype(np.float32)
    state = model.state()
    state.joint_q.assign(joint_q)
    newton.eval_fk(model, state.joint_q, wp.zeros_like(state.joint_qd), state)
    return state


def test_mass_matrices_agree(twins):
    spec, model, _, twin, newton = twins
    plant = twin.plant
    context = plant.CreateDefaultContext()
    worst = scale = 0.0
    for q in _random_poses(spec, 5):
        state = _newton_state(model, newton, q)
        h_newton = newton.eval_mass_matrix(model, state).numpy()[0][6:, 6:]
        positions = plant.GetPositions(context)
        positions[twin.q_index] = q
        plant.SetPositions(context, positions)
        m_drake = plant.CalcMassMatrix(context)[np.ix_(twin.v_index, twin.v_index)]
        worst = max(worst, float(np.abs(h_newton - m_drake).max()))
        scale = max(scale, float(np.abs(m_drake).max()))
    assert worst <= FLOAT32_REL_MASS_MATRIX * scale, (
        f"joint-space mass matrices differ by {worst:.3e} ({worst / scale:.1e} of the largest entry {scale:.3f})")


def test_com_and_feet_agree(twins):
    spec, model, layout, twin, newton = twins
    plant = twin.plant
    context = plant.CreateDefaultContext()
    masses = model.body_mass.numpy()
    coms = model.body_com.numpy()
    for q in _random_poses(spec, 3, seed=1):
        state = _newton_state(model, newton, q)
        body_q = state.body_q.numpy()
        positions = plant.GetPositions(context)
        positions[twin.q_index] = q
        plant.SetPositions(context, positions)
        spec_poses = link_poses(spec, dict(zip(spec.joint_names, q, strict=True)))
        atol = FLOAT32_REL_POSITION * max(np.linalg.norm(spec_poses[foot][1]) for foot in spec.feet)
        for foot, body in zip(spec.feet, layout.foot_bodies, strict=True):
            drake_foot = plant.EvalBodyPoseInWorld(context, plant.GetBodyByName(foot, twin.robot)).translation()
            np.testing.assert_allclose(body_q[body, :3], drake_foot, atol=atol)
            np.testing.assert_allclose(spec_poses[foot][1], drake_foot, atol=1e-9)
        world_coms = [_transform_point(body_q[b], coms[b]) for b in range(layout.body_count)]
        newton_com = np.average(world_coms, axis=0, weights=masses)
        drake_com = plant.CalcCenterOfMassPositionInWorld(context)
        np.testing.assert_allclose(newton_com, drake_com, atol=atol)
        np.testing.assert_allclose(whole_body_com(spec, dict(zip(spec.joint_names, q, strict=True))), drake_com,
                                   atol=1e-9)


def _transform_point(pose: np.ndarray, point: np.ndarray) -> np.ndarray:
    """Apply a Newton transform (p, quaternion xyzw) to a point."""
    p, (x, y, z, w) = pose[:3], pose[3:]
    u = np.array([x, y, z])
    return p + 2 * np.dot(u, point) * u + (w * w - np.dot(u, u)) * point + 2 * w * np.cross(u, point)


def _roll_pitch(quat_xyzw: np.ndarray) -> tuple[float, float]:
    x, y, z, w = quat_xyzw
    roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2 * (w * y - z * x), -1, 1))
    return float(roll), float(pitch)


def _newton_stand(spec, times: tuple[float, ...]) -> list[tuple[float, float, float]]:
    """Base (height, roll, pitch) at each of ``times`` [s] of one Newton run under the spec's PD from the spawn pose."""
    import newton

    from decap_diff.sim.model import SimCfg, build_model

    cfg = SimCfg(device="cpu", world_count=1)
    model, _ = build_model(spec, cfg)
    solver = newton.solvers.SolverMuJoCo(model, nconmax=cfg.contacts_per_world, njmax=cfg.constraints_per_world)
    state, next_state, control = model.state(), model.state(), model.control()
    kp, kd = spec.per_joint(spec.kp), spec.per_joint(spec.kd)
    target = spec.per_joint(spec.default_joint_pos)
    limit = np.array([j.effort for j in spec.actuated_joints])
    force = np.zeros(model.joint_dof_count, dtype=np.float32)
    samples, step = [], 0
    for t in times:
        for _ in range(round(t / cfg.dt) - step):
            q, qd = state.joint_q.numpy(), state.joint_qd.numpy()
            force[6:] = np.clip(kp * (target - q[7:]) - kd * qd[6:], -limit, limit)
            control.joint_f.assign(force)
            solver.step(state, next_state, control, None, cfg.dt)
            state, next_state = next_state, state
        step = round(t / cfg.dt)
        q = state.joint_q.numpy()
        samples.append((float(q[2]), *_roll_pitch(q[3:7])))
    return samples


def _drake_stand(spec, times: tuple[float, ...]) -> list[tuple[float, float, float]]:
    """Base (height, roll, pitch) at each of ``times`` [s] of one Drake run (built-in joint PD, same gains)."""
    from pydrake.systems.analysis import Simulator

    from verify.drake_plant import build_twin, set_standing_state

    twin = build_twin(spec, dt=0.002)
    plant = twin.plant
    context = twin.diagram.CreateDefaultContext()
    set_standing_state(twin, spec, context)
    plant_context = plant.GetMyMutableContextFromRoot(context)
    plant.get_actuation_input_port(twin.robot).FixValue(plant_context, np.zeros(spec.dof_count))
    desired = np.zeros(2 * spec.dof_count)
    desired[twin.actuator_index] = spec.per_joint(spec.default_joint_pos)
    plant.get_desired_state_input_port(twin.robot).FixValue(plant_context, desired)
    simulator = Simulator(twin.diagram, context)
    samples = []
    for t in times:
        simulator.AdvanceTo(t)
        pose = plant.EvalBodyPoseInWorld(plant_context, plant.GetBodyByName(spec.base, twin.robot))
        w, x, y, z = pose.rotation().ToQuaternion().wxyz()
        samples.append((float(pose.translation()[2]), *_roll_pitch(np.array([x, y, z, w]))))
    return samples


STAND_TIMES = (0.25, 0.5, 1.0)


@pytest.mark.parametrize("name", ROBOTS)
def test_pd_stand_agrees(name):
    """Same gains, 1 s from the spawn pose: both simulators go through the same motion (base height within 2 cm,
    roll and pitch within 0.05 rad at 0.25, 0.5 and 1 s) and, unless the robot is in ``PD_STAND_FALLS``, end upright."""
    spec = get_spec(name)
    newton_samples = _newton_stand(spec, STAND_TIMES)
    drake_samples = _drake_stand(spec, STAND_TIMES)
    for t, newton_sample, drake_sample in zip(STAND_TIMES, newton_samples, drake_samples, strict=True):
        (newton_h, *newton_angles), (drake_h, *drake_angles) = newton_sample, drake_sample
        assert abs(newton_h - drake_h) <= 0.02, (t, newton_sample, drake_sample)
        np.testing.assert_allclose(newton_angles, drake_angles, atol=0.05, err_msg=f"roll, pitch at {t} s")
    if name not in PD_STAND_FALLS:
        for angle in (*newton_samples[-1][1:], *drake_samples[-1][1:]):
            assert abs(angle) < 0.1, (newton_samples[-1], drake_samples[-1])


def test_matrix_to_rpy_inverts_rpy_to_matrix():
    """Round trip, including gimbal lock (pitch ±pi/2, Cassie's leg frames), where only roll ∓ yaw is defined."""
    rng = np.random.default_rng(0)
    cases = [tuple(rng.uniform([-np.pi, -np.pi / 2, -np.pi], [np.pi, np.pi / 2, np.pi])) for _ in range(20)]
    cases += [(0.3, np.pi / 2, -0.2), (0.3, -np.pi / 2, -0.2), (0.0, np.pi / 2 - 1e-7, 0.0), (0.0, np.pi / 2, 0.0)]
    for rpy in cases:
        rot = rpy_to_matrix(rpy)
        np.testing.assert_allclose(rpy_to_matrix(matrix_to_rpy(rot)), rot, atol=1e-12, err_msg=str(rpy))
    # At pitch +pi/2 the angle kept is roll - yaw (0.5), at -pi/2 roll + yaw (0.1); yaw is set to 0.
    np.testing.assert_allclose(matrix_to_rpy(rpy_to_matrix((0.3, np.pi / 2, -0.2))), (0.5, np.pi / 2, 0.0), atol=1e-12)
    np.testing.assert_allclose(matrix_to_rpy(rpy_to_matrix((0.3, -np.pi / 2, -0.2))), (0.1, -np.pi / 2, 0.0),
                               atol=1e-12)


# --- bad specs ---------------------------------------------------------------------------------------------------


def _with_link(spec, name: str, **changes):
    links = tuple(dataclasses.replace(link, **changes) if link.name == name else link for link in spec.links)
    return dataclasses.replace(spec, links=links)


def test_missing_figure_is_named():
    spec = get_spec("go1")
    joints = tuple(dataclasses.replace(j, effort=None) if j.name == "FR_calf_joint" else j for j in spec.joints)
    with pytest.raises(SpecError, match="FR_calf_joint.*effort"):
        dataclasses.replace(spec, joints=joints).validate()


def test_non_positive_definite_inertia_is_named():
    spec = get_spec("go1")
    bad = Inertial(1.0, (0.0, 0.0, 0.0), (1e-3, 1e-3, 1e-3, 2e-3, 0.0, 0.0))  # eigenvalues -1e-3, 1e-3, 3e-3
    with pytest.raises(SpecError, match="RL_thigh.*not positive definite"):
        _with_link(spec, "RL_thigh", inertial=bad).validate()


def test_triangle_inequality_is_checked():
    spec = get_spec("go1")
    bad = Inertial(1.0, (0.0, 0.0, 0.0), (1e-3, 1e-3, 3e-3, 0.0, 0.0, 0.0))  # 1e-3 + 1e-3 < 3e-3
    with pytest.raises(SpecError, match="trunk.*triangle"):
        _with_link(spec, "trunk", inertial=bad).validate()


def test_unknown_joint_name_is_named():
    spec = get_spec("go1")
    kp = dict(spec.kp, FL_knee_joint=20.0)
    with pytest.raises(SpecError, match="FL_knee_joint"):
        dataclasses.replace(spec, kp=kp).validate()


def test_unknown_robot_lists_valid_ones():
    with pytest.raises(ValueError, match="go1_decap"):
        get_spec("go2")
