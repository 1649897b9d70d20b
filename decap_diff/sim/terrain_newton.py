"""Build a :class:`decap_diff.terrain.Terrain` into a Newton ``ModelBuilder`` as ground.

Every terrain gets a ground plane at ``z = 0`` (flat ground, zero-height columns, everything outside the grid). A
non-flat terrain adds its raised columns on top, in one of two representations (:class:`GroundShape`); by default
``BOXES`` when the terrain needs at most ``MAX_BOXES`` boxes (boards, steps of a few metres), ``HEIGHTFIELD``
otherwise (random heightfields, large areas).

``BOXES``: one static box per merged run of raised columns (:meth:`Terrain.boxes`), exactly Drake's geometry, and
collided by MuJoCo's box primitives, correct for every robot shape. Costs a geom per box, and the broadphase
checks every robot geom against every box: Go1, 2 worlds, CPU, ``decap_diff.bench``'s raw physics, 2985 policy
steps/s on flat ground, 704 on 20 x 20 m level-1 boards as 834 boxes, 2115 on the same boards as a heightfield,
1890 on 8 x 8 m steps as 97 boxes and 1475 as a heightfield (the GPU cost at thousands of worlds was not measured).

``HEIGHTFIELD``: one :class:`newton.Heightfield`, which ``SolverMuJoCo`` turns into a MuJoCo ``hfield`` geom
(collided prism by prism, not convexified like a mesh). A MuJoCo heightfield interpolates linearly between samples
(two triangles per sample cell), while the terrain is piecewise-constant columns (what Drake builds from boxes), so
the sampling is chosen to make the two agree:

- each column is sampled ``samples_per_cell`` x ``samples_per_cell`` times, at the centres of its sub-cells, so a
  column's top is exactly flat except for a rim of half a sample spacing ``s = cell / samples_per_cell``, and the
  wall between two columns is a ramp of horizontal width ``s`` centred on the column edge (vertical in Drake);
- zero-height columns (and a one-sample border around the grid) are sunk to ``-hidden_depth``, below the ground
  plane, so there the plane alone is the ground: no second, coplanar contact, and the wall of a column of height
  ``h`` rising from the ground is steeper, its ramp above ``z = 0`` only ``s * h / (h + hidden_depth)`` wide.

Residual difference from Drake's boxes, all within ``s / 2`` of a column edge (:func:`heightfield_surface` gives the
exact surface; it matches MuJoCo's own ray casts to 5e-8 m): a foot more than ``s / 2`` plus its radius from every
edge sees identical ground; nearer, it meets a ramp instead of a vertical wall. With the defaults (cell 0.1 m, 4
samples, ramp 0.025 m wide), the ground differs by more than 1 mm on about 4-5 % of the area of boards and steps and
22 % (level 1) to 32 % (level 3) of a random heightfield, whose every column has edges. ``hidden_depth`` must exceed
the contact gap of the shapes touching the ground (``ShapeConfig.gap``, or ``ModelBuilder.rigid_gap`` which defaults
to 0.1 m; the project uses 0.01 m), or feet on flat ground also detect the sunk heightfield.

Limits of mujoco_warp 3.17's heightfield collision, measured with SolverMuJoCo on CPU: **spheres** (Go1's feet) rest
at the column height within 0.4 mm from any drop height, but a free ball on a flat heightfield top creeps sideways
(3-60 mm over 1-3 s; several prisms' contacts with slightly different normals; on the plane and on ``BOXES`` it
stays put); **boxes** are unreliable: a 4 cm cube dropped 2-10 cm onto
a flat top usually tumbles off (at 1, 2 or 4 samples per cell), and **capsules** sometimes do (1 of 6 drops); MuJoCo
C (``use_mujoco_cpu=True``) and Newton's own collision pipeline (``use_mujoco_contacts=False``) rest both. So with
mujoco_warp contacts keep ``HEIGHTFIELD`` for robots that touch the ground with spheres only, or use ``BOXES``.
mujoco_warp also collides a geom with at most 50 prisms (``MJ_MAXCONPAIR``; it prints a warning when exceeded, e.g.
a Go1 trunk box lying on raised terrain at 4 samples per 0.1 m); fewer samples per cell reduce this at the price of
wider ramps.

Import cost: Warp and Newton are imported inside the functions.
"""

from __future__ import annotations

import enum
import logging
from typing import TYPE_CHECKING

import numpy as np

from decap_diff.terrain import Terrain

if TYPE_CHECKING:
    import newton

log = logging.getLogger(__name__)

HIDDEN_DEPTH = 0.05
"""Default depth [m] below ``z = 0`` of the heightfield where the terrain is at ground level."""
SAMPLES_PER_CELL = 4
"""Default heightfield samples per column along each axis."""
MAX_BOXES = 256
"""Default box budget of the automatic choice between ``BOXES`` and ``HEIGHTFIELD``."""


class GroundShape(enum.Enum):
    """How the raised columns of a terrain become Newton shapes."""

    HEIGHTFIELD = "heightfield"
    """One heightfield shape (MuJoCo ``hfield``), sampled finely so its walls are near-vertical."""
    BOXES = "boxes"
    """One static box per box of :meth:`Terrain.boxes` (identical to the Drake terrain)."""


def heightfield_samples(
    terrain: Terrain, samples_per_cell: int = SAMPLES_PER_CELL, hidden_depth: float = HIDDEN_DEPTH
) -> tuple[np.ndarray, float, tuple[float, float]]:
    """Sample a terrain for a heightfield that interpolates linearly between samples.

    Args:
        terrain: The terrain.
        samples_per_cell: Samples per column along each axis, >= 1.
        hidden_depth: Height [m] given (as ``-hidden_depth``) to samples of zero-height columns and of the
            one-sample border around the grid, > 0.

    Returns:
        ``(samples, spacing, corner)``: heights [m] of shape (nx * k + 2, ny * k + 2) indexed ``[ix, iy]`` (x first,
        unlike Newton's row = y convention), the sample spacing [m], and the world (x, y) [m] of sample (0, 0).
    """
    if samples_per_cell < 1:
        raise ValueError(f"samples_per_cell must be >= 1, got {samples_per_cell}")
    if not hidden_depth > 0.0:
        raise ValueError(f"hidden_depth must be > 0 m, got {hidden_depth}")
    k = int(samples_per_cell)
    fine = np.repeat(np.repeat(terrain.heights, k, axis=0), k, axis=1)
    fine = np.pad(fine, 1, constant_values=0.0)
    fine[fine == 0.0] = -hidden_depth
    spacing = terrain.cell / k
    corner = (terrain.origin[0] - 0.5 * spacing, terrain.origin[1] - 0.5 * spacing)
    return fine, spacing, corner


def heightfield_surface(
    samples: np.ndarray, spacing: float, corner: tuple[float, float], x: np.ndarray, y: np.ndarray
) -> np.ndarray:
    """Height of the surface MuJoCo builds from heightfield samples, clipped below at the ``z = 0`` plane.

    mujoco_warp (``ccd_hfield_kernel``) splits each sample cell (c, r)-(c+1, r+1) along its (c, r)-(c+1, r+1)
    diagonal into two triangular prisms, so the surface is linear on each triangle. Used to measure how far the
    heightfield is from the piecewise-constant terrain.

    Args:
        samples: Sample heights [m], shape (n_x, n_y), from :func:`heightfield_samples`.
        spacing: Sample spacing [m].
        corner: World (x, y) [m] of sample (0, 0).
        x: World x [m] of query points, any shape (same as ``y``).
        y: World y [m] of query points.

    Returns:
        Ground height [m] (max of the heightfield and the plane), the shape of ``x``; 0 outside the samples.
    """
    x, y = np.broadcast_arrays(np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64))
    n_x, n_y = samples.shape
    u = (x - corner[0]) / spacing
    v = (y - corner[1]) / spacing
    inside = (u >= 0.0) & (u <= n_x - 1) & (v >= 0.0) & (v <= n_y - 1)
    c = np.clip(np.floor(u).astype(np.int64), 0, n_x - 2)
    r = np.clip(np.floor(v).astype(np.int64), 0, n_y - 2)
    fu, fv = u - c, v - r
    z00, z10 = samples[c, r], samples[c + 1, r]
    z01, z11 = samples[c, r + 1], samples[c + 1, r + 1]
    upper = fv >= fu  # triangle (c, r), (c, r + 1), (c + 1, r + 1); else (c, r), (c + 1, r), (c + 1, r + 1)
    z = np.where(upper, z00 + fv * (z01 - z00) + fu * (z11 - z01), z00 + fu * (z10 - z00) + fv * (z11 - z10))
    return np.where(inside, np.maximum(z, 0.0), 0.0)


def add_terrain(
    builder: newton.ModelBuilder,
    terrain: Terrain,
    cfg: newton.ModelBuilder.ShapeConfig | None = None,
    *,
    friction: float | None = None,
    shape: GroundShape | None = None,
    max_boxes: int = MAX_BOXES,
    samples_per_cell: int = SAMPLES_PER_CELL,
    hidden_depth: float = HIDDEN_DEPTH,
    box_depth: float = 0.1,
    label: str = "terrain",
) -> list[int]:
    """Add a terrain to a builder as static ground: a ground plane, plus a heightfield or boxes when not flat.

    Add it once, to the scene builder outside any world context (``builder.current_world == -1``), so all worlds
    share it; one heightfield per world would also trip Newton's heightfield-vs-heightfield warning.

    Args:
        builder: The builder.
        terrain: The terrain.
        cfg: Contact and material settings of the ground shapes (friction ``mu``, ``gap``, ...); ``None`` uses
            ``builder.default_shape_cfg``.
        friction: Coulomb friction coefficient of the ground; overrides ``cfg.mu`` when given.
        shape: Representation of the raised columns; ``None`` picks ``BOXES`` when the terrain needs at most
            ``max_boxes`` boxes (boards and steps of a few metres), ``HEIGHTFIELD`` otherwise.
        max_boxes: Box budget of the automatic choice.
        samples_per_cell: Heightfield samples per column along each axis (``HEIGHTFIELD`` only).
        hidden_depth: Depth [m] of the heightfield under zero-height columns (``HEIGHTFIELD`` only); must exceed
            the contact gap.
        box_depth: How far below ``z = 0`` the boxes reach [m] (``BOXES`` only).
        label: Prefix of the shape labels.

    Returns:
        Indices of the added shapes, ground plane first.
    """
    import newton
    import warp as wp

    cfg = (cfg or builder.default_shape_cfg).copy()
    if friction is not None:
        cfg.mu = float(friction)
    shapes = [builder.add_ground_plane(cfg=cfg, label=f"{label}_ground")]
    if terrain.is_flat:
        return shapes
    centers, half_extents = terrain.boxes(depth=box_depth)
    if shape is None:
        shape = GroundShape.BOXES if len(centers) <= max_boxes else GroundShape.HEIGHTFIELD
    shape = GroundShape(shape)
    log.info("terrain %s: %d raised boxes, built as %s", label, len(centers), shape.name)
    if shape is GroundShape.HEIGHTFIELD:
        gap = cfg.gap if cfg.gap is not None else builder.rigid_gap
        if hidden_depth <= gap + cfg.margin:
            log.warning(
                "terrain %s: hidden_depth %.3f m <= contact gap + margin %.3f m: shapes on flat ground also detect "
                "the heightfield sunk below it (set a smaller gap, e.g. 0.01 m)", label, hidden_depth, gap + cfg.margin
            )
        samples, spacing, corner = heightfield_samples(terrain, samples_per_cell, hidden_depth)
        n_x, n_y = samples.shape
        half_x = 0.5 * spacing * (n_x - 1)
        half_y = 0.5 * spacing * (n_y - 1)
        # Newton and MuJoCo index heightfield data [row = y, column = x].
        field = newton.Heightfield(
            data=samples.T.astype(np.float32),
            nrow=n_y,
            ncol=n_x,
            hx=half_x,
            hy=half_y,
            min_z=-hidden_depth,
            max_z=terrain.max_height,
        )
        xform = wp.transform(wp.vec3(corner[0] + half_x, corner[1] + half_y, 0.0), wp.quat_identity())
        shapes.append(builder.add_shape_heightfield(xform=xform, heightfield=field, cfg=cfg, label=f"{label}_hfield"))
    else:
        for k, (center, half) in enumerate(zip(centers, half_extents, strict=True)):
            shapes.append(
                builder.add_shape_box(
                    body=-1,
                    xform=wp.transform(wp.vec3(*center), wp.quat_identity()),
                    hx=float(half[0]),
                    hy=float(half[1]),
                    hz=float(half[2]),
                    cfg=cfg,
                    label=f"{label}_box_{k}",
                )
            )
    return shapes
