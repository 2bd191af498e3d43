"""Occupancy grid: exact, conservative inflation of boxes, cylinders, spheres, points, bounds."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from planning_core import occupancy
from planning_core.errors import PlanningError
from planning_core.mission import (
    Bounds,
    BoxObstacle,
    CylinderObstacle,
    MapSpec,
    SphereObstacle,
)
from planning_core.occupancy import OccupancyError, VoxelGrid, build_occupancy, grid_shape

TOL = 1e-8


def point_distance(ob: object, x: np.ndarray) -> np.ndarray:
    """Independent distance (metres) from points x (N, 3) to a primitive's solid (0 inside)."""
    if isinstance(ob, BoxObstacle):
        nearest = np.clip(x, ob.min_m, ob.max_m)
        return np.linalg.norm(x - nearest, axis=1)
    if isinstance(ob, CylinderObstacle):
        rel = x[:, :2] - np.asarray(ob.center_xy_m)
        rho = np.linalg.norm(rel, axis=1)
        scale = np.where(rho > ob.radius_m, ob.radius_m / np.maximum(rho, 1e-300), 1.0)
        nearest_xy = np.asarray(ob.center_xy_m) + rel * scale[:, None]
        nearest_z = np.clip(x[:, 2], ob.z_min_m, ob.z_max_m)
        nearest = np.column_stack([nearest_xy, nearest_z])
        return np.linalg.norm(x - nearest, axis=1)
    assert isinstance(ob, SphereObstacle)
    return np.maximum(np.linalg.norm(x - np.asarray(ob.center_m), axis=1) - ob.radius_m, 0.0)


def cube_samples(grid: VoxelGrid, idx: np.ndarray, rng: np.random.Generator, k: int = 6):
    """Points of the closed cubes `idx` (M, 3): their 8 corners, centre and k random points."""
    corners = np.array(list(itertools.product((0.0, 1.0), repeat=3)))
    local = np.concatenate([corners, [[0.5, 0.5, 0.5]], rng.random((k, 3))])
    return grid.origin_m + (idx[:, None, :] + local[None, :, :]) * grid.resolution_m


def free_index(grid: VoxelGrid) -> np.ndarray:
    return np.argwhere(~grid.occupied)


BOUNDS = Bounds((0.0, 0.0, 0.0), (4.0, 3.0, 2.0))

coord = st.floats(-0.5, 4.5, allow_nan=False)
size = st.floats(0.05, 1.5, allow_nan=False)
box_st = st.builds(
    lambda x, y, z, a, b, c: BoxObstacle((x, y, z), (x + a, y + b, z + c)),
    coord, coord, coord, size, size, size,
)
cyl_st = st.builds(
    lambda x, y, r, z, h: CylinderObstacle((x, y), r, z, z + h), coord, coord, size, coord, size
)
sph_st = st.builds(lambda x, y, z, r: SphereObstacle((x, y, z), r), coord, coord, coord, size)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    obstacles=st.lists(st.one_of(box_st, cyl_st, sph_st), min_size=1, max_size=4),
    radius=st.one_of(st.just(0.0), st.floats(0.0, 0.7, allow_nan=False)),
    res=st.sampled_from([0.15, 0.2, 0.25, 0.3]),
    seed=st.integers(0, 2**16),
)
def test_free_cubes_keep_clearance(obstacles, radius, res, seed) -> None:
    m = MapSpec(BOUNDS, res, tuple(obstacles))
    grid = build_occupancy(m, radius)
    assert grid.shape == grid_shape(m)
    rng = np.random.default_rng(seed)
    idx = free_index(grid)
    samples = cube_samples(grid, idx, rng).reshape(-1, 3)
    lo, hi = np.asarray(BOUNDS.min_m), np.asarray(BOUNDS.max_m)
    # Conservative: every sampled point of every free cube keeps the clearance.
    assert np.all(samples >= lo + radius - TOL) and np.all(samples <= hi - radius + TOL)
    for ob in obstacles:
        d = point_distance(ob, samples)
        assert d.min(initial=np.inf) >= radius - TOL, ob
    # Not absurdly conservative: an occupied cube that satisfies the bounds rule has its centre
    # within radius + half a diagonal of some obstacle (else the exact cube distance is ≥ r).
    cidx = np.argwhere(grid.occupied)
    centres = grid.centers(cidx)
    half = res * np.sqrt(3) / 2
    in_bounds = np.all((centres - res / 2 >= lo + radius - TOL)
                       & (centres + res / 2 <= hi - radius + TOL), axis=1)
    near = np.zeros(len(centres), dtype=bool)
    for ob in obstacles:
        near |= point_distance(ob, centres) < radius + half + TOL
    assert np.all(near[in_bounds])


def test_grid_shape_and_helpers() -> None:
    m = MapSpec(Bounds((1.0, -2.0, 0.0), (2.0, -1.4, 0.6)), 0.3)
    assert grid_shape(m) == (4, 2, 2)  # 1/0.3 → 4 (sticks out); 0.6/0.3 stays 2
    g = build_occupancy(MapSpec(Bounds((0, 0, 0), (1, 1, 1)), 0.2), 0.0)
    assert g.shape == (5, 5, 5) and g.free_fraction == 1.0
    np.testing.assert_allclose(g.centers(np.array([[0, 0, 0], [4, 2, 1]])),
                               [[0.1, 0.1, 0.1], [0.9, 0.5, 0.3]])
    np.testing.assert_array_equal(g.index_of(np.array([[0.0, 0.19, 0.21], [-0.01, 1.0, 0.5]])),
                                  [[0, 0, 1], [-1, 5, 2]])
    np.testing.assert_array_equal(
        g.contains_index(np.array([[0, 0, 0], [4, 4, 4], [5, 0, 0], [0, -1, 0]])),
        [True, True, False, False])
    np.testing.assert_array_equal(
        g.is_free_point(np.array([[0.5, 0.5, 0.5], [1.5, 0.5, 0.5], [0.5, -0.1, 0.5]])),
        [True, False, False])


def test_empty_map_only_bounds_shrink() -> None:
    g = build_occupancy(MapSpec(Bounds((0, 0, 0), (2, 2, 2)), 0.25), 0.3)
    # Cube [0.25 i, 0.25 (i+1)] ⊂ [0.3, 1.7] ⇔ i ∈ {2, 3, 4, 5} on each axis.
    expected = np.zeros((8, 8, 8), dtype=bool)
    expected[2:6, 2:6, 2:6] = True
    np.testing.assert_array_equal(~g.occupied, expected)
    assert g.free_fraction == pytest.approx(64 / 512)
    # A protruding last layer (2.1 / 0.25 → 9 voxels) is occupied even with radius 0.
    g0 = build_occupancy(MapSpec(Bounds((0, 0, 0), (2.1, 1, 1)), 0.25), 0.0)
    assert g0.shape == (9, 4, 4)
    assert g0.occupied[8].all() and not g0.occupied[:8].any()


def test_box_wall_free_voxels_along_a_line() -> None:
    wall = BoxObstacle((4.0, -1.0, -1.0), (6.0, 3.0, 3.0))
    g = build_occupancy(MapSpec(Bounds((0, 0, 0), (10, 2, 2)), 0.5, (wall,)), 0.5)
    # x: cube [0.5 i, 0.5 i + 0.5] needs ≤ 3.5 or ≥ 6.5 and ⊂ [0.5, 9.5].
    free_i = np.flatnonzero(~g.occupied[:, 1, 2])
    np.testing.assert_array_equal(free_i, [1, 2, 3, 4, 5, 6, 13, 14, 15, 16, 17, 18])
    assert g.occupied[:, 0, :].all() and g.occupied[:, 3, :].all()  # bounds in y


def test_exact_distance_at_box_edge_not_minkowski_box() -> None:
    """Diagonal to a box edge, a cube is free when its Euclidean gap is ≥ r (box inflation
    would occupy it), and occupied when it is not."""
    box = BoxObstacle((0.0, 0.0, -5.0), (1.0, 1.0, 5.0))
    b = Bounds((-3.0, -3.0, -1.0), (3.0, 3.0, 1.0))
    g = build_occupancy(MapSpec(b, 0.1, (box,)), 0.5)
    k = 10  # z voxel [0, 0.1]
    assert not g.occupied[44, 44, k]  # cube [1.4, 1.5]²: gap hypot(0.4, 0.4) ≈ 0.566
    assert g.occupied[43, 43, k]  # cube [1.3, 1.4]²: gap hypot(0.3, 0.3) ≈ 0.424
    assert not g.occupied[45, 34, k]  # cube x [1.5, 1.6], y [0.4, 0.5]: gap exactly r → free
    assert g.occupied[44, 34, k]  # x [1.4, 1.5]: gap 0.4


def test_cylinder_and_sphere_known_cases() -> None:
    b = Bounds((-3.0, -3.0, -3.0), (3.0, 3.0, 3.0))
    cyl = CylinderObstacle((0.0, 0.0), 0.9, -0.9, 0.9)
    g = build_occupancy(MapSpec(b, 0.2, (cyl,)), 0.4)
    ix = lambda x: round((x + 3.0) / 0.2)  # noqa: E731 - index of the voxel starting at x
    # On the x axis at mid height: cube [1.4, 1.6] keeps 0.5 → free; [1.2, 1.4] keeps 0.3.
    assert not g.occupied[ix(1.4), ix(0.0), ix(0.0)]
    assert g.occupied[ix(1.2), ix(0.0), ix(0.0)]
    # Above the top cap: cube z [1.4, 1.6] free, z [1.2, 1.4] occupied.
    assert not g.occupied[ix(0.0), ix(0.0), ix(1.4)] and g.occupied[ix(0.0), ix(0.0), ix(1.2)]
    # Diagonally off the rim: (ρ - R, dz) = (0.3, 0.3) → 0.424 ≥ 0.4 free; (0.3, 0.1) not.
    assert not g.occupied[ix(1.2), ix(0.0), ix(1.2)]
    assert g.occupied[ix(1.2), ix(0.0), ix(1.0)]
    # Off the side diagonally in xy: ρ = √2 (cube corner (1, 1)), ρ - R = 0.514 → free.
    assert not g.occupied[ix(1.0), ix(1.0), ix(0.0)]
    assert g.occupied[ix(0.8), ix(0.8), ix(0.0)]  # ρ = 1.131, ρ - R = 0.231
    sph = SphereObstacle((0.0, 0.0, 0.0), 1.0)
    gs = build_occupancy(MapSpec(b, 0.2, (sph,)), 0.4)
    # Cube [1.4, 1.6] × [0, 0.2]²: exactly 0.4 from the ball → free; [1.2, 1.4] not.
    assert not gs.occupied[ix(1.4), ix(0.0), ix(0.0)] and gs.occupied[ix(1.2), ix(0.0), ix(0.0)]
    # Cube [1.0, 1.2]³: nearest point (1, 1, 1) is √3 - 1 ≈ 0.732 from the ball → free;
    # cube [0.6, 0.8]³: nearest (0.6, 0.6, 0.6), 1.039 - 1 = 0.039 → occupied.
    assert not gs.occupied[ix(1.0), ix(1.0), ix(1.0)]
    assert gs.occupied[ix(0.6), ix(0.6), ix(0.6)]


def brute_force_points(grid: VoxelGrid, pts: np.ndarray, r: float) -> np.ndarray:
    """Reference: voxels whose cube comes within r of a point (closest point by clamping)."""
    idx = np.argwhere(np.ones(grid.shape, dtype=bool))
    lo = grid.origin_m + idx * grid.resolution_m
    hi = grid.origin_m + (idx + 1) * grid.resolution_m
    hit = np.zeros(len(idx), dtype=bool)
    for p in pts:
        d = np.linalg.norm(np.clip(p, lo, hi) - p, axis=1)
        hit |= d < r - 1e-9 if r > 1e-9 else d <= 0
    return hit.reshape(grid.shape)


@pytest.mark.parametrize("radius", [0.0, 0.25, 0.6])
def test_point_cloud_matches_brute_force(radius: float) -> None:
    rng = np.random.default_rng(3)
    b = Bounds((0.0, 0.0, 0.0), (3.0, 2.0, 1.5))
    pts = rng.uniform((-0.5, -0.5, -0.5), (3.5, 2.5, 2.0), size=(60, 3))
    pts = np.concatenate([pts, pts[:10], [[1.0, 1.0, 0.5], [50.0, 50.0, 50.0]]])  # dups, far
    g = build_occupancy(MapSpec(b, 0.1, (), pts), radius)
    bounds_only = build_occupancy(MapSpec(b, 0.1), radius).occupied
    np.testing.assert_array_equal(g.occupied, bounds_only | brute_force_points(g, pts, radius))
    # Conservativeness directly: corners and samples of free cubes keep the radius from points.
    samples = cube_samples(g, free_index(g), rng).reshape(-1, 3)
    for p in pts:
        assert np.linalg.norm(samples - p, axis=1).min() >= radius - TOL
    # The grid-aligned point (1, 1, 0.5) sits on a corner shared by 8 voxels: all occupied.
    assert g.occupied[9:11, 9:11, 4:6].all()


def test_point_cloud_many_chunks(monkeypatch: pytest.MonkeyPatch) -> None:
    """Many small chunks and a wide window (large radius) against the brute force."""
    monkeypatch.setattr(occupancy, "_POINT_CHUNK_ELEMS", 1000)
    rng = np.random.default_rng(5)
    b = Bounds((0.0, 0.0, 0.0), (4.0, 4.0, 1.0))
    for n, res, r in ((12, 0.5, 1.3), (300, 0.25, 0.05)):
        pts = rng.uniform((0, 0, 0), (4, 4, 1), size=(n, 3))
        g = build_occupancy(MapSpec(b, res, (), pts), r)
        ref = build_occupancy(MapSpec(b, res), r).occupied | brute_force_points(g, pts, r)
        np.testing.assert_array_equal(g.occupied, ref)
        assert 0.0 < g.free_fraction < 1.0 or n == 12


def test_one_voxel_gap_stays_open() -> None:
    """A slot exactly res + 2 r wide, aligned with the grid, keeps a free column through it."""
    res, r = 0.2, 0.3
    a = BoxObstacle((1.9, -1.0, -1.0), (2.1, 1.7, 2.0))
    c = BoxObstacle((1.9, 2.5, -1.0), (2.1, 5.0, 2.0))
    g = build_occupancy(MapSpec(Bounds((0, 0, 0), (4, 4, 1.2)), res, (a, c)), r)
    j, k = 10, 2  # y cube [2.0, 2.2] keeps 0.3 from both walls; z cube [0.4, 0.6]
    np.testing.assert_array_equal(np.flatnonzero(~g.occupied[:, j, k]), np.arange(2, 18))
    wall_i = [g.index_of(np.array([[x, 0.0, 0.0]]))[0, 0] for x in (1.95, 2.05)]
    for i in wall_i:
        assert g.occupied[i, :j, k].all() and g.occupied[i, j + 1 :, k].all()
    # Narrow the slot by 1 mm: it closes.
    c2 = BoxObstacle((1.9, 2.499, -1.0), (2.1, 5.0, 2.0))
    g2 = build_occupancy(MapSpec(Bounds((0, 0, 0), (4, 4, 1.2)), res, (a, c2)), r)
    assert g2.occupied[wall_i[0], :, k].all()


def test_radius_zero_touching_is_occupied_and_outside_grid_obstacles_ignored() -> None:
    b = Bounds((0, 0, 0), (2, 2, 2))
    box = BoxObstacle((0.5, 0.5, 0.5), (1.0, 1.0, 1.0))
    far = SphereObstacle((10.0, 10.0, 10.0), 1.0)
    g = build_occupancy(MapSpec(b, 0.5, (box, far)), 0.0)
    # Voxel 1 is the box itself; voxels 0 and 2 share a face with it (touching).
    assert g.occupied[:3, :3, :3].all() and not g.occupied[3:, :, :].any()
    assert g.occupied.sum() == 27


def test_bad_arguments() -> None:
    m = MapSpec(Bounds((0, 0, 0), (1, 1, 1)), 0.1)
    for r in (-0.1, float("nan"), float("inf")):
        with pytest.raises(OccupancyError, match="radius_m"):
            build_occupancy(m, r)
    with pytest.raises(OccupancyError, match="coarser"):
        build_occupancy(MapSpec(Bounds((0, 0, 0), (1000, 1000, 1000)), 0.01), 0.1)
    assert issubclass(OccupancyError, PlanningError)


@pytest.mark.parametrize("radius", [0.0, 0.3])
def test_many_cylinders_at_once_equal_the_per_obstacle_marking(radius: float) -> None:
    """The compiled all-cylinders pass marks exactly the voxels the per-primitive numpy pass
    marks, for trees inside, straddling and outside the grid."""
    rng = np.random.default_rng(7)
    b = Bounds((0.0, 0.0, 0.0), (12.0, 10.0, 4.0))
    trees = tuple(CylinderObstacle((float(x), float(y)), float(r), float(z0), float(z0 + h))
                  for x, y, r, z0, h in zip(rng.uniform(-1, 13, 40), rng.uniform(-1, 11, 40),
                                            rng.uniform(0.1, 0.8, 40), rng.uniform(-1, 3, 40),
                                            rng.uniform(0.2, 4, 40), strict=True))
    spec = MapSpec(b, 0.2, trees)
    got = build_occupancy(spec, radius).occupied
    ctx = occupancy._Grid(np.zeros(3), 0.2, grid_shape(spec), radius)
    ref = build_occupancy(MapSpec(b, 0.2), radius).occupied.copy()
    for ob in trees:
        occupancy._mark_obstacle(ctx, ref, ob)
    assert got.any() and np.array_equal(got, ref)
