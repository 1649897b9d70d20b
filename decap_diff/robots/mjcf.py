"""Read an MJCF file into the importer's :class:`~decap_diff.robots.importer.ParsedRobot`, through MuJoCo's compiler.

``mujoco.MjModel.from_xml_path`` resolves defaults, includes, angle units and inertias (given, or computed from
geoms), so the figures read here are the ones MuJoCo itself simulates. Frames: a spec link's frame is its body's
frame moved to the body's hinge anchor (the spec puts a joint at its child link's origin); a body without a joint is
welded to its parent. Effort limits come from the actuators on a joint (a motor's ``ctrlrange`` x gear, a
``forcerange`` x gear, the joint's ``actuatorfrcrange``: the smallest); MJCF has no velocity limits. A keyframe
called ``home`` gives the default pose.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from decap_diff.robots.importer import ParsedLink, ParsedRobot, RobotFileError, moved_shape, rotated_inertial
from decap_diff.robots.spec import Joint, Shape, matrix_to_rpy

HOME_KEY = "home"
"""Name of the keyframe read as the default pose (MuJoCo Menagerie's convention)."""


def read_mjcf(path: str | Path) -> ParsedRobot:
    """Bodies (mass properties, collision geoms), hinges and the ``home`` pose of the MJCF model at ``path``.

    Raises:
        RobotFileError: naming the file and the body, joint or constraint that a spec cannot express.
    """
    import mujoco

    path = Path(path)
    try:
        model = mujoco.MjModel.from_xml_path(str(path))
    except ValueError as error:
        raise RobotFileError(f"{path}: MuJoCo cannot compile it: {error}") from None
    if model.neq:
        raise RobotFileError(f"{path}: equality constraint '{model.equality(0).name or 0}' couples bodies or joints "
                             "(a closed loop); the spec is an open tree")
    if model.ntendon:
        raise RobotFileError(f"{path}: tendon '{model.tendon(0).name or 0}' couples joints; the spec cannot express it")
    names = [_named(path, "body", model.body(b).name, b) for b in range(model.nbody)]
    anchors = np.zeros((model.nbody, 3))  # hinge anchor in its body's frame: where the spec's link frame sits
    hinge = {}
    root = None
    for b in range(1, model.nbody):
        count, first = int(model.body_jntnum[b]), int(model.body_jntadr[b])
        if count > 1:
            raise RobotFileError(f"{path}: body '{names[b]}' has {count} joints; the spec needs one joint per link "
                                 "(split it into bodies)")
        kind = int(model.jnt_type[first]) if count else None
        if kind == int(mujoco.mjtJoint.mjJNT_FREE):
            if model.body_parentid[b] != 0 or root is not None:
                raise RobotFileError(f"{path}: body '{names[b]}' has a free joint; only one top-level body may float")
            root = b
        elif kind == int(mujoco.mjtJoint.mjJNT_HINGE):
            hinge[b] = first
            anchors[b] = model.jnt_pos[first]
        elif kind is not None:
            raise RobotFileError(f"{path}: joint '{model.joint(first).name}' of body '{names[b]}' is a "
                                 f"{mujoco.mjtJoint(kind).name[6:].lower()} joint; the spec has hinges (revolute) and "
                                 "welds only")
    if root is None:
        raise RobotFileError(f"{path}: no body has a free joint; the spec's base floats (add <freejoint/> to it)")
    for b in range(1, model.nbody):
        if model.body_parentid[b] == 0 and b != root:
            raise RobotFileError(f"{path}: body '{names[b]}' is fixed to the world; the model must be one floating "
                                 "robot")
    effort = _effort_limits(model)
    links, joints = [], []
    for b in range(1, model.nbody):
        links.append(_link(path, model, b, names[b], anchors[b]))
        if b == root:
            continue
        parent = int(model.body_parentid[b])
        rot = _matrix(model.body_quat[b])
        origin = model.body_pos[b] + rot @ anchors[b] - anchors[parent]
        frame = {"parent": names[parent], "child": names[b], "origin": tuple(float(x) for x in origin),
                 "rpy": matrix_to_rpy(rot)}
        if b not in hinge:
            joints.append(Joint(name=f"{names[b]}_weld", fixed=True, **frame))
            continue
        j = hinge[b]
        name = _named(path, "joint", model.joint(j).name, j)
        if not model.jnt_limited[j]:
            raise RobotFileError(f"{path}: joint '{name}' has no range (limited false): the spec needs position limits")
        dof = int(model.jnt_dofadr[j])
        joints.append(Joint(name=name, **frame, axis=tuple(float(x) for x in model.jnt_axis[j]),
                            lower=float(model.jnt_range[j, 0]), upper=float(model.jnt_range[j, 1]),
                            effort=effort.get(j), velocity=None, armature=float(model.dof_armature[dof]),
                            damping=float(model.dof_damping[dof]), friction=float(model.dof_frictionloss[dof])))
    pose = {}
    for k in range(model.nkey):
        if model.key(k).name == HOME_KEY:
            pose = {model.joint(j).name: float(model.key_qpos[k, model.jnt_qposadr[j]]) for j in hinge.values()}
    return ParsedRobot(source=path, kind="MJCF", links=tuple(links), joints=tuple(joints), root=names[root],
                       pose=pose)


def _named(path: Path, what: str, name: str, index: int) -> str:
    if index == 0 and what == "body":
        return "world"
    if not name:
        raise RobotFileError(f"{path}: {what} #{index} has no name; every body and joint needs one")
    return name


def _matrix(quat_wxyz: np.ndarray) -> np.ndarray:
    import mujoco

    rot = np.zeros(9)
    mujoco.mju_quat2Mat(rot, np.asarray(quat_wxyz, dtype=float))
    return rot.reshape(3, 3)


def _effort_limits(model) -> dict[int, float]:
    """Joint id -> the smallest actuator torque bound on it [N·m] (joints without one are left out)."""
    import mujoco

    limits: dict[int, list[float]] = {}
    for j in range(model.njnt):
        if model.jnt_actfrclimited[j]:
            limits.setdefault(j, []).append(float(np.abs(model.jnt_actfrcrange[j]).max()))
    for a in range(model.nu):
        if model.actuator_trntype[a] != int(mujoco.mjtTrn.mjTRN_JOINT):
            continue
        j, gear = int(model.actuator_trnid[a, 0]), abs(float(model.actuator_gear[a, 0]))
        if model.actuator_forcelimited[a]:
            limits.setdefault(j, []).append(gear * float(np.abs(model.actuator_forcerange[a]).max()))
        motor = (model.actuator_gaintype[a] == int(mujoco.mjtGain.mjGAIN_FIXED)
                 and model.actuator_biastype[a] == int(mujoco.mjtBias.mjBIAS_NONE))
        if motor and model.actuator_ctrllimited[a]:
            limits.setdefault(j, []).append(gear * float(model.actuator_gainprm[a, 0])
                                            * float(np.abs(model.actuator_ctrlrange[a]).max()))
    return {j: min(values) for j, values in limits.items()}


def _link(path: Path, model, b: int, name: str, anchor: np.ndarray) -> ParsedLink:
    import mujoco

    mass = float(model.body_mass[b])
    inertial = None
    if mass > 0:
        inertial = rotated_inertial(mass, model.body_ipos[b] - anchor, np.diag(model.body_inertia[b]),
                                    _matrix(model.body_iquat[b]))
    shapes, meshes = [], []
    kinds = {int(mujoco.mjtGeom.mjGEOM_SPHERE): "sphere", int(mujoco.mjtGeom.mjGEOM_CAPSULE): "capsule",
             int(mujoco.mjtGeom.mjGEOM_CYLINDER): "cylinder", int(mujoco.mjtGeom.mjGEOM_BOX): "box"}
    for g in range(model.ngeom):
        if model.geom_bodyid[g] != b or not (model.geom_contype[g] or model.geom_conaffinity[g]):
            continue  # another body's, or visual only
        label = f"body '{name}' geom '{model.geom(g).name or g}'"
        kind, size = int(model.geom_type[g]), model.geom_size[g]
        if kind == int(mujoco.mjtGeom.mjGEOM_MESH):
            meshes.append(f"{label}: mesh '{model.mesh(model.geom_dataid[g]).name}'")
            continue
        if kind not in kinds:
            raise RobotFileError(f"{path}: {label} is a {mujoco.mjtGeom(kind).name[7:].lower()}; collision shapes "
                                 "must be boxes, spheres, cylinders, capsules (or meshes, with --drop-meshes)")
        own = {"sphere": (size[0],), "capsule": (size[0], 2 * size[1]), "cylinder": (size[0], 2 * size[1]),
               "box": tuple(2 * size)}[kinds[kind]]  # MuJoCo sizes are half lengths
        shape = Shape(kinds[kind], tuple(float(s) for s in own))
        shapes.append(moved_shape(shape, _matrix(model.geom_quat[g]), model.geom_pos[g] - anchor, f"{path}: {label}"))
    return ParsedLink(name=name, inertial=inertial, shapes=tuple(shapes), meshes=tuple(meshes))
