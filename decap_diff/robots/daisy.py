"""HEBI Daisy hexapod figure specs: ``daisy`` (HEBI's figures) and ``daisy_decap`` (DecAP's "Yuna" URDF).

Both are 18-DoF hexapods: six legs of base yaw -> shoulder -> elbow, legs mounted at ±30°/±150° on a 0.2375 m
radius and at ±90° on 0.1875 m. Legs are numbered as the HEBI module names (``L1_J1_Base`` ... ``L6_J3_Elbow``) and
DecAP's Yuna code: L1 front-left, L2 front-right, L3 middle-left, L4 middle-right, L5 rear-left, L6 rear-right;
odd legs are on the left (+y). Actions, feet and joint groups follow that order, base/shoulder/elbow within a leg.

Names here: the link turned by the base (yaw) joint is the ``coxa`` (it carries the shoulder actuator), the link
turned by the shoulder is the ``femur`` (it carries the elbow actuator), the link turned by the elbow is the
``tibia``, and the ``foot`` sphere is welded to its end. Actuator housings fixed to the chassis are merged into it.

Sources (see ``shared/reference/robots.md`` §5.3):
- [hebi-xacro] hebi_description ``actuator.xacro``, ``bracket.xacro``, ``link.xacro`` (Apache-2.0): X8 masses, body
  COM and inertia, output height, bracket output pose, joint damping/friction of HEBI's simulation.
- [hebi-py] HEBI's ``robot_model`` (the Daisy HRDF as parsed by hebi-py): link mass 0.329 kg, output 0.0451 m above
  the input, link output offset (0.325, 0, 0.02·(1 + cos twist)), leg FK at q = 0 and at elbow -π/2, leg mass.
- [hrdf] HEBI ``Daisy.hrdf`` / ``hex_config.xml`` (hebi-ros-daisy, MIT): leg mounts, chassis 5.0 kg at
  (0.05, 0, 0.075), foot 0.060 kg, whole robot 21 kg, stance radius 0.55 m.
- [hebi-docs] HEBI X-series data: X8-9 peak 20 N·m at up to 3.142 rad/s, X8-16 peak 38 N·m at up to 1.571 rad/s.
- [yuna] DecAP's Yuna URDF (``m6.urdf.xacro`` output, CMU M6 meshes) as summarised in robots.md, checked against the
  public copy ``mukundbala/yuna_probing_tests: urdf/yuna.urdf`` for frames and inertias (that copy has 30 N·m
  efforts and a massless foot; DecAP's has 60 N·m and a 0.06 kg foot, which we use).
- [own] our own choice or derivation, said where it is made.
"""

from __future__ import annotations

import math

import numpy as np

from decap_diff.robots.spec import Inertial, Joint, Link, RobotSpec, Shape, merge_inertials

# (leg, mount yaw [rad], mount radius [m], left +1 / right -1) [hrdf]; the same mounts in [yuna].
LEGS = (
    ("L1", math.radians(30.0), 0.2375, 1),
    ("L2", math.radians(-30.0), 0.2375, -1),
    ("L3", math.radians(90.0), 0.1875, 1),
    ("L4", math.radians(-90.0), 0.1875, -1),
    ("L5", math.radians(150.0), 0.2375, 1),
    ("L6", math.radians(-150.0), 0.2375, -1),
)
JOINTS_PER_LEG = ("base", "shoulder", "elbow")
_PI = math.pi


# --- mass-property helpers (all [own] arithmetic: rigid-body merging and primitive inertias) -------------------


def _rot_x(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _rot_y(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _rot_z(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _inertial(mass: float, com, matrix: np.ndarray) -> Inertial:
    m = 0.5 * (matrix + matrix.T)
    return Inertial(float(mass), tuple(float(c) for c in com),
                    (float(m[0, 0]), float(m[1, 1]), float(m[2, 2]), float(m[0, 1]), float(m[0, 2]), float(m[1, 2])))


def _box(mass: float, size, com) -> Inertial:
    """Uniform solid box of full extents ``size`` [m], axes along the link frame, centred at ``com``."""
    x, y, z = size
    return _inertial(mass, com, np.diag([y * y + z * z, x * x + z * z, x * x + y * y]) * mass / 12.0)


def _rod_x(mass: float, length: float, radius: float, com) -> Inertial:
    """Uniform solid cylinder along the link's x axis, centred at ``com``."""
    axial = 0.5 * mass * radius**2
    transverse = mass * (3 * radius**2 + length**2) / 12.0
    return _inertial(mass, com, np.diag([axial, transverse, transverse]))


def _sphere(mass: float, radius: float) -> Inertial:
    return _inertial(mass, (0.0, 0.0, 0.0), np.eye(3) * 0.4 * mass * radius**2)


def _moved(part: Inertial, rot: np.ndarray, pos) -> Inertial:
    """``part`` (given in its own frame) expressed in a frame where its frame sits at ``pos`` turned by ``rot``."""
    com = np.asarray(pos, dtype=float) + rot @ np.asarray(part.com)
    return _inertial(part.mass, com, rot @ part.matrix() @ rot.T)


_merged = merge_inertials


def _mount(yaw: float, radius: float) -> np.ndarray:
    return np.array([radius * math.cos(yaw), radius * math.sin(yaw), 0.0])


def _wrap(angle: float) -> float:
    return math.atan2(math.sin(angle), math.cos(angle))


# --- gains and the pieces both variants share ----------------------------------------------------------------------


def _per_joint(base: float, shoulder: float, elbow: float) -> dict[str, float]:
    return {f"{leg}_{j}_joint": (base, shoulder, elbow)[k] for leg, *_ in LEGS for k, j in enumerate(JOINTS_PER_LEG)}


def _default_pose() -> dict[str, float]:
    # All joints 0 with the elbows at ∓π/2 (left -π/2, right +π/2): femur horizontal, tibia vertical, the foot
    # straight below the elbow. DecAP's Yuna rest pose [yuna]; the same shape is HEBI's elbow -π/2 FK case [hebi-py].
    return {f"{leg}_{j}_joint": (-side * _PI / 2 if j == "elbow" else 0.0)
            for leg, _, _, side in LEGS for j in JOINTS_PER_LEG}


def _spec(name: str, description: str, chassis: Link, legs: list[tuple[list[Link], list[Joint]]], foot_radius: float,
          spawn_height: float, kp, kd, deploy_kp, deploy_kd, notes: tuple[str, ...]) -> RobotSpec:
    links, joints = [chassis], []
    for leg_links, leg_joints in legs:
        links += leg_links
        joints += leg_joints
    return RobotSpec(
        name=name,
        description=description,
        base="chassis",
        links=tuple(links),
        joints=tuple(joints),
        feet=tuple(f"{leg}_foot" for leg, *_ in LEGS),
        foot_radius=foot_radius,
        default_joint_pos=_default_pose(),
        spawn_height=spawn_height,
        kp=_per_joint(*kp),
        kd=_per_joint(*kd),
        prior_kp=_per_joint(*kp),  # DecAP: the prior uses the position stage's gains
        prior_kd=_per_joint(*kd),
        deploy_kp=_per_joint(*deploy_kp),
        deploy_kd=_per_joint(*deploy_kd),
        friction=1.0,  # legged_gym default static friction (as for Go1)
        # The chassis on the ground ends an episode; a hexapod's coxae sit next to it and fall with it. Knee
        # (femur) and shin (tibia) contacts are penalised, as Go1's thigh and calf contacts are.
        termination_links=("chassis",),
        penalised_links=tuple(f"{leg}_{part}" for leg, *_ in LEGS for part in ("femur", "tibia")),
        notes=notes,
    )


# --- daisy: HEBI's figures -------------------------------------------------------------------------------------------

_X8_OUTPUT = 0.0451  # output interface above the input [hebi-py] (robots.md: 0.045 in the xacro)
# X8 housing: COM and inertia about it in the actuator's input frame [hebi-xacro]; the same body for X8-9 and X8-16.
_X8_COM = (-0.0145, -0.0031, 0.0242)
_X8_INERTIA = np.array([[2.46e-4, 4.44e-5, 2.66e-5], [4.44e-5, 3.80e-4, 4.22e-6], [2.66e-5, 4.22e-6, 4.63e-4]])
_X8_9_MASS = 0.480  # [hebi-xacro]
_X8_16_MASS = 0.500  # [hebi-xacro]
_BRACKET_MASS = 0.215  # X5-HeavyBracket [hebi-xacro]
_BRACKET_OUTPUT = (0.0225, 0.055)  # output at (0, ∓0.0225, 0.055), roll ∓π/2, left/right inside [hebi-xacro]
_LINK_LENGTH = 0.325  # X5 link extension [hebi-py] = Daisy HRDF
_LINK_MASS = 0.329  # [hebi-py]; the xacro's 0.4·(0.325 + 0.03) + 0.26 = 0.402 would make the leg 0.146 kg heavier
_LINK_RADIUS = 0.016  # X5 link tube [hebi-xacro]
_FOOT_MASS = 0.060  # [hrdf]
_DAISY_FOOT_RADIUS = 0.025  # [own] rubber ball foot; robots.md gives no figure (Yuna's URDF uses 0.03)
_CHASSIS_MASS = 5.0  # [hrdf]
_CHASSIS_COM = (0.05, 0.0, 0.075)  # [hrdf]
# [own] The HRDF gives no chassis inertia: a uniform box just inside the leg mounts (corner mounts at
# x = ±0.206, y = ±0.119; middle mounts at y = ±0.1875) and twice the COM height tall.
_CHASSIS_BOX = (0.40, 0.30, 0.15)
# X8-9 peak 20 N·m / 3.142 rad/s, X8-16 peak 38 N·m / 1.571 rad/s [hebi-docs]. The clamp is an instantaneous
# limit, so it takes the peak figures; the continuous ratings (~9 / ~16 N·m) are thermal averages that a per-step
# clamp cannot express. Standing on six legs needs ~10 N·m at each shoulder (1/6 of 19.4 kg x 9.81 at 0.325 m),
# a tripod ~21 N·m: above the X8-16's continuous rating, so a continuous clamp would forbid walking.
_DAISY_EFFORT = (20.0, 38.0, 20.0)  # base X8-9, shoulder X8-16, elbow X8-9
_DAISY_VELOCITY = (3.142, 1.571, 3.142)
# [own] HEBI publishes no joint ranges (X-series outputs turn without end stops); those of DecAP's Yuna [yuna].
_RANGES = ((-_PI / 2, _PI / 2), (-_PI / 2, _PI / 2), (-_PI, _PI))
# [own] Reflected rotor inertia: gear ratios and rotor inertias are unpublished (~762:1 and ~1462:1 from memory,
# unverified, would make the true value large). 0.005 kg·m² is the small floor the team measured to keep MuJoCo at
# dt 0.005 stable with light links (zero-armature Go1 blew up, 0.005 did not).
_DAISY_ARMATURE = 0.005
_DAISY_DAMPING = 0.5  # N·m·s/rad, HEBI's simulation figure [hebi-xacro]; chosen over 0: high-ratio gearboxes are
_DAISY_FRICTION = 0.5  # N·m, lossy, and these are the only published figures [hebi-xacro]


def _x8(mass: float) -> Inertial:
    return _inertial(mass, _X8_COM, _X8_INERTIA)


def _daisy_leg(leg: str, yaw: float, radius: float, side: int) -> tuple[list[Link], list[Joint]]:
    """One HEBI leg: X8-9 (on the chassis) -> bracket -> X8-16 -> link (twist π) -> X8-9 -> link -> foot."""
    bracket_roll = -side * _PI / 2
    bracket_out = np.array([0.0, -side * _BRACKET_OUTPUT[0], _BRACKET_OUTPUT[1]])
    # [own] bracket as a uniform box spanning its input and output interfaces
    bracket = _box(_BRACKET_MASS, (0.06, 0.045, 0.055), 0.5 * bracket_out)
    coxa = _merged(bracket, _moved(_x8(_X8_16_MASS), _rot_x(bracket_roll), bracket_out))
    # Link 1 has twist π: output at (0.325, 0, 0.02·(1 + cos π)) = (0.325, 0, 0), turned by π about x [hebi-py].
    link_1 = _rod_x(_LINK_MASS, _LINK_LENGTH, _LINK_RADIUS, (_LINK_LENGTH / 2, 0.0, 0.0))
    femur = _merged(link_1, _moved(_x8(_X8_9_MASS), _rot_x(_PI), (_LINK_LENGTH, 0.0, 0.0)))
    # Link 2 has twist 0: output at (0.325, 0, 0.04) [hebi-py]; mass centred between the interfaces [own].
    tibia = _rod_x(_LINK_MASS, _LINK_LENGTH, _LINK_RADIUS, (_LINK_LENGTH / 2, 0.0, 0.02))
    foot_pos = (_LINK_LENGTH, 0.0, 0.04)

    names = {part: f"{leg}_{part}" for part in ("coxa", "femur", "tibia", "foot")}
    links = [
        Link(names["coxa"], coxa),
        # [own] capsules along the link tubes, clear of the interfaces; the foot sphere ends the tibia
        Link(names["femur"], femur, (Shape("capsule", (_LINK_RADIUS, 0.245), (_LINK_LENGTH / 2, 0.0, 0.0), "x"),)),
        Link(names["tibia"], tibia, (Shape("capsule", (_LINK_RADIUS, 0.25), (0.155, 0.0, 0.02), "x"),)),
        Link(names["foot"], _sphere(_FOOT_MASS, _DAISY_FOOT_RADIUS), (Shape("sphere", (_DAISY_FOOT_RADIUS,)),)),
    ]
    common = {"armature": _DAISY_ARMATURE, "damping": _DAISY_DAMPING, "friction": _DAISY_FRICTION}

    def revolute(j: int, parent: str, child: str, origin, rpy) -> Joint:
        return Joint(f"{leg}_{JOINTS_PER_LEG[j]}_joint", parent, child, tuple(float(v) for v in origin), rpy,
                     axis=(0.0, 0.0, 1.0), lower=_RANGES[j][0], upper=_RANGES[j][1], effort=_DAISY_EFFORT[j],
                     velocity=_DAISY_VELOCITY[j], **common)

    # Every HEBI actuator turns its output about its own z axis, 0.0451 m above its input.
    shoulder_origin = bracket_out + _rot_x(bracket_roll) @ np.array([0.0, 0.0, _X8_OUTPUT])
    joints = [
        revolute(0, "chassis", names["coxa"], _mount(yaw, radius) + np.array([0.0, 0.0, _X8_OUTPUT]), (0.0, 0.0, yaw)),
        revolute(1, names["coxa"], names["femur"], shoulder_origin, (bracket_roll, 0.0, 0.0)),
        revolute(2, names["femur"], names["tibia"], (_LINK_LENGTH, 0.0, -_X8_OUTPUT), (_PI, 0.0, 0.0)),
        Joint(f"{leg}_foot_fixed", names["tibia"], names["foot"], foot_pos, fixed=True),
    ]
    return links, joints


def _daisy_chassis() -> Link:
    # [hrdf] mounts in the chassis frame's z = 0 plane (COM 0.075 above it); the base X8-9 housings sit on them.
    housings = [_moved(_x8(_X8_9_MASS), _rot_z(yaw), _mount(yaw, radius)) for _, yaw, radius, _ in LEGS]
    body = _box(_CHASSIS_MASS, _CHASSIS_BOX, _CHASSIS_COM)
    return Link("chassis", _merged(body, *housings), (Shape("box", _CHASSIS_BOX, (0.0, 0.0, 0.075)),))


def daisy() -> RobotSpec:
    """The HEBI Daisy hexapod with HEBI's published figures (19.36 kg: chassis 5.0 + 6 x (2.333 + 0.06))."""
    return _spec(
        "daisy",
        "HEBI Daisy hexapod, HEBI X8 actuator and Daisy HRDF figures, peak actuator torques",
        _daisy_chassis(),
        [_daisy_leg(*leg) for leg in LEGS],
        foot_radius=_DAISY_FOOT_RADIUS,
        # Feet 0.2249 m below the mounts in the default pose + 0.025 foot radius = 0.2499 m first contact
        # (standing_height); spawned 2 cm above it.
        spawn_height=0.27,
        # [own] Kp reaches the peak torque at 0.2 rad (11°) of error: 100 on the X8-9 joints, 190 on the X8-16
        # shoulder (38/20 x 100). Standing sags the shoulders by ~10/190 = 0.05 rad. Kd: the joint inertias at the
        # default pose (diagonal of the joint-space mass matrix, armature included) are 0.106 (base), 0.122
        # (shoulder) and 0.023 (elbow) kg·m²; Kd = 3 / 5 / 1.5 gives damping ratios 0.46 / 0.52 / 0.49 with the
        # leg in the air and Kd·dt/I <= 0.33 at dt 0.005 (the PD is an explicit torque: it needs Kd·dt/I < 2).
        kp=(100.0, 190.0, 100.0),
        kd=(3.0, 5.0, 1.5),
        # [own] the paper's "low-gain PD" has no figure: 1/4 of Kp with the same Kd (as for Go1)
        deploy_kp=(25.0, 47.5, 25.0),
        deploy_kd=(3.0, 5.0, 1.5),
        notes=(
            "HEBI's whole-robot figure is 21 kg (hex_config.xml); the modules, links, feet and chassis add to 19.36.",
            "Joint ranges are Yuna's (HEBI publishes none); armature is a numerical floor, not a measured figure.",
        ),
    )


# --- daisy_decap: DecAP's Yuna URDF -------------------------------------------------------------------------------

_YUNA_YAW_HEIGHT = 0.03105  # base joint above the mount [yuna]
_YUNA_SHOULDER = (0.00855, 0.055)  # shoulder joint at (0, 0.00855, 0.055) in the coxa frame [yuna]
_YUNA_UPPER = 0.3195  # shoulder -> elbow [yuna]
_YUNA_LOWER = 0.31  # elbow -> foot [yuna]
_YUNA_FOOT_RADIUS = 0.03  # [yuna]
_YUNA_EFFORT = 60.0  # every joint [yuna] (the public copy says 30, yuna_colli.urdf 100)
_YUNA_VELOCITY = 2.209  # 2.208932 rad/s [yuna]
# Inertials in the URDF's link frames [yuna]: base motor housing (on the chassis, frame facing inward), coxa
# ("shoulderN__INPUT_INTERFACE"), femur ("elbowN__INPUT_INTERFACE"), tibia ("legN__LAST_LINK").
_YUNA_BASE_MOTOR = Inertial(1.2804, (0.015005, 0.001775, 0.015011),
                            (0.000533112547871023, 0.000959826064510336, 0.00130175668733721, 8.52907138161489e-05,
                             6.73224445510202e-07, 8.0840859065961e-07))
_YUNA_COXA_LEFT = Inertial(1.4679, (-0.012554, -0.0090693, 0.0503697),
                           (0.00085304, 0.0016596, 0.00113592, -4.463e-05, 4.178e-05, 4.4e-06))
# The right coxa frame faces inward (x turned by π), so its mirror image of the left coxa has x, Ixy and Ixz
# negated [own]. The URDF copy read negates z, Ixz and Iyz instead, which puts 1.47 kg 10 cm below the link's own
# collision box (whose centre does follow the x-mirror: (∓0.019070, -0.014470, 0.0525)); we take that as an error.
_YUNA_COXA_RIGHT = Inertial(1.4679, (0.012554, -0.0090693, 0.0503697),
                            (0.00085304, 0.0016596, 0.00113592, 4.463e-05, -4.178e-05, 4.4e-06))
_YUNA_FEMUR = Inertial(1.58985, (0.27885723, 0.00143862, -0.00919708),
                       (0.00087813, 0.01121522, 0.01137087, -2.653e-05, -0.00101493, -1.36e-05))
_YUNA_TIBIA = Inertial(0.229433, (0.12121923, 0.0, 0.01723596), (7.471e-05, 0.00331684, 0.0033262, 0.0, 7.798e-05, 0.0))
_YUNA_FOOT_MASS = 0.06  # [yuna] (DecAP's copy; the public copy's foot is massless)
_YUNA_BASE_MASS = 1.8476  # [yuna]
_YUNA_BASE_COM = (-0.0028085, -0.0003448, 0.0270705)  # [yuna]
# [own] The URDF's base inertia is zero, which no simulator accepts as a body: a uniform box of the base's own
# collision box (0.26194 x 0.223 x 0.18 m, the electronics case) about the URDF's COM.
_YUNA_BASE_BOX = (0.26194, 0.223, 0.18)
# RealSense D435 fixed to base_link in the same URDF: 0.564 kg at (0, 0.0175, 0.0125) in a frame at (0.1, 0, 0.3)
# pitched 0.2 rad; inertia (0.003881243, 0.000498940, 0.003879257) [yuna] (the URDF calls these values "not
# reliable"). Merged into the chassis: with it the model's total is the URDF's 30.2 kg.
_YUNA_CAMERA = Inertial(0.564, (0.0, 0.0, 0.0), (0.003881243, 0.00049894, 0.003879257, 0.0, 0.0, 0.0))


def _yuna_leg(leg: str, yaw: float, radius: float, side: int) -> tuple[list[Link], list[Joint]]:
    """One Yuna leg with the URDF's frames: mount (facing inward) -> base yaw -> shoulder -> elbow -> foot."""
    names = {part: f"{leg}_{part}" for part in ("coxa", "femur", "tibia", "foot")}
    links = [
        Link(names["coxa"], _YUNA_COXA_LEFT if side > 0 else _YUNA_COXA_RIGHT),
        # The URDF's link cylinders (r 0.015811) as capsules, and its foot sphere [yuna]
        Link(names["femur"], _YUNA_FEMUR, (Shape("capsule", (0.015811, 0.246), (0.1595, 0.0, 0.02), "x"),)),
        Link(names["tibia"], _YUNA_TIBIA, (Shape("capsule", (0.015811, 0.2305), (0.15125, 0.0, 0.02), "x"),)),
        Link(names["foot"], _sphere(_YUNA_FOOT_MASS, _YUNA_FOOT_RADIUS), (Shape("sphere", (_YUNA_FOOT_RADIUS,)),)),
    ]
    # Joint damping/friction 0 [own]: the URDF copies carry 0.1 / 0.2, but DecAP's legged_gym drives joints in
    # effort mode with its defaults (as for go1_decap). Armature 0 as in the URDF and legged_gym's default;
    # conf/robot/daisy_decap.yaml sets the team's numerical floor for MuJoCo.

    def revolute(j: int, parent: str, child: str, origin, rpy) -> Joint:
        lower, upper = _RANGES[j]  # ±π/2, ±π/2, ±π [yuna] (the URDF writes 1.57075 and 3.1415)
        return Joint(f"{leg}_{JOINTS_PER_LEG[j]}_joint", parent, child, tuple(float(v) for v in origin), rpy,
                     axis=(0.0, 0.0, 1.0), lower=lower, upper=upper, effort=_YUNA_EFFORT, velocity=_YUNA_VELOCITY)

    # The mount frame faces inward (yaw + π). Left legs turn the coxa frame outward at the base joint (yaw π),
    # right legs keep it inward and turn at the shoulder (rpy (π/2, 0, π)); both elbows flip by π about x [yuna].
    base_yaw = _wrap(yaw + _PI + (_PI if side > 0 else 0.0))
    shoulder_rpy = (-_PI / 2, 0.0, 0.0) if side > 0 else (_PI / 2, 0.0, _PI)
    joints = [
        revolute(0, "chassis", names["coxa"], _mount(yaw, radius) + np.array([0.0, 0.0, _YUNA_YAW_HEIGHT]),
                 (0.0, 0.0, base_yaw)),
        revolute(1, names["coxa"], names["femur"], (0.0, _YUNA_SHOULDER[0], _YUNA_SHOULDER[1]), shoulder_rpy),
        revolute(2, names["femur"], names["tibia"], (_YUNA_UPPER, 0.0, -_YUNA_YAW_HEIGHT), (_PI, 0.0, 0.0)),
        Joint(f"{leg}_foot_fixed", names["tibia"], names["foot"], (_YUNA_LOWER, 0.0, 0.02), fixed=True),
    ]
    return links, joints


def _yuna_chassis() -> Link:
    body = _box(_YUNA_BASE_MASS, _YUNA_BASE_BOX, _YUNA_BASE_COM)
    # Base motor housings: fixed to the chassis at the mounts, their URDF frames facing inward (yaw + π) [yuna].
    motors = [_moved(_YUNA_BASE_MOTOR, _rot_z(yaw + _PI), _mount(yaw, radius)) for _, yaw, radius, _ in LEGS]
    camera_frame = np.array([0.1, 0.0, 0.3])
    camera = _moved(_YUNA_CAMERA, _rot_y(0.2), camera_frame + _rot_y(0.2) @ np.array([0.0, 0.0175, 0.0125]))
    shapes = (
        Shape("box", _YUNA_BASE_BOX, (-0.02003, 0.0, 0.09)),  # [yuna] electronics case
        Shape("cylinder", (0.0777, 0.063), (0.0, 0.0, -0.0335)),  # [yuna] belly cylinder
    )
    return Link("chassis", _merged(body, *motors, camera), shapes)


def daisy_decap() -> RobotSpec:
    """The hexapod DecAP trained ("Yuna", a HEBI Daisy-type robot): its URDF's figures, 60 N·m on every joint."""
    return _spec(
        "daisy_decap",
        "DecAP's Yuna hexapod (HEBI Daisy type): m6 URDF figures, 60 N·m everywhere",
        _yuna_chassis(),
        [_yuna_leg(*leg) for leg in LEGS],
        foot_radius=_YUNA_FOOT_RADIUS,
        # Feet 0.22395 m below the base origin in the default pose + 0.03 = 0.254 m first contact; DecAP spawns at
        # 0.3 m (a 4.6 cm drop), we spawn 2 cm above first contact instead (as for go1_decap).
        spawn_height=0.275,
        # Kp 300: DecAP's hexapod. Kd: [own]; the authors' yuna_config.py gives 0.05 / 0.01 / 0.05, damping
        # ratios 0.0035 / 0.0007 / 0.013 at the inertias below (undamped; experiments/results/ROBOTS_PREP.md).
        # The default-pose joint inertias
        # (mass-matrix diagonal, no armature) are 0.166 (base), 0.177 (shoulder) and 0.0125 (elbow) kg·m²;
        # Kd = 6 / 6 / 1.5 gives damping ratios 0.43 / 0.41 / 0.39 with the leg in the air and Kd·dt/I <= 0.6 at
        # dt 0.005 (0.43 with the yaml's armature floor), inside the explicit-PD bound of 2.
        kp=(300.0, 300.0, 300.0),
        kd=(6.0, 6.0, 1.5),
        deploy_kp=(75.0, 75.0, 75.0),  # [own] 1/4 of Kp with the same Kd (as for Go1)
        deploy_kd=(6.0, 6.0, 1.5),
        notes=(
            "Right coxa inertial mirrored from the left one (the URDF copy read negates z instead of x).",
            "Base inertia derived from its collision box (the URDF's is zero); the D435 camera is merged in.",
        ),
    )
