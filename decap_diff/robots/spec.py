"""Figure specs of robot models: the single source of truth for the Newton (USD) and Drake (SDF) twins.

A spec is a tree of rigid links connected by revolute or fixed joints, plus what the rest of the library needs per
robot (joint order, feet, default pose, gains, spawn height). Frames follow URDF conventions: each joint has an
origin (position and roll-pitch-yaw) in its parent link's frame; the child link's frame coincides with the joint
frame; a revolute joint rotates about ``axis`` expressed in that frame.

Only NumPy is imported here, so specs are cheap to load from Drake-side code.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

Vec3 = tuple[float, float, float]


class SpecError(ValueError):
    """A robot spec is incomplete or physically invalid."""


@dataclass(frozen=True)
class Inertial:
    """Mass properties of one link.

    Attributes:
        mass: Mass [kg].
        com: Centre of mass in the link frame [m].
        inertia: Inertia tensor about the COM in the link frame [kg·m²] as (ixx, iyy, izz, ixy, ixz, iyz), the
            tensor's own elements (URDF/SDF convention, products already carry their sign).
    """

    mass: float
    com: Vec3
    inertia: tuple[float, float, float, float, float, float]

    def matrix(self) -> np.ndarray:
        """Inertia tensor about the COM as a symmetric 3x3 matrix [kg·m²]."""
        ixx, iyy, izz, ixy, ixz, iyz = self.inertia
        return np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]], dtype=float)


@dataclass(frozen=True)
class Shape:
    """A primitive collision shape attached to a link.

    Attributes:
        kind: ``"box"``, ``"sphere"``, ``"capsule"`` or ``"cylinder"``.
        size: box: full extents (x, y, z) [m]; sphere: (radius,); capsule and cylinder: (radius, length) with
            ``length`` the distance between the end-cap centres (capsule) or the full height (cylinder) [m].
        pos: Shape centre in the link frame [m].
        axis: Long axis of a capsule or cylinder in the link frame: ``"x"``, ``"y"`` or ``"z"``.
    """

    kind: str
    size: tuple[float, ...]
    pos: Vec3 = (0.0, 0.0, 0.0)
    axis: str = "z"


@dataclass(frozen=True)
class Link:
    """A rigid body: mass properties and collision shapes (no meshes)."""

    name: str
    inertial: Inertial
    shapes: tuple[Shape, ...] = ()


@dataclass(frozen=True)
class Joint:
    """A revolute or fixed joint.

    Attributes:
        name: Joint name (unique).
        parent: Parent link name.
        child: Child link name; its frame is the joint frame.
        origin: Joint frame position in the parent frame [m].
        rpy: Joint frame orientation in the parent frame, roll-pitch-yaw (fixed-axis XYZ) [rad].
        axis: Rotation axis in the joint frame (unit vector); ignored for fixed joints.
        lower: Lower position limit [rad].
        upper: Upper position limit [rad].
        effort: Actuator effort limit [N·m].
        velocity: Velocity limit [rad/s].
        armature: Reflected rotor inertia added to the joint's diagonal of the mass matrix [kg·m²].
        damping: Viscous joint damping [N·m·s/rad].
        friction: Coulomb joint friction [N·m].
        fixed: True for a weld (no degree of freedom).
    """

    name: str
    parent: str
    child: str
    origin: Vec3
    rpy: Vec3 = (0.0, 0.0, 0.0)
    axis: Vec3 = (1.0, 0.0, 0.0)
    lower: float | None = None
    upper: float | None = None
    effort: float | None = None
    velocity: float | None = None
    armature: float = 0.0
    damping: float = 0.0
    friction: float = 0.0
    fixed: bool = False


@dataclass(frozen=True)
class RobotSpec:
    """A robot model and the per-robot facts the library relies on.

    Attributes:
        name: Variant name (file stem of its assets, e.g. ``go1``).
        description: One line: what the variant models and where its figures come from.
        base: Name of the floating base link.
        links: All links, base first.
        joints: All joints; revolute joints listed in action order.
        feet: Foot link names (end effectors), in the order imitation data stores them.
        foot_radius: Radius of the foot spheres [m].
        default_joint_pos: Default (standing) joint angle per actuated joint [rad].
        spawn_height: Base height at spawn with the default pose [m].
        nominal_base_height: Base height the robot should walk at [m] (target of the ``base_height_l2`` shaping
            term); None falls back to :func:`standing_height` (the default pose touching the ground, no sag).
        kp: Position-policy PD stiffness per actuated joint [N·m/rad].
        kd: Position-policy PD damping per actuated joint [N·m·s/rad].
        prior_kp: DecAP prior stiffness per actuated joint [N·m/rad].
        prior_kd: DecAP prior damping per actuated joint [N·m·s/rad].
        deploy_kp: Low-gain PD stiffness of the position-assisted deployment controller [N·m/rad].
        deploy_kd: Low-gain PD damping of the deployment controller [N·m·s/rad].
        friction: Coulomb friction coefficient of every collision shape against the ground.
        termination_links: Links whose ground contact ends an episode.
        penalised_links: Links whose ground contact is penalised (collision reward).
    """

    name: str
    description: str
    base: str
    links: tuple[Link, ...]
    joints: tuple[Joint, ...]
    feet: tuple[str, ...]
    foot_radius: float
    default_joint_pos: dict[str, float]
    spawn_height: float
    kp: dict[str, float]
    kd: dict[str, float]
    prior_kp: dict[str, float]
    prior_kd: dict[str, float]
    deploy_kp: dict[str, float]
    deploy_kd: dict[str, float]
    friction: float = 1.0
    nominal_base_height: float | None = None
    termination_links: tuple[str, ...] = ()
    penalised_links: tuple[str, ...] = ()
    notes: tuple[str, ...] = field(default=())

    @property
    def actuated_joints(self) -> tuple[Joint, ...]:
        """Revolute joints in action order."""
        return tuple(j for j in self.joints if not j.fixed)

    @property
    def joint_names(self) -> list[str]:
        """Actuated joint names in action order."""
        return [j.name for j in self.actuated_joints]

    @property
    def dof_count(self) -> int:
        """Number of actuated joints."""
        return len(self.actuated_joints)

    @property
    def link_names(self) -> list[str]:
        """Link names, base first."""
        return [link.name for link in self.links]

    def link(self, name: str) -> Link:
        """The link called ``name``."""
        for link in self.links:
            if link.name == name:
                return link
        raise SpecError(f"{self.name}: no link '{name}' (links: {', '.join(self.link_names)})")

    def per_joint(self, values: dict[str, float]) -> np.ndarray:
        """A per-joint dict as an array in action order, shape (dof_count,)."""
        return np.array([values[n] for n in self.joint_names], dtype=float)

    @property
    def total_mass(self) -> float:
        """Sum of all link masses [kg]."""
        return float(sum(link.inertial.mass for link in self.links))

    def validate(self) -> RobotSpec:
        """Check completeness and physical validity; raise ``SpecError`` naming the first problem found."""
        names = self.link_names
        if len(set(names)) != len(names):
            raise SpecError(f"{self.name}: duplicate link names")
        if not self.links or self.links[0].name != self.base:
            raise SpecError(f"{self.name}: the first link must be the base '{self.base}'")
        for link in self.links:
            _check_inertial(self.name, link)
            for shape in link.shapes:
                _check_shape(self.name, link.name, shape)
        joint_names = [j.name for j in self.joints]
        if len(set(joint_names)) != len(joint_names):
            raise SpecError(f"{self.name}: duplicate joint names")
        children = set()
        for joint in self.joints:
            for end in (joint.parent, joint.child):
                if end not in names:
                    raise SpecError(f"{self.name}: joint '{joint.name}' names unknown link '{end}'")
            if joint.child in children or joint.child == self.base:
                raise SpecError(f"{self.name}: link '{joint.child}' has more than one parent joint")
            children.add(joint.child)
            _check_joint(self.name, joint)
        if children != set(names) - {self.base}:
            missing = sorted(set(names) - {self.base} - children)
            raise SpecError(f"{self.name}: links not attached to the tree: {missing}")
        actuated = set(self.joint_names)
        for table_name in ("default_joint_pos", "kp", "kd", "prior_kp", "prior_kd", "deploy_kp", "deploy_kd"):
            table = getattr(self, table_name)
            unknown = sorted(set(table) - actuated)
            if unknown:
                raise SpecError(
                    f"{self.name}: {table_name} names unknown joint(s) {unknown}; actuated joints: {self.joint_names}"
                )
            missing = [n for n in self.joint_names if n not in table]
            if missing:
                raise SpecError(f"{self.name}: {table_name} has no value for joint(s) {missing}")
            for n, v in table.items():
                if v is None or not math.isfinite(v):
                    raise SpecError(f"{self.name}: {table_name}['{n}'] is missing or not finite: {v}")
        for group_name in ("feet", "termination_links", "penalised_links"):
            for n in getattr(self, group_name):
                if n not in names:
                    raise SpecError(f"{self.name}: {group_name} names unknown link '{n}'")
        for joint in self.actuated_joints:
            q = self.default_joint_pos[joint.name]
            if not joint.lower <= q <= joint.upper:
                raise SpecError(
                    f"{self.name}: default position {q} of '{joint.name}' is outside [{joint.lower}, {joint.upper}]"
                )
        return self


def _check_inertial(robot: str, link: Link) -> None:
    inertial = link.inertial
    values = (inertial.mass, *inertial.com, *inertial.inertia)
    if any(v is None for v in values):
        raise SpecError(f"{robot}: link '{link.name}' has a missing inertial figure: {inertial}")
    if not all(math.isfinite(v) for v in values):
        raise SpecError(f"{robot}: link '{link.name}' has a non-finite inertial figure: {inertial}")
    if inertial.mass <= 0:
        raise SpecError(f"{robot}: link '{link.name}' mass must be positive, got {inertial.mass}")
    eig = np.linalg.eigvalsh(inertial.matrix())
    if eig[0] <= 0:
        raise SpecError(
            f"{robot}: link '{link.name}' inertia is not positive definite (principal moments {eig.tolist()})"
        )
    # Principal moments of a real body obey the triangle inequality; Drake refuses inertias that do not.
    if eig[0] + eig[1] < eig[2] * (1 - 1e-9):
        raise SpecError(
            f"{robot}: link '{link.name}' principal moments {eig.tolist()} violate the triangle inequality"
        )


def _check_shape(robot: str, link: str, shape: Shape) -> None:
    want = {"box": 3, "sphere": 1, "capsule": 2, "cylinder": 2}
    if shape.kind not in want:
        raise SpecError(f"{robot}: link '{link}' shape kind '{shape.kind}' unknown; valid: {sorted(want)}")
    if len(shape.size) != want[shape.kind] or any(s is None or not s > 0 for s in shape.size):
        raise SpecError(
            f"{robot}: link '{link}' {shape.kind} needs {want[shape.kind]} positive sizes, got {shape.size}"
        )
    if shape.axis not in ("x", "y", "z"):
        raise SpecError(f"{robot}: link '{link}' shape axis must be x, y or z, got '{shape.axis}'")


def _check_joint(robot: str, joint: Joint) -> None:
    if joint.fixed:
        return
    for attr in ("lower", "upper", "effort", "velocity"):
        v = getattr(joint, attr)
        if v is None or not math.isfinite(v):
            raise SpecError(f"{robot}: joint '{joint.name}' has a missing figure '{attr}'")
    if not joint.lower < joint.upper:
        raise SpecError(f"{robot}: joint '{joint.name}' lower limit {joint.lower} is not below upper {joint.upper}")
    if joint.effort <= 0 or joint.velocity <= 0:
        raise SpecError(f"{robot}: joint '{joint.name}' effort and velocity limits must be positive")
    if joint.armature < 0 or joint.damping < 0 or joint.friction < 0:
        raise SpecError(f"{robot}: joint '{joint.name}' armature, damping and friction must be non-negative")
    if abs(np.linalg.norm(joint.axis) - 1.0) > 1e-9:
        raise SpecError(f"{robot}: joint '{joint.name}' axis {joint.axis} is not a unit vector")


# --- Kinematics helpers shared by the generator, tests and verification ---------------------------------------


def rpy_to_matrix(rpy: Vec3) -> np.ndarray:
    """Rotation matrix of fixed-axis roll-pitch-yaw angles (URDF convention: R = Rz(yaw)·Ry(pitch)·Rx(roll))."""
    r, p, y = rpy
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def merge_inertials(*parts: Inertial) -> Inertial:
    """One rigid body made of ``parts`` (all in the same frame): total mass, joint COM, parallel-axis inertia."""
    mass = sum(p.mass for p in parts)
    com = sum(p.mass * np.asarray(p.com) for p in parts) / mass
    t = np.zeros((3, 3))
    for p in parts:
        d = np.asarray(p.com) - com
        t += p.matrix() + p.mass * (np.dot(d, d) * np.eye(3) - np.outer(d, d))
    return Inertial(float(mass), tuple(float(c) for c in com),
                    (float(t[0, 0]), float(t[1, 1]), float(t[2, 2]), float(t[0, 1]), float(t[0, 2]), float(t[1, 2])))


def matrix_to_rpy(rot: np.ndarray) -> tuple[float, float, float]:
    """Fixed-axis roll-pitch-yaw of a rotation matrix (inverse of :func:`rpy_to_matrix`).

    Pitch comes from ``atan2`` (not ``asin``), so it stays accurate near ±pi/2; exactly there (gimbal lock) only
    roll ∓ yaw is defined and yaw is taken as 0. Frames rotated by a right angle (Cassie's leg frames) hit this.
    """
    cos_pitch = math.hypot(rot[0, 0], rot[1, 0])
    pitch = math.atan2(-rot[2, 0], cos_pitch)
    if cos_pitch > 1e-9:
        return math.atan2(rot[2, 1], rot[2, 2]), pitch, math.atan2(rot[1, 0], rot[0, 0])
    # R[0,1] = sin(roll - yaw) and R[1,1] = cos(roll - yaw) at pitch +pi/2; -sin(roll + yaw), cos(roll + yaw) at -pi/2.
    sin_pitch = math.copysign(1.0, -rot[2, 0])
    return math.atan2(sin_pitch * rot[0, 1], rot[1, 1]), pitch, 0.0


def axis_angle_matrix(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rotation matrix of ``angle`` [rad] about unit ``axis`` (Rodrigues)."""
    x, y, z = axis
    k = np.array([[0, -z, y], [z, 0, -x], [-y, x, 0]])
    return np.eye(3) + math.sin(angle) * k + (1 - math.cos(angle)) * (k @ k)


def link_poses(spec: RobotSpec, q: dict[str, float] | None = None) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Forward kinematics with the base at the origin.

    Args:
        spec: The robot.
        q: Joint angles by name [rad]; missing joints are at 0.

    Returns:
        Link name -> (rotation (3, 3), position (3,) [m]) in the base frame.
    """
    q = q or {}
    poses = {spec.base: (np.eye(3), np.zeros(3))}
    pending = list(spec.joints)
    while pending:
        progressed = False
        for joint in list(pending):
            if joint.parent not in poses:
                continue
            rot_p, pos_p = poses[joint.parent]
            rot = rot_p @ rpy_to_matrix(joint.rpy)
            pos = pos_p + rot_p @ np.asarray(joint.origin, dtype=float)
            if not joint.fixed:
                rot = rot @ axis_angle_matrix(np.asarray(joint.axis, dtype=float), q.get(joint.name, 0.0))
            poses[joint.child] = (rot, pos)
            pending.remove(joint)
            progressed = True
        if not progressed:
            raise SpecError(f"{spec.name}: joints {[j.name for j in pending]} do not connect to the base")
    return poses


def whole_body_com(spec: RobotSpec, q: dict[str, float] | None = None) -> np.ndarray:
    """Whole-body centre of mass in the base frame [m], shape (3,)."""
    poses = link_poses(spec, q)
    total = np.zeros(3)
    for link in spec.links:
        rot, pos = poses[link.name]
        total += link.inertial.mass * (pos + rot @ np.asarray(link.inertial.com))
    return total / spec.total_mass


def spec_digest(spec: RobotSpec) -> str:
    """A short digest of every figure of ``spec`` (16 hex characters): two specs with equal digests are equal."""
    import hashlib

    return hashlib.sha256(repr(spec).encode()).hexdigest()[:16]


def nominal_base_height(spec: RobotSpec) -> float:
    """The base height the robot should walk at [m]: the spec's figure, else :func:`standing_height`."""
    return float(spec.nominal_base_height) if spec.nominal_base_height is not None else standing_height(spec)


def standing_height(spec: RobotSpec) -> float:
    """Base height at which the lowest foot sphere just touches flat ground in the default pose [m]."""
    poses = link_poses(spec, spec.default_joint_pos)
    return float(-min(poses[f][1][2] for f in spec.feet) + spec.foot_radius)
