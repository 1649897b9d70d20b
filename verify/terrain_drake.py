"""Build a :class:`decap_diff.terrain.Terrain` into a Drake ``MultibodyPlant`` as ground.

The ground is one large box with its top at ``z = 0`` (flat ground, zero-height columns and everything around the
grid) plus one welded box per merged run of raised columns (:meth:`Terrain.boxes`). Boxes, not meshes: Drake's point
contact treats a mesh as its convex hull. Zero-height columns get no box because a box coplanar with the ground would
double the contacts of a foot resting there.

Why not a ``HalfSpace``: in drake 1.51.1 a plant holding an anchored half-space and more than about 60 other anchored
geometries segfaults inside FCL's broadphase on a later geometry registration (the half-space's infinite bounding
box; cf. RobotLocomotion/drake#19263), whatever the order. A finite ground box reaching ``ground_margin`` beyond the
grid has no such problem.

Cost: Drake's geometry registration grows faster than linearly with the number of anchored boxes (measured on this
2-core machine, drake 1.51.1: 500 boxes 0.1-0.2 s, 1500 boxes 1.3-2.7 s, 3200 boxes 29 s and 2 GB, 6400 boxes 190 s
and 7 GB), and the first simulation step adds up to about as much again; later steps stay cheap. A random
heightfield has about one box per column, so build Drake heightfields small (a few metres), or cut the reachable part
out with :meth:`Terrain.crop`; boards and steps of 20 x 20 m need about 830 and 560 boxes, of 10 x 10 m about 210
and 170.

Contact caveats (Drake's point contact, not the terrain): a box-shaped body resting face-down on any box, the
ground box included, gets one contact point per pair and sinks about 3 mm (a 4 cm cube: 2.8 mm after 0.6 s, still
creeping); spheres (feet) rest within 0.2 mm, as on a half-space. A ball landing within about 2 mm outside the top
edge of a box meets that edge and is kicked sideways (it then rolls on), also where a coplanar box continues the
surface; :meth:`Terrain.boxes` overlaps coplanar boxes, which removes most such edges on one side of each seam.

Imports pydrake and NumPy only (never Warp or Newton), so the Drake verification runs without a GPU stack.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from pydrake.geometry import AddContactMaterial, Box, GeometryId, ProximityProperties
from pydrake.math import RigidTransform
from pydrake.multibody.plant import CoulombFriction, MultibodyPlant

from decap_diff.terrain import Terrain

GROUND_COLOR = np.array([0.45, 0.45, 0.47, 1.0])
"""RGBA of the ground box."""
BOX_COLOR = np.array([0.62, 0.52, 0.38, 1.0])
"""RGBA of the terrain boxes (wood)."""


@dataclass
class DrakeTerrain:
    """What :func:`add_terrain` registered.

    Attributes:
        ground: Collision geometry of the ground box (top face at ``z = 0``).
        boxes: Collision geometries of the raised boxes, in :meth:`Terrain.boxes` order.
        visuals: Visual geometries (empty when ``visual=False``).
    """

    ground: GeometryId
    boxes: list[GeometryId] = field(default_factory=list)
    visuals: list[GeometryId] = field(default_factory=list)

    @property
    def collision_geometries(self) -> list[GeometryId]:
        """Every collision geometry of the terrain (ground first)."""
        return [self.ground, *self.boxes]


def add_terrain(
    plant: MultibodyPlant,
    terrain: Terrain,
    friction: CoulombFriction | None = None,
    *,
    point_stiffness: float | None = None,
    dissipation: float | None = None,
    visual: bool = True,
    depth: float = 0.1,
    ground_margin: float = 100.0,
    ground_thickness: float = 1.0,
    name: str = "terrain",
) -> DrakeTerrain:
    """Weld a terrain to the plant's world body as a ground box plus raised boxes.

    Call before ``plant.Finalize()``.

    Args:
        plant: The plant (not finalized).
        terrain: The terrain to build.
        friction: Coulomb friction of the ground; ``None`` gives ``CoulombFriction(1.0, 1.0)``. Drake combines it
            with the other body's friction as ``2 mu1 mu2 / (mu1 + mu2)``.
        point_stiffness: Point-contact stiffness [N/m]; ``None`` leaves Drake's default (from the plant's
            penetration allowance).
        dissipation: Hunt-Crossley dissipation [s/m]; ``None`` leaves Drake's default.
        visual: Also register illustration geometry.
        depth: How far below ``z = 0`` the raised boxes reach [m] (see :meth:`Terrain.boxes`).
        ground_margin: How far the ground box reaches beyond the grid on every side [m].
        ground_thickness: Thickness of the ground box below ``z = 0`` [m].
        name: Prefix of the geometry names.

    Returns:
        The registered geometry ids.
    """
    if friction is None:
        friction = CoulombFriction(1.0, 1.0)
    properties = ProximityProperties()
    AddContactMaterial(dissipation=dissipation, point_stiffness=point_stiffness, friction=friction,
                       properties=properties)
    world = plant.world_body()
    x_min, y_min, x_max, y_max = terrain.bounds
    ground_pose = RigidTransform([0.5 * (x_min + x_max), 0.5 * (y_min + y_max), -0.5 * ground_thickness])
    ground_shape = Box(x_max - x_min + 2.0 * ground_margin, y_max - y_min + 2.0 * ground_margin, ground_thickness)
    result = DrakeTerrain(
        ground=plant.RegisterCollisionGeometry(world, ground_pose, ground_shape, f"{name}_ground", properties)
    )
    if visual:
        result.visuals.append(
            plant.RegisterVisualGeometry(world, ground_pose, ground_shape, f"{name}_ground_visual", GROUND_COLOR)
        )
    centers, half_extents = terrain.boxes(depth=depth)
    for k, (center, half) in enumerate(zip(centers, half_extents, strict=True)):
        pose = RigidTransform(center)
        shape = Box(*(2.0 * half))
        result.boxes.append(plant.RegisterCollisionGeometry(world, pose, shape, f"{name}_box_{k}", properties))
        if visual:
            result.visuals.append(plant.RegisterVisualGeometry(world, pose, shape, f"{name}_box_{k}_visual", BOX_COLOR))
    return result
