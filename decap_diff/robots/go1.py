"""Unitree Go1 figure specs: ``go1`` (the real robot) and ``go1_decap`` (the older figures DecAP trained on).

Sources (see ``shared/reference/robots.md`` §3 and §5.1):
- [U-new] unitree_ros ``go1_description/xacro/const.xacro``, newer revision (commit ca57a18), BSD-3 © Unitree.
- [U-old] the same file, older revision (commit 2bf4935), as used by legged_gym and DecAP.
- [mjlab] mjlab ``go1_constants.py``: gear ratios 6 (hip, thigh) and 9 (knee), unverified against Unitree docs.
- [merged] computed here from [U-new] by parallel-axis merging of the rotor links into their parents (rotors are
  rigid parts of the parent link; their spin inertia reflected through the gearbox is the joint armature).

Figures are given for the front-left (FL) leg in its own frames. Mirroring, as in every source: right legs negate
COM y and the products Ixy, Iyz; rear hip links additionally negate COM x and Ixy, Ixz (thigh and calf are the
same front and rear).
"""

from __future__ import annotations

from dataclasses import dataclass

from decap_diff.robots.spec import Inertial, Joint, Link, RobotSpec, Shape

LEGS = (("FL", 1, 1), ("FR", 1, -1), ("RL", -1, 1), ("RR", -1, -1))  # (prefix, front +1 / rear -1, left +1 / right -1)


@dataclass(frozen=True)
class _Go1Figures:
    trunk: Inertial
    hip: Inertial
    thigh: Inertial
    calf: Inertial
    hip_range: float
    thigh_range: tuple[float, float]
    calf_range: tuple[float, float]
    effort: tuple[float, float, float]
    velocity: tuple[float, float, float]
    armature: tuple[float, float, float]
    damping: float
    friction: float


# The real robot: [U-new] with the rotors merged [merged]; total 13.0994 kg (the 1 g IMU is left out).
_GO1 = _Go1Figures(
    # trunk 5.204 kg + 4 hip rotors of 0.089 kg at (±0.11215, ±0.04675, 0) [merged]
    trunk=Inertial(5.56, (0.020872, 0.001872, -0.000468), (0.0180397, 0.06789157, 0.077316042, -0.000244538,
                                                         -0.000290814, -0.00004154)),
    # hip 0.591 kg + thigh rotor at (0, -0.00015, 0) [merged]
    hip=Inertial(0.68, (-0.004917, -0.007626, -0.000089), (0.00039938, 0.000733419, 0.000468422, -0.00001459,
                                                           0.000001246, 0.000001575)),
    # thigh 0.92 kg + calf rotor at (0, -0.03235, 0) [merged]
    thigh=Inertial(1.009, (-0.003047, -0.019315, -0.0305), (0.004598796, 0.004689224, 0.000817448, 0.000061374,
                                                           -0.000227529, 0.000610808)),
    # calf [U-new] (the foot is its own link)
    calf=Inertial(0.135862, (0.006197, 0.001408, -0.116695), (0.001088793059, 0.001100428748, 0.000024787446,
                                                              -0.000000255679, 0.000007117814, 0.000002077264)),
    hip_range=0.863,  # [U-new]
    thigh_range=(-0.686, 4.501),  # [U-new]
    calf_range=(-2.818, -0.888),  # [U-new]
    effort=(23.7, 23.7, 35.55),  # [U-new] N·m
    velocity=(30.1, 30.1, 20.06),  # [U-new] rad/s
    armature=(0.004026, 0.004026, 0.009059),  # rotor spin inertia 1.11842e-4 [U-new] x gear² 6², 9² [mjlab]
    damping=0.01,  # [U-new] URDF dynamics
    friction=0.2,  # [U-new] URDF dynamics
)

# The description DecAP trained on: [U-old], no armature, no joint damping/friction (legged_gym defaults).
_GO1_DECAP = _Go1Figures(
    trunk=Inertial(4.8, (0.011611, 0.004437, 0.000108), (0.016131, 0.036508, 0.044694, 0.000593, 0.0000073,
                                                        0.000021)),
    hip=Inertial(0.510299, (-0.00541, -0.00074, 0.000006), (0.00030529, 0.00059089, 0.00039659, -0.00000779,
                                                            0.00000022, -0.000000017)),
    thigh=Inertial(0.898919, (-0.003468, -0.018947, -0.032736), (0.00539587, 0.00514245, 0.00102479, 0.0000001,
                                                                 0.0003375, -0.00000582)),
    calf=Inertial(0.158015, (0.006286, 0.001307, -0.122269), (0.00360765, 0.00362677, 0.000035148, 0.00000149,
                                                              -0.00013278, -0.00002864)),
    hip_range=0.802851,  # [U-old] ±46°
    thigh_range=(-1.0471976, 4.1887902),  # [U-old] -60°..240°
    calf_range=(-2.6965337, -0.9162979),  # [U-old] -154.5°..-52.5°
    effort=(33.5, 33.5, 33.5),  # [U-old]
    velocity=(50.0, 28.0, 28.0),  # [U-old]
    armature=(0.0, 0.0, 0.0),  # legged_gym asset.armature = 0
    damping=0.0,
    friction=0.0,
)

_FOOT = Inertial(0.06, (0.0, 0.0, 0.0), (9.6e-6, 9.6e-6, 9.6e-6, 0.0, 0.0, 0.0))  # [U-new] = [U-old]: 0.06 kg sphere


def _mirror(inertial: Inertial, left: int, front: int, is_hip: bool) -> Inertial:
    (cx, cy, cz), (ixx, iyy, izz, ixy, ixz, iyz) = inertial.com, inertial.inertia
    if left < 0:
        cy, ixy, iyz = -cy, -ixy, -iyz
    if is_hip and front < 0:
        cx, ixy, ixz = -cx, -ixy, -ixz
    return Inertial(inertial.mass, (cx, cy, cz), (ixx, iyy, izz, ixy, ixz, iyz))


def _build(name: str, description: str, fig: _Go1Figures, default_pose: dict[str, tuple[float, float, float]],
           spawn_height: float) -> RobotSpec:
    # Collision primitives [U-new] simplified collision set; capsule radii our own choice (robots.md §5.1).
    links = [Link("trunk", fig.trunk, (Shape("box", (0.3762, 0.0935, 0.114)),))]
    joints = []
    for prefix, front, left in LEGS:
        hip, thigh, calf, foot = (f"{prefix}_{part}" for part in ("hip", "thigh", "calf", "foot"))
        links += [
            Link(hip, _mirror(fig.hip, left, front, True), (Shape("cylinder", (0.046, 0.04), axis="y"),)),
            Link(thigh, _mirror(fig.thigh, left, front, False), (Shape("capsule", (0.017, 0.15), (0, 0, -0.1065)),)),
            Link(calf, _mirror(fig.calf, left, front, False), (Shape("capsule", (0.011, 0.14), (0, 0, -0.1)),)),
            Link(foot, _FOOT, (Shape("sphere", (0.02,)),)),
        ]
        common = {"damping": fig.damping, "friction": fig.friction}
        joints += [
            Joint(f"{prefix}_hip_joint", "trunk", hip, (0.1881 * front, 0.04675 * left, 0.0), axis=(1.0, 0.0, 0.0),
                  lower=-fig.hip_range, upper=fig.hip_range, effort=fig.effort[0], velocity=fig.velocity[0],
                  armature=fig.armature[0], **common),
            Joint(f"{prefix}_thigh_joint", hip, thigh, (0.0, 0.08 * left, 0.0), axis=(0.0, 1.0, 0.0),
                  lower=fig.thigh_range[0], upper=fig.thigh_range[1], effort=fig.effort[1], velocity=fig.velocity[1],
                  armature=fig.armature[1], **common),
            Joint(f"{prefix}_calf_joint", thigh, calf, (0.0, 0.0, -0.213), axis=(0.0, 1.0, 0.0),
                  lower=fig.calf_range[0], upper=fig.calf_range[1], effort=fig.effort[2], velocity=fig.velocity[2],
                  armature=fig.armature[2], **common),
            Joint(f"{prefix}_foot_fixed", calf, foot, (0.0, 0.0, -0.213), fixed=True),
        ]
    names = [j.name for j in joints if not j.fixed]

    def per_joint(hip: float, thigh: float, calf: float) -> dict[str, float]:
        return {n: (hip, thigh, calf)[i % 3] for i, n in enumerate(names)}

    default = {}
    for prefix, _, _ in LEGS:
        for part, value in zip(("hip", "thigh", "calf"), default_pose[prefix], strict=True):
            default[f"{prefix}_{part}_joint"] = value
    return RobotSpec(
        name=name,
        description=description,
        base="trunk",
        links=tuple(links),
        joints=tuple(joints),
        feet=tuple(f"{p}_foot" for p, _, _ in LEGS),
        foot_radius=0.02,
        default_joint_pos=default,
        spawn_height=spawn_height,
        kp=per_joint(20.0, 20.0, 20.0),  # DecAP Go1 config: stiffness 20
        kd=per_joint(0.5, 0.5, 0.5),  # DecAP Go1 config: damping 0.5
        prior_kp=per_joint(20.0, 20.0, 20.0),  # DecAP: the prior uses the position stage's gains
        prior_kd=per_joint(0.5, 0.5, 0.5),
        deploy_kp=per_joint(5.0, 5.0, 5.0),  # own choice: the paper's "low-gain PD" gives no figure (1/4 of Kp)
        deploy_kd=per_joint(0.5, 0.5, 0.5),
        friction=1.0,  # legged_gym default static friction
        # DecAP Go1 config base_height_target 0.28; the authors' reference gait holds 0.276-0.287 (5-95 %).
        nominal_base_height=0.28,
        termination_links=("trunk",) + tuple(f"{p}_{part}" for p, _, _ in LEGS for part in ("hip", "thigh")),
        penalised_links=tuple(f"{p}_{part}" for p, _, _ in LEGS for part in ("thigh", "calf")),
    )


# DecAP / legged_gym Go1 default joint angles (hip, thigh, calf).
_DECAP_POSE = {"FL": (0.1, 0.8, -1.5), "FR": (-0.1, 0.8, -1.5), "RL": (0.1, 1.0, -1.5), "RR": (-0.1, 1.0, -1.5)}


def go1() -> RobotSpec:
    """The real Unitree Go1 (newer Unitree figures, rotor masses kept, reflected armature)."""
    # The DecAP pose, not mjlab's home pose (±0.1, 0.9, -1.8): under kp 20 the home pose pitched this 13.1 kg
    # model by 0.16-0.19 rad within 1 s in both simulators, the DecAP pose by 0.01. First contact at 0.322 m.
    return _build("go1", "Unitree Go1, newer unitree_ros figures with rotors merged and reflected armature",
                  _GO1, _DECAP_POSE, spawn_height=0.34)


def go1_decap() -> RobotSpec:
    """The Go1 description DecAP trained on (older Unitree figures, 33.5 N·m everywhere, no armature)."""
    # DecAP spawns at 0.29 m, which at its default pose puts the feet ~3 cm into the ground in this model
    # (first contact at 0.322 m by forward kinematics); we spawn about 2 cm above first contact instead.
    return _build("go1_decap", "Unitree Go1 as trained by DecAP/legged_gym: older unitree_ros figures",
                  _GO1_DECAP, _DECAP_POSE, spawn_height=0.34)
