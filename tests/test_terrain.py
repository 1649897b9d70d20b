"""Terrain: determinism, levels, flat patches, boxes, records, and the same ground in Newton and in Drake.

The simulator tests drop small bodies on a hand-built terrain (a raised 2 x 2 block, a single column, flat ground)
and on a generated one, and check that they come to rest at the column height in Newton (SolverMuJoCo on CPU, as a
heightfield and as boxes) and in Drake (SAP, point contact, dt 0.002).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from decap_diff.sim.terrain_newton import heightfield_samples, heightfield_surface  # noqa: E402
from decap_diff.terrain import (  # noqa: E402
    BOARD_THICKNESS_PER_LEVEL,
    HEIGHTFIELD_QUANTUM,
    HEIGHTFIELD_RANGE_PER_LEVEL,
    KINDS,
    STEP_HEIGHT_PER_LEVEL,
    Terrain,
    TerrainCfg,
    generate,
)

ROUGH = ("boards", "steps", "heightfield")
SMALL = (6.0, 6.0)  # [m], 60 x 60 columns: fast to generate, large enough to hold every feature


def _cfg(kind: str, level: int, seed: int = 0, **kw) -> TerrainCfg:
    return TerrainCfg(kind=kind, roughness=level, size=kw.pop("size", SMALL), seed=seed, **kw)


def _box_tops(terrain: Terrain, include_ground: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Highest box top over each column centre and the number of boxes covering it, each (nx, ny)."""
    centers, half = terrain.boxes(include_ground=include_ground)
    x, y = terrain.column_centers()
    top = np.zeros(terrain.shape)
    count = np.zeros(terrain.shape, dtype=int)
    for c, h in zip(centers, half, strict=True):
        inside = (np.abs(x - c[0]) < h[0]) & (np.abs(y - c[1]) < h[1])
        top = np.where(inside, np.maximum(top, c[2] + h[2]), top)
        count += inside
    return top, count


def _hand_terrain() -> Terrain:
    """6 x 6 columns of 0.1 m from (-0.3, -0.3): a 2 x 2 block of 0.05 m at x, y in [-0.2, 0), one 0.03 m column
    at x in [0.1, 0.2), y in [0, 0.1), the rest flat."""
    heights = np.zeros((6, 6))
    heights[1:3, 1:3] = 0.05
    heights[4, 3] = 0.03
    return Terrain(heights, 0.1, (-0.3, -0.3))


# Drop points: (x, y) [m] and the ground height under them [m].
DROPS = [(-0.1, -0.1, 0.05), (0.15, 0.05, 0.03), (0.2, -0.2, 0.0), (0.6, 0.6, 0.0)]


# ---------------------------------------------------------------------------------------------- generation
@pytest.mark.parametrize("kind", ROUGH)
def test_same_seed_same_heights_other_seed_differs(kind):
    a = generate(_cfg(kind, 2, seed=7))
    b = generate(_cfg(kind, 2, seed=7))
    c = generate(_cfg(kind, 2, seed=8))
    np.testing.assert_array_equal(a.heights, b.heights)
    assert a.digest() == b.digest()
    assert not np.array_equal(a.heights, c.heights)


@pytest.mark.parametrize("kind", KINDS)
def test_roughness_zero_is_flat(kind):
    terrain = generate(_cfg(kind, 0))
    assert terrain.is_flat and terrain.max_height == 0.0
    assert terrain.boxes()[0].shape == (0, 3)


def test_flat_kind_ignores_level():
    assert generate(_cfg("flat", 3)).is_flat


@pytest.mark.parametrize("level", [1, 2, 3])
def test_heightfield_range_per_level(level):
    h = generate(_cfg("heightfield", level, flat_patch=0.0)).heights
    top = HEIGHTFIELD_RANGE_PER_LEVEL * level
    assert h.min() == 0.0 and h.max() == pytest.approx(top)  # 3600 draws hit both ends of the lattice
    np.testing.assert_allclose(h / HEIGHTFIELD_QUANTUM, np.round(h / HEIGHTFIELD_QUANTUM), atol=1e-9)
    assert len(np.unique(h)) == round(top / HEIGHTFIELD_QUANTUM) + 1


@pytest.mark.parametrize("level", [1, 3])
def test_boards_thickness_per_level(level):
    h = generate(_cfg("boards", level, flat_patch=0.0)).heights
    t = BOARD_THICKNESS_PER_LEVEL * level
    np.testing.assert_allclose(np.unique(h), [0.0, t, 2 * t])  # ground, one board, two stacked
    assert 0.15 < np.mean(h > 0) < 0.45  # about 30 % coverage minus overlaps


@pytest.mark.parametrize("level", [1, 3])
def test_steps_height_per_level(level):
    terrain = generate(_cfg("steps", level, flat_patch=0.0))
    s = STEP_HEIGHT_PER_LEVEL * level
    np.testing.assert_allclose(np.unique(terrain.heights), [0.0, s, 2 * s])
    tiles = terrain.heights.reshape(12, 5, 12, 5)  # 0.5 m tiles of 5 x 5 columns
    assert np.all(tiles == tiles[:, :1, :, :1])


@pytest.mark.parametrize("kind", ROUGH)
def test_flat_patch_at_spawn_is_level(kind):
    spawn = [[0.0, 0.0], [1.23, -0.77]]
    terrain = generate(_cfg(kind, 3, spawn=spawn, flat_patch=0.45))
    rng = np.random.default_rng(0)
    for px, py in spawn:
        r = 0.45 * np.sqrt(rng.uniform(size=2000))
        a = rng.uniform(0.0, 2 * np.pi, size=2000)
        assert np.all(terrain.height_at(px + r * np.cos(a), py + r * np.sin(a)) == 0.0)
        assert terrain.spawn_height(px, py, radius=0.45) == 0.0
    assert terrain.max_height > 0.0


def test_cfg_validation_names_the_problem():
    with pytest.raises(ValueError, match="valid kinds: flat, boards, steps, heightfield"):
        generate(TerrainCfg(kind="lava"))
    with pytest.raises(ValueError, match="roughness"):
        generate(TerrainCfg(kind="steps", roughness=-1))
    with pytest.raises(ValueError, match="multiple of cell"):
        generate(TerrainCfg(size=(1.05, 1.0), cell=0.1))
    with pytest.raises(ValueError, match=">= 0"):
        Terrain(-np.ones((2, 2)), 0.1)


def test_structured_config():
    omegaconf = pytest.importorskip("omegaconf")
    base = omegaconf.OmegaConf.structured(TerrainCfg)
    cfg = omegaconf.OmegaConf.merge(base, {"kind": "steps", "roughness": 2, "size": [2.0, 3.0], "seed": 4})
    terrain = generate(omegaconf.OmegaConf.to_object(cfg))
    assert terrain.shape == (20, 30) and terrain.size == pytest.approx((2.0, 3.0))
    assert terrain.to_dict()["cfg"]["size"] == [2.0, 3.0]
    np.testing.assert_array_equal(generate(cfg).heights, terrain.heights)  # a DictConfig works as well
    assert isinstance(generate(cfg).cfg, TerrainCfg)


# ---------------------------------------------------------------------------------------------- lookups
def test_height_at_piecewise_constant_and_zero_outside():
    terrain = _hand_terrain()
    x, y = terrain.column_centers()
    np.testing.assert_array_equal(terrain.height_at(x, y), terrain.heights)
    assert terrain.height_at(-0.2 + 1e-9, -0.1) == 0.05 and terrain.height_at(-0.2 - 1e-9, -0.1) == 0.0
    np.testing.assert_array_equal(terrain.height_at([-5.0, 0.3, 0.0], [0.0, 0.0, 5.0]), [0.0, 0.0, 0.0])
    assert terrain.height_at(np.zeros((2, 3)), 0.0).shape == (2, 3)


def test_max_height_in_disc():
    terrain = _hand_terrain()
    # The 0.05 m block covers x, y in [-0.2, 0): (0.05, -0.1) is 0.05 m from its edge x = 0.
    assert terrain.max_height_in_disc(0.05, -0.1, 0.049) == 0.0
    assert terrain.max_height_in_disc(0.05, -0.1, 0.051) == 0.05
    # Diagonal reach: the block corner (0, 0) is 0.03 * sqrt(2) = 0.0424 m from (0.03, 0.03); the 0.03 m column
    # (x in [0.1, 0.2), y in [0, 0.1)) is 0.07 m away.
    assert terrain.max_height_in_disc(0.03, 0.03, 0.042) == 0.0
    assert terrain.max_height_in_disc(0.03, 0.03, 0.043) == 0.05
    assert terrain.max_height_in_disc(0.155, 0.05, 0.3) == 0.05
    np.testing.assert_array_equal(terrain.spawn_height([-0.1, 0.6], [-0.1, 0.6], radius=0.0), [0.05, 0.0])


# ---------------------------------------------------------------------------------------------- boxes
@pytest.mark.parametrize("kind", ROUGH)
def test_boxes_reproduce_height_at(kind):
    terrain = generate(_cfg(kind, 2, flat_patch=0.3))
    x, y = terrain.column_centers()
    top, count = _box_tops(terrain)
    np.testing.assert_allclose(top, terrain.height_at(x, y), rtol=0, atol=1e-15)  # center + half-extent rounding
    np.testing.assert_array_equal(count > 0, terrain.heights > 0)  # boxes may overlap, never over flat ground
    centers, half = terrain.boxes(depth=0.1)
    np.testing.assert_allclose(centers[:, 2] - half[:, 2], -0.1)
    top, count = _box_tops(terrain, include_ground=True)
    np.testing.assert_allclose(top, terrain.heights, rtol=0, atol=1e-15)
    assert np.all(count >= 1)


def test_boxes_overlap_across_coplanar_seams():
    """An L of one height becomes two overlapping boxes, not a seam: each covers the corner square."""
    heights = np.zeros((6, 6))
    heights[:, 0:3] = 0.06  # a bar along x ...
    heights[0:3, 3:5] = 0.06  # ... and one along y
    heights[4, 4] = 0.09  # a higher column, its own box
    heights[3:6, 5] = 0.06
    terrain = Terrain(heights, 0.1, (0.0, 0.0))
    centers, half = terrain.boxes()
    lo, hi = centers - half, centers + half
    rects = sorted((tuple(np.round(lo[k, :2], 9)), tuple(np.round(hi[k, :2], 9)), round(hi[k, 2], 9))
                   for k in range(len(centers)))
    assert ((0.0, 0.0), (0.3, 0.5), 0.06) in rects and ((0.0, 0.0), (0.6, 0.3), 0.06) in rects
    assert ((0.3, 0.5), (0.6, 0.6), 0.06) in rects and ((0.4, 0.4), (0.5, 0.5), 0.09) in rects
    assert len(rects) == 4

def test_flat_ground_needs_few_boxes():
    flat = generate(TerrainCfg(kind="flat", size=(20.0, 20.0)))
    assert len(flat.boxes()[0]) == 0
    assert len(flat.boxes(include_ground=True)[0]) == 1
    boards = generate(TerrainCfg(kind="boards", roughness=1, size=(20.0, 20.0)))
    assert len(boards.boxes()[0]) < 0.15 * np.count_nonzero(boards.heights)


# ---------------------------------------------------------------------------------------------- records
@pytest.mark.parametrize("kind", KINDS)
def test_record_round_trip(kind):
    terrain = generate(_cfg(kind, 2, seed=3))
    record = json.loads(json.dumps(terrain.to_dict()))
    assert "heights" not in record
    again = Terrain.from_dict(record)
    np.testing.assert_array_equal(again.heights, terrain.heights)
    assert again.origin == terrain.origin and again.cell == terrain.cell and again.cfg == terrain.cfg
    full = Terrain.from_dict(json.loads(json.dumps(terrain.to_dict(include_heights=True))))
    np.testing.assert_array_equal(full.heights, terrain.heights)


def test_record_of_hand_built_and_cropped_terrains():
    hand = _hand_terrain()
    np.testing.assert_array_equal(Terrain.from_dict(json.loads(json.dumps(hand.to_dict()))).heights, hand.heights)
    big = generate(_cfg("steps", 2, seed=5))
    crop = big.crop(-1.0, -0.5, 1.0, 0.55)
    assert crop.shape == (20, 11) and crop.origin == pytest.approx((-1.0, -0.5))
    x, y = crop.column_centers()
    np.testing.assert_array_equal(crop.heights, big.height_at(x, y))
    again = Terrain.from_dict(json.loads(json.dumps(crop.to_dict())))
    np.testing.assert_array_equal(again.heights, crop.heights)
    assert again.origin == pytest.approx(crop.origin)


def test_record_refuses_a_different_ground():
    record = generate(_cfg("heightfield", 1, seed=1)).to_dict()
    record["cfg"]["seed"] = 2
    with pytest.raises(ValueError, match="digest"):
        Terrain.from_dict(record)
    with pytest.raises(ValueError, match="format"):
        Terrain.from_dict({"format": "something else"})


# ---------------------------------------------------------------------------------------------- heightfield
@pytest.mark.parametrize("k", [2, 4])
def test_heightfield_sampling_agrees_away_from_column_edges(k):
    """The sampled heightfield equals the columns wherever a point is more than half a sample from an edge."""
    terrain = generate(_cfg("heightfield", 3, size=(2.0, 2.0), flat_patch=0.3))
    samples, spacing, corner = heightfield_samples(terrain, k)
    assert samples.shape == (20 * k + 2, 20 * k + 2) and spacing == pytest.approx(0.1 / k)
    rng = np.random.default_rng(1)
    x, y = rng.uniform(-1.1, 1.1, (2, 50000))
    dz = heightfield_surface(samples, spacing, corner, x, y) - terrain.height_at(x, y)
    u, v = (x - terrain.origin[0]) / terrain.cell, (y - terrain.origin[1]) / terrain.cell
    edge = np.minimum(np.abs(u - np.round(u)), np.abs(v - np.round(v))) * terrain.cell  # distance to a grid line
    np.testing.assert_allclose(dz[edge > 0.5 * spacing + 1e-9], 0.0, atol=1e-12)
    assert np.abs(dz).max() <= terrain.max_height + 1e-12


# ---------------------------------------------------------------------------------------------- Newton
@pytest.fixture(scope="module")
def newton_drop():
    """Rest heights [m] of bodies dropped 3 cm onto the hand-built terrain in Newton: one world per drop point."""
    wp = pytest.importorskip("warp")
    newton = pytest.importorskip("newton")
    from decap_diff.sim.terrain_newton import GroundShape, add_terrain

    def run(shape: GroundShape, body: str, radius: float = 0.02) -> np.ndarray:
        terrain = _hand_terrain()
        builder = newton.ModelBuilder()
        builder.default_shape_cfg.gap = 0.01
        add_terrain(builder, terrain, shape=shape, friction=1.0)
        for x, y, h in DROPS:
            builder.begin_world()
            b = builder.add_body(xform=wp.transform(wp.vec3(x, y, h + radius + 0.03), wp.quat_rpy(0.0, 0.0, 0.3)))
            if body == "sphere":
                builder.add_shape_sphere(b, radius=radius)
            else:
                builder.add_shape_box(b, hx=radius, hy=radius, hz=radius)
            builder.end_world()
        model = builder.finalize(device="cpu")
        solver = newton.solvers.SolverMuJoCo(model, nconmax=16, njmax=64)
        s0, s1, control = model.state(), model.state(), model.control()
        for _ in range(120):  # 0.6 s at dt 0.005
            solver.step(s0, s1, control, None, 0.005)
            s0, s1 = s1, s0
        return s0.body_q.numpy()

    return run


def _check_rest(q: np.ndarray, radius: float, tol: float) -> None:
    for (x, y, h), pose in zip(DROPS, q, strict=True):
        assert np.hypot(pose[0] - x, pose[1] - y) < 2e-3, f"drop at ({x}, {y}) moved to {pose[:2]}"
        assert pose[2] - radius == pytest.approx(h, abs=tol), f"drop at ({x}, {y}) rests at {pose[2]}"


def test_newton_heightfield_sphere_rests_on_columns(newton_drop):
    from decap_diff.sim.terrain_newton import GroundShape

    _check_rest(newton_drop(GroundShape.HEIGHTFIELD, "sphere"), 0.02, 2e-3)


def test_newton_boxes_box_rests_on_columns(newton_drop):
    from decap_diff.sim.terrain_newton import GroundShape

    _check_rest(newton_drop(GroundShape.BOXES, "box"), 0.02, 2e-3)


def test_newton_flat_terrain_is_a_ground_plane():
    newton = pytest.importorskip("newton")
    from decap_diff.sim.terrain_newton import add_terrain

    builder = newton.ModelBuilder()
    shapes = add_terrain(builder, generate(TerrainCfg(kind="boards", roughness=0)))
    assert len(shapes) == 1 and builder.shape_type[shapes[0]] == newton.GeoType.PLANE
    shapes = add_terrain(newton.ModelBuilder(), _hand_terrain())  # 2 boxes: within the box budget
    assert len(shapes) == 3


# ---------------------------------------------------------------------------------------------- Drake
def _drake_drop(terrain: Terrain, drops: list[tuple[float, float, float]], body: str, radius: float = 0.02,
                duration: float = 0.6) -> np.ndarray:
    """Rest positions [m], shape (n, 3), of bodies dropped 3 cm onto the terrain in Drake (SAP, point, dt 0.002)."""
    pytest.importorskip("pydrake")
    from pydrake.geometry import Box, CollisionFilterDeclaration, GeometrySet, Sphere
    from pydrake.math import RigidTransform, RollPitchYaw
    from pydrake.multibody.plant import (
        AddMultibodyPlantSceneGraph,
        ContactModel,
        CoulombFriction,
        DiscreteContactApproximation,
    )
    from pydrake.multibody.tree import SpatialInertia
    from pydrake.systems.analysis import Simulator
    from pydrake.systems.framework import DiagramBuilder

    from verify.terrain_drake import add_terrain

    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, time_step=0.002)
    plant.set_discrete_contact_approximation(DiscreteContactApproximation.kSap)
    plant.set_contact_model(ContactModel.kPoint)
    add_terrain(plant, terrain, CoulombFriction(1.0, 1.0), visual=False)
    bodies, geometries = [], []
    for k, _ in enumerate(drops):
        if body == "sphere":
            b = plant.AddRigidBody(f"drop{k}", SpatialInertia.SolidSphereWithMass(0.1, radius))
            shape = Sphere(radius)
        else:
            b = plant.AddRigidBody(f"drop{k}", SpatialInertia.SolidBoxWithMass(0.1, *(3 * [2 * radius])))
            shape = Box(2 * radius, 2 * radius, 2 * radius)
        geometries.append(plant.RegisterCollisionGeometry(b, RigidTransform(), shape, f"drop{k}",
                                                          CoulombFriction(1.0, 1.0)))
        bodies.append(b)
    plant.Finalize()
    scene_graph.collision_filter_manager().Apply(CollisionFilterDeclaration().ExcludeWithin(GeometrySet(geometries)))
    simulator = Simulator(builder.Build())
    context = plant.GetMyMutableContextFromRoot(simulator.get_mutable_context())
    for b, (x, y, h) in zip(bodies, drops, strict=True):
        plant.SetFreeBodyPose(context, b, RigidTransform(RollPitchYaw(0.0, 0.0, 0.3), [x, y, h + radius + 0.03]))
    simulator.AdvanceTo(duration)
    return np.array([plant.EvalBodyPoseInWorld(context, b).translation() for b in bodies])


@pytest.mark.parametrize(("body", "tol"), [("sphere", 1e-3), ("box", 4e-3)])
def test_drake_body_rests_on_columns(body, tol):
    # Drake's point contact gives a box-on-box pair one contact point: a resting cube sinks about 3 mm (and slowly
    # creeps deeper), on any box, the ground box included; a sphere rests within 0.2 mm.
    _check_rest(_drake_drop(_hand_terrain(), DROPS, body), 0.02, tol)


def test_drake_never_imports_warp():
    import subprocess

    code = ("import sys; import verify.terrain_drake; "
            "bad = [m for m in ('warp', 'newton') if m in sys.modules]; assert not bad, bad")
    subprocess.run([sys.executable, "-c", code], check=True, cwd=ROOT)


# ---------------------------------------------------------------------------------------------- both
def test_newton_heightfield_and_drake_agree_on_generated_steps():
    """Spheres dropped at column centres of a generated steps terrain rest at the same height in both."""
    wp = pytest.importorskip("warp")
    newton = pytest.importorskip("newton")
    from decap_diff.sim.terrain_newton import GroundShape, add_terrain

    terrain = generate(TerrainCfg(kind="steps", roughness=2, size=(2.0, 2.0), seed=11, flat_patch=0.3))
    x, y = terrain.column_centers()
    pick = np.random.default_rng(0).choice(x.size, 6, replace=False)
    drops = [(float(x.flat[i]), float(y.flat[i]), float(terrain.heights.flat[i])) for i in pick]
    assert len({h for _, _, h in drops}) > 1

    builder = newton.ModelBuilder()
    builder.default_shape_cfg.gap = 0.01
    add_terrain(builder, terrain, shape=GroundShape.HEIGHTFIELD)
    for px, py, h in drops:
        builder.begin_world()
        b = builder.add_body(xform=wp.transform(wp.vec3(px, py, h + 0.05), wp.quat_identity()))
        builder.add_shape_sphere(b, radius=0.02)
        builder.end_world()
    model = builder.finalize(device="cpu")
    solver = newton.solvers.SolverMuJoCo(model, nconmax=16, njmax=64)
    s0, s1, control = model.state(), model.state(), model.control()
    for _ in range(120):
        solver.step(s0, s1, control, None, 0.005)
        s0, s1 = s1, s0
    z_newton = s0.body_q.numpy()[:, 2]
    z_drake = _drake_drop(terrain, drops, "sphere")[:, 2]
    expected = np.array([h for _, _, h in drops]) + 0.02
    np.testing.assert_allclose(z_newton, expected, atol=1.5e-3)
    np.testing.assert_allclose(z_drake, expected, atol=1.5e-3)
    np.testing.assert_allclose(z_newton, z_drake, atol=1e-3)
