"""Legs around a mission: take-off columns, the approach from where the fleet is, the timeline."""

from __future__ import annotations

import math

import numpy as np
import pytest

from planning_core.certify import certify_trajectory
from planning_core.legs import (
    LegError,
    chain,
    check_launch,
    column_clearance_m,
    plan_flight,
    plan_transfer,
)
from planning_core.mission import (
    Bounds,
    BoxObstacle,
    CylinderObstacle,
    MapSpec,
    SphereObstacle,
    distance_to_obstacle,
    parse_mission,
)
from planning_core.pipeline import plan_mission
from planning_core.scenarios import load_scenario
from planning_core.trajectory import PiecewisePolynomial


@pytest.fixture(scope="module")
def narrow():
    mission = parse_mission(load_scenario("narrow_passage"))
    plan = plan_mission(mission)
    return mission, {vp.vehicle.id: vp.trajectory for vp in plan.vehicles}


def _map(*obstacles, points=None) -> MapSpec:
    return MapSpec(Bounds((0, 0, 0), (10, 10, 5)), 0.25, tuple(obstacles),
                   np.zeros((0, 3)) if points is None else np.asarray(points, float))


def test_column_clearance_is_exact_for_each_primitive():
    box = BoxObstacle((4, 4, 2), (6, 6, 3))
    assert column_clearance_m(_map(box), (5, 5), 0, 1) == pytest.approx(1.0)  # below it
    assert column_clearance_m(_map(box), (7, 5), 0, 5) == pytest.approx(1.0)  # beside it
    assert column_clearance_m(_map(box), (7, 7), 0, 1) == pytest.approx(math.sqrt(3))
    cyl = CylinderObstacle((5, 5), 1.0, 0, 4)
    assert column_clearance_m(_map(cyl), (8, 5), 0, 2) == pytest.approx(2.0)
    assert column_clearance_m(_map(cyl), (5, 5), 4.5, 5) == pytest.approx(0.5)
    ball = SphereObstacle((5, 5, 3), 1.0)
    assert column_clearance_m(_map(ball), (7, 5), 0, 5) == pytest.approx(1.0)
    assert column_clearance_m(_map(ball), (5, 5), 0, 1) == pytest.approx(1.0)
    pts = _map(points=[[5, 5, 3]])
    assert column_clearance_m(pts, (5, 6), 0, 1) == pytest.approx(math.sqrt(5))
    assert column_clearance_m(_map(), (5, 5), 0, 5) == math.inf


def test_column_clearance_matches_dense_sampling():
    rng = np.random.default_rng(7)
    obs = [BoxObstacle((2, 2, 1), (3, 4, 2)), CylinderObstacle((7, 3), 0.8, 0.5, 3.0),
           SphereObstacle((5, 7, 2), 1.2)]
    for _ in range(30):
        x, y = rng.uniform(0, 10, 2)
        z0, z1 = sorted(rng.uniform(0, 5, 2))
        zs = np.linspace(z0, z1, 4001)
        dense = min(distance_to_obstacle(o, np.array([x, y, z])) for o in obs for z in zs)
        exact = column_clearance_m(_map(*obs), (x, y), z0, z1)
        assert exact <= dense + 1e-12 and dense - exact < (z1 - z0) / 4000 + 1e-9


@pytest.mark.parametrize(("moved", "message"), [
    ({"uav_0": (240_000.0, 0.0, 0.0)}, "uav_0: is 239998 m from its start"),
    ({"uav_1": (-3.0, 10.0, 0.0)}, "uav_1: position (-3.00, 10.00, 0.00) m is outside the map"),
    ({"uav_2": (20.0, 4.0, 0.0)}, "uav_2: an obstacle is 0.00 m from its take-off column"),
    ({"uav_2": (17.9, 4.0, 0.0)}, "uav_2: an obstacle is 0.10 m from its take-off column"),
    ({"uav_1": (38.2, 16.0, 0.0)}, "uav_0: launch point 0.20 m from uav_1's"),
    ({"uav_1": (float("nan"), 0.0, 0.0)}, "uav_1: position"),
])
def test_launch_refusals_name_the_vehicle(narrow, moved, message):
    mission, _ = narrow
    pos = {v.id: (v.goal_m[0], v.goal_m[1], 0.0) for v in mission.vehicles} | moved
    with pytest.raises(LegError) as err:
        check_launch(mission, pos)
    assert str(err.value).startswith(message), str(err.value)
    with pytest.raises(LegError):
        check_launch(mission, {k: p for k, p in pos.items() if k != "uav_0"})


def test_approach_from_the_far_side_of_the_passage_is_certified(narrow):
    """The fleet stands at its goals (on the ground, beyond the blocks): the approach flies it
    back through the passage; the whole timeline keeps limits, clearance and separation."""
    mission, trajs = narrow
    pos = {v.id: (v.goal_m[0], v.goal_m[1], 0.0) for v in mission.vehicles}
    tl = plan_flight(mission, trajs, pos)
    assert tl.approach is not None and tl.approach.deconfliction.conflict_free
    assert tl.min_separation_m >= 0.8 - 1e-6
    for v in mission.vehicles:
        traj = tl.trajectories[v.id]
        np.testing.assert_allclose(traj.start_m, (v.goal_m[0], v.goal_m[1], v.start_m[2]),
                                   atol=1e-9)  # the take-off point
        np.testing.assert_allclose(traj.end_m, v.goal_m, atol=1e-6)
        assert traj.t0_s == 0.0
        # the mission plan is unchanged, only shifted
        t = np.linspace(0, trajs[v.id].end_time_s, 200)
        np.testing.assert_allclose(traj.evaluate(t + tl.mission_offset_s),
                                   trajs[v.id].evaluate(t), atol=1e-9)
        # independent dense check: speed and clearance from both blocks everywhere
        ts = np.linspace(0, traj.end_time_s, 20_000)
        assert np.max(np.linalg.norm(traj.evaluate(ts, 1), axis=1)) <= v.v_max + 1e-6
        p = traj.evaluate(ts)
        clear = min(distance_to_obstacle(o, x) for o in mission.map.obstacles for x in p[::10])
        assert clear >= v.radius_m - 1e-3


def test_a_vehicle_near_its_start_takes_a_short_certified_move(narrow):
    mission, trajs = narrow
    pos = {v.id: (v.start_m[0], v.start_m[1], v.start_m[2]) for v in mission.vehicles}
    pos["uav_1"] = (2.1, 10.05, 2.5)  # airborne, 0.11 m off its start
    tl = plan_flight(mission, trajs, pos)
    assert tl.approach is None and tl.mission_offset_s > 0
    traj = tl.trajectories["uav_1"]
    np.testing.assert_allclose(traj.start_m, pos["uav_1"], atol=1e-12)
    box = (np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1.0]]),
           np.array([40, 0, 20, 0, 6, 0.0]))
    move = PiecewisePolynomial(traj.durations_s[:1], traj.coefficients[:1])
    cert = certify_trajectory(move, [box], [0], 2.0, 2.0)
    assert cert.feasible and cert.max_speed <= 0.9 * 2.0 + 1e-9
    np.testing.assert_allclose(move.end_m, mission.vehicles[1].start_m, atol=1e-12)
    assert tl.trajectories["uav_0"].start_m.tolist() == list(mission.vehicles[0].start_m)


def test_transfer_refuses_an_uncertifiable_leg(narrow):
    mission, _ = narrow
    frm = {v.id: v.goal_m for v in mission.vehicles}
    to = {v.id: v.start_m for v in mission.vehicles}
    to["uav_1"] = (20.0, 4.0, 2.5)  # inside a block
    with pytest.raises(LegError) as err:
        plan_transfer(mission, frm, to, "return")
    assert str(err.value).startswith("uav_1: return leg cannot be planned")


def test_chain_fills_gaps_with_hovers_and_refuses_gaps_in_space():
    a = PiecewisePolynomial([2.0], [[[0, 1, 0, 0, 0, 0], [0] * 6, [1, 0, 0, 0, 0, 0]]], 1.0)
    b = PiecewisePolynomial([1.0], [[[2, 0, 0, 0, 0, 0], [0, 1, 0, 0, 0, 0], [1] + [0] * 5]],
                            5.0)
    c = chain([a, b], 0.0, 8.0)
    assert c.t0_s == 0.0 and c.end_time_s == 8.0 and c.num_pieces == 5
    np.testing.assert_allclose(c.evaluate(np.array([0.5, 2.0, 4.0, 5.5, 7.0])),
                               [[0, 0, 1], [1, 0, 1], [2, 0, 1], [2, 0.5, 1], [2, 1, 1]])
    with pytest.raises(LegError, match="not at"):
        chain([b, a], 0.0)
    with pytest.raises(LegError, match="before"):
        chain([a, PiecewisePolynomial(b.durations_s, b.coefficients, 2.0)], 0.0)


def _clearance(mission, traj: PiecewisePolynomial) -> float:
    t = np.linspace(traj.t0_s, traj.end_time_s, 3000)
    return min(distance_to_obstacle(o, p) for p in traj.evaluate(t) for o in mission.map.obstacles)


def test_legs_keep_a_tracking_margin_beyond_the_radius_where_the_map_allows(narrow):
    """Through the passage the return is planned for radius + 0.1 m; a target closer than that
    to a block leaves no room for it, and the leg is planned at the radius itself."""
    mission, _ = narrow
    frm = {v.id: v.goal_m for v in mission.vehicles}
    to = {v.id: v.start_m for v in mission.vehicles}
    wide = plan_transfer(mission, frm, to, "return", margin_m=0.1)
    assert wide.margin_m == 0.1
    for v in mission.vehicles:
        assert _clearance(mission, wide.legs[v.id]) >= v.radius_m + 0.1 - 1e-6
    tight = dict(to, uav_1=(20.0, 8.85, 2.5))  # in the passage, 0.35 m from a block
    assert min(distance_to_obstacle(o, np.array(tight["uav_1"]))
               for o in mission.map.obstacles) == pytest.approx(0.35)
    fallback = plan_transfer(mission, frm, tight, "return", margin_m=0.1)
    assert fallback.margin_m == 0.0
    assert _clearance(mission, fallback.legs["uav_1"]) >= 0.3 - 1e-6


def test_legs_keep_the_tracking_allowance_too(narrow):
    """A vehicle planned with a tracking allowance flies its approach and return legs with it:
    clearance r + allowance + the leg's margin (the legs are planned through `plan_mission`,
    which widens every radius by the allowance)."""
    from dataclasses import replace

    mission, _ = narrow
    # 0.35 m: without it the return keeps 0.66 m here, less than r + 0.35 + 0.1
    mission = replace(mission, vehicles=tuple(replace(v, tracking_allowance_m=0.35)
                                              for v in mission.vehicles))
    frm = {v.id: v.goal_m for v in mission.vehicles}
    to = {v.id: v.start_m for v in mission.vehicles}
    leg = plan_transfer(mission, frm, to, "return", margin_m=0.1)
    assert leg.margin_m == 0.1
    for v in mission.vehicles:
        assert _clearance(mission, leg.legs[v.id]) >= v.radius_m + 0.35 + 0.1 - 1e-6
