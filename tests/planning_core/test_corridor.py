"""Corridor properties: free boxes, overlapping interiors, the path inside; robust cases."""

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from planning_core.astar import astar, prune_path, voxel_walk
from planning_core.corridor import build_corridor, initial_pieces, summed_volume
from planning_core.errors import NoPathError
from planning_core.mission import parse_mission
from planning_core.occupancy import VoxelGrid, build_occupancy


def _check_corridor(grid: VoxelGrid, corridor, walk, start, goal):
    occ = grid.occupied
    for lo, hi in zip(corridor.lo_idx, corridor.hi_idx, strict=True):
        assert np.all(lo <= hi)
        assert not occ[lo[0]:hi[0] + 1, lo[1]:hi[1] + 1, lo[2]:hi[2] + 1].any()
    for k in range(corridor.num_polytopes - 1):
        lo, hi = corridor.overlap_m(k)
        assert np.all(hi - lo >= grid.resolution_m - 1e-9), "overlap must hold a whole voxel"
    polys = corridor.polytopes
    assert polys[0].contains(start)[0]
    assert polys[-1].contains(goal)[0]
    centres = grid.centers(walk)
    inside_any = np.zeros(len(centres), bool)
    for p in polys:
        inside_any |= p.contains(centres)
    assert inside_any.all()
    # the initial piecewise-linear guess lies in its boxes
    points, sigma = initial_pieces(corridor, start, goal)
    for i, s in enumerate(sigma):
        seg = points[i] + np.linspace(0, 1, 50)[:, None] * (points[i + 1] - points[i])
        assert polys[s].contains(seg, tol=1e-9).all()
    # no NaN, finite vertices inside the map
    for p in polys:
        v = p.vertices()
        assert np.all(np.isfinite(v))
        assert np.all(v >= grid.origin_m - 1e-9)


def _plan_corridor(doc, **kwargs):
    mission = parse_mission(doc)
    veh = mission.vehicles[0]
    grid = build_occupancy(mission.map, veh.radius_m)
    start, goal = np.array(veh.start_m), np.array(veh.goal_m)
    path = astar(grid, start, goal)
    pruned = prune_path(grid, path, start, goal)
    walk = voxel_walk(grid, pruned)
    corridor = build_corridor(grid, walk, **kwargs)
    _check_corridor(grid, corridor, walk, start, goal)
    return grid, corridor


def _doc(bounds_max, obstacles, start, goal, radius=0.3, res=0.2):
    return {"schema": "corridor-gcs/mission/v1",
            "map": {"bounds": {"min": [0, 0, 0], "max": bounds_max}, "resolution_m": res,
                    "obstacles": obstacles},
            "vehicles": [{"id": "a", "start": start, "goal": goal, "radius_m": radius,
                          "v_max": 2.0, "a_max": 2.0}]}


def test_empty_map_is_one_box_within_the_shrunk_bounds():
    grid, corridor = _plan_corridor(_doc([7, 6, 4], [], [1, 1, 1], [6, 5, 3]), max_box_size_m=20)
    assert corridor.num_polytopes == 1
    np.testing.assert_allclose(corridor.lo_m[0], [0.4, 0.4, 0.4], atol=1e-9)
    np.testing.assert_allclose(corridor.hi_m[0], [6.6, 5.6, 3.6], atol=1e-9)


def test_path_at_the_bounding_planes():
    # start and goal as close to the floor and walls as the radius allows
    grid, corridor = _plan_corridor(_doc([12, 6, 3], [{"type": "box", "min": [5, 0, 0],
                                                        "max": [7, 4, 3]}],
                                         [0.5, 0.5, 0.5], [11.5, 0.5, 0.5]))
    assert corridor.num_polytopes >= 2
    assert np.all(corridor.lo_m >= 0.3 - 1e-9)
    assert np.all(corridor.hi_m <= np.array([12, 6, 3]) - 0.3 + 1e-9)


def test_path_hugging_a_wall():
    obstacles = [{"type": "box", "min": [0, 2.0, 0], "max": [20, 3, 3]}]
    grid, corridor = _plan_corridor(_doc([20, 3, 3], obstacles, [1, 1.5, 1.5], [19, 1.5, 1.5]))
    assert np.all(corridor.hi_m[:, 1] <= 2.0 - 0.3 + 1e-9)


def test_one_voxel_wide_gap():
    # a wall at x in [5, 6] with a hole whose free-voxel width is exactly one voxel
    r = 0.3
    hole_lo, hole_hi = 2.0 - r, 2.2 + r  # free voxels need the whole cube >= r away
    obstacles = [
        {"type": "box", "min": [5, 0, 0], "max": [6, hole_lo, 3]},
        {"type": "box", "min": [5, hole_hi, 0], "max": [6, 4, 3]},
    ]
    grid, corridor = _plan_corridor(_doc([10, 4, 3], obstacles, [1, 2, 1.5], [9, 2, 1.5]))
    gap = [k for k in range(corridor.num_polytopes)
           if corridor.lo_m[k, 0] < 6 and corridor.hi_m[k, 0] > 5]
    assert gap
    for k in gap:
        assert corridor.hi_m[k, 1] - corridor.lo_m[k, 1] == pytest.approx(0.2, abs=1e-9)


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 10_000))
def test_random_forests_give_valid_corridors(seed):
    """Random forests that keep start and goal clear: the corridor is valid (checked inside
    `_plan_corridor`); only a forest that truly walls the way off may end in NoPathError, and
    such forests are rejected as examples (hypothesis fails the test if that is frequent)."""
    rng = np.random.default_rng(seed)
    start, goal = np.array([0.6, 0.6]), np.array([19.4, 11.4])
    obstacles = []
    while len(obstacles) < 12:
        c = rng.uniform([2, 1], [18, 11])
        radius = float(rng.uniform(0.2, 0.8))
        if min(np.linalg.norm(c - start), np.linalg.norm(c - goal)) < radius + 0.6:
            continue  # never on the start or the goal
        obstacles.append({"type": "cylinder", "center": c.tolist(), "radius": radius,
                          "z_min": 0, "z_max": 3})
    doc = _doc([20, 12, 3], obstacles, [*start, 1.5], [*goal, 1.5])
    try:
        _plan_corridor(doc)
    except NoPathError:
        assume(False)


@settings(max_examples=40, deadline=None)
@given(st.tuples(st.integers(1, 9), st.integers(1, 9), st.integers(1, 9)),
       st.floats(0.0, 1.0), st.integers(0, 2**31 - 1))
def test_summed_volume_counts_every_box(shape, density, seed):
    occ = np.random.default_rng(seed).uniform(size=shape) < density
    S = summed_volume(occ)
    ref = np.zeros(tuple(n + 1 for n in shape), dtype=np.int64)
    ref[1:, 1:, 1:] = occ.astype(np.int64).cumsum(0).cumsum(1).cumsum(2)
    assert S.dtype == np.int32 and np.array_equal(S, ref)
