"""Build batched Newton models of a robot from its committed USD asset.

One robot per world, ``world_count`` worlds replicated from one template, a shared ground, and the index
bookkeeping the environment needs (which Newton body and DoF is which spec link and joint), checked once here so
that no other code does free-joint offset arithmetic or trusts asset order blindly.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np

from decap_diff.robots import asset_path
from decap_diff.robots.spec import RobotSpec

log = logging.getLogger(__name__)

FREE_COORDS = 7  # free joint: position (3) + quaternion xyzw (4)
FREE_DOFS = 6  # free joint: linear velocity (3) + angular velocity (3), world frame


@dataclass
class SimCfg:
    """Physics settings.

    Attributes:
        device: Warp/torch device (``cuda``, ``cuda:N`` or ``cpu``); empty selects CUDA when present.
        world_count: Number of parallel worlds (robots).
        dt: Physics time step [s].
        decimation: Physics steps per policy step.
        contact_gap: Contact detection gap added to every shape [m] (small: a standing Go1 with the default gap
            produced 48 contacts).
        contacts_per_world: Contact capacity per world (``SolverMuJoCo(nconmax=...)``, a per-world figure).
        constraints_per_world: Constraint-row capacity per world (``njmax``, also per world).
        iterations: Solver iterations.
        ls_iterations: Line-search iterations.
        graph: Capture the physics substeps in a graph and replay it (CUDA graphs; Warp CPU graphs on the CPU).
        min_armature: Lower bound on every actuated joint's armature [kg·m²]. A numerical floor, not a figure of
            the robot: MuJoCo at dt 0.005 blows up under random torques on the zero-armature ``go1_decap`` (light
            calves), where PhysX (the original's simulator) did not; 0 keeps the spec's values.
    """

    device: str = ""
    world_count: int = 4096
    dt: float = 0.005
    decimation: int = 4
    contact_gap: float = 0.01
    contacts_per_world: int = 64
    constraints_per_world: int = 256
    iterations: int = 10
    ls_iterations: int = 10
    graph: bool = True
    min_armature: float = 0.0

    @property
    def control_dt(self) -> float:
        """Policy period [s]."""
        return self.dt * self.decimation


class DeviceError(ValueError):
    """A simulation device that is not a device name or is not on this machine."""


def resolve_device(device: str) -> str:
    """``device`` itself, checked to exist here, or ``cuda:0`` when empty and CUDA is present, else ``cpu``.

    Raises:
        DeviceError: ``device`` is neither ``cpu``, ``cuda`` nor ``cuda:N``, or names a GPU this machine lacks.
    """
    if device == "cpu":
        return device
    import warp as wp

    if not device:
        return "cuda:0" if wp.is_cuda_available() else "cpu"
    kind, _, index = device.partition(":")
    if kind != "cuda" or (index and not index.isdigit()):
        raise DeviceError(f"device {device!r}: expected cpu, cuda or cuda:N (or empty: CUDA when present)")
    count = wp.get_cuda_device_count() if wp.is_cuda_available() else 0
    if int(index or 0) >= count:
        raise DeviceError(f"device {device!r}: this machine has {count} CUDA device(s) that Warp can use; pass "
                          "cpu, or leave the device empty to take CUDA when present")
    return device


def device_name(device: str) -> str:
    """What results record as the device: the card's name for a CUDA device (``NVIDIA H100 80GB HBM3``), else
    ``device`` itself (``cpu``)."""
    if not device.startswith("cuda"):
        return device
    import torch

    return torch.cuda.get_device_name(torch.device(device))


@dataclass
class RobotLayout:
    """Where the spec's links and joints live in a Newton model of ``world_count`` identical worlds.

    Attributes:
        world_count: Number of worlds.
        body_count: Bodies per world.
        coord_count: Joint coordinates per world (free joint 7 + one per revolute joint).
        dof_count: Joint DoFs per world (free joint 6 + one per revolute joint).
        base_body: Index of the base body within a world.
        foot_bodies: Indices of the foot bodies within a world, in spec order.
        body_names: Spec link name per body index within a world.
        joint_names: Actuated joint names in action order (equal to the spec's).
    """

    world_count: int
    body_count: int
    coord_count: int
    dof_count: int
    base_body: int
    foot_bodies: list[int]
    body_names: list[str]
    joint_names: list[str]
    shape_body: np.ndarray = field(repr=False, default_factory=lambda: np.zeros(0, dtype=np.int64))

    def bodies(self, names: list[str] | tuple[str, ...]) -> list[int]:
        """Per-world body indices of the links called ``names``."""
        return [self.body_names.index(n) for n in names]


def _template_builder(spec: RobotSpec, cfg: SimCfg):
    import newton

    robot = newton.ModelBuilder()
    newton.solvers.SolverMuJoCo.register_custom_attributes(robot)
    robot.default_shape_cfg.gap = cfg.contact_gap
    robot.add_usd(str(asset_path(spec.name, "usd")), floating=True, enable_self_collisions=False)
    return robot


def _check_layout(spec: RobotSpec, robot) -> RobotLayout:
    """Map Newton's labels onto the spec and refuse an asset that does not match it."""
    body_names = [label.rsplit("/", 1)[-1] for label in robot.body_label]
    if sorted(body_names) != sorted(spec.link_names):
        raise ValueError(
            f"{asset_path(spec.name, 'usd')}: bodies {body_names} do not match the spec's links {spec.link_names}; "
            "regenerate with `python -m decap_diff.robots.generate`"
        )
    revolute = [label.rsplit("/", 1)[-1] for label, dofs in zip(robot.joint_label, _joint_dof_counts(robot),
                                                                 strict=True) if dofs == 1]
    if revolute != spec.joint_names:
        raise ValueError(
            f"{asset_path(spec.name, 'usd')}: Newton's joint order {revolute} differs from the spec's action order "
            f"{spec.joint_names}"
        )
    if robot.joint_coord_count != FREE_COORDS + spec.dof_count or robot.joint_dof_count != FREE_DOFS + spec.dof_count:
        raise ValueError(f"{spec.name}: expected one free joint and {spec.dof_count} revolute joints")
    return RobotLayout(
        world_count=1,
        body_count=robot.body_count,
        coord_count=robot.joint_coord_count,
        dof_count=robot.joint_dof_count,
        base_body=body_names.index(spec.base),
        foot_bodies=[body_names.index(f) for f in spec.feet],
        body_names=body_names,
        joint_names=list(spec.joint_names),
        shape_body=np.asarray(robot.shape_body, dtype=np.int64),
    )


def _joint_dof_counts(robot) -> list[int]:
    starts = list(robot.joint_qd_start) + [robot.joint_dof_count]
    return [starts[i + 1] - starts[i] for i in range(robot.joint_count)]


def initial_joint_q(spec: RobotSpec, height: float | None = None) -> np.ndarray:
    """Spawn coordinates of one world: base at ``height`` (default: the spec's spawn height), upright, default pose.

    Returns:
        Joint coordinates, shape (7 + dof_count,): position [m], quaternion xyzw, joint angles [rad].
    """
    z = spec.spawn_height if height is None else height
    return np.concatenate([[0.0, 0.0, z, 0.0, 0.0, 0.0, 1.0], spec.per_joint(spec.default_joint_pos)])


def build_model(spec: RobotSpec, cfg: SimCfg, terrain=None, requires_grad: bool = False):
    """A finalized Newton model of ``cfg.world_count`` copies of the robot on shared ground.

    Args:
        spec: The robot.
        cfg: Physics settings (device, world count, contact gap).
        terrain: A ``decap_diff.terrain.Terrain``; ``None`` or flat gives a ground plane.
        requires_grad: Allocate gradient buffers (differentiable rollouts).

    Returns:
        (model, layout): the ``newton.Model`` and the :class:`RobotLayout` of its worlds.
    """
    import newton

    robot = _template_builder(spec, cfg)
    layout = _check_layout(spec, robot)
    robot.joint_q[:] = initial_joint_q(spec).tolist()
    if cfg.min_armature > 0:
        robot.joint_armature[FREE_DOFS:] = [max(a, cfg.min_armature) for a in robot.joint_armature[FREE_DOFS:]]

    builder = newton.ModelBuilder()
    newton.solvers.SolverMuJoCo.register_custom_attributes(builder)
    builder.default_shape_cfg.gap = cfg.contact_gap
    builder.replicate(robot, cfg.world_count)
    builder.default_shape_cfg.mu = spec.friction
    if terrain is None or terrain.is_flat:
        builder.add_ground_plane()
    else:
        from decap_diff.sim.terrain_newton import add_terrain

        add_terrain(builder, terrain, friction=spec.friction)
    model = builder.finalize(device=resolve_device(cfg.device), requires_grad=requires_grad)
    layout.world_count = cfg.world_count
    log.info("built %d worlds of %s on %s", cfg.world_count, spec.name, model.device)
    return model, layout
