"""The bottleneck delay bound (planning_core.bounds): its parts on hand-checked cases, and the
bound against the plans the planner makes."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from planning_core.bounds import (
    bottleneck_delay_bound,
    find_bottleneck,
    max_points_apart,
    schedule_lower_bound,
)
from planning_core.mission import parse_mission
from planning_core.pipeline import plan_mission
from planning_core.scenarios import load_scenario


def test_schedule_bound_is_first_come_first_served_through_one_lane():
    # one at a time, 1 s each, all released at 0: done at 1, 2, 3 (exact for K = 1)
    assert schedule_lower_bound(np.zeros(3), 1, 1.0, 1.0).tolist() == [1.0, 2.0, 3.0]
    # released far apart: each only needs its own traverse
    assert schedule_lower_bound(np.array([0.0, 10.0]), 1, 1.0, 1.0).tolist() == [1.0, 11.0]
    # two at a time: the third waits for half a presence of work per place
    np.testing.assert_allclose(schedule_lower_bound(np.zeros(3), 2, 1.0, 1.0), [1.0, 1.0, 1.5])


def test_schedule_bound_never_exceeds_a_brute_force_optimum():
    """K = 1, presence = traverse = p: the bound equals the best order's completions."""
    rng = np.random.default_rng(3)
    for _ in range(20):
        r = rng.uniform(0.0, 3.0, 5)
        best = np.inf
        for order in itertools.permutations(range(5)):
            t, total = -np.inf, 0.0
            for k in order:
                t = max(t, r[k]) + 1.0
                total += t
            best = min(best, total)
        assert np.sum(schedule_lower_bound(r, 1, 1.0, 1.0)) == pytest.approx(best)


def test_points_apart_in_a_square():
    assert max_points_apart(1.4, 1.4, 0.8) == 6  # spread of 6 points: 0.6009 · 1.4 / 0.8 ≥ 1
    assert max_points_apart(1.0, 1.0, 1.0) == 4
    assert max_points_apart(1.0, 1.0, 1.01) == 3
    assert max_points_apart(0.0, 0.0, 0.5) == 1
    # a rectangle: Oler's inequality, never fewer than a grid that fits
    assert max_points_apart(3.0, 1.0, 1.0) >= 8


def test_wall_gap_has_one_bottleneck_and_swap_none():
    neck = find_bottleneck(parse_mission(load_scenario("wall_gap", vehicles=4)))
    assert neck is not None and neck.axis == 1
    assert (neck.lo_m, neck.hi_m) == (14.5, 15.5)
    assert np.subtract(neck.open_hi_m, neck.open_lo_m).tolist() == [2.0, 2.0]
    assert find_bottleneck(parse_mission(load_scenario("swap", vehicles=4))) is None


def _narrow_gap(vehicles: int, gap_m: float) -> dict:
    """wall_gap with a gap that lets only one vehicle through at a time (K = 1 per layer)."""
    doc = load_scenario("wall_gap", vehicles=vehicles)
    width = doc["map"]["bounds"]["max"][0]
    cx, half = width / 2, gap_m / 2
    lo, hi = 14.5, 15.5
    top = doc["map"]["bounds"]["max"][2]
    doc["map"]["obstacles"] = [
        {"type": "box", "min": [0, lo, 0], "max": [cx - half, hi, top]},
        {"type": "box", "min": [cx + half, lo, 0], "max": [width, hi, top]},
        {"type": "box", "min": [cx - half, lo, 0], "max": [cx + half, hi, 2.5 - half]},
        {"type": "box", "min": [cx - half, lo, 2.5 + half], "max": [cx + half, hi, top]},
    ]
    return doc


@pytest.mark.parametrize("doc", [load_scenario("wall_gap", vehicles=8),
                                 _narrow_gap(8, 1.1)], ids=["wall_gap_8", "one_lane_gap_8"])
def test_bound_holds_for_the_plans_the_planner_makes(doc):
    mission = parse_mission(doc)
    plan = plan_mission(mission)
    rep = plan.deconfliction
    assert rep.conflict_free
    bound = rep.delay_bound
    assert bound is not None and bound.crossing == len(mission.vehicles)
    achieved = sum(v.trajectory.end_time_s - b.trajectory.end_time_s
                   for v, b in zip(plan.vehicles, plan.initial_vehicles, strict=True))
    assert rep.total_added_delay_s == pytest.approx(achieved)
    assert 0.0 <= bound.delay_s <= achieved + 1e-9


def test_one_lane_gap_gives_a_positive_bound():
    """A 1.1 m gap leaves 0.5 m for the centres of 0.3 m vehicles kept 0.8 m apart: one at a
    time, so vehicles arriving together must wait."""
    mission = parse_mission(_narrow_gap(8, 1.1))
    from planning_core.pipeline import plan_vehicle

    free = [plan_vehicle(mission.map, v, mission.planner).trajectory for v in mission.vehicles]
    bound = bottleneck_delay_bound(mission, free)
    assert bound is not None and bound.lanes == 1
    assert bound.delay_s > 0.5


def test_bound_is_tight_without_a_wait():
    """One vehicle through the gap: no one to wait for, the bound and the delay are 0."""
    mission = parse_mission(load_scenario("wall_gap", vehicles=1))
    from planning_core.pipeline import plan_vehicle

    free = [plan_vehicle(mission.map, v, mission.planner).trajectory for v in mission.vehicles]
    bound = bottleneck_delay_bound(mission, free)
    assert bound is not None and bound.delay_s == 0.0 and bound.lane_model_delay_s == 0.0


def test_lane_schedule_spaces_each_lane_by_its_headway():
    from planning_core.bounds import lane_schedule

    np.testing.assert_allclose(lane_schedule(np.zeros(5), 2, 1.0), [0, 0, 1, 1, 2])
    np.testing.assert_allclose(lane_schedule(np.array([0.0, 5.0]), 1, 1.0), [0, 5])


def test_two_openings_are_no_bottleneck():
    doc = load_scenario("wall_gap", vehicles=4)
    doc["map"]["obstacles"][0]["max"][0] -= 3.0  # a second opening at the left of the wall
    assert find_bottleneck(parse_mission(doc)) is None


def test_the_plan_document_carries_the_bound_and_the_delay():
    import json

    from planning_core.document import plan_document

    plan = plan_mission(parse_mission(load_scenario("wall_gap", vehicles=4)))
    doc = json.loads(json.dumps(plan_document(plan), allow_nan=False))["deconfliction"]
    assert doc["delay_lower_bound"]["crossing_vehicles"] == 4
    assert doc["delay_lower_bound"]["wall"]["axis"] == "y"
    assert 0.0 <= doc["delay_lower_bound"]["delay_s"] <= doc["total_added_delay_s"] + 1e-9
    swap = plan_mission(parse_mission(load_scenario("swap", vehicles=4)))
    assert plan_document(swap)["deconfliction"]["delay_lower_bound"] is None


def test_one_lane_entries_by_brute_force():
    """The entry programme equals the best of every order (FIFO or not) on small cases."""
    from planning_core.bounds import one_lane_entry_bound

    rng = np.random.default_rng(3)
    for _ in range(30):
        n = int(rng.integers(1, 6))
        rel = np.round(rng.uniform(0, 2, n), 2)
        fwd = rng.uniform(size=n) < 0.5
        best = np.inf
        for order in itertools.permutations(range(n)):
            t, last, total = -np.inf, None, 0.0
            for k in order:
                gap = 0.2 if last in (None, fwd[k]) else 0.5
                t = max(rel[k], t + gap)
                total += t
                last = fwd[k]
            best = min(best, total)
        assert one_lane_entry_bound(rel, fwd, 0.2, 0.5) == pytest.approx(best)


def test_opposite_directions_through_one_lane_raise_the_bound(monkeypatch):
    """In the 1.1 m gap (centres in a 0.5 m square, diagonal 0.71 m < D = 0.8 m) the two
    directions traverse one at a time: the bound grows beyond the packing one (8 vehicles:
    1.45 s -> 5.37 s), and the planner's plans still respect it (the test above)."""
    import planning_core.bounds as b
    from planning_core.pipeline import plan_vehicle

    mission = parse_mission(_narrow_gap(8, 1.1))
    free = [plan_vehicle(mission.map, v, mission.planner).trajectory for v in mission.vehicles]
    with_directions = bottleneck_delay_bound(mission, free)
    monkeypatch.setattr(b, "one_lane_entry_bound", lambda *args: -np.inf)
    packing_only = bottleneck_delay_bound(mission, free)
    assert with_directions is not None and packing_only is not None
    assert with_directions.delay_s > packing_only.delay_s + 2.0
    assert b.one_lane_entry_bound.__name__ == "<lambda>"
    monkeypatch.undo()
    assert b.one_lane_entry_bound(np.zeros(2), np.array([True, False]), 0.2, 0.5) == 0.5
    assert b.one_lane_entry_bound(np.zeros(2), np.array([True, True]), 0.2, 0.5) == 0.2
