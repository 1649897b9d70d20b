"""Read a URDF file (standard library XML) into the importer's :class:`~decap_diff.robots.importer.ParsedRobot`.

URDF frames are the spec's: a joint's ``<origin>`` is its frame in the parent link, the child link's frame is the
joint frame, ``<axis>`` is expressed in it. An ``<inertial>``'s inertia is given in its ``<origin>``'s rotated frame
and is turned into the link frame here. ``<visual>``, ``<transmission>``, ``<gazebo>`` and materials are ignored.
Drake's ``<capsule radius length>`` extension is read (length between the end-cap centres).
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from decap_diff.robots.importer import ParsedLink, ParsedRobot, RobotFileError, moved_shape, rotated_inertial
from decap_diff.robots.spec import Joint, Shape, rpy_to_matrix

_REFUSED_JOINTS = {
    "continuous": "has no position limits, which the spec needs: make it revolute with <limit lower upper>",
    "prismatic": "slides; the spec has revolute and fixed joints only",
    "planar": "moves in a plane; the spec has revolute and fixed joints only",
    "floating": "is a free joint inside the tree; only the base floats",
}


def read_urdf(path: str | Path) -> ParsedRobot:
    """Links (mass properties, collision primitives) and joints of the URDF at ``path``.

    Raises:
        RobotFileError: naming the file and the element that is malformed or that a spec cannot express.
    """
    path = Path(path)
    try:
        robot = ET.parse(path).getroot()
    except ET.ParseError as error:
        raise RobotFileError(f"{path}: not valid XML: {error}") from None
    if robot.tag != "robot":
        raise RobotFileError(f"{path}: root element is <{robot.tag}>, not URDF's <robot>")
    links = tuple(_link(path, element) for element in robot.findall("link"))
    joints = tuple(_joint(path, element) for element in robot.findall("joint"))
    return ParsedRobot(source=path, kind="URDF", links=links, joints=joints)


def _name(path: Path, element: ET.Element) -> str:
    name = element.get("name")
    if not name:
        raise RobotFileError(f"{path}: a <{element.tag}> has no name")
    return name


def _floats(path: Path, where: str, text: str | None, count: int, default: tuple[float, ...] | None = None):
    if text is None:
        if default is None:
            raise RobotFileError(f"{path}: {where} is missing")
        return default
    try:
        values = tuple(float(x) for x in text.split())
    except ValueError:
        raise RobotFileError(f"{path}: {where} is not {count} number(s): '{text}'") from None
    if len(values) != count or not all(math.isfinite(v) for v in values):
        raise RobotFileError(f"{path}: {where} is not {count} finite number(s): '{text}'")
    return values


def _origin(path: Path, where: str, parent: ET.Element) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """(roll-pitch-yaw [rad], position [m]) of the ``<origin>`` under ``parent`` (zeros when absent)."""
    origin = parent.find("origin")
    if origin is None:
        return (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)
    xyz = _floats(path, f"{where} <origin xyz>", origin.get("xyz"), 3, (0.0, 0.0, 0.0))
    rpy = _floats(path, f"{where} <origin rpy>", origin.get("rpy"), 3, (0.0, 0.0, 0.0))
    return rpy, xyz


def _link(path: Path, element: ET.Element) -> ParsedLink:
    name = _name(path, element)
    where = f"<link name='{name}'>"
    inertial = None
    node = element.find("inertial")
    if node is not None:
        mass_node, inertia_node = node.find("mass"), node.find("inertia")
        if mass_node is None or inertia_node is None:
            raise RobotFileError(f"{path}: {where} <inertial> needs <mass> and <inertia>")
        (mass,) = _floats(path, f"{where} <mass value>", mass_node.get("value"), 1)
        if mass < 0:
            raise RobotFileError(f"{path}: {where} has a negative mass {mass}")
        keys = ("ixx", "ixy", "ixz", "iyy", "iyz", "izz")
        i = {k: _floats(path, f"{where} <inertia {k}>", inertia_node.get(k), 1)[0] for k in keys}
        tensor = np.array([[i["ixx"], i["ixy"], i["ixz"]], [i["ixy"], i["iyy"], i["iyz"]],
                           [i["ixz"], i["iyz"], i["izz"]]])
        rpy, com = _origin(path, f"{where} <inertial>", node)
        if mass > 0:  # URDF's mass 0 is how dummy frames are written: massless, like no <inertial>
            inertial = rotated_inertial(mass, com, tensor, rpy_to_matrix(rpy))
    shapes, meshes = [], []
    for k, collision in enumerate(element.findall("collision")):
        label = f"{where} <collision> {collision.get('name') or k}"
        geometry = collision.find("geometry")
        if geometry is None or len(geometry) != 1:
            raise RobotFileError(f"{path}: {label} needs one <geometry> child")
        (shape_node,) = list(geometry)
        rpy, pos = _origin(path, label, collision)
        if shape_node.tag == "mesh":
            meshes.append(f"{label}: {shape_node.get('filename')}")
            continue
        shape = _shape(path, label, shape_node)
        shapes.append(moved_shape(shape, rpy_to_matrix(rpy), np.array(pos), f"{path}: {label}"))
    return ParsedLink(name=name, inertial=inertial, shapes=tuple(shapes), meshes=tuple(meshes))


def _shape(path: Path, label: str, node: ET.Element) -> Shape:
    """A primitive in its own frame (cylinder and capsule along z)."""
    if node.tag == "box":
        return Shape("box", _floats(path, f"{label} <box size>", node.get("size"), 3))
    if node.tag == "sphere":
        return Shape("sphere", _floats(path, f"{label} <sphere radius>", node.get("radius"), 1))
    if node.tag in ("cylinder", "capsule"):
        (radius,) = _floats(path, f"{label} <{node.tag} radius>", node.get("radius"), 1)
        (length,) = _floats(path, f"{label} <{node.tag} length>", node.get("length"), 1)
        return Shape(node.tag, (radius, length), axis="z")
    raise RobotFileError(f"{path}: {label}: geometry <{node.tag}> unknown; valid: box, sphere, cylinder, capsule, mesh")


def _joint(path: Path, element: ET.Element) -> Joint:
    name = _name(path, element)
    kind = element.get("type")
    where = f"<joint name='{name}' type='{kind}'>"
    if kind in _REFUSED_JOINTS:
        raise RobotFileError(f"{path}: {where} {_REFUSED_JOINTS[kind]}")
    if kind not in ("revolute", "fixed"):
        raise RobotFileError(f"{path}: {where}: type unknown; valid: revolute, fixed (and URDF's "
                             f"{', '.join(_REFUSED_JOINTS)}, which the spec cannot express)")
    if element.find("mimic") is not None:
        raise RobotFileError(f"{path}: {where} mimics '{element.find('mimic').get('joint')}': coupled joints cannot be "
                             "expressed")
    ends = {}
    for end in ("parent", "child"):
        node = element.find(end)
        if node is None or not node.get("link"):
            raise RobotFileError(f"{path}: {where} has no <{end} link>")
        ends[end] = node.get("link")
    rpy, xyz = _origin(path, where, element)
    frame = {"name": name, "parent": ends["parent"], "child": ends["child"], "origin": xyz, "rpy": rpy}
    if kind == "fixed":
        return Joint(**frame, fixed=True)
    axis_node = element.find("axis")
    axis = np.array(_floats(path, f"{where} <axis xyz>", None if axis_node is None else axis_node.get("xyz"), 3,
                            (1.0, 0.0, 0.0)))
    if np.linalg.norm(axis) < 1e-9:
        raise RobotFileError(f"{path}: {where} has a zero <axis>")
    limit = element.find("limit")
    if limit is None:
        raise RobotFileError(f"{path}: {where} has no <limit>; a revolute joint needs lower, upper, effort, velocity")
    figures = {}
    for key in ("lower", "upper", "effort", "velocity"):
        text = limit.get(key)
        figures[key] = None if text is None else _floats(path, f"{where} <limit {key}>", text, 1)[0]
    dynamics = element.find("dynamics")
    damping = friction = 0.0
    if dynamics is not None:
        (damping,) = _floats(path, f"{where} <dynamics damping>", dynamics.get("damping"), 1, (0.0,))
        (friction,) = _floats(path, f"{where} <dynamics friction>", dynamics.get("friction"), 1, (0.0,))
    for key in ("lower", "upper"):
        if figures[key] is None:
            raise RobotFileError(f"{path}: {where} <limit> has no '{key}'")
    return Joint(**frame, axis=tuple(float(x) for x in axis / np.linalg.norm(axis)), lower=figures["lower"],
                 upper=figures["upper"], effort=figures["effort"], velocity=figures["velocity"], damping=damping,
                 friction=friction)
