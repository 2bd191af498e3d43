"""A*: optimality against Dijkstra, no corner cutting, no path; exact line of sight."""

import numpy as np
import pytest
from scipy.sparse import lil_matrix
from scipy.sparse.csgraph import dijkstra

from planning_core.astar import astar, prune_path, segment_is_free, voxel_walk
from planning_core.errors import NoPathError
from planning_core.occupancy import VoxelGrid


def _grid(occ: np.ndarray, res: float = 1.0) -> VoxelGrid:
    return VoxelGrid(origin_m=np.zeros(3), resolution_m=res, occupied=occ)


def _cost(path: np.ndarray) -> float:
    return float(np.sum(np.linalg.norm(np.diff(path, axis=0), axis=1)))


def _dijkstra_cost(occ, s, t):
    nx, ny, nz = occ.shape
    n = occ.size
    G = lil_matrix((n, n))
    idx = lambda x, y, z: (x * ny + y) * nz + z  # noqa: E731
    for x, y, z in np.argwhere(~occ):
        for dx in (-1, 0, 1):
            for dy in (-1, 0, 1):
                for dz in (-1, 0, 1):
                    if not (dx or dy or dz):
                        continue
                    v = (x + dx, y + dy, z + dz)
                    if min(v) < 0 or v[0] >= nx or v[1] >= ny or v[2] >= nz:
                        continue
                    block = occ[min(x, v[0]):max(x, v[0]) + 1, min(y, v[1]):max(y, v[1]) + 1,
                                min(z, v[2]):max(z, v[2]) + 1]
                    if block.any():
                        continue
                    G[idx(x, y, z), idx(*v)] = np.sqrt(dx * dx + dy * dy + dz * dz)
    d = dijkstra(G.tocsr(), indices=idx(*s))
    return d[idx(*t)]


@pytest.mark.parametrize("seed", range(6))
def test_astar_cost_equals_dijkstra(seed):
    rng = np.random.default_rng(seed)
    occ = rng.random((9, 8, 4)) < 0.25
    s, t = (0, 0, 0), (8, 7, 3)
    occ[s] = occ[t] = False
    best = _dijkstra_cost(occ, s, t)
    grid = _grid(occ)
    if not np.isfinite(best):
        with pytest.raises(NoPathError):
            astar(grid, np.array(s) + 0.5, np.array(t) + 0.5)
        return
    path = astar(grid, np.array(s) + 0.5, np.array(t) + 0.5)
    assert _cost(path) == pytest.approx(best, rel=1e-9)
    # never cuts a corner: the box spanned by consecutive voxels is free
    for a, b in zip(path[:-1], path[1:], strict=True):
        lo, hi = np.minimum(a, b), np.maximum(a, b)
        assert not occ[lo[0]:hi[0] + 1, lo[1]:hi[1] + 1, lo[2]:hi[2] + 1].any()


@pytest.mark.parametrize("seed", range(3))
def test_astar_cost_equals_dijkstra_with_interior_voxels(seed):
    """A grid with many voxels away from its faces (the search's fast path without bounds
    tests) and obstacles in the way: still Dijkstra's cost, a connected path, no corner cut."""
    rng = np.random.default_rng(100 + seed)
    occ = rng.random((16, 14, 6)) < 0.3
    s, t = (1, 2, 1), (14, 12, 4)
    occ[s] = occ[t] = False
    best = _dijkstra_cost(occ, s, t)
    if not np.isfinite(best):
        pytest.skip("this seed's grid has no path")
    path = astar(_grid(occ), np.array(s) + 0.5, np.array(t) + 0.5)
    assert tuple(path[0]) == s and tuple(path[-1]) == t
    assert np.all(np.abs(np.diff(path, axis=0)).max(axis=1) == 1)
    assert _cost(path) == pytest.approx(best, rel=1e-9)
    for a, b in zip(path[:-1], path[1:], strict=True):
        lo, hi = np.minimum(a, b), np.maximum(a, b)
        assert not occ[lo[0]:hi[0] + 1, lo[1]:hi[1] + 1, lo[2]:hi[2] + 1].any()


def test_empty_grid_path_is_octile_shortest():
    occ = np.zeros((20, 10, 5), bool)
    path = astar(_grid(occ), np.array([0.5, 0.5, 0.5]), np.array([19.5, 9.5, 4.5]))
    assert _cost(path) == pytest.approx(4 * np.sqrt(3) + 5 * np.sqrt(2) + 10, rel=1e-12)


def test_wall_without_gap_raises_and_one_voxel_gap_is_found():
    occ = np.zeros((10, 10, 3), bool)
    occ[5, :, :] = True
    grid = _grid(occ)
    with pytest.raises(NoPathError, match="no collision-free path"):
        astar(grid, np.array([1.5, 1.5, 1.5]), np.array([8.5, 8.5, 1.5]))
    occ[5, 7, 1] = False  # one-voxel hole
    path = astar(_grid(occ), np.array([1.5, 1.5, 1.5]), np.array([8.5, 8.5, 1.5]))
    assert any((p == [5, 7, 1]).all() for p in path)


def test_occupied_start_is_a_clear_error():
    occ = np.zeros((5, 5, 5), bool)
    occ[0, 0, 0] = True
    with pytest.raises(NoPathError, match="start voxel"):
        astar(_grid(occ), np.array([0.5, 0.5, 0.5]), np.array([4.5, 4.5, 4.5]))


@pytest.mark.parametrize("seed", range(20))
def test_line_of_sight_agrees_with_dense_sampling(seed):
    rng = np.random.default_rng(seed)
    occ = rng.random((12, 12, 4)) < 0.08
    grid = _grid(occ)
    a = rng.uniform(0, [12, 12, 4])
    b = rng.uniform(0, [12, 12, 4])
    s = np.linspace(0, 1, 20001)[:, None]
    pts = a + s * (b - a)
    idx = np.clip(np.floor(pts).astype(int), 0, [11, 11, 3])
    sampled_free = not occ[idx[:, 0], idx[:, 1], idx[:, 2]].any()
    if segment_is_free(grid, a, b):
        assert sampled_free  # exact check is never more permissive than sampling
    elif sampled_free:
        # disagreement only allowed when the segment grazes an occupied cube's boundary
        dist = min(np.min(np.abs(pts - np.round(pts)), axis=1))
        assert dist < 1e-2


def test_segment_through_an_edge_touches_both_neighbours():
    occ = np.zeros((4, 4, 1), bool)
    occ[1, 0, 0] = True  # the diagonal from (0,0) to (2,2) passes exactly through a corner of it
    assert not segment_is_free(_grid(occ), np.array([0.0, 0.0, 0.5]), np.array([2.0, 2.0, 0.5]))


def test_pruned_path_stays_in_free_space_and_walk_is_connected():
    rng = np.random.default_rng(4)
    occ = rng.random((30, 30, 3)) < 0.15
    occ[0, 0, 1] = occ[29, 29, 1] = False
    grid = _grid(occ)
    try:
        path = astar(grid, np.array([0.5, 0.5, 1.5]), np.array([29.5, 29.5, 1.5]))
    except NoPathError:
        pytest.skip("random map has no path")
    pruned = prune_path(grid, path, np.array([0.5, 0.5, 1.5]), np.array([29.5, 29.5, 1.5]))
    assert len(pruned) < len(path)
    for a, b in zip(pruned[:-1], pruned[1:], strict=True):
        assert segment_is_free(grid, a, b)
    walk = voxel_walk(grid, pruned)
    assert not occ[walk[:, 0], walk[:, 1], walk[:, 2]].any()
    steps = np.abs(np.diff(walk, axis=0))
    assert steps.max() <= 1


def test_a_search_that_outgrows_the_heap_is_still_optimal():
    """The window map's search holds ~18 000 open entries (the heap starts at 4096 and grows
    between calls of the search kernel): forward and backward searches find the same cost, a
    connected path without corner cuts."""
    from planning_core.mission import parse_mission
    from planning_core.occupancy import build_occupancy
    from planning_core.scenarios import load_scenario

    m = parse_mission(load_scenario("window"))
    v = m.vehicles[0]
    grid = build_occupancy(m.map, v.radius_m)
    fwd = astar(grid, np.asarray(v.start_m), np.asarray(v.goal_m))
    bwd = astar(grid, np.asarray(v.goal_m), np.asarray(v.start_m))
    assert _cost(fwd) == pytest.approx(_cost(bwd), rel=1e-12)
    assert _cost(fwd) > 1.3 * np.linalg.norm(fwd[-1] - fwd[0])  # the wall forces a detour
    assert np.all(np.abs(np.diff(fwd, axis=0)).max(axis=1) == 1)
    occ = grid.occupied
    for a, b in zip(fwd[:-1], fwd[1:], strict=True):
        lo, hi = np.minimum(a, b), np.maximum(a, b)
        assert not occ[lo[0]:hi[0] + 1, lo[1]:hi[1] + 1, lo[2]:hi[2] + 1].any()
