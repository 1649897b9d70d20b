"""Robots from files: a URDF or MJCF model becomes a figure spec that the generator turns into the twins.

``python -m decap_diff.robots.import FILE --name NAME --kp KP --kd KD`` reads ``FILE`` (URDF by
:mod:`decap_diff.robots.urdf`, MJCF by :mod:`decap_diff.robots.mjcf`), maps it onto a
:class:`~decap_diff.robots.spec.RobotSpec` and writes that spec as YAML (:mod:`decap_diff.robots.spec_file`) plus a
Hydra robot config for training. ``python -m decap_diff.robots.generate NAME`` then writes the USD and SDF models.
(``import`` is a Python keyword: this module holds the code, ``decap_diff/robots/import.py`` only runs :func:`main`.)

How a file maps onto a spec:
- Links become links (mass, centre of mass, inertia rotated into the link frame), collision primitives (box, sphere,
  cylinder, capsule) become shapes; a shape must lie along the link's axes. Visual elements are ignored; a mesh
  collision is an error unless ``--drop-meshes``.
- The root link floats (the spec's base). Revolute joints with limits become actuated joints, in depth-first order
  from the base (children in file order), as Newton orders them; fixed joints become welds.
- A link without mass (no inertial, or mass 0) on a fixed joint is a frame of its parent: merged into it (its
  shapes and children move to the parent). A massless base with one fixed child hands the base to that child.
- Feet: the leaf links below a revolute joint (or ``--feet``); each carries a collision sphere centred on its frame
  (or gets one of ``--foot-radius``), all of one radius.
- Not in the files, so given or set by a rule: the gains (``--kp``/``--kd`` required; the DecAP prior uses them,
  the deployment PD takes Kp/4 and Kd unless given), the default pose (``--default-pose``, else MJCF's ``home``
  keyframe, else each joint's 0 clipped into its limits), the spawn height (2 cm above the default pose's first
  ground contact), armature (URDF: 0), velocity limits (MJCF: ``--velocity`` required), the ground friction (1.0),
  the termination links (the base) and the penalised links (the other links with shapes, feet excepted).
- Refused, with the element named: prismatic, continuous, planar, floating, ball and mimic joints, a second joint
  on one link, closed loops (a link with two parents, MJCF equality constraints), a moving link without mass.
"""

from __future__ import annotations

import argparse
import fnmatch
import hashlib
import math
import re
import sys
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from decap_diff.robots.spec import (
    Inertial,
    Joint,
    Link,
    RobotSpec,
    Shape,
    SpecError,
    matrix_to_rpy,
    rpy_to_matrix,
    standing_height,
)

PerJoint = float | Mapping[str, float]
"""One value for every actuated joint, or joint-name patterns (``fnmatch``, later ones win) -> value."""

SPAWN_CLEARANCE = 0.02
"""Spawn height above the default pose's first ground contact [m] (Go1: first contact 0.322 m, spawn 0.34 m)."""

_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]*\Z")  # USD prim names, which the generator builds from these names
_AXIS_TOL = math.cos(2e-3)  # a shape axis within 2 mrad (0.11°) of a link axis is taken as that axis


class RobotFileError(SpecError):
    """A robot file holds what a figure spec cannot express, or lacks a figure the spec needs."""


@dataclass(frozen=True)
class ParsedLink:
    """A link as read from a file.

    Attributes:
        name: Link (URDF) or body (MJCF) name.
        inertial: Mass properties in the link frame; None when the file gives the link no mass.
        shapes: Collision primitives in the link frame.
        meshes: Descriptions of mesh collisions, which a spec cannot hold (dropped with ``drop_meshes``).
    """

    name: str
    inertial: Inertial | None
    shapes: tuple[Shape, ...] = ()
    meshes: tuple[str, ...] = ()


@dataclass(frozen=True)
class ParsedRobot:
    """A robot model as read from a file, before the spec's rules are applied.

    Attributes:
        source: The file.
        kind: ``"URDF"`` or ``"MJCF"``.
        links: Links in file order.
        joints: Revolute and fixed joints in file order, frames as the spec's (child frame = joint frame); limits,
            effort and velocity are None where the file has none.
        root: The floating base when the file names it (MJCF's free joint); None: the link without a parent.
        pose: Default joint angles the file gives [rad] (MJCF's ``home`` keyframe); URDF has none.
    """

    source: Path
    kind: str
    links: tuple[ParsedLink, ...]
    joints: tuple[Joint, ...]
    root: str | None = None
    pose: Mapping[str, float] = field(default_factory=dict)


# --- placing shapes -----------------------------------------------------------------------------------------------


def moved_shape(shape: Shape, rot: np.ndarray, pos: np.ndarray, where: str) -> Shape:
    """``shape`` given in a frame that sits at ``pos`` with orientation ``rot`` in the link frame, in the link frame.

    A box, cylinder or capsule must stay along the link's axes (the spec's shapes have no rotation).

    Raises:
        RobotFileError: naming ``where`` when the shape would be tilted off the link's axes.
    """
    rot = np.asarray(rot, dtype=float)
    centre = _clean(rot @ np.asarray(shape.pos, dtype=float) + np.asarray(pos, dtype=float), 1e-12)
    if shape.kind == "sphere":
        return Shape("sphere", shape.size, centre)
    if shape.kind in ("cylinder", "capsule"):
        axis = _aligned_axis(rot @ _UNIT[shape.axis], shape, where)
        return Shape(shape.kind, shape.size, centre, "xyz"[axis])
    size = [0.0, 0.0, 0.0]
    for own, extent in enumerate(shape.size):
        size[_aligned_axis(rot[:, own], shape, where)] = extent
    return Shape("box", tuple(size), centre)


_UNIT = {"x": np.array([1.0, 0.0, 0.0]), "y": np.array([0.0, 1.0, 0.0]), "z": np.array([0.0, 0.0, 1.0])}


def _aligned_axis(direction: np.ndarray, shape: Shape, where: str) -> int:
    index = int(np.argmax(np.abs(direction)))
    if abs(direction[index]) < _AXIS_TOL:
        raise RobotFileError(f"{where}: a {shape.kind} tilted off the link's axes (axis {np.round(direction, 4)}) "
                             "cannot be expressed: spec shapes have no rotation")
    return index


def rotated_inertial(mass: float, com, inertia: np.ndarray, rot: np.ndarray) -> Inertial:
    """Mass properties whose inertia tensor [kg·m²] (about the COM) is given in a frame rotated by ``rot``."""
    tensor = rot @ np.asarray(inertia, dtype=float) @ rot.T
    t = _clean(tensor.ravel(), 1e-12 * float(np.abs(tensor).max()))
    return Inertial(float(mass), tuple(float(c) for c in com), (t[0], t[4], t[8], t[1], t[2], t[5]))


def _clean(values: np.ndarray, tol: float) -> tuple[float, ...]:
    """``values`` as floats, those within ``tol`` of 0 made 0 (rounding noise of rotations by right angles)."""
    return tuple(0.0 if abs(v) <= tol else float(v) for v in values)


# --- files ------------------------------------------------------------------------------------------------------


def read_robot_file(path: str | Path) -> ParsedRobot:
    """Parse a URDF (root element ``<robot>``) or MJCF (``<mujoco>``) file."""
    import xml.etree.ElementTree as ET

    path = Path(path)
    if not path.is_file():
        raise RobotFileError(f"{path}: no such file")
    if path.suffix == ".xacro":
        raise RobotFileError(f"{path}: a xacro macro file; expand it first (`xacro {path.name} > robot.urdf`)")
    try:
        tag = ET.parse(path).getroot().tag
    except ET.ParseError as error:
        raise RobotFileError(f"{path}: not valid XML: {error}") from None
    if tag == "robot":
        from decap_diff.robots.urdf import read_urdf

        return read_urdf(path)
    if tag == "mujoco":
        from decap_diff.robots.mjcf import read_mjcf

        return read_mjcf(path)
    raise RobotFileError(f"{path}: root element <{tag}> is neither URDF's <robot> nor MJCF's <mujoco>")


# --- the spec -----------------------------------------------------------------------------------------------------


def import_robot(model: ParsedRobot, name: str, kp: PerJoint, kd: PerJoint, *, prior_kp: PerJoint | None = None,
                 prior_kd: PerJoint | None = None, deploy_kp: PerJoint | None = None,
                 deploy_kd: PerJoint | None = None, default_pose: PerJoint | None = None,
                 effort: PerJoint | None = None, velocity: PerJoint | None = None, armature: PerJoint | None = None,
                 feet: list[str] | None = None, foot_radius: float | None = None,
                 termination_links: list[str] | None = None, penalised_links: list[str] | None = None,
                 friction: float = 1.0, drop_meshes: bool = False, description: str = "") -> RobotSpec:
    """The validated figure spec of a parsed robot file (see the module docstring for the mapping and its rules).

    Args:
        model: The parsed file (:func:`read_robot_file`).
        name: Robot name (letters, digits, underscores): file stem of its spec and models.
        kp: Position-policy PD stiffness [N·m/rad]; also the prior's unless ``prior_kp``.
        kd: Position-policy PD damping [N·m·s/rad]; also the prior's and the deployment PD's unless given.
        prior_kp: DecAP prior stiffness [N·m/rad]. prior_kd: its damping [N·m·s/rad].
        deploy_kp: Deployment PD stiffness [N·m/rad] (default Kp/4). deploy_kd: its damping [N·m·s/rad].
        default_pose: Default joint angles [rad]; joints not matched take the file's (MJCF's ``home`` keyframe),
            else 0 clipped into their limits.
        effort: Effort limits [N·m], replacing the file's. velocity: Velocity limits [rad/s], replacing the file's.
        armature: Reflected rotor inertia [kg·m²], replacing the file's (URDF has none: 0).
        feet: Foot link names in the order imitation data stores them; default: leaf links below a revolute joint.
        foot_radius: Radius [m] of a sphere given to each foot that has none centred on its frame.
        termination_links: Link name patterns whose ground contact ends an episode (default: the base).
        penalised_links: Link name patterns whose contact is penalised (default: links with shapes but base, feet).
        friction: Coulomb friction of every shape against the ground.
        drop_meshes: Leave mesh collisions out instead of refusing them.
        description: One line on what the robot is (default: where it was imported from).

    Raises:
        RobotFileError: naming the file and the element when the file cannot become a spec.
    """
    where = str(model.source)
    if not _NAME.match(name):
        raise RobotFileError(f"robot name '{name}' must be letters, digits and underscores, not starting with a digit")
    links, joints, notes = _tree(model, drop_meshes)
    base = links[0].name
    parents = {j.parent for j in joints}
    below_revolute = _below_revolute(base, joints)
    feet = list(feet) if feet else [link.name for link in links if link.name not in parents
                                    and link.name in below_revolute]
    links, radius = _feet(where, links, feet, foot_radius)
    actuated = [j for j in joints if not j.fixed]
    if not actuated:
        raise RobotFileError(f"{where}: no revolute joint: nothing to actuate")
    for attr, values in (("effort", effort), ("velocity", velocity), ("armature", armature)):
        if values is not None:
            table = _per_joint(values, actuated, f"--{attr}")
            joints = [replace(j, **{attr: table[j.name]}) if j.name in table else j for j in joints]
    actuated = [j for j in joints if not j.fixed]
    for joint in actuated:
        for attr in ("effort", "velocity"):
            if getattr(joint, attr) is None:
                raise RobotFileError(f"{where}: joint '{joint.name}' has no {attr} limit in the file; "
                                     f"give it with --{attr}")
    kp_table = _per_joint(kp, actuated, "--kp", complete=True)
    kd_table = _per_joint(kd, actuated, "--kd", complete=True)
    pose = {j.name: model.pose.get(j.name, min(max(0.0, j.lower), j.upper)) for j in actuated}
    pose.update(_per_joint(default_pose, actuated, "--default-pose"))
    link_names = [link.name for link in links]
    shaped = [link.name for link in links if link.shapes and link.name != base and link.name not in feet]
    source_digest = hashlib.sha256(model.source.read_bytes()).hexdigest()[:16]
    spec = RobotSpec(
        name=name,
        description=description or f"imported from {model.kind} file {model.source.name}",
        base=base,
        links=tuple(links),
        joints=tuple(joints),
        feet=tuple(feet),
        foot_radius=radius,
        default_joint_pos=pose,
        spawn_height=0.0,
        kp=kp_table,
        kd=kd_table,
        # Unmatched joints keep the rule: the prior uses the position gains (DecAP), the deployment PD Kp/4 and Kd.
        prior_kp={**kp_table, **_per_joint(prior_kp, actuated, "--prior-kp")},
        prior_kd={**kd_table, **_per_joint(prior_kd, actuated, "--prior-kd")},
        deploy_kp={**{n: v / 4 for n, v in kp_table.items()}, **_per_joint(deploy_kp, actuated, "--deploy-kp")},
        deploy_kd={**kd_table, **_per_joint(deploy_kd, actuated, "--deploy-kd")},
        friction=float(friction),
        termination_links=tuple(_links_matching(termination_links, link_names, "--termination-links")
                                if termination_links is not None else [base]),
        penalised_links=tuple(_links_matching(penalised_links, link_names, "--penalised-links")
                              if penalised_links is not None else shaped),
        notes=(f"imported from {model.source.name} ({model.kind}, sha256 {source_digest}) by "
               "python -m decap_diff.robots.import", *notes),
    )
    try:
        spec.validate()
        return replace(spec, spawn_height=round(standing_height(spec) + SPAWN_CLEARANCE, 4)).validate()
    except RobotFileError:
        raise
    except SpecError as error:
        raise RobotFileError(f"{where}: {error}") from None


def _tree(model: ParsedRobot, drop_meshes: bool) -> tuple[list[Link], list[Joint], list[str]]:
    """Links and joints in depth-first order from the base, massless fixed links merged; notes on what changed."""
    where = str(model.source)
    parsed = {}
    for link in model.links:
        if link.name in parsed:
            raise RobotFileError(f"{where}: two links are called '{link.name}'")
        parsed[link.name] = link
    notes = []
    for link in model.links:
        if link.meshes and not drop_meshes:
            raise RobotFileError(f"{where}: link '{link.name}' has a mesh collision ({link.meshes[0]}), which the "
                                 "spec cannot hold (primitives only); replace it by primitives or pass --drop-meshes")
        if link.meshes:
            notes.append(f"mesh collisions of '{link.name}' dropped: {', '.join(link.meshes)}")
    parent_joint: dict[str, Joint] = {}
    for joint in model.joints:
        for end in (joint.parent, joint.child):
            if end not in parsed:
                raise RobotFileError(f"{where}: joint '{joint.name}' names unknown link '{end}'")
        if joint.child in parent_joint:
            first = parent_joint[joint.child].name
            raise RobotFileError(f"{where}: link '{joint.child}' is the child of joints '{first}' and '{joint.name}': "
                                 "a closed loop, and a spec is a tree")
        parent_joint[joint.child] = joint
    if len({j.name for j in model.joints}) != len(model.joints):
        raise RobotFileError(f"{where}: two joints share a name")
    roots = [name for name in parsed if name not in parent_joint]
    if model.root is not None:
        roots = [model.root] if model.root not in parent_joint else []
    if len(roots) != 1:
        detail = f"roots {roots}" if roots else "every link has a parent: the joints form a loop"
        raise RobotFileError(f"{where}: the model must be one tree with one floating base; {detail}")
    if roots[0] == "world":
        raise RobotFileError(f"{where}: link 'world' fixes the robot in place; the spec's base floats: remove it and "
                             "its joint")
    # Until the massless links are merged away, a Link's inertial may be None (checked below).
    links = {name: Link(name, p.inertial, p.shapes) for name, p in parsed.items()}
    joints = list(model.joints)
    root = roots[0]
    root, joints = _merge_massless_base(where, root, links, joints, notes)
    joints = _merge_massless_frames(where, links, joints, notes)
    order = _depth_first(where, root, joints)
    missing = [name for name in links if name not in order]
    if missing:
        raise RobotFileError(f"{where}: links {missing} are not connected to the base '{root}'")
    for name in order:
        if links[name].inertial is None:
            moving = next((j.name for j in joints if j.child == name), None)
            raise RobotFileError(f"{where}: link '{name}' has no mass (no inertial, or mass 0) and moves on joint "
                                 f"'{moving}': the spec needs its mass and inertia")
    for name in [*order, *(j.name for j in joints)]:
        if not _NAME.match(name):
            raise RobotFileError(f"{where}: name '{name}' must be letters, digits and underscores (USD prim names)")
    rank = {name: i for i, name in enumerate(order)}
    return [links[n] for n in order], sorted(joints, key=lambda j: rank[j.child]), notes


def _merge_massless_base(where: str, root: str, links: dict[str, Link], joints: list[Joint],
                         notes: list[str]) -> tuple[str, list[Joint]]:
    """A massless base whose one joint is fixed (URDF's ``base`` -> ``trunk``) hands the base to its child."""
    if links[root].inertial is not None:
        return root, joints
    own = [j for j in joints if j.parent == root]
    if len(own) != 1 or not own[0].fixed:
        raise RobotFileError(f"{where}: the base link '{root}' has no mass (no inertial, or mass 0); give it mass "
                             "properties (a massless base is merged only into a single fixed child)")
    joint = own[0]
    rot, pos = rpy_to_matrix(joint.rpy), np.asarray(joint.origin, dtype=float)
    child = links[joint.child]
    # The old base's frame seen from the child: the inverse of the joint's transform.
    moved = [moved_shape(s, rot.T, -rot.T @ pos, f"{where}: link '{root}'") for s in links[root].shapes]
    links[joint.child] = replace(child, shapes=child.shapes + tuple(moved))
    del links[root]
    notes.append(f"massless base '{root}' merged into its fixed child '{joint.child}', the base")
    return joint.child, [j for j in joints if j is not joint]


def _merge_massless_frames(where: str, links: dict[str, Link], joints: list[Joint], notes: list[str]) -> list[Joint]:
    """Links without mass on fixed joints merged into their parents (shapes and child joints move up)."""
    while True:
        joint = next((j for j in joints if j.fixed and links[j.child].inertial is None), None)
        if joint is None:
            return joints
        rot, pos = rpy_to_matrix(joint.rpy), np.asarray(joint.origin, dtype=float)
        frame, parent = links.pop(joint.child), links[joint.parent]
        moved = [moved_shape(s, rot, pos, f"{where}: link '{frame.name}'") for s in frame.shapes]
        links[parent.name] = replace(parent, shapes=parent.shapes + tuple(moved))
        merged = []
        for other in joints:
            if other is joint:
                continue
            if other.parent == frame.name:
                other = replace(other, parent=parent.name, origin=tuple(float(x) for x in rot @ other.origin + pos),
                                rpy=matrix_to_rpy(rot @ rpy_to_matrix(other.rpy)))
            merged.append(other)
        joints = merged
        notes.append(f"massless link '{frame.name}' merged into '{parent.name}'")


def _depth_first(where: str, root: str, joints: list[Joint]) -> list[str]:
    order, stack = [], [root]
    while stack:
        name = stack.pop()
        if name in order:
            raise RobotFileError(f"{where}: link '{name}' is reached twice: a closed loop")
        order.append(name)
        stack += reversed([j.child for j in joints if j.parent == name])
    return order


def _below_revolute(base: str, joints: list[Joint]) -> set[str]:
    """Links with at least one revolute joint between them and the base."""
    parent_joint = {j.child: j for j in joints}
    below = set()
    for name in parent_joint:
        link = name
        while link != base:
            joint = parent_joint[link]
            if not joint.fixed:
                below.add(name)
                break
            link = joint.parent
    return below


def _feet(where: str, links: list[Link], feet: list[str], foot_radius: float | None) -> tuple[list[Link], float]:
    """Links with every foot's sphere (``foot_radius`` added where a foot has none) and the common radius [m]."""
    by_name = {link.name: link for link in links}
    if len(feet) < 1:
        raise RobotFileError(f"{where}: no foot found (no leaf link below a revolute joint); name them with --feet")
    radii = {}
    for foot in feet:
        if foot not in by_name:
            raise RobotFileError(f"{where}: foot '{foot}' is not a link; links: {', '.join(by_name)}")
        link = by_name[foot]
        centred = [s for s in link.shapes if s.kind == "sphere" and np.allclose(s.pos, 0.0, atol=1e-9)]
        if not centred and foot_radius is not None:
            centred = [Shape("sphere", (float(foot_radius),))]
            by_name[foot] = replace(link, shapes=link.shapes + (centred[0],))
        if not centred:
            offset = [s.pos for s in link.shapes if s.kind == "sphere"]
            hint = (f"its sphere is at {offset[0]}, not at the link's origin; make the foot a link of its own (with "
                    "mass) at the sphere's centre" if offset else "give it a collision sphere, or pass --foot-radius")
            raise RobotFileError(f"{where}: foot '{foot}' has no collision sphere centred on its frame: {hint}")
        radii[foot] = centred[0].size[0]
    if max(radii.values()) - min(radii.values()) > 1e-9:
        raise RobotFileError(f"{where}: the feet's spheres differ ({radii}); the spec has one foot radius")
    return [by_name[link.name] for link in links], float(next(iter(radii.values())))


def _per_joint(values: PerJoint | None, joints: list[Joint], option: str, complete: bool = False) -> dict[str, float]:
    """Joint name -> value from one value or ``fnmatch`` patterns (later ones win); every joint when ``complete``."""
    names = [j.name for j in joints]
    if values is None:
        values = {}
    elif not isinstance(values, Mapping):
        values = {"*": values}
    table = {}
    for pattern, value in values.items():
        matched = fnmatch.filter(names, pattern)
        if not matched:
            raise RobotFileError(f"{option}: '{pattern}' matches no actuated joint; joints: {', '.join(names)}")
        value = float(value)
        if not math.isfinite(value):
            raise RobotFileError(f"{option}: value for '{pattern}' is not finite: {value}")
        table.update(dict.fromkeys(matched, value))
    missing = [n for n in names if n not in table]
    if complete and missing:
        raise RobotFileError(f"{option}: no value for joint(s) {missing}")
    return table


def _links_matching(patterns: list[str], names: list[str], option: str) -> list[str]:
    chosen = []
    for pattern in patterns:
        matched = fnmatch.filter(names, pattern)
        if not matched:
            raise RobotFileError(f"{option}: '{pattern}' matches no link; links: {', '.join(names)}")
        chosen += [n for n in matched if n not in chosen]
    return [n for n in names if n in chosen]


# --- the training config ------------------------------------------------------------------------------------------


def robot_config_text(spec: RobotSpec, spec_path: str) -> str:
    """A Hydra robot config (``conf/robot/<name>.yaml``) for ``spec``: its name and starting figures, not tuned."""
    swing = round(0.3 * standing_height(spec), 3)
    lines = [
        "# @package _global_",
        f"# {spec.name}: {spec.description} ({spec_path}). Gains, feet and pose live in the spec.",
        "# Written by python -m decap_diff.robots.import: starting figures, not tuned on this robot.",
        "env:",
        f"  robot: {spec.name}",
        "  position_action_scale: 0.25  # DecAP's quadrupeds (its biped and hexapod: 0.5)",
        "  torque_action_scale: 8.0     # DecAP",
        "  commands:",
        "    lin_vel_x: [-0.5, 0.5]     # DecAP's Go1 ranges",
        "    lin_vel_y: [-0.5, 0.5]",
        "    ang_vel_z: [-0.5, 0.5]",
        "    resample_s: 10.0",
        "  shaping:",
        f"    swing_height: {swing}  # foot-centre swing height [m]: 0.3 x the standing height (Go1: 0.08 at 0.28)",
    ]
    if all(j.armature == 0 for j in spec.actuated_joints):
        lines += [
            "sim:",
            "  # Numerical floor, not a robot figure: without armature MuJoCo (dt 0.005) blew up under random torques",
            "  # on go1_decap, and 0.005 kg·m² kept it stable (conf/robot/go1_decap.yaml).",
            "  min_armature: 0.005",
        ]
    return "\n".join(lines) + "\n"


# --- CLI ----------------------------------------------------------------------------------------------------------


def _per_joint_arg(items: list[str] | None, option: str) -> dict[str, float] | None:
    """``VALUE`` (every joint) or ``PATTERN=VALUE`` command-line items as a pattern table."""
    if items is None:
        return None
    table = {}
    for item in items:
        pattern, _, text = item.rpartition("=")
        try:
            table[pattern or "*"] = float(text)
        except ValueError:
            raise RobotFileError(f"{option}: '{item}' is not VALUE or PATTERN=VALUE") from None
    return table


def main(argv: list[str] | None = None) -> int:
    from decap_diff.paths import PACKAGE_ROOT, SOURCE_TREE
    from decap_diff.robots import IMPORTED_ROOT, ROBOT_PATH_ENV, robot_names
    from decap_diff.robots.spec_file import write_spec

    parser = argparse.ArgumentParser(
        prog="python -m decap_diff.robots.import", description=__doc__.split("\n")[0],
        epilog="Per-joint options take VALUE (every joint) or PATTERN=VALUE items (fnmatch, later ones win), e.g. "
               "--kp 20 '*_calf_joint=30'.")
    parser.add_argument("file", type=Path, help="URDF or MJCF file")
    parser.add_argument("--name", required=True, help="robot name (letters, digits, underscores)")
    parser.add_argument("--out", type=Path, default=None,
                        help="folder for NAME.yaml and conf/robot/NAME.yaml (then its models go to DIR/usd, DIR/sdf); "
                             "default, in a clone: decap_diff/robots/imported/ and decap_diff/conf/robot/")
    per_joint = {
        "kp": "position PD stiffness [N·m/rad] (required; also the prior's)",
        "kd": "position PD damping [N·m·s/rad] (required; also the prior's and the deployment PD's)",
        "prior-kp": "DecAP prior stiffness [N·m/rad]", "prior-kd": "DecAP prior damping [N·m·s/rad]",
        "deploy-kp": "deployment PD stiffness [N·m/rad] (default Kp/4)", "deploy-kd": "deployment PD damping",
        "default-pose": "default joint angles [rad] (default: 0 clipped into the limits)",
        "effort": "effort limits [N·m], replacing the file's", "velocity": "velocity limits [rad/s] (MJCF: required)",
        "armature": "reflected rotor inertia [kg·m²] (URDF: 0)",
    }
    for option, text in per_joint.items():
        parser.add_argument(f"--{option}", nargs="+", required=option in ("kp", "kd"), metavar="[PATTERN=]VALUE",
                            help=text)
    parser.add_argument("--feet", nargs="+", help="foot links (default: the leaf links below a revolute joint)")
    parser.add_argument("--foot-radius", type=float, help="sphere radius [m] for feet without a centred sphere")
    parser.add_argument("--termination-links", nargs="*", metavar="PATTERN", help="default: the base")
    parser.add_argument("--penalised-links", nargs="*", metavar="PATTERN",
                        help="default: the links with shapes, base and feet excepted")
    parser.add_argument("--friction", type=float, default=1.0, help="ground friction coefficient (default 1.0)")
    parser.add_argument("--drop-meshes", action="store_true", help="leave mesh collisions out instead of refusing")
    parser.add_argument("--description", default="", help="one line on what the robot is")
    parser.add_argument("--force", action="store_true", help="overwrite this robot's files from an earlier import")
    args = parser.parse_args(argv)
    try:
        if args.out is None and not SOURCE_TREE:
            raise RobotFileError("an installed copy cannot take robots into its own folder: pass --out DIR")
        if args.out is None:
            spec_path = IMPORTED_ROOT / f"{args.name}.yaml"
            config_path = PACKAGE_ROOT / "conf" / "robot" / f"{args.name}.yaml"
        else:
            args.out.mkdir(parents=True, exist_ok=True)  # before DECAP_DIFF_ROBOTS, which may name it, is read
            spec_path = args.out / f"{args.name}.yaml"
            config_path = args.out / "conf" / "robot" / f"{args.name}.yaml"
        taken = [p for p in (spec_path, config_path) if p.exists()]
        if taken and not args.force:
            raise RobotFileError(f"{', '.join(map(str, taken))} exist(s); pass --force to replace")
        if args.name in robot_names() and not (args.force and spec_path.exists()):
            raise RobotFileError(f"robot '{args.name}' exists already; pick another --name")
        options = {key.replace("-", "_"): _per_joint_arg(getattr(args, key.replace("-", "_")), f"--{key}")
                   for key in per_joint}
        spec = import_robot(read_robot_file(args.file), args.name, feet=args.feet, foot_radius=args.foot_radius,
                            termination_links=args.termination_links, penalised_links=args.penalised_links,
                            friction=args.friction, drop_meshes=args.drop_meshes, description=args.description,
                            **options)
    except ValueError as error:  # SpecError and RobotFileError, and a bad DECAP_DIFF_ROBOTS
        print(f"error: {error}", file=sys.stderr)
        return 2
    header = (f"{spec.name}: figure spec imported from {args.file.name} by python -m decap_diff.robots.import.\n"
              f"Edit it freely, then regenerate the models: python -m decap_diff.robots.generate {spec.name}")
    write_spec(spec, spec_path, header)
    config_path.parent.mkdir(parents=True, exist_ok=True)
    config_path.write_text(robot_config_text(spec, spec_path.name))
    print(f"wrote {spec_path} ({spec.dof_count} joints, {len(spec.feet)} feet, {spec.total_mass:.4g} kg)")
    print(f"wrote {config_path} (Hydra robot config; starting figures, not tuned)")
    if args.out is None:
        print(f"next:\n  python -m decap_diff.robots.generate {spec.name}\n"
              f"  python -m decap_diff.train robot={spec.name}")
    else:
        out = args.out.resolve()
        print(f"next:\n  export {ROBOT_PATH_ENV}={out}\n  python -m decap_diff.robots.generate {spec.name}"
              f"   # {out}/usd, {out}/sdf\n  python -m decap_diff.train 'hydra.searchpath=[file://{out}/conf]' "
              f"robot={spec.name}")
    return 0
