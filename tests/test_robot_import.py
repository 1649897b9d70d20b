"""Robots from files: a small quadruped written here as URDF (and as its MJCF twin) is imported, its figures checked
against the numbers written in it, generated into USD/SDF and loaded by Newton and Drake; what a spec cannot express
is refused with the element named."""

from __future__ import annotations

import math

import numpy as np
import pytest

from decap_diff.robots import ROBOT_PATH_ENV, generate, get_spec, robot_names
from decap_diff.robots.importer import RobotFileError, import_robot, main, read_robot_file
from decap_diff.robots.spec import SpecError, standing_height
from decap_diff.robots.spec_file import read_spec, write_spec

LEGS = (("FL", 1, 1), ("FR", 1, -1), ("RL", -1, 1), ("RR", -1, -1))  # prefix, front +1 / rear -1, left +1 / right -1
GAINS = ["--kp", "20", "--kd", "0.5"]
POSE = ["--default-pose", "*_thigh_joint=0.8", "*_calf_joint=-1.5"]
LEG = 0.15  # thigh and calf length [m]


def quadruped_urdf() -> str:
    """8 kg: a 4 kg body (its inertial turned by a yaw of 90°), a massless root and IMU frame, and 4 legs of 1 kg."""
    legs = []
    for leg, front, left in LEGS:
        legs.append(f"""
  <link name="{leg}_hip">
    <inertial><mass value="0.3"/><inertia ixx="3e-4" iyy="3e-4" izz="3e-4" ixy="0" ixz="0" iyz="0"/></inertial>
    <collision><origin rpy="0 1.5707963267948966 0"/><geometry><cylinder radius="0.03" length="0.04"/></geometry>
    </collision>
  </link>
  <link name="{leg}_thigh">
    <inertial><origin xyz="0 0 -0.075"/><mass value="0.5"/>
      <inertia ixx="2e-3" iyy="2e-3" izz="3e-4" ixy="0" ixz="0" iyz="0"/></inertial>
    <visual><geometry><mesh filename="thigh.stl"/></geometry></visual>
    <collision><origin xyz="0 0 -0.075"/><geometry><capsule radius="0.02" length="0.11"/></geometry></collision>
  </link>
  <link name="{leg}_calf">
    <inertial><origin xyz="0 0 -0.075"/><mass value="0.15"/>
      <inertia ixx="5e-4" iyy="5e-4" izz="5e-5" ixy="0" ixz="0" iyz="0"/></inertial>
    <collision><origin xyz="0 0 -0.07"/><geometry><cylinder radius="0.012" length="0.1"/></geometry></collision>
  </link>
  <link name="{leg}_foot">
    <inertial><mass value="0.05"/><inertia ixx="8e-6" iyy="8e-6" izz="8e-6" ixy="0" ixz="0" iyz="0"/></inertial>
    <collision><geometry><sphere radius="0.02"/></geometry></collision>
  </link>
  <joint name="{leg}_hip_joint" type="revolute">
    <parent link="body"/><child link="{leg}_hip"/><origin xyz="{0.15 * front} {0.08 * left} 0"/><axis xyz="1 0 0"/>
    <limit lower="-0.8" upper="0.8" effort="20" velocity="25"/><dynamics damping="0.01" friction="0.1"/>
  </joint>
  <joint name="{leg}_thigh_joint" type="revolute">
    <parent link="{leg}_hip"/><child link="{leg}_thigh"/><origin xyz="0 {0.05 * left} 0"/><axis xyz="0 1 0"/>
    <limit lower="-1.5" upper="3.0" effort="20" velocity="25"/>
  </joint>
  <joint name="{leg}_calf_joint" type="revolute">
    <parent link="{leg}_thigh"/><child link="{leg}_calf"/><origin xyz="0 0 -{LEG}"/><axis xyz="0 1 0"/>
    <limit lower="-2.6" upper="-0.9" effort="30" velocity="20"/>
  </joint>
  <joint name="{leg}_foot_fixed" type="fixed">
    <parent link="{leg}_calf"/><child link="{leg}_foot"/><origin xyz="0 0 -{LEG}"/>
  </joint>""")
    return f"""<?xml version="1.0"?>
<robot name="tinyquad">
  <link name="base"/>
  <link name="body">
    <inertial><origin xyz="0.01 0 0" rpy="0 0 1.5707963267948966"/><mass value="4.0"/>
      <inertia ixx="0.056667" iyy="0.016667" izz="0.066667" ixy="0" ixz="0" iyz="0"/></inertial>
    <collision><geometry><box size="0.4 0.2 0.1"/></geometry></collision>
  </link>
  <link name="imu">
    <inertial><mass value="0"/><inertia ixx="0" iyy="0" izz="0" ixy="0" ixz="0" iyz="0"/></inertial>
    <collision><origin xyz="0 0 0.06"/><geometry><box size="0.02 0.04 0.01"/></geometry></collision>
  </link>
  <joint name="base_fixed" type="fixed"><parent link="base"/><child link="body"/></joint>
  <joint name="imu_fixed" type="fixed">
    <parent link="body"/><child link="imu"/><origin xyz="0.1 0 0" rpy="0 0 1.5707963267948966"/>
  </joint>
{"".join(legs)}
</robot>
"""


def quadruped_mjcf() -> str:
    """The same robot in MJCF (without the IMU frame); the hips' hinges sit 1 cm off their bodies' origins."""
    legs = []
    for leg, front, left in LEGS:
        legs.append(f"""
      <body name="{leg}_hip" pos="{0.15 * front} {0.07 * left} 0">
        <joint name="{leg}_hip_joint" pos="0 {0.01 * left} 0" axis="1 0 0" range="-0.8 0.8" damping="0.01"
               frictionloss="0.1"/>
        <inertial pos="0 {0.01 * left} 0" mass="0.3" diaginertia="3e-4 3e-4 3e-4"/>
        <geom type="cylinder" size="0.03 0.02" pos="0 {0.01 * left} 0" euler="0 1.5707963267948966 0"/>
        <body name="{leg}_thigh" pos="0 {0.06 * left} 0">
          <joint name="{leg}_thigh_joint" axis="0 1 0" range="-1.5 3.0"/>
          <inertial pos="0 0 -0.075" mass="0.5" diaginertia="2e-3 2e-3 3e-4"/>
          <geom type="capsule" size="0.02 0.055" pos="0 0 -0.075"/>
          <body name="{leg}_calf" pos="0 0 -{LEG}">
            <joint name="{leg}_calf_joint" axis="0 1 0" range="-2.6 -0.9"/>
            <inertial pos="0 0 -0.075" mass="0.15" diaginertia="5e-4 5e-4 5e-5"/>
            <geom type="cylinder" size="0.012 0.05" pos="0 0 -0.07"/>
            <body name="{leg}_foot" pos="0 0 -{LEG}">
              <inertial pos="0 0 0" mass="0.05" diaginertia="8e-6 8e-6 8e-6"/>
              <geom type="sphere" size="0.02"/>
            </body>
          </body>
        </body>
      </body>""")
    motors = "".join(f"""
    <motor joint="{leg}_{part}_joint" gear="{gear}" ctrlrange="{-limit} {limit}"/>"""
                     for leg, _, _ in LEGS for part, gear, limit in (("hip", 1, 20), ("thigh", 2, 10), ("calf", 2, 15)))
    home = " ".join(["0 0 0.3 1 0 0 0"] + ["0 0.8 -1.5"] * 4)
    return f"""<mujoco model="tinyquad">
  <compiler angle="radian" inertiafromgeom="false"/>
  <worldbody>
    <geom name="floor" type="plane" size="5 5 0.1"/>
    <body name="body" pos="0 0 0.3">
      <freejoint/>
      <inertial pos="0.01 0 0" mass="4" fullinertia="0.016667 0.056667 0.066667 0 0 0"/>
      <geom type="box" size="0.2 0.1 0.05"/>
      <geom type="sphere" size="0.01" pos="0 0 0.1" contype="0" conaffinity="0"/>
      {"".join(legs)}
    </body>
  </worldbody>
  <actuator>{motors}
  </actuator>
  <keyframe><key name="home" qpos="{home}"/></keyframe>
</mujoco>
"""


@pytest.fixture(scope="module")
def imported(tmp_path_factory):
    """``tinyquad`` imported by the CLI into a robot folder on ``DECAP_DIFF_ROBOTS``, its models generated there."""
    folder = tmp_path_factory.mktemp("tinyquad")
    urdf = folder / "tinyquad.urdf"
    urdf.write_text(quadruped_urdf())
    out = folder / "robots"
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv(ROBOT_PATH_ENV, str(out))
        assert main([str(urdf), "--name", "tinyquad", "--out", str(out), *GAINS, *POSE]) == 0
        assert generate.main(["tinyquad"]) == 0
        yield get_spec("tinyquad"), out


def test_imported_figures_are_the_files(imported):
    spec, out = imported
    assert (out / "tinyquad.yaml").is_file() and (out / "usd/tinyquad.usda").is_file()
    assert (out / "sdf/tinyquad.sdf").is_file() and (out / "conf/robot/tinyquad.yaml").is_file()
    # The massless root 'base' hands the base to 'body'; the massless 'imu' frame merges into it.
    assert spec.base == "body"
    assert spec.link_names == ["body"] + [f"{leg}_{part}" for leg, _, _ in LEGS
                                          for part in ("hip", "thigh", "calf", "foot")]
    assert spec.total_mass == pytest.approx(4.0 + 4 * (0.3 + 0.5 + 0.15 + 0.05), abs=1e-12)
    body = spec.link("body")
    # The inertial frame's yaw of 90° swaps ixx and iyy.
    np.testing.assert_allclose(body.inertial.inertia, (0.016667, 0.056667, 0.066667, 0, 0, 0), atol=1e-15)
    assert body.inertial.com == (0.01, 0.0, 0.0)
    # The IMU's box, turned by the same yaw, lies on body's axes with its x and y extents swapped.
    assert [(s.kind, s.size, s.pos) for s in body.shapes] == [("box", (0.4, 0.2, 0.1), (0, 0, 0)),
                                                               ("box", (0.04, 0.02, 0.01), (0.1, 0, 0.06))]
    assert [(s.kind, s.axis) for s in spec.link("FR_hip").shapes] == [("cylinder", "x")]  # pitched by 90°
    assert spec.link("RL_thigh").shapes[0].size == (0.02, 0.11)
    assert spec.link("RL_calf").inertial.com == (0.0, 0.0, -0.075)
    assert spec.joint_names == [f"{leg}_{part}_joint" for leg, _, _ in LEGS for part in ("hip", "thigh", "calf")]
    for joint in spec.actuated_joints:
        part = joint.name.split("_")[1]
        assert (joint.lower, joint.upper) == {"hip": (-0.8, 0.8), "thigh": (-1.5, 3.0), "calf": (-2.6, -0.9)}[part]
        assert (joint.effort, joint.velocity) == {"hip": (20, 25), "thigh": (20, 25), "calf": (30, 20)}[part]
        assert (joint.damping, joint.friction) == ((0.01, 0.1) if part == "hip" else (0.0, 0.0))
        assert joint.armature == 0.0
    hip = next(j for j in spec.joints if j.name == "RR_hip_joint")
    assert hip.origin == (-0.15, -0.08, 0.0) and hip.axis == (1.0, 0.0, 0.0)
    assert spec.feet == ("FL_foot", "FR_foot", "RL_foot", "RR_foot") and spec.foot_radius == 0.02
    assert spec.default_joint_pos["FR_hip_joint"] == 0.0 and spec.default_joint_pos["RL_calf_joint"] == -1.5
    assert set(spec.kp.values()) == {20.0} and set(spec.prior_kd.values()) == {0.5}
    assert set(spec.deploy_kp.values()) == {5.0} and set(spec.deploy_kd.values()) == {0.5}
    assert spec.termination_links == ("body",)
    assert "RR_calf" in spec.penalised_links and "RR_foot" not in spec.penalised_links
    # Foot under the hip at thigh 0.8, calf -1.5 (legs in the x-z plane): 0.15 (cos 0.8 + cos 0.7), plus the radius.
    stand = LEG * (math.cos(0.8) + math.cos(0.7)) + 0.02
    assert standing_height(spec) == pytest.approx(stand, abs=1e-12)
    assert spec.spawn_height == pytest.approx(stand + 0.02, abs=1e-4)
    assert read_spec(out / "tinyquad.yaml") == spec


def test_newton_loads_the_imported_robot_and_it_stands(imported):
    """One world, 0.5 s under the spec's PD from the spawn pose: finite, upright, the base above its knees."""
    import newton

    from decap_diff.sim.model import SimCfg, build_model

    spec, _ = imported
    cfg = SimCfg(device="cpu", world_count=1)
    model, layout = build_model(spec, cfg)
    assert model.body_mass.numpy().sum() == pytest.approx(spec.total_mass, rel=1e-6)
    assert layout.joint_names == spec.joint_names
    np.testing.assert_allclose(model.joint_effort_limit.numpy()[6:], [j.effort for j in spec.actuated_joints])
    solver = newton.solvers.SolverMuJoCo(model, nconmax=cfg.contacts_per_world, njmax=cfg.constraints_per_world)
    state, next_state, control = model.state(), model.state(), model.control()
    kp, kd, target = spec.per_joint(spec.kp), spec.per_joint(spec.kd), spec.per_joint(spec.default_joint_pos)
    limit = np.array([j.effort for j in spec.actuated_joints])
    force = np.zeros(model.joint_dof_count, dtype=np.float32)
    for _ in range(100):
        q, qd = state.joint_q.numpy(), state.joint_qd.numpy()
        force[6:] = np.clip(kp * (target - q[7:]) - kd * qd[6:], -limit, limit)
        control.joint_f.assign(force)
        solver.step(state, next_state, control, None, cfg.dt)
        state, next_state = next_state, state
    q = state.joint_q.numpy()
    assert np.isfinite(q).all() and np.isfinite(state.joint_qd.numpy()).all()
    x, y, z, w = q[3:7]
    assert 1 - 2 * (x * x + y * y) > math.cos(0.1)  # base tilt under 0.1 rad
    assert 0.6 * standing_height(spec) < q[2] < spec.spawn_height


def test_drake_builds_the_imported_robot(imported):
    from verify.drake_plant import build_twin

    spec, _ = imported
    twin = build_twin(spec)
    context = twin.plant.CreateDefaultContext()
    assert twin.plant.CalcTotalMass(context) == pytest.approx(8.0, rel=1e-12)
    assert twin.plant.num_actuators() == spec.dof_count == 12


def test_imported_robot_config_composes(imported):
    """``robot=tinyquad`` from the folder's ``conf/`` (on Hydra's search path) selects the robot and its floor."""
    from hydra import compose, initialize_config_module
    from omegaconf import OmegaConf

    from decap_diff.conf.schema import register, validate

    _, out = imported
    register()
    with initialize_config_module("decap_diff.conf", version_base=None):
        cfg = OmegaConf.to_object(compose("config", overrides=[f"hydra.searchpath=[file://{out}/conf]",
                                                                "robot=tinyquad"]))
    validate(cfg)
    assert cfg.env.robot == "tinyquad" and cfg.sim.min_armature == 0.005  # the file gives no armature


def test_rules_for_what_urdf_does_not_give(tmp_path):
    """Default pose: 0 clipped into the limits; gains by pattern, later ones winning; deployment Kp = Kp / 4 where
    not given; the prior's gains are the position gains."""
    path = tmp_path / "tinyquad.urdf"
    path.write_text(quadruped_urdf())
    spec = import_robot(read_robot_file(path), "quad", kp={"*": 20, "*_calf_joint": 32}, kd=0.5,
                        armature={"*_calf_joint": 0.01}, deploy_kp={"*_hip_joint": 3},
                        termination_links=["body", "*_thigh"])
    assert spec.default_joint_pos["FL_thigh_joint"] == 0.0 and spec.default_joint_pos["FL_calf_joint"] == -0.9
    assert spec.kp["RR_calf_joint"] == 32 and spec.kp["RR_thigh_joint"] == 20 and spec.deploy_kp["RR_calf_joint"] == 8
    assert spec.deploy_kp["RR_hip_joint"] == 3 and spec.prior_kp == spec.kp
    assert [j.armature for j in spec.actuated_joints[:3]] == [0.0, 0.0, 0.01]
    assert spec.termination_links == ("body", "FL_thigh", "FR_thigh", "RL_thigh", "RR_thigh")
    with pytest.raises(RobotFileError, match="--kp: 'knee' matches no actuated joint"):
        import_robot(read_robot_file(path), "quad", kp={"knee": 1}, kd=0.5)


def _broken(text: str, old: str, new: str) -> str:
    assert old in text, old
    return text.replace(old, new, 1)


BROKEN_URDF = {
    "continuous": (('name="FR_calf_joint" type="revolute"', 'name="FR_calf_joint" type="continuous"'),
                   r"<joint name='FR_calf_joint' type='continuous'> has no position limits"),
    "prismatic": (('name="RL_hip_joint" type="revolute"', 'name="RL_hip_joint" type="prismatic"'),
                  r"<joint name='RL_hip_joint' type='prismatic'> slides"),
    "no inertial": (('<inertial><origin xyz="0 0 -0.075"/><mass value="0.5"/>\n      '
                     '<inertia ixx="2e-3" iyy="2e-3" izz="3e-4" ixy="0" ixz="0" iyz="0"/></inertial>', ''),
                    r"link 'FL_thigh' has no mass .* moves on joint 'FL_thigh_joint'"),
    "closed loop": (('<child link="FR_foot"/>', '<child link="FL_foot"/>'),
                    r"link 'FL_foot' is the child of joints 'FL_foot_fixed' and 'FR_foot_fixed': a closed loop"),
    "mesh": (('<geometry><box size="0.4 0.2 0.1"/></geometry>', '<geometry><mesh filename="body.stl"/></geometry>'),
             r"link 'body' has a mesh collision .*body.stl.*--drop-meshes"),
    "tilted": (('<collision><origin xyz="0 0 -0.07"/>', '<collision><origin xyz="0 0 -0.07" rpy="0.3 0 0"/>'),
               r"<link name='FL_calf'> <collision> 0: a cylinder tilted off the link's axes"),
    "name": (('"RR_hip_joint"', '"RR-hip"'), r"name 'RR-hip' must be letters, digits and underscores"),
    "no effort": (('effort="30" velocity="20"', 'velocity="20"'), r"joint 'FL_calf_joint' has no effort limit"),
}


@pytest.mark.parametrize("case", sorted(BROKEN_URDF))
def test_what_a_spec_cannot_express_is_refused_by_name(tmp_path, case):
    (old, new), message = BROKEN_URDF[case]
    path = tmp_path / "broken.urdf"
    path.write_text(_broken(quadruped_urdf(), old, new))
    with pytest.raises(RobotFileError, match=message):
        import_robot(read_robot_file(path), "broken", kp=20, kd=0.5)


def test_cli_reports_a_refusal_and_writes_nothing(tmp_path, capsys):
    path = tmp_path / "broken.urdf"
    path.write_text(_broken(quadruped_urdf(), 'name="FR_calf_joint" type="revolute"',
                            'name="FR_calf_joint" type="continuous"'))
    assert main([str(path), "--name", "broken", "--out", str(tmp_path / "out"), *GAINS]) == 2
    assert "FR_calf_joint" in capsys.readouterr().err
    assert not (tmp_path / "out" / "broken.yaml").exists()
    assert main([str(path), "--name", "go1", "--out", str(tmp_path / "out"), *GAINS]) == 2  # a robot's name
    assert "exists already" in capsys.readouterr().err


def test_mjcf_twin_gives_the_urdf_figures(tmp_path):
    """MuJoCo's compiled figures of the MJCF twin give the URDF's spec: frames moved to the hinge anchors, efforts
    from the motors (ctrlrange x gear), the default pose from the ``home`` keyframe."""
    (tmp_path / "quad.urdf").write_text(quadruped_urdf())
    (tmp_path / "quad.xml").write_text(quadruped_mjcf())
    urdf = import_robot(read_robot_file(tmp_path / "quad.urdf"), "quad", kp=20, kd=0.5,
                        default_pose={"*_thigh_joint": 0.8, "*_calf_joint": -1.5})
    mjcf = import_robot(read_robot_file(tmp_path / "quad.xml"), "quad", kp=20, kd=0.5,
                        velocity={"*": 25, "*_calf_joint": 20})
    assert mjcf.link_names == urdf.link_names and mjcf.joint_names == urdf.joint_names
    for a, b in zip(mjcf.links, urdf.links, strict=True):
        assert a.inertial.mass == pytest.approx(b.inertial.mass, rel=1e-12), a.name
        np.testing.assert_allclose(a.inertial.com, b.inertial.com, atol=1e-12, err_msg=a.name)
        np.testing.assert_allclose(a.inertial.inertia, b.inertial.inertia, atol=1e-9, err_msg=a.name)
        if a.name != "body":  # the URDF's body also carries the IMU's box
            assert [(s.kind, s.axis) for s in a.shapes] == [(s.kind, s.axis) for s in b.shapes], a.name
            for s, t in zip(a.shapes, b.shapes, strict=True):
                np.testing.assert_allclose(s.size + s.pos, t.size + t.pos, atol=1e-12, err_msg=a.name)
    for a, b in zip(mjcf.actuated_joints, urdf.actuated_joints, strict=True):
        np.testing.assert_allclose(a.origin, b.origin, atol=1e-12, err_msg=a.name)
        np.testing.assert_allclose(a.axis, b.axis, atol=1e-12, err_msg=a.name)
        assert (a.lower, a.upper, a.effort, a.velocity) == (b.lower, b.upper, b.effort, b.velocity), a.name
        assert (a.damping, a.friction) == pytest.approx((b.damping, b.friction), abs=1e-12), a.name
    assert mjcf.default_joint_pos == pytest.approx(urdf.default_joint_pos, abs=1e-12)
    assert mjcf.spawn_height == urdf.spawn_height and mjcf.total_mass == pytest.approx(8.0, rel=1e-12)


@pytest.mark.parametrize("case", ["equality", "slide"])
def test_mjcf_loops_and_slide_joints_are_refused(tmp_path, case):
    text = quadruped_mjcf()
    if case == "equality":
        text = _broken(text, "</actuator>", '</actuator>\n  <equality><connect name="rod" body1="FL_foot" '
                                            'body2="FR_foot" anchor="0 0 0"/></equality>')
        message = "equality constraint 'rod' .* closed loop"
    else:
        text = _broken(text, '<joint name="RR_hip_joint"', '<joint name="RR_hip_joint" type="slide"')
        text = _broken(text, '<motor joint="RR_hip_joint" gear="1" ctrlrange="-20 20"/>', "")
        message = "joint 'RR_hip_joint' of body 'RR_hip' is a slide joint"
    path = tmp_path / "quad.xml"
    path.write_text(text)
    with pytest.raises(RobotFileError, match=message):
        read_robot_file(path)


def test_spec_files_round_trip_every_robot(tmp_path):
    for name in robot_names():
        spec = get_spec(name)
        assert read_spec(write_spec(spec, tmp_path / f"{name}.yaml")) == spec, name


def test_registry_refuses_a_second_robot_of_one_name(tmp_path, monkeypatch):
    go1 = get_spec("go1")
    write_spec(go1, tmp_path / "go1.yaml")
    write_spec(go1, tmp_path / "elsewhere" / "other.yaml")
    monkeypatch.setenv(ROBOT_PATH_ENV, str(tmp_path))
    with pytest.raises(ValueError, match="robot 'go1' is defined twice"):
        get_spec("go1")
    monkeypatch.setenv(ROBOT_PATH_ENV, str(tmp_path / "missing"))
    with pytest.raises(ValueError, match="DECAP_DIFF_ROBOTS names .*missing.*not a folder"):
        robot_names()
    with pytest.raises(SpecError, match="name 'go1' must be the file's name 'other'"):
        read_spec(tmp_path / "elsewhere" / "other.yaml")


def test_clone_takes_a_robot_into_the_package_and_an_installed_copy_asks_for_a_folder(tmp_path, monkeypatch, capsys):
    """Without ``--out``: the spec into ``robots/imported/`` (read by the registry, models in ``assets/``), the Hydra
    config into ``conf/robot/``; nothing is overwritten without ``--force``. An installed copy needs ``--out``."""
    import decap_diff.paths
    import decap_diff.robots
    from decap_diff.robots import asset_path

    urdf = tmp_path / "tinyquad.urdf"
    urdf.write_text(quadruped_urdf())
    monkeypatch.setattr(decap_diff.robots, "IMPORTED_ROOT", tmp_path / "package/robots/imported")
    monkeypatch.setattr(decap_diff.paths, "PACKAGE_ROOT", tmp_path / "package")
    assert main([str(urdf), "--name", "quad", *GAINS, *POSE]) == 0
    assert (tmp_path / "package/robots/imported/quad.yaml").is_file()
    assert "robot: quad" in (tmp_path / "package/conf/robot/quad.yaml").read_text()
    assert get_spec("quad").total_mass == pytest.approx(8.0) and asset_path("quad", "usd").parent.name == "usd"
    assert asset_path("quad", "sdf") == decap_diff.paths.ASSET_ROOT / "sdf/quad.sdf"
    assert main([str(urdf), "--name", "quad", *GAINS, *POSE]) == 2
    assert "pass --force" in capsys.readouterr().err
    assert main([str(urdf), "--name", "quad", "--force", *GAINS, *POSE]) == 0
    monkeypatch.setattr(decap_diff.paths, "SOURCE_TREE", False)
    assert main([str(urdf), "--name", "quad2", *GAINS]) == 2
    assert "pass --out DIR" in capsys.readouterr().err
