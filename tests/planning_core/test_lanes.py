"""Lanes through a narrow passage (planning_core.lanes): found from the routes, opposite
directions kept D apart inside it, and the fleets without one left alone."""

from __future__ import annotations

import numpy as np
import pytest

from planning_core.lanes import find_passages
from planning_core.mission import parse_mission
from planning_core.occupancy import build_occupancy
from planning_core.pipeline import plan_mission
from planning_core.scenarios import load_scenario


def _passages(doc):
    mission = parse_mission(doc)
    plan = plan_mission(mission)
    grids = {r: build_occupancy(mission.map, r) for r in {v.radius_m for v in mission.vehicles}}
    return mission, plan, grids, find_passages(plan.initial_vehicles, grids,
                                               mission.planner.safety_margin_m)


@pytest.fixture(scope="module")
def wall_gap_8():
    return _passages(load_scenario("wall_gap", vehicles=8))


def test_the_wall_gap_is_found_from_the_routes(wall_gap_8):
    mission, _, grids, passages = wall_gap_8
    assert len(passages) == 1
    p = passages[0]
    assert p.axis == 1 and p.vehicles == tuple(range(8))
    # even vehicles fly +y, odd ones −y (the scenario's sides)
    assert p.directions == tuple(1 if k % 2 == 0 else -1 for k in range(8))
    grid = grids[0.3]
    y = grid.origin_m[1] + (np.array(p.slices) + 0.5) * grid.resolution_m
    assert y.min() > 14.5 - 0.3 - grid.resolution_m and y.max() < 15.5 + 0.3 + grid.resolution_m
    assert p.distance_m == pytest.approx(2 * 0.3 + mission.planner.safety_margin_m)


def test_the_two_lanes_are_a_pair_distance_apart(wall_gap_8):
    """Every voxel one direction keeps is ≥ D from every voxel the other keeps (across the
    split axis), and each keeps at least one."""
    from planning_core.lanes import _lateral, _side_mask

    _, _, grids, (p,) = wall_gap_8
    grid = grids[0.3]
    ax = _lateral(p.axis)[p.split]
    spans = []
    for d in (1, -1):
        _, kept = _side_mask(p, grid, d)
        assert kept.any()
        u = p.lo[p.split] + np.flatnonzero(kept.any(axis=1 - p.split))
        spans.append((grid.origin_m[ax] + u.min() * grid.resolution_m,
                      grid.origin_m[ax] + (u.max() + 1) * grid.resolution_m))
    (lo_a, hi_a), (lo_b, hi_b) = sorted(spans)
    assert lo_b - hi_a >= p.distance_m - 1e-9


def test_the_fleet_flies_its_lanes_certified_and_with_less_delay(wall_gap_8):
    """Inside the passage every vehicle's centre stays in its direction's half (sampled); the
    fleet is conflict-free and certified; the total delay is a few seconds (31 s when both
    directions took the same corner of the gap)."""
    from planning_core.lanes import _lateral

    mission, plan, grids, (p,) = wall_gap_8
    assert plan.deconfliction.conflict_free and plan.feasible
    grid = grids[0.3]
    ax = _lateral(p.axis)[p.split]
    y_lo = grid.origin_m[1] + min(p.slices) * grid.resolution_m
    y_hi = grid.origin_m[1] + (max(p.slices) + 1) * grid.resolution_m
    for k, d in zip(p.vehicles, p.directions, strict=True):
        tr = plan.vehicles[k].trajectory
        x = tr.evaluate(np.arange(tr.t0_s, tr.end_time_s, 0.005))
        inside = x[(x[:, 1] >= y_lo) & (x[:, 1] <= y_hi)]
        assert inside.size
        if d == p.low_direction:
            assert inside[:, ax].max() <= p.c_m - p.distance_m / 2 + 1e-6
        else:
            assert inside[:, ax].min() >= p.c_m + p.distance_m / 2 - 1e-6
    assert plan.deconfliction.total_added_delay_s < 10.0


def test_lanes_are_deterministic(wall_gap_8):
    _, plan, _, _ = wall_gap_8
    again = plan_mission(parse_mission(load_scenario("wall_gap", vehicles=8)))
    for a, b in zip(plan.vehicles, again.vehicles, strict=True):
        assert a.trajectory.t0_s == b.trajectory.t0_s
        np.testing.assert_array_equal(a.trajectory.coefficients, b.trajectory.coefficients)


@pytest.mark.parametrize("name,n", [("crossing", 8), ("swap", 4), ("narrow_passage", None)])
def test_no_passage_in_open_space_or_a_wide_one(name, n):
    doc = load_scenario(name) if n is None else load_scenario(name, vehicles=n)
    _, plan, _, passages = _passages(doc)
    assert passages == []
    assert plan.deconfliction.conflict_free and plan.feasible
