"""Agility Cassie figure spec: ``cassie_decap``, the 12-DoF open chain DecAP trains, with the real robot's figures.

DecAP (after legged_gym) turns Cassie into an open chain with all 12 joints actuated: hip abduction (roll), hip
rotation (yaw), hip flexion (pitch), knee (DecAP's ``thigh_joint``), the tarsus as an actuated "ankle" and the toe.
The achilles and plantar rods (the two loops per leg) are gone and the shin and heel springs are rigid. This spec
keeps that action space but takes every body from MuJoCo Menagerie's model of the real robot, so that, unlike the
DecAP URDF, it has the knee-to-shin offset, physical inertias and collision primitives on the legs.

Sources (see ``shared/reference/robots.md`` §5.2):
- [menagerie] mujoco_menagerie ``agility_cassie/cassie.xml`` (MIT © Agility Robotics): body positions and frames
  (``xyaxes``), inertials, joint ranges, damping, armature, motor gears, torque limits, speeds, home keyframe,
  collision geoms. Positions are child-body origins in the parent body's frame.
- [DecAP] DecAP / legged_gym ``cassie.urdf`` (MIT © J. Reher) and ``cassie_config.py``: the 12-DoF abstraction,
  joint ranges, effort limits of the 195 N·m joints, default pose, PD gains.
- [merged] computed here: passive bodies merged into the link that carries them in the open chain (parallel axis
  theorem), at the pose of the menagerie ``home`` keyframe where a passive joint is involved.

Joint conventions are menagerie's (and DecAP's, which match): on the left leg positive abduction moves the foot
outwards (+y), positive flexion swings the thigh forwards, knee angles are negative (bent backwards), tarsus
("ankle") angles positive, toe angles negative. Menagerie's knee and tarsus frames carry an ``xyaxes`` rotation
Rz(-45°) resp. Rz(58°) together with a joint ``ref`` of -45° resp. 58°; the two cancel, so at joint angle q the
child frame is Rz(q) in the parent frame, as in the DecAP URDF (joint origin rpy 0). The right leg mirrors the
left as menagerie does: the pelvis, hip-roll and hip-yaw frames mirror y, the hip-pitch frame and everything
below it mirror z (the leg frames' z axis is the pelvis's -y). Abduction and rotation angles change sign (their
ranges swap), the others do not.
"""

from __future__ import annotations

import math

import numpy as np

from decap_diff.robots.spec import Inertial, Joint, Link, RobotSpec, Shape, matrix_to_rpy, merge_inertials

_RPM = 2 * math.pi / 60  # rad/s per rpm


# --- frame and inertia helpers ----------------------------------------------------------------------------------


def _xyaxes(x: tuple[float, float, float], y: tuple[float, float, float]) -> np.ndarray:
    """Rotation of a MuJoCo ``xyaxes`` frame (columns x, y, z), orthonormalised as MuJoCo does (Gram-Schmidt)."""
    x_axis = np.asarray(x, dtype=float) / np.linalg.norm(x)
    y_axis = np.asarray(y, dtype=float) - np.dot(y, x_axis) * x_axis
    y_axis /= np.linalg.norm(y_axis)
    return np.column_stack([x_axis, y_axis, np.cross(x_axis, y_axis)])


def _rz(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _quat(w: float, x: float, y: float, z: float) -> np.ndarray:
    """Rotation of a MuJoCo quaternion (w, x, y, z), normalised."""
    w, x, y, z = np.array([w, x, y, z]) / np.linalg.norm([w, x, y, z])
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def _rpy(rot: np.ndarray) -> tuple[float, float, float]:
    return tuple(float(a) for a in matrix_to_rpy(rot))


def _inertial(mass: float, com, full_inertia) -> Inertial:
    """An Inertial from MuJoCo figures: ``fullinertia`` is (ixx, iyy, izz, ixy, ixz, iyz), the spec's order."""
    return Inertial(float(mass), tuple(float(c) for c in com), tuple(float(v) for v in full_inertia))


def _to_tensor(matrix: np.ndarray) -> tuple[float, ...]:
    return tuple(float(v) for v in (matrix[0, 0], matrix[1, 1], matrix[2, 2], matrix[0, 1], matrix[0, 2],
                                    matrix[1, 2]))


def _moved(inertial: Inertial, pos, rot: np.ndarray | None = None) -> Inertial:
    """``inertial`` of a body whose frame sits at ``pos`` with orientation ``rot`` (default: none) in the target
    frame."""
    rot = np.eye(3) if rot is None else rot
    com = np.asarray(pos, dtype=float) + rot @ np.asarray(inertial.com)
    return Inertial(inertial.mass, tuple(float(c) for c in com), _to_tensor(rot @ inertial.matrix() @ rot.T))


_merged = merge_inertials


def _scaled(inertial: Inertial, fraction: float) -> Inertial:
    """A share of a body: the same COM, mass and inertia times ``fraction`` (shares add up to the body)."""
    return Inertial(inertial.mass * fraction, inertial.com, tuple(v * fraction for v in inertial.inertia))


def _mirror_inertial(inertial: Inertial, axis: int) -> Inertial:
    """Reflection through the plane normal to ``axis``: negate that COM coordinate and the products with it."""
    com = list(inertial.com)
    com[axis] = -com[axis]
    ixx, iyy, izz, ixy, ixz, iyz = inertial.inertia
    ixy, ixz, iyz = {0: (-ixy, -ixz, iyz), 1: (-ixy, ixz, -iyz), 2: (ixy, -ixz, -iyz)}[axis]
    return Inertial(inertial.mass, tuple(com), (ixx, iyy, izz, ixy, ixz, iyz))


def _mirror_vec(v, axis: int) -> tuple[float, float, float]:
    out = [float(x) for x in v]
    out[axis] = -out[axis]
    return tuple(out)


# --- figures (left leg, menagerie frames) -----------------------------------------------------------------------

# [menagerie] pelvis; its COM y (0.000346) is the model's, not mirrored away.
_PELVIS = _inertial(10.33, (0.05066, 0.000346, 0.02841), (0.085821, 0.049222, 0.08626, 1.276e-05, -0.00016022,
                                                         -0.000414))
# [menagerie] left-hip-roll. Menagerie's right-hip-roll keeps COM y +0.0001 (not mirrored, 0.1 mm); we mirror exactly.
_HIP_ROLL = _inertial(1.82, (-0.01793, 0.0001, -0.04428), (0.003431, 0.003793, 0.002135, -6.65e-07, -0.00084,
                                                           3.99e-06))
# [menagerie] left-hip-yaw
_HIP_YAW = _inertial(1.171, (0.0, -1e-05, -0.034277), (0.002443, 0.002803, 0.000842, -4e-08, 2.462e-07, -2.71e-08))
# [menagerie] left-hip-pitch (the thigh)
_HIP_PITCH = _inertial(5.52, (0.05946, 5e-05, -0.03581), (0.010898, 0.029714, 0.030257, -0.0002669, -5.721e-05,
                                                          9.17e-06))
# [menagerie] left-achilles-rod: at (0, 0, 0.045) in hip-pitch, xyaxes below, ball joint at the home keyframe's
# quaternion (0.97861, -0.0164104, 0.0177766, -0.204298).
_ACHILLES_ROD = _inertial(0.1567, (0.24719, 0.0, 0.0), (3.754e-06, 0.004487, 0.004488, -3.74e-08, -1.61e-08, 0.0))
_ACHILLES_POSE = ((0.0, 0.0, 0.045), _xyaxes((0.7922, -0.60599, -0.072096), (0.60349, 0.79547, -0.054922))
                  @ _quat(0.97861, -0.0164104, 0.0177766, -0.204298))
# [menagerie] left-knee (the knee joint's output link)
_KNEE = _inertial(0.7578, (0.023, 0.03207, -0.002181), (0.001376, 0.0010335, 0.0021637, -0.00039744, -4.085e-05,
                                                        -5.374e-05))
# [menagerie] left-knee-spring, rigid on the knee at (0.06068, 0.08241, 0)
_KNEE_SPRING = _inertial(0.186, (0.0836, 0.0034, 0.0), (5.215e-05, 0.00041205, 0.0003669, 6.87e-06, 0.0, 0.0))
_KNEE_SPRING_POS = (0.06068, 0.08241, 0.0)
# [menagerie] left-shin at (0.06068, 0.04741, 0) in the knee: the knee-to-shin offset the DecAP URDF lost. Its
# 1500 N·m/rad spring joint is rigid here, at its rest angle 0 (also the home keyframe's).
_SHIN = _inertial(0.577, (0.18338, 0.001169, 0.0002123), (0.00035939, 0.014728, 0.014707, -0.00020981, 2.266e-05,
                                                          -1.2e-07))
_SHIN_POS = (0.06068, 0.04741, 0.0)
# [menagerie] left-tarsus at (0.43476, 0.02, 0) in the shin
_TARSUS = _inertial(0.782, (0.11046, -0.03058, -0.00131), (0.00039238, 0.013595, 0.013674, 0.00023651, -4.987e-05,
                                                           -4.82e-06))
_TARSUS_IN_SHIN = (0.43476, 0.02, 0.0)
# [menagerie] left-heel-spring on the tarsus (spring joint rigid at rest; home keyframe -2.3e-6 rad)
_HEEL_SPRING = _inertial(0.126, (0.081, 0.0022, 0.0), (2.959e-05, 0.00022231, 0.0002007, 7.15e-06, -6e-07, 1e-07))
_HEEL_SPRING_POSE = ((-0.01269, -0.03059, 0.00092), _xyaxes((-0.91211, 0.40829, 0.036948),
                                                            (-0.40992, -0.90952, -0.068841)))
# [menagerie] left-foot-crank at (0.058, -0.034, 0.02275) in the tarsus, hinge z at home -1.52439 rad
_FOOT_CRANK = _inertial(0.1261, (0.00493, 2e-05, -0.00215), (2.6941e-05, 4.9621e-05, 6.3362e-05, -2.1e-09,
                                                             -3.9623e-06, -1.09e-08))
_FOOT_CRANK_POSE = ((0.058, -0.034, 0.02275), _rz(-1.52439))
# [menagerie] left-plantar-rod at (0.055, 0, -0.00791) in the foot crank, hinge z at home 1.50645 rad
_PLANTAR_ROD = _inertial(0.1186, (0.17792, 0.0, 0.0), (2.779e-06, 0.001774, 0.001775, -2.34e-08, -8.1e-09, 0.0))
_PLANTAR_ROD_POSE = ((0.055, 0.0, -0.00791), _rz(1.50645))
# [menagerie] left-foot (the toe link) at (0.408, -0.04, 0) in the tarsus
_TOE = _inertial(0.1498, (0.00474, 0.02748, -0.00014), (0.00017388, 0.00016793, 0.00033261, 0.00011814, 1.36e-06,
                                                        -4e-07))
_TOE_IN_TARSUS = (0.408, -0.04, 0.0)
# [menagerie] the toe's collision capsule, r 0.02, fromto (-0.052821, 0.092622, 0) -> (0.069746, -0.010224, 0) in
# the toe frame: the sole, 0.16 m between cap centres, at -40° about z.
_SOLE_FROM, _SOLE_TO, _SOLE_RADIUS = np.array([-0.052821, 0.092622, 0.0]), np.array([0.069746, -0.010224, 0.0]), 0.02

# [merged] the open chain's links in their own (menagerie) frames.
_THIGH_LINK = _merged(_HIP_PITCH, _moved(_ACHILLES_ROD, *_ACHILLES_POSE))
_SHIN_LINK = _merged(_KNEE, _moved(_KNEE_SPRING, _KNEE_SPRING_POS), _moved(_SHIN, _SHIN_POS))
_crank_rot = _FOOT_CRANK_POSE[1]
_TARSUS_LINK = _merged(
    _TARSUS,
    _moved(_HEEL_SPRING, *_HEEL_SPRING_POSE),
    _moved(_FOOT_CRANK, *_FOOT_CRANK_POSE),
    _moved(_PLANTAR_ROD, np.asarray(_FOOT_CRANK_POSE[0]) + _crank_rot @ np.asarray(_PLANTAR_ROD_POSE[0]),
           _crank_rot @ _PLANTAR_ROD_POSE[1]),
)
# The foot link is a fixed frame at the sole capsule's centre, x along the capsule, so its origin is the contact
# point (foot_radius above the ground when the sole lies flat). Newton and Drake need mass on every body, so the
# toe's mass properties are split evenly between the two rigidly joined links: both halves at the toe's COM with
# half its inertia, which add up exactly to menagerie's toe.
_SOLE_CENTRE = (_SOLE_FROM + _SOLE_TO) / 2
_SOLE_DIRECTION = _SOLE_TO - _SOLE_FROM
_SOLE_YAW = math.atan2(_SOLE_DIRECTION[1], _SOLE_DIRECTION[0])
_SOLE_LENGTH = float(np.linalg.norm(_SOLE_DIRECTION))
_TOE_LINK = _scaled(_TOE, 0.5)
_FOOT_LINK = _moved(_scaled(_TOE, 0.5), -_rz(_SOLE_YAW).T @ _SOLE_CENTRE, _rz(_SOLE_YAW).T)

# Motors [menagerie]: gear 25/25/16/16/50, motor torque 4.5/4.5/12.2/12.2/0.9 N·m, no-load speed 2900/2900/1300/1300/
# 5500 rpm, rotor inertia 6.1e-5/6.1e-5/3.65e-4/3.65e-4/4.9e-6 kg·m² (the same rotor/gear figures are in the DecAP
# URDF's commented transmissions), so armature = rotor inertia x gear² = menagerie's armature attributes.
_HIP_ROLL_YAW = {"effort": 4.5 * 25, "velocity": 2900 * _RPM / 25, "armature": 6.1e-5 * 25**2}  # 112.5, 12.15, 0.038125
# Pitch/knee: 12.2 x 16 = 195.2 N·m at the motor; DecAP's URDF gives 195, which we use.
_PITCH_KNEE = {"effort": 195.0, "velocity": 1300 * _RPM / 16, "armature": 3.65e-4 * 16**2}  # 8.51 rad/s, 0.09344
_TOE_MOTOR = {"effort": 0.9 * 50, "velocity": 5500 * _RPM / 50, "armature": 4.9e-6 * 50**2}  # 45, 11.52, 0.01225
# The tarsus has no motor: on the robot the knee motor drives it through the achilles rod, a near-parallelogram
# four-bar (tarsus ~ 0.23 rad - knee: home keyframe knee -1.1997, tarsus 1.42671), so the knee's speed (8.51 rad/s)
# and reflected rotor inertia (0.09344 kg·m²) are the figures that move it. DecAP gives it the knee's 195 N·m and
# Kp 200 / Kd 6; we give it the knee's speed and armature too (the armature also keeps its effective inertia near
# its neighbours', which MuJoCo at dt 0.005 likes).
_TARSUS_ACTUATOR = dict(_PITCH_KNEE)

_DAMPING = {"hip_abduction": 1.0, "hip_rotation": 1.0, "hip_flexion": 1.0, "knee": 1.0, "ankle": 0.1,
            "toe": 1.0}  # [menagerie] joint damping [N·m·s/rad]; the tarsus's 0.1 is its passive joint's

# Ranges [DecAP] URDF, left leg (radians of menagerie's degrees, except the ankle: menagerie's passive tarsus
# range is 50°..170°, DecAP's actuated one 37°..164°, the knee's range negated).
_RANGES = {
    "hip_abduction": (-0.2618, 0.3927),  # -15°..22.5°
    "hip_rotation": (-0.3927, 0.3927),  # ±22.5°
    "hip_flexion": (-0.8727, 1.3963),  # -50°..80°
    "knee": (-2.8623, -0.6458),  # -164°..-37°
    "ankle": (0.6458, 2.8623),  # 37°..164°
    "toe": (-2.4435, -0.5236),  # -140°..-30°
}
_ACTUATORS = {"hip_abduction": _HIP_ROLL_YAW, "hip_rotation": _HIP_ROLL_YAW, "hip_flexion": _PITCH_KNEE,
              "knee": _PITCH_KNEE, "ankle": _TARSUS_ACTUATOR, "toe": _TOE_MOTOR}
_PARTS = ("hip_abduction", "hip_rotation", "hip_flexion", "knee", "ankle", "toe")  # action order within a leg

# [DecAP] cassie_config.py: default pose (left leg; the right leg's abduction is -0.1), PD gains.
_DEFAULT = {"hip_abduction": 0.1, "hip_rotation": 0.0, "hip_flexion": 1.0, "knee": -1.8, "ankle": 1.57, "toe": -1.57}
_KP = {"hip_abduction": 100.0, "hip_rotation": 100.0, "hip_flexion": 200.0, "knee": 200.0, "ankle": 200.0,
       "toe": 40.0}
_KD = {"hip_abduction": 3.0, "hip_rotation": 3.0, "hip_flexion": 6.0, "knee": 6.0, "ankle": 6.0, "toe": 1.0}

SIDES = (("left", 1), ("right", -1))


def _leg(side: str, sign: int) -> tuple[list[Link], list[Joint]]:
    """One leg's links and joints; ``sign`` -1 mirrors the left leg (y above the hip pitch, z from it down)."""
    def lat(v):  # a vector in the pelvis / hip-roll / hip-yaw frames
        return _mirror_vec(v, 1) if sign < 0 else tuple(float(x) for x in v)

    def leg(v):  # a vector in the hip-pitch frame or below
        return _mirror_vec(v, 2) if sign < 0 else tuple(float(x) for x in v)

    def lat_i(i):
        return _mirror_inertial(i, 1) if sign < 0 else i

    def leg_i(i):
        return _mirror_inertial(i, 2) if sign < 0 else i

    n = {part: f"{side}_{part}" for part in ("hip_roll", "hip_yaw", "thigh", "shin", "tarsus", "toe", "foot")}
    # Collision primitives, axis-aligned approximations of [menagerie]'s capsules (its shin and tarsus capsules
    # tilt by 1-5° off the link x axis; self-collision is off, so only ground contact matters).
    links = [
        Link(n["hip_roll"], lat_i(_HIP_ROLL)),
        Link(n["hip_yaw"], lat_i(_HIP_YAW)),
        # [menagerie] capsule r 0.08 fromto (0, 0, -0.05) -> (0.12, 0, -0.05)
        Link(n["thigh"], leg_i(_THIGH_LINK), (Shape("capsule", (0.08, 0.12), leg((0.06, 0.0, -0.05)), "x"),)),
        # [menagerie] shin capsules r 0.04 (x -0.06..0.17) and r 0.027 (x 0.17..0.38) along the shin, which starts
        # at the knee-to-shin offset (0.06068, 0.04741) in this (knee) frame.
        Link(n["shin"], leg_i(_SHIN_LINK), (
            Shape("capsule", (0.04, 0.23), leg((0.06068 + 0.055, 0.04741 - 0.005, 0.0)), "x"),
            Shape("capsule", (0.027, 0.21), leg((0.06068 + 0.275, 0.04741 - 0.0115, 0.0)), "x"),
        )),
        # [menagerie] tarsus capsules r 0.028/0.033 (x 0.01..0.23) and r 0.02 (x 0.208..0.43) at y -0.03..-0.07;
        # the lower one ends at x 0.38 here, clear of the ground when the sole is flat (the foot carries contact).
        Link(n["tarsus"], leg_i(_TARSUS_LINK), (
            Shape("capsule", (0.03, 0.2), leg((0.12, -0.045, 0.0)), "x"),
            Shape("capsule", (0.02, 0.16), leg((0.30, -0.04, 0.0)), "x"),
        )),
        Link(n["toe"], leg_i(_TOE_LINK)),
        Link(n["foot"], leg_i(_FOOT_LINK), (Shape("capsule", (_SOLE_RADIUS, _SOLE_LENGTH), axis="x"),)),
    ]

    def actuated(part: str, parent: str, child: str, origin, rpy=(0.0, 0.0, 0.0)) -> Joint:
        lower, upper = _RANGES[part]
        if sign < 0 and part in ("hip_abduction", "hip_rotation"):  # mirrored about x / z: the angle changes sign
            lower, upper = -upper, -lower
        return Joint(f"{side}_{part}_joint", parent, child, origin, rpy=rpy, axis=(0.0, 0.0, 1.0), lower=lower,
                     upper=upper, damping=_DAMPING[part], **_ACTUATORS[part])

    # Joint frames = menagerie body frames (hinge axis z). xyaxes are the same on both legs (mirror-invariant).
    joints = [
        # [menagerie] left-hip-roll at (0.021, 0.135, 0), xyaxes (0 0 -1, 0 1 0): z = pelvis x
        actuated("hip_abduction", "pelvis", n["hip_roll"], lat((0.021, 0.135, 0.0)),
                 _rpy(_xyaxes((0, 0, -1), (0, 1, 0)))),
        # [menagerie] left-hip-yaw at (0, 0, -0.07), xyaxes (0 0 1, 0 1 0): back to the pelvis orientation, z up
        actuated("hip_rotation", n["hip_roll"], n["hip_yaw"], lat((0.0, 0.0, -0.07)),
                 _rpy(_xyaxes((0, 0, 1), (0, 1, 0)))),
        # [menagerie] left-hip-pitch at (0, 0, -0.09), xyaxes (0 0 -1, 1 0 0): x down the leg, z = pelvis -y
        actuated("hip_flexion", n["hip_yaw"], n["thigh"], lat((0.0, 0.0, -0.09)),
                 _rpy(_xyaxes((0, 0, -1), (1, 0, 0)))),
        # [menagerie] left-knee at (0.12, 0, 0.0045); xyaxes Rz(-45°) and ref -45° cancel (module docstring)
        actuated("knee", n["thigh"], n["shin"], leg((0.12, 0.0, 0.0045))),
        # [menagerie] left-tarsus at (0.43476, 0.02, 0) in the shin, i.e. shin offset + that in the knee frame;
        # xyaxes Rz(58°) and ref 58° cancel
        actuated("ankle", n["shin"], n["tarsus"], leg(np.add(_SHIN_POS, _TARSUS_IN_SHIN))),
        # [menagerie] left-foot at (0.408, -0.04, 0), no rotation
        actuated("toe", n["tarsus"], n["toe"], leg(_TOE_IN_TARSUS)),
        Joint(f"{side}_foot_fixed", n["toe"], n["foot"], leg(_SOLE_CENTRE), rpy=(0.0, 0.0, _SOLE_YAW), fixed=True),
    ]
    return links, joints


def _per_joint(values: dict[str, float]) -> dict[str, float]:
    return {f"{side}_{part}_joint": values[part] for side, _ in SIDES for part in _PARTS}


def cassie_decap() -> RobotSpec:
    """Cassie as DecAP's 12-DoF open chain (all joints actuated), bodies from menagerie's real-robot model."""
    # [menagerie] pelvis collision: an ellipsoid 0.15/0.12/0.13 at (0.03, 0, 0.03), here a capsule along x with the
    # same x extent and radius 0.125, and the two hip-motor capsules r 0.095 fromto (-0.04, ±0.14, 0.01) ->
    # (0.02, ±0.14, 0.01).
    links = [Link("pelvis", _PELVIS, (
        Shape("capsule", (0.125, 0.05), (0.03, 0.0, 0.03), "x"),
        Shape("capsule", (0.095, 0.06), (-0.01, 0.14, 0.01), "x"),
        Shape("capsule", (0.095, 0.06), (-0.01, -0.14, 0.01), "x"),
    ))]
    joints = []
    for side, sign in SIDES:
        leg_links, leg_joints = _leg(side, sign)
        links += leg_links
        joints += leg_joints
    default = _per_joint(_DEFAULT)
    default["right_hip_abduction_joint"] = -_DEFAULT["hip_abduction"]
    kp, kd = _per_joint(_KP), _per_joint(_KD)
    return RobotSpec(
        name="cassie_decap",
        description="Agility Cassie as DecAP's 12-DoF open chain (all joints actuated, springs rigid, no loops), "
                    "bodies from mujoco_menagerie agility_cassie",
        base="pelvis",
        links=tuple(links),
        joints=tuple(joints),
        feet=("left_foot", "right_foot"),
        foot_radius=_SOLE_RADIUS,
        default_joint_pos=default,
        # DecAP spawns at 1.0 m. In the DecAP pose this model's sole centres are 0.9005 m below the pelvis, so
        # standing_height (+ the 0.02 m radius) is 0.9205 m; the soles tilt 4.1°, so their lower ends touch first,
        # at 0.9263 m. We spawn 2 cm above standing_height (1.4 cm above first contact).
        spawn_height=0.94,
        kp=kp,
        kd=kd,
        prior_kp=dict(kp),  # DecAP: the prior uses the position stage's gains
        prior_kd=dict(kd),
        # Own choice, as for Go1: the paper gives no figure for the deployment PD; 1/4 of Kp, the same Kd.
        deploy_kp={k: v / 4 for k, v in kp.items()},
        deploy_kd=dict(kd),
        friction=1.0,  # legged_gym default static friction
        termination_links=("pelvis", "left_thigh", "right_thigh"),
        penalised_links=("left_shin", "right_shin", "left_tarsus", "right_tarsus"),
        notes=(
            "Total mass 33.312 kg = menagerie's (every body kept; passive ones merged into their carriers).",
            "Tarsus ('ankle') actuated with the knee's figures: 195 N·m, 8.51 rad/s, armature 0.09344.",
        ),
    )
