"""Deconfliction in space and time (the default rule): swap and crossing fleets, the parts
(segment distance, space-time search, separating planes, swept boxes), and the refusal of
starts or goals closer than r_i + r_j + safety_margin_m."""

from __future__ import annotations

import numpy as np
import pytest

from planning_core.certify import min_separation
from planning_core.mission import MissionError, parse_mission
from planning_core.pipeline import plan_mission
from planning_core.scenarios import load_scenario
from planning_core.timing import stop_and_go
from planning_core.trajectory import PiecewisePolynomial


def _dense_min_distance(a, b, dt=0.01):
    t = np.arange(min(a.t0_s, b.t0_s), max(a.end_time_s, b.end_time_s) + dt, dt)
    return float(np.min(np.linalg.norm(a.evaluate(t) - b.evaluate(t), axis=1)))


def _assert_separated_and_certified(mission, plan):
    rep = plan.deconfliction
    assert rep.conflict_free and not rep.conflicts
    assert plan.feasible  # every trajectory certified: corridor, speed, acceleration
    margin = mission.planner.safety_margin_m
    for i, a in enumerate(plan.vehicles):
        assert a.certificate.feasible
        for b in plan.vehicles[i + 1:]:
            required = a.vehicle.radius_m + b.vehicle.radius_m + margin
            d, _ = min_separation(a.trajectory, b.trajectory)
            assert d >= required, (a.vehicle.id, b.vehicle.id, d, required)
            assert _dense_min_distance(a.trajectory, b.trajectory) >= d - 1e-9
        np.testing.assert_allclose(a.trajectory.start_m, a.vehicle.start_m, atol=1e-6)
        np.testing.assert_allclose(a.trajectory.end_m, a.vehicle.goal_m, atol=1e-6)


@pytest.mark.parametrize(("name", "n"), [("swap", 4), ("swap", 8), ("crossing", 4),
                                         ("crossing", 8)])
def test_swap_and_crossing_are_separated_exactly_with_the_defaults(name, n):
    mission = parse_mission(load_scenario(name, vehicles=n))
    assert mission.planner.delay_rule == "spacetime"
    plan = plan_mission(mission)
    assert plan.deconfliction.initial_conflicts  # the straight plans collide
    _assert_separated_and_certified(mission, plan)


def test_swap_needs_routes_not_delays():
    """Goals on each other's line: no delay helps, so the fleet leaves the line."""
    mission = parse_mission(load_scenario("swap", vehicles=4))
    plan = plan_mission(mission)
    resolutions = [r.resolution for r in plan.deconfliction.rounds]
    assert "route" in resolutions
    routed = [v for v in plan.vehicles if any("re-routed" in r for r in v.repairs)]
    assert routed
    for v in routed:  # a route leaves the straight line between start and goal
        p = v.trajectory.evaluate(np.linspace(v.trajectory.t0_s, v.trajectory.end_time_s, 200))
        off_line = np.hypot(p[:, 1] - v.vehicle.start_m[1], p[:, 2] - v.vehicle.start_m[2])
        assert off_line.max() > 0.3
        assert v.corridor.num_polytopes == len(v.trajectory.durations_s)


def test_the_same_mission_gives_the_same_plan():
    from planning_core.document import plan_document

    mission = parse_mission(load_scenario("swap", vehicles=4))

    def strip(doc):
        for v in doc["vehicles"]:
            v.pop("stage_times_s")
            v["metrics"].pop("runtime_s")
        doc.pop("runtime_s")
        doc["deconfliction"].pop("runtime_s")
        return doc

    assert strip(plan_document(plan_mission(mission))) == strip(plan_document(
        plan_mission(mission)))


def test_narrow_passage_and_wall_gap_with_the_defaults():
    for doc in (load_scenario("narrow_passage"), load_scenario("wall_gap", vehicles=8)):
        mission = parse_mission(doc)
        plan = plan_mission(mission)
        _assert_separated_and_certified(mission, plan)


def test_unresolvable_pair_is_named_with_the_spot():
    """One vehicle hovers for good on the only way of another through a wall gap."""
    doc = load_scenario("wall_gap", vehicles=2)
    gap_x = doc["map"]["bounds"]["max"][0] / 2
    doc["vehicles"][1]["start"] = [gap_x, 15.0, 2.5]  # inside the gap ...
    doc["vehicles"][1]["goal"] = [gap_x, 15.0, 2.5]  # ... and staying there,
    doc["vehicles"][1]["radius_m"] = 0.7  # too big to be passed in the 2 m gap
    mission = parse_mission(doc)
    plan = plan_mission(mission)
    rep = plan.deconfliction
    assert not rep.conflict_free and rep.conflicts
    rows = [r for r in rep.rounds if r.resolution == "none"]
    assert rows and set(rows[0].pair) == {"uav_0", "uav_1"}
    assert len(rows[0].spot_m) == 3 and "uav_0" in rows[0].reason


# ---------------------------------------------------------------- mission validation


def _two_vehicle_doc(start_b, goal_b, radius_b=0.3, margin=0.2):
    doc = load_scenario("crossing", vehicles=2)
    doc["planner"]["safety_margin_m"] = margin
    doc["vehicles"][1].update({"start": start_b, "goal": goal_b, "radius_m": radius_b})
    return doc


def test_starts_closer_than_required_are_refused_naming_both():
    doc = load_scenario("crossing", vehicles=2)
    a = doc["vehicles"][0]["start"]
    doc = _two_vehicle_doc([a[0], a[1] + 0.79, a[2]], doc["vehicles"][1]["goal"])
    with pytest.raises(MissionError) as err:
        parse_mission(doc)
    assert err.value.field == "vehicles[1].start"
    assert "uav_0" in str(err.value) and "uav_1" in str(err.value)
    assert "0.800 m" in str(err.value)


def test_same_start_and_close_goals_are_refused():
    doc = load_scenario("crossing", vehicles=2)
    a = doc["vehicles"][0]
    same = _two_vehicle_doc(list(a["start"]), doc["vehicles"][1]["goal"])
    with pytest.raises(MissionError, match=r"vehicles\[1\]\.start: 0\.000 m"):
        parse_mission(same)
    g = a["goal"]
    close = _two_vehicle_doc(doc["vehicles"][1]["start"], [g[0], g[1], g[2] + 0.85],
                             radius_b=0.4)  # 0.3 + 0.4 + 0.2 = 0.9 m needed
    with pytest.raises(MissionError) as err:
        parse_mission(close)
    assert err.value.field == "vehicles[1].goal" and "0.900 m" in str(err.value)


def test_starts_exactly_far_enough_are_accepted():
    doc = load_scenario("crossing", vehicles=2)
    a = doc["vehicles"][0]["start"]
    ok = _two_vehicle_doc([a[0], a[1], a[2] + 0.8], doc["vehicles"][1]["goal"])
    parse_mission(ok)
    # a goal on another vehicle's start is fine: that vehicle may leave first
    swap = _two_vehicle_doc(doc["vehicles"][0]["goal"], a)
    parse_mission(swap)


# ---------------------------------------------------------------- the parts


def test_segment_distance_matches_dense_sampling():
    from planning_core.spacetime import segment_distance

    rng = np.random.default_rng(3)
    s = np.linspace(0, 1, 401)
    for _ in range(200):
        p0, p1, q0, q1 = rng.normal(size=(4, 3))
        if rng.uniform() < 0.2:
            p1 = p0.copy()  # a point
        d = segment_distance(p0, p1, q0, q1)
        P = p0 + s[:, None] * (p1 - p0)
        Q = q0 + s[:, None] * (q1 - q0)
        dense = np.min(np.linalg.norm(P[:, None] - Q[None], axis=2))
        assert d <= dense + 1e-12
        assert d >= dense - 0.01


def test_separating_plane_keeps_the_required_distance():
    from planning_core.separation import separating_plane

    rng = np.random.default_rng(5)
    found = 0
    for _ in range(200):
        a, b = rng.normal(size=(2, 3))
        ctrl = rng.normal(size=(6, 3)) * 0.3 + rng.normal(size=3) * 3
        plane = separating_plane(a, b, ctrl, 0.5)
        if plane is None:
            continue
        found += 1
        n, beta = plane
        assert np.isclose(np.linalg.norm(n), 1.0)
        assert max(a @ n, b @ n) <= beta
        assert np.all(ctrl @ n >= beta + 0.5 - 1e-12)
    assert found > 50


def test_window_control_points_hold_the_curve_and_its_waits():
    from planning_core.separation import SweptBoxes, window_control_points

    traj = stop_and_go(np.array([[0, 0, 1], [3, 1, 1], [3, 4, 2.0]]), 2.0, 2.0, t0_s=1.0)
    for t_a, t_b in ((0.0, 0.5), (0.5, 2.0), (1.3, 3.1), (2.0, traj.end_time_s + 3)):
        ctrl = window_control_points(traj, t_a, t_b)
        p = traj.evaluate(np.linspace(t_a, t_b, 300))
        lo, hi = SweptBoxes.of(traj).window_box(t_a, t_b)
        assert np.all(p >= ctrl.min(axis=0) - 1e-9) and np.all(p <= ctrl.max(axis=0) + 1e-9)
        assert np.all(p >= lo - 1e-9) and np.all(p <= hi + 1e-9)


def test_separation_lower_bound_is_a_lower_bound():
    from planning_core.separation import SweptBoxes, separation_lower_bound

    a = stop_and_go(np.array([[0, 0, 1], [6, 0, 1.0]]), 2.0, 2.0)
    for shift in (0.0, 1.0, 3.0, 6.0):
        b = stop_and_go(np.array([[6, 0.5, 1], [0, 0.5, 1.0]]), 2.0, 2.0, t0_s=shift)
        lb = separation_lower_bound(SweptBoxes.of(a), SweptBoxes.of(b))
        assert lb <= min_separation(a, b)[0] + 1e-9  # the roots are exact to ~1e-12


def test_space_time_search_waits_or_steps_aside_for_an_oncoming_vehicle():
    from planning_core.corridor import summed_volume
    from planning_core.occupancy import build_occupancy
    from planning_core.spacetime import segment_distance, space_time_search

    mission = parse_mission(load_scenario("crossing", vehicles=2))
    grid = build_occupancy(mission.map, 0.3)
    start, goal = np.array([5.0, 9.0, 2.5]), np.array([13.0, 9.0, 2.5])
    other = stop_and_go(np.array([[14.0, 9.0, 2.5], [4.0, 9.0, 2.5]]), 2.0, 2.0)
    step = 0.35
    path = space_time_search(grid, summed_volume(grid.occupied), start, goal, [other],
                             np.array([0.8]), 0.0, 0.0, 0.4, step, 0.1, 200)
    assert path is not None
    np.testing.assert_allclose(path.points_m[0], start)
    np.testing.assert_allclose(path.points_m[-1], goal)
    assert np.all(np.diff(path.steps) >= 1)
    t = path.t_base_s + step * path.steps
    o = other.evaluate(t)
    for k in range(len(t) - 1):  # each step's segment keeps 0.8 + 0.1 m from the other's chord
        assert segment_distance(path.points_m[k], path.points_m[k + 1], o[k], o[k + 1]) >= 0.9


def test_a_delay_is_used_where_it_suffices():
    """Two vehicles crossing one point at right angles: the later one just departs later
    (a delay keeps its certified trajectory)."""
    doc = load_scenario("crossing", vehicles=2)
    doc["vehicles"][1]["start"] = [9.0, 3.0, 2.5]
    doc["vehicles"][1]["goal"] = [9.0, 15.0, 2.5]
    doc["vehicles"][0]["start"] = [3.0, 9.0, 2.5]
    doc["vehicles"][0]["goal"] = [15.0, 9.0, 2.5]
    mission = parse_mission(doc)
    plan = plan_mission(mission)
    assert plan.deconfliction.initial_conflicts
    _assert_separated_and_certified(mission, plan)
    rows = plan.deconfliction.rounds
    assert [r.resolution for r in rows] == ["delay"]
    loser = next(v for v in plan.vehicles if v.vehicle.id == rows[0].loser)
    before = next(v for v in plan.initial_vehicles if v.vehicle.id == rows[0].loser)
    assert isinstance(loser.trajectory, PiecewisePolynomial)
    np.testing.assert_array_equal(loser.trajectory.coefficients, before.trajectory.coefficients)
    assert loser.trajectory.t0_s == pytest.approx(before.trajectory.t0_s + rows[0].delay_s)


def test_the_schedule_clearance_table_equals_clearing_delay():
    """The schedule's cached test (moving parts in k-d trees, waits and hovers as intervals)
    gives exactly `clearing_delay`'s shifts, joint and per vehicle."""
    from planning_core import deconflict as dc

    doc = load_scenario("crossing", vehicles=6)
    doc["planner"]["delay_rule"] = "clearing"
    plans = list(plan_mission(parse_mission(doc)).initial_vehicles)
    rng = np.random.default_rng(1)
    shifted = [v.trajectory.with_t0(float(rng.uniform(0, 6))) for v in plans]
    for trajs in ([v.trajectory for v in plans], shifted):
        table = dc._ClearanceTable(plans, 0.05)
        for k in range(len(plans)):
            others = [trajs[j] for j in range(len(plans)) if j != k]
            req = [0.8] * len(others)
            loser = plans[k].trajectory
            joint, own = table.delays(loser, others, req)
            assert table.first_free(joint) == pytest.approx(
                dc.clearing_delay(loser, others, req, 0.05, 0.0), abs=1e-9)
            assert own == pytest.approx(
                [dc.clearing_delay(loser, [o], [0.8], 0.05, 0.0) for o in others], abs=1e-9)


def test_max_rounds_zero_turns_deconfliction_off():
    doc = load_scenario("narrow_passage")
    doc["planner"]["max_rounds"] = 0
    plan = plan_mission(parse_mission(doc))
    rep = plan.deconfliction
    assert not rep.conflict_free and rep.conflicts and not rep.rounds
    for a, b in zip(plan.vehicles, plan.initial_vehicles, strict=True):
        assert a.trajectory is b.trajectory
