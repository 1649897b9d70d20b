"""Seeded terrain that Newton and Drake both build from, so one seed means the same ground in both.

A terrain is a grid of square, piecewise-constant columns (cells) of height ``heights[ix, iy]`` [m] lying on the
``z = 0`` ground. The grid covers ``[origin_x, origin_x + nx * cell] x [origin_y, origin_y + ny * cell]``; outside it,
and on every zero-height column, the ground is the plane ``z = 0``. Heights are never negative, so each simulator can
represent the terrain as "a ground plane plus raised columns" (Drake: a half-space and welded boxes; Newton: a ground
plane and a heightfield or boxes, see :mod:`decap_diff.sim.terrain_newton` and ``verify/terrain_drake.py``).

Roughness levels. Level 0 is flat for every kind; a level ``L >= 1`` scales the heights linearly:

- ``flat``: always flat (the level is ignored).
- ``heightfield``: every column's height is drawn independently and uniformly from the 5 mm lattice on
  ``[0, 0.02 L]`` m. L=1: 0-0.02 m, L=2: 0-0.04 m, L=3: 0-0.06 m.
- ``boards``: axis-aligned boards 0.6-1.2 m long and 0.2-0.3 m wide (x or y orientation at random) covering
  about 30 % of the area, each ``0.02 L`` m thick; overlapping boards stack up to 2 layers, so heights are
  ``{0, t, 2t}``. L=1: 0.02 m boards (0.04 m stacked), L=2: 0.04 (0.08), L=3: 0.06 (0.12).
- ``steps``: square tiles of 0.5 m (rounded to whole cells), each raised by 0, 1 or 2 steps of ``0.03 L`` m
  (uniformly). L=1: 0.03 m steps (0.06 m highest), L=2: 0.06 (0.12), L=3: 0.09 (0.18).

The figures suit a 0.3 m-tall quadruped with 0.02 m feet (Go1): level 1 is a mild disturbance, level 3 a hard one
(a Go1 steps over about 0.1 m). A flat patch of radius ``flat_patch`` around every spawn point is set to ``z = 0``
so robots start level.

Determinism: heights come from ``numpy.random.default_rng(seed)`` in a fixed draw order. :meth:`Terrain.to_dict`
records the configuration and a SHA-256 digest of the heights (optionally the heights themselves), and
:meth:`Terrain.from_dict` refuses a regeneration whose digest differs, so a report always names the ground it used.

This module imports only NumPy and the standard library.
"""

from __future__ import annotations

import hashlib
import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

KINDS: tuple[str, ...] = ("flat", "boards", "steps", "heightfield")
"""Valid values of :attr:`TerrainCfg.kind`."""

HEIGHTFIELD_RANGE_PER_LEVEL = 0.02
"""Heightfield: the largest column height per roughness level [m]."""
HEIGHTFIELD_QUANTUM = 0.005
"""Heightfield: column heights are multiples of this [m]."""
BOARD_THICKNESS_PER_LEVEL = 0.02
"""Boards: board thickness per roughness level [m]."""
BOARD_LENGTH_RANGE = (0.6, 1.2)
"""Boards: board length range [m]."""
BOARD_WIDTH_RANGE = (0.2, 0.3)
"""Boards: board width range [m]."""
BOARD_COVERAGE = 0.3
"""Boards: total board area over grid area (before overlaps)."""
BOARD_MAX_LAYERS = 2
"""Boards: overlapping boards stack up to this many layers."""
STEP_HEIGHT_PER_LEVEL = 0.03
"""Steps: height of one step per roughness level [m]."""
STEP_TILE = 0.5
"""Steps: side of a square tile [m], rounded to whole cells."""
STEP_MAX_COUNT = 2
"""Steps: a tile is raised by 0 ... this many steps."""

FORMAT = "decap_diff.terrain"
FORMAT_VERSION = 1


@dataclass
class TerrainCfg:
    """Terrain configuration (a Hydra structured config: plain fields only).

    Attributes:
        kind: One of :data:`KINDS`: ``"flat"``, ``"boards"``, ``"steps"``, ``"heightfield"``.
        roughness: Roughness level, ``0`` = flat; see the module docstring for metres per level.
        size: Grid extent (x, y) [m]; each must be a whole number of cells. The grid is centred on the world origin.
        cell: Column width [m]; columns are square.
        seed: Random seed; the same configuration and seed give identical heights.
        flat_patch: Radius [m] around each spawn point inside which every column touching the disc is at ``z = 0``
            (0 disables the patches).
        spawn: Spawn points, world (x, y) [m], shape (n, 2); each gets a flat patch.
    """

    kind: str = "flat"
    roughness: int = 0
    size: tuple[float, float] = (20.0, 20.0)
    cell: float = 0.1
    seed: int = 0
    flat_patch: float = 0.5
    spawn: list[list[float]] = field(default_factory=lambda: [[0.0, 0.0]])

    def validate(self) -> None:
        """Raise ``ValueError`` naming the first field that is invalid."""
        if self.kind not in KINDS:
            raise ValueError(f"terrain kind {self.kind!r} is unknown; valid kinds: {', '.join(KINDS)}")
        if int(self.roughness) != self.roughness or self.roughness < 0:
            raise ValueError(f"terrain roughness must be an integer >= 0, got {self.roughness!r}")
        if not self.cell > 0.0:
            raise ValueError(f"terrain cell must be > 0 m, got {self.cell!r}")
        if len(self.size) != 2:
            raise ValueError(f"terrain size must be (x, y) [m], got {self.size!r}")
        for axis, extent in zip("xy", self.size, strict=True):
            cells = extent / self.cell
            if not extent > 0.0 or abs(cells - round(cells)) > 1e-6 * max(1.0, cells):
                raise ValueError(f"terrain size {axis} = {extent!r} m must be a positive multiple of cell {self.cell}")
        if self.flat_patch < 0.0:
            raise ValueError(f"terrain flat_patch must be >= 0 m, got {self.flat_patch!r}")
        for point in self.spawn:
            if len(point) != 2:
                raise ValueError(f"terrain spawn points must be (x, y) [m], got {point!r}")


@dataclass(eq=False)
class Terrain:
    """A grid of square piecewise-constant columns on the ``z = 0`` ground.

    Attributes:
        heights: Column heights [m], shape (nx, ny), ``heights[ix, iy]`` covers
            ``x in [origin_x + ix * cell, origin_x + (ix + 1) * cell)`` and likewise in y. Never negative.
        cell: Column width [m].
        origin: World (x, y) [m] of the grid corner at index (0, 0).
        cfg: The configuration the terrain was generated from, or ``None`` for a hand-built terrain.
        window: For a terrain cut out of the generated one with :meth:`crop`, the column index window
            ``(ix0, ix1, iy0, iy1)`` (ends exclusive) into ``generate(cfg)``; ``None`` otherwise.
    """

    heights: np.ndarray
    cell: float
    origin: tuple[float, float] = (0.0, 0.0)
    cfg: TerrainCfg | None = None
    window: tuple[int, int, int, int] | None = None

    def __post_init__(self) -> None:
        self.heights = np.ascontiguousarray(self.heights, dtype=np.float64)
        self.cell = float(self.cell)
        self.origin = (float(self.origin[0]), float(self.origin[1]))
        if self.window is not None:
            self.window = tuple(int(i) for i in self.window)  # type: ignore[assignment]
        if self.heights.ndim != 2 or min(self.heights.shape) < 1:
            raise ValueError(f"terrain heights must have shape (nx, ny) with nx, ny >= 1, got {self.heights.shape}")
        if not np.all(np.isfinite(self.heights)):
            raise ValueError("terrain heights must be finite")
        if np.any(self.heights < 0.0):
            raise ValueError(f"terrain heights must be >= 0 m (z = 0 is the ground), min is {self.heights.min()}")
        if not self.cell > 0.0:
            raise ValueError(f"terrain cell must be > 0 m, got {self.cell}")

    # ------------------------------------------------------------------ geometry
    @property
    def shape(self) -> tuple[int, int]:
        """Number of columns (nx, ny)."""
        return self.heights.shape  # type: ignore[return-value]

    @property
    def size(self) -> tuple[float, float]:
        """Grid extent (x, y) [m]."""
        return self.heights.shape[0] * self.cell, self.heights.shape[1] * self.cell

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        """Grid bounds (x_min, y_min, x_max, y_max) [m]."""
        sx, sy = self.size
        return self.origin[0], self.origin[1], self.origin[0] + sx, self.origin[1] + sy

    @property
    def max_height(self) -> float:
        """Highest column [m]."""
        return float(self.heights.max())

    @property
    def is_flat(self) -> bool:
        """True when every column is at ``z = 0``."""
        return not np.any(self.heights)

    def column_centers(self) -> tuple[np.ndarray, np.ndarray]:
        """World coordinates of the column centres.

        Returns:
            ``(x, y)`` [m], each of shape (nx, ny).
        """
        nx, ny = self.shape
        x = self.origin[0] + (np.arange(nx) + 0.5) * self.cell
        y = self.origin[1] + (np.arange(ny) + 0.5) * self.cell
        return np.meshgrid(x, y, indexing="ij")

    def height_at(self, x: np.ndarray | float, y: np.ndarray | float) -> np.ndarray:
        """Ground height under world points (piecewise-constant lookup).

        A point on the edge between two columns takes the height of one of them (the larger index, up to the
        rounding of ``(x - origin) / cell``); outside the grid the ground is at 0.

        Args:
            x: World x [m], any shape broadcastable with ``y``.
            y: World y [m].

        Returns:
            Ground height [m], the broadcast shape of ``x`` and ``y``.
        """
        x, y = np.broadcast_arrays(np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64))
        ix = np.floor((x - self.origin[0]) / self.cell).astype(np.int64)
        iy = np.floor((y - self.origin[1]) / self.cell).astype(np.int64)
        nx, ny = self.shape
        inside = (ix >= 0) & (ix < nx) & (iy >= 0) & (iy < ny)
        out = np.zeros(x.shape, dtype=np.float64)
        out[inside] = self.heights[ix[inside], iy[inside]]
        return out

    def max_height_in_disc(self, x: np.ndarray | float, y: np.ndarray | float, radius: float) -> np.ndarray:
        """Highest ground within a horizontal disc: the column tops a body of that footprint can rest on.

        Args:
            x: Disc centre world x [m], any shape broadcastable with ``y``.
            y: Disc centre world y [m].
            radius: Disc radius [m], >= 0 (0 gives :meth:`height_at`).

        Returns:
            Highest ground height [m] touching the closed disc, the broadcast shape of ``x`` and ``y``.
        """
        x, y = np.broadcast_arrays(np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64))
        out = self.height_at(x, y)
        if radius <= 0.0:
            return out
        u = (x - self.origin[0]) / self.cell
        v = (y - self.origin[1]) / self.cell
        ix = np.floor(u).astype(np.int64)
        iy = np.floor(v).astype(np.int64)
        reach = int(math.ceil(radius / self.cell)) + 1
        nx, ny = self.shape
        r = radius / self.cell
        for dx in range(-reach, reach + 1):
            for dy in range(-reach, reach + 1):
                jx, jy = ix + dx, iy + dy
                # Distance (in cells) from the disc centre to the nearest point of column (jx, jy).
                gx = np.maximum(np.maximum(jx - u, u - (jx + 1)), 0.0)
                gy = np.maximum(np.maximum(jy - v, v - (jy + 1)), 0.0)
                touch = (gx * gx + gy * gy <= r * r) & (jx >= 0) & (jx < nx) & (jy >= 0) & (jy < ny)
                if np.any(touch):
                    out[touch] = np.maximum(out[touch], self.heights[jx[touch], jy[touch]])
        return out

    def spawn_height(self, x: np.ndarray | float, y: np.ndarray | float, radius: float = 0.3) -> np.ndarray:
        """Ground height to spawn a robot on: the highest column under its footprint.

        Add the robot's nominal base height (above flat ground) to this to place its base.

        Args:
            x: Spawn world x [m], any shape broadcastable with ``y``.
            y: Spawn world y [m].
            radius: Footprint radius [m] (Go1: feet within about 0.25 m of the base, plus the 0.02 m foot).

        Returns:
            Ground height [m], the broadcast shape of ``x`` and ``y``.
        """
        return self.max_height_in_disc(x, y, radius)

    def boxes(self, depth: float = 0.1, include_ground: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """Axis-aligned boxes whose union is the terrain, for simulators that build it from boxes (Drake).

        Columns are merged into rectangles of one height each, which may overlap and may extend under higher
        columns (where they are hidden), so that flat regions cost few boxes and coplanar boxes seldom meet at a seam
        (a seam kicks a ball landing next to it sideways). Each box spans ``z in [-depth, h]``, reaching below the
        ground so that a deep penetration near ``z = 0`` still meets a box; the highest box over a column has the
        column's height.

        Args:
            depth: How far below ``z = 0`` the boxes reach [m], > 0.
            include_ground: Also emit boxes for zero-height columns (top at 0). Leave False when the simulator has a
                ground plane or half-space at ``z = 0``: boxes coplanar with it double the contacts.

        Returns:
            ``(centers, half_extents)`` [m], each of shape (n_boxes, 3), in world coordinates.
        """
        if not depth > 0.0:
            raise ValueError(f"box depth must be > 0 m, got {depth}")
        rects = _cover_rectangles(self.heights, include_zero=include_ground)
        if not rects:
            return np.zeros((0, 3)), np.zeros((0, 3))
        r = np.asarray(rects, dtype=np.float64)  # (n, 5): ix0, ix1, iy0, iy1 (inclusive), height
        x0 = self.origin[0] + r[:, 0] * self.cell
        x1 = self.origin[0] + (r[:, 1] + 1.0) * self.cell
        y0 = self.origin[1] + r[:, 2] * self.cell
        y1 = self.origin[1] + (r[:, 3] + 1.0) * self.cell
        z0 = np.full(len(r), -depth)
        z1 = r[:, 4]
        centers = np.stack([0.5 * (x0 + x1), 0.5 * (y0 + y1), 0.5 * (z0 + z1)], axis=1)
        half_extents = np.stack([0.5 * (x1 - x0), 0.5 * (y1 - y0), 0.5 * (z1 - z0)], axis=1)
        return centers, half_extents

    def crop(self, x_min: float, y_min: float, x_max: float, y_max: float) -> Terrain:
        """The whole columns that overlap a world rectangle, as a terrain of their own (flat ground around it).

        Use it to keep box counts small where only part of a large terrain can be reached (Drake's cost grows
        faster than linearly with the number of boxes).

        Args:
            x_min: Rectangle lower x [m].
            y_min: Rectangle lower y [m].
            x_max: Rectangle upper x [m], > ``x_min``.
            y_max: Rectangle upper y [m], > ``y_min``.

        Returns:
            The cropped terrain, same world placement of every kept column.

        Raises:
            ValueError: When the rectangle misses the grid.
        """
        nx, ny = self.shape
        ix0 = max(0, math.floor((x_min - self.origin[0]) / self.cell))
        ix1 = min(nx, math.ceil((x_max - self.origin[0]) / self.cell))
        iy0 = max(0, math.floor((y_min - self.origin[1]) / self.cell))
        iy1 = min(ny, math.ceil((y_max - self.origin[1]) / self.cell))
        if ix1 <= ix0 or iy1 <= iy0:
            raise ValueError(f"crop rectangle ({x_min}, {y_min}, {x_max}, {y_max}) misses the grid {self.bounds}")
        base = self.window or (0, nx, 0, ny)
        return Terrain(
            self.heights[ix0:ix1, iy0:iy1].copy(),
            self.cell,
            (self.origin[0] + ix0 * self.cell, self.origin[1] + iy0 * self.cell),
            self.cfg,
            (base[0] + ix0, base[0] + ix1, base[2] + iy0, base[2] + iy1),
        )

    # ------------------------------------------------------------------ records
    def digest(self) -> str:
        """SHA-256 (hex) of the heights (float64, C order), shape, cell and origin."""
        h = hashlib.sha256()
        h.update(np.asarray(self.heights.shape, dtype=np.int64).tobytes())
        h.update(np.asarray([self.cell, *self.origin], dtype=np.float64).tobytes())
        h.update(self.heights.tobytes())
        return h.hexdigest()

    def to_dict(self, include_heights: bool = False) -> dict[str, Any]:
        """A JSON-ready record of exactly this ground.

        Args:
            include_heights: Also store the heights (nested lists, row ``ix``); needed for a hand-built terrain
                (``cfg is None``), optional otherwise since the configuration regenerates them.

        Returns:
            Dict with ``format``, ``version``, ``cfg`` (or None), ``shape``, ``cell``, ``origin``, ``window`` (or
            None), ``max_height``, ``digest`` and optionally ``heights``.
        """
        record: dict[str, Any] = {
            "format": FORMAT,
            "version": FORMAT_VERSION,
            "cfg": _cfg_to_dict(self.cfg) if self.cfg is not None else None,
            "shape": list(self.shape),
            "cell": self.cell,
            "origin": list(self.origin),
            "window": list(self.window) if self.window is not None else None,
            "max_height": self.max_height,
            "digest": self.digest(),
        }
        if include_heights or self.cfg is None:
            record["heights"] = self.heights.tolist()
        return record

    @classmethod
    def from_dict(cls, record: dict[str, Any]) -> Terrain:
        """Rebuild a terrain from :meth:`to_dict`, checking it against the recorded digest.

        Raises:
            ValueError: On a wrong format tag or version, or when the rebuilt heights do not match the digest
                (e.g. a NumPy whose random streams changed).
        """
        if record.get("format") != FORMAT or record.get("version") != FORMAT_VERSION:
            raise ValueError(
                f"not a terrain record: format {record.get('format')!r} version {record.get('version')!r}, "
                f"expected {FORMAT!r} version {FORMAT_VERSION}"
            )
        cfg = _cfg_from_dict(record["cfg"]) if record.get("cfg") is not None else None
        window = tuple(int(i) for i in record["window"]) if record.get("window") is not None else None
        if "heights" in record:
            heights = np.asarray(record["heights"], dtype=np.float64)
            terrain = cls(heights, record["cell"], tuple(record["origin"]), cfg, window)  # type: ignore[arg-type]
        elif cfg is not None:
            terrain = generate(cfg)
            if window is not None:
                ix0, ix1, iy0, iy1 = window
                terrain = cls(
                    terrain.heights[ix0:ix1, iy0:iy1].copy(),
                    terrain.cell,
                    (terrain.origin[0] + ix0 * terrain.cell, terrain.origin[1] + iy0 * terrain.cell),
                    terrain.cfg,
                    window,
                )
        else:
            raise ValueError("terrain record has neither heights nor cfg")
        if "digest" in record and terrain.digest() != record["digest"]:
            raise ValueError(
                f"rebuilt terrain digest {terrain.digest()} differs from the recorded {record['digest']}: "
                "the heights are not the ground the record describes"
            )
        return terrain


# ---------------------------------------------------------------------- generation
def generate(cfg: TerrainCfg) -> Terrain:
    """Generate the terrain a configuration describes (deterministic for a seed).

    Args:
        cfg: Terrain configuration (a :class:`TerrainCfg`, or any mapping of its fields such as an OmegaConf
            ``DictConfig``); validated here.

    Returns:
        The terrain, grid centred on the world origin, flat patches applied.
    """
    cfg = _cfg_copy(cfg)
    cfg.validate()
    nx = round(cfg.size[0] / cfg.cell)
    ny = round(cfg.size[1] / cfg.cell)
    origin = (-0.5 * nx * cfg.cell, -0.5 * ny * cfg.cell)
    rng = np.random.default_rng(cfg.seed)
    level = int(cfg.roughness)
    if cfg.kind == "flat" or level == 0:
        heights = np.zeros((nx, ny))
    else:
        heights = _GENERATORS[cfg.kind](rng, nx, ny, cfg.cell, level)
    terrain = Terrain(heights, cfg.cell, origin, cfg)
    _apply_flat_patches(terrain, cfg.spawn, cfg.flat_patch)
    return terrain


def _heightfield(rng: np.random.Generator, nx: int, ny: int, cell: float, level: int) -> np.ndarray:
    top = round(HEIGHTFIELD_RANGE_PER_LEVEL * level / HEIGHTFIELD_QUANTUM)
    return rng.integers(0, top + 1, size=(nx, ny)) * HEIGHTFIELD_QUANTUM


def _boards(rng: np.random.Generator, nx: int, ny: int, cell: float, level: int) -> np.ndarray:
    thickness = BOARD_THICKNESS_PER_LEVEL * level
    mean_area = 0.25 * sum(BOARD_LENGTH_RANGE) * sum(BOARD_WIDTH_RANGE)
    count = math.ceil(BOARD_COVERAGE * nx * ny * cell * cell / mean_area)
    layers = np.zeros((nx, ny), dtype=np.int64)
    centers_x = (np.arange(nx) + 0.5) * cell
    centers_y = (np.arange(ny) + 0.5) * cell
    # One draw of all board parameters, so the stream does not depend on the rasterisation.
    length = rng.uniform(*BOARD_LENGTH_RANGE, size=count)
    width = rng.uniform(*BOARD_WIDTH_RANGE, size=count)
    along_y = rng.integers(0, 2, size=count).astype(bool)
    cx = rng.uniform(0.0, nx * cell, size=count)
    cy = rng.uniform(0.0, ny * cell, size=count)
    for k in range(count):
        half_x, half_y = 0.5 * length[k], 0.5 * width[k]
        if along_y[k]:
            half_x, half_y = half_y, half_x
        in_x = np.abs(centers_x - cx[k]) < half_x
        in_y = np.abs(centers_y - cy[k]) < half_y
        layers[np.ix_(in_x, in_y)] += 1
    return np.minimum(layers, BOARD_MAX_LAYERS) * thickness


def _steps(rng: np.random.Generator, nx: int, ny: int, cell: float, level: int) -> np.ndarray:
    tile = max(1, round(STEP_TILE / cell))
    tiles = rng.integers(0, STEP_MAX_COUNT + 1, size=(-(-nx // tile), -(-ny // tile)))
    counts = np.repeat(np.repeat(tiles, tile, axis=0), tile, axis=1)[:nx, :ny]
    return counts * (STEP_HEIGHT_PER_LEVEL * level)


_GENERATORS = {"boards": _boards, "steps": _steps, "heightfield": _heightfield}


def _apply_flat_patches(terrain: Terrain, spawn: Sequence[Sequence[float]], radius: float) -> None:
    """Set every column that touches a spawn disc to 0 (in place)."""
    if not spawn or radius <= 0.0:
        return
    u0 = (terrain.origin[0]) / terrain.cell
    v0 = (terrain.origin[1]) / terrain.cell
    nx, ny = terrain.shape
    jx = np.arange(nx)[:, None]
    jy = np.arange(ny)[None, :]
    r = radius / terrain.cell
    for px, py in spawn:
        u = px / terrain.cell - u0
        v = py / terrain.cell - v0
        gx = np.maximum(np.maximum(jx - u, u - (jx + 1)), 0.0)
        gy = np.maximum(np.maximum(jy - v, v - (jy + 1)), 0.0)
        terrain.heights[gx * gx + gy * gy <= r * r] = 0.0


def _cover_rectangles(heights: np.ndarray, include_zero: bool) -> list[tuple[int, int, int, int, float]]:
    """Cover the columns with rectangles, one top height each, that may overlap wherever that hides no column.

    For each height ``v``, every column of height ``v`` is covered by rectangles of top ``v`` that stay inside the
    columns of height ``>= v``: a rectangle grows from an uncovered column along x as far as the allowed region
    goes, then along y (both ways) as far as its whole x-range stays allowed. Growing under higher columns and
    overlapping its neighbours removes most seams between coplanar boxes: a ball landing within a few mm of such a
    seam meets the neighbour's edge and is kicked sideways (seen in both MuJoCo and Drake), while flat regions still
    cost a few boxes. The union of the boxes is the terrain: a box only ever extends under columns at least as high.

    Returns:
        ``(ix0, ix1, iy0, iy1, height)`` with inclusive index ranges, sorted (height, iy0, ix0, iy1, ix1).
    """
    nx, ny = heights.shape
    rects: list[tuple[int, int, int, int, float]] = []
    for v in np.unique(heights).tolist():
        if v == 0.0 and not include_zero:
            continue
        allowed = heights >= v
        todo = heights == v
        rows = allowed.T.tolist()  # rows[iy][ix]
        for iy, ix in zip(*np.nonzero(todo.T), strict=True):
            if not todo[ix, iy]:
                continue
            x0 = x1 = int(ix)
            while x0 > 0 and rows[iy][x0 - 1]:
                x0 -= 1
            while x1 < nx - 1 and rows[iy][x1 + 1]:
                x1 += 1
            y0 = y1 = int(iy)
            while y0 > 0 and allowed[x0 : x1 + 1, y0 - 1].all():
                y0 -= 1
            while y1 < ny - 1 and allowed[x0 : x1 + 1, y1 + 1].all():
                y1 += 1
            todo[x0 : x1 + 1, y0 : y1 + 1] = False
            rects.append((x0, x1, y0, y1, float(v)))
    rects.sort(key=lambda r: (r[4], r[2], r[0], r[3], r[1]))
    return rects


def _cfg_copy(cfg: Any) -> TerrainCfg:
    """A fresh :class:`TerrainCfg` of plain Python values (from a TerrainCfg or a mapping of its fields)."""
    return _cfg_from_dict(_cfg_to_dict(cfg))


def _cfg_to_dict(cfg: Any) -> dict[str, Any]:
    """Plain-Python view of a config (a dataclass or a mapping such as an OmegaConf ``DictConfig``)."""
    record = asdict(cfg) if hasattr(cfg, "__dataclass_fields__") else {k: cfg[k] for k in cfg}
    record = {**asdict(TerrainCfg()), **record}
    record["size"] = [float(v) for v in record["size"]]
    record["spawn"] = [[float(v) for v in point] for point in record["spawn"]]
    record["roughness"] = int(record["roughness"])
    record["seed"] = int(record["seed"])
    record["cell"] = float(record["cell"])
    record["flat_patch"] = float(record["flat_patch"])
    return record


def _cfg_from_dict(record: dict[str, Any]) -> TerrainCfg:
    names = set(TerrainCfg.__dataclass_fields__)
    unknown = set(record) - names
    if unknown:
        raise ValueError(f"unknown terrain cfg keys {sorted(unknown)}; valid keys: {sorted(names)}")
    record = dict(record)
    if "size" in record:
        record["size"] = tuple(float(v) for v in record["size"])
    if "spawn" in record:
        record["spawn"] = [[float(v) for v in point] for point in record["spawn"]]
    return TerrainCfg(**record)
