"""The Drake twin of a robot: a MultibodyPlant from ``assets/sdf/<robot>.sdf`` on flat or rough ground.

Point contact with the SAP discrete solver (TAMSI is removed in Drake 1.58). Joints are addressed by name.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from decap_diff.robots import asset_path
from decap_diff.robots.spec import RobotSpec


@dataclass
class DrakeTwin:
    """A built plant and the handles a rollout needs.

    Attributes:
        diagram: The diagram holding the plant and scene graph.
        plant: The finalized MultibodyPlant.
        robot: The robot's model instance.
        joint_names: Actuated joint names in the spec's action order.
        q_index: Position index of each actuated joint in the plant's state, shape (dof_count,).
        v_index: Velocity index of each actuated joint, shape (dof_count,).
        actuator_index: Actuator index of each actuated joint, shape (dof_count,).
    """

    diagram: object
    plant: object
    robot: object
    joint_names: list[str]
    q_index: np.ndarray
    v_index: np.ndarray
    actuator_index: np.ndarray


def build_twin(spec: RobotSpec, dt: float = 0.002, terrain=None, ground: bool = True,
               pd_gains: Mapping[str, tuple[float, float]] | None = None,
               effort_limits: Mapping[str, float] | None = None, min_armature: float = 0.0) -> DrakeTwin:
    """A Drake plant of ``spec`` (its committed SDF) on a ground half-space or on ``terrain`` boxes.

    Args:
        spec: The robot; its SDF must name the same actuated joints.
        dt: Discrete time step [s].
        terrain: A ``decap_diff.terrain.Terrain`` (rough ground as boxes); ``None`` gives a flat half-space.
        ground: Add ground at all (off for kinematic comparisons).
        pd_gains: Joint name -> ``(kp [N·m/rad], kd [N·m·s/rad])`` of Drake's built-in joint PD, replacing the
            SDF's ``drake:controller_gains`` (the spec's kp/kd) before ``Finalize``; ``(0, 0)`` removes the PD
            (pure feed-forward actuation). Joints not named keep the SDF's gains.
        effort_limits: Joint name -> actuator effort limit [N·m], replacing the SDF's; Drake clamps the total
            actuation (feed-forward plus PD) of every actuator to it at each step.
        min_armature: Lower bound on every actuated joint's reflected rotor inertia (armature) [kg·m²], as
            ``decap_diff.sim.model.SimCfg.min_armature`` bounds Newton's: ``max(spec armature, min_armature)``.
    """
    from pydrake.geometry import AddContactMaterial, HalfSpace, ProximityProperties
    from pydrake.math import RigidTransform
    from pydrake.multibody.parsing import Parser
    from pydrake.multibody.plant import AddMultibodyPlant, CoulombFriction, MultibodyPlantConfig
    from pydrake.multibody.tree import PdControllerGains
    from pydrake.systems.framework import DiagramBuilder

    builder = DiagramBuilder()
    config = MultibodyPlantConfig(time_step=dt, discrete_contact_approximation="sap", contact_model="point")
    plant, _ = AddMultibodyPlant(config, builder)
    robot = Parser(plant).AddModels(str(asset_path(spec.name, "sdf")))[0]
    if ground:
        friction = CoulombFriction(spec.friction, spec.friction)
        if terrain is None or terrain.is_flat:
            props = ProximityProperties()
            AddContactMaterial(friction=friction, properties=props)
            plant.RegisterCollisionGeometry(plant.world_body(), RigidTransform(), HalfSpace(), "ground", props)
        else:
            from verify.terrain_drake import add_terrain

            add_terrain(plant, terrain, friction=friction)
    # Gains and limits are model parameters that must be set before Finalize (zero gains change the plant's
    # structure: the actuator then has no PD constraint), so a controller needing other gains needs its own plant.
    for name, (kp, kd) in (pd_gains or {}).items():
        gains = PdControllerGains()
        gains.p, gains.d = float(kp), float(kd)
        plant.get_mutable_joint_actuator(_actuator_index_of(plant, robot, name, spec)).set_controller_gains(gains)
    for name, limit in (effort_limits or {}).items():
        plant.get_mutable_joint_actuator(_actuator_index_of(plant, robot, name, spec)).set_effort_limit(float(limit))
    if min_armature > 0:
        for name in spec.joint_names:
            actuator = plant.get_mutable_joint_actuator(_actuator_index_of(plant, robot, name, spec))
            if actuator.default_reflected_inertia() < min_armature:
                # reflected inertia = rotor inertia x gear ratio²; the SDF's gear ratio stays
                actuator.set_default_rotor_inertia(min_armature / actuator.default_gear_ratio() ** 2)
    plant.Finalize()
    diagram = builder.Build()

    q_index, v_index, actuator_index = [], [], []
    for name in spec.joint_names:
        if not plant.HasJointNamed(name, robot):
            raise ValueError(f"{asset_path(spec.name, 'sdf')}: no joint named '{name}' (spec {spec.name})")
        joint = plant.GetJointByName(name, robot)
        q_index.append(joint.position_start())
        v_index.append(joint.velocity_start())
        actuator_index.append(_actuator_of(plant, joint))
    return DrakeTwin(diagram, plant, robot, list(spec.joint_names), np.array(q_index), np.array(v_index),
                     np.array(actuator_index))


def _actuator_index_of(plant, robot, name: str, spec: RobotSpec):
    """The JointActuatorIndex driving joint ``name`` of model instance ``robot``."""
    if not plant.HasJointNamed(name, robot):
        raise ValueError(f"{asset_path(spec.name, 'sdf')}: no joint named '{name}' (spec {spec.name}); "
                         f"actuated joints: {', '.join(spec.joint_names)}")
    joint = plant.GetJointByName(name, robot)
    for index in plant.GetJointActuatorIndices():
        if plant.get_joint_actuator(index).joint().index() == joint.index():
            return index
    raise ValueError(f"joint '{name}' has no actuator in the SDF")


def _actuator_of(plant, joint) -> int:
    for index in plant.GetJointActuatorIndices():
        if plant.get_joint_actuator(index).joint().index() == joint.index():
            return int(index)
    raise ValueError(f"joint '{joint.name()}' has no actuator in the SDF")


def set_standing_state(twin: DrakeTwin, spec: RobotSpec, context, height: float | None = None,
                       joint_pos: np.ndarray | None = None, xy: tuple[float, float] = (0.0, 0.0)) -> None:
    """Put the robot upright at ``height`` (default: spawn height) above ``xy`` in ``joint_pos`` (default pose)."""
    from pydrake.math import RigidTransform

    plant = twin.plant
    plant_context = plant.GetMyMutableContextFromRoot(context)
    base = plant.GetBodyByName(spec.base, twin.robot)
    z = spec.spawn_height if height is None else height
    plant.SetFreeBodyPose(plant_context, base, RigidTransform([xy[0], xy[1], z]))
    q = plant.GetPositions(plant_context)
    q[twin.q_index] = spec.per_joint(spec.default_joint_pos) if joint_pos is None else joint_pos
    plant.SetPositions(plant_context, q)
    plant.SetVelocities(plant_context, np.zeros(plant.num_velocities()))
