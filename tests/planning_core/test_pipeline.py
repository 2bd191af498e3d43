"""Whole single-vehicle pipeline on the forest: certified, clear of every primitive, in limits."""

import numpy as np
import pytest

from planning_core.mission import (
    BoxObstacle,
    CylinderObstacle,
    SphereObstacle,
    distance_to_obstacle,
    parse_mission,
)
from planning_core.pipeline import plan_mission, plan_vehicle
from planning_core.scenarios import load_scenario


def _dense_check(mission, vp, dt=0.01):
    traj = vp.trajectory
    t = np.arange(traj.t0_s, traj.end_time_s, dt)
    pos = traj.evaluate(t)
    vel = np.linalg.norm(traj.evaluate(t, 1), axis=1)
    acc = np.linalg.norm(traj.evaluate(t, 2), axis=1)
    v = vp.vehicle
    assert vel.max() <= v.v_max + 1e-9
    assert acc.max() <= v.a_max + 1e-9
    lo = np.array(mission.map.bounds.min_m) + v.radius_m
    hi = np.array(mission.map.bounds.max_m) - v.radius_m
    assert np.all(pos >= lo - 1e-9) and np.all(pos <= hi + 1e-9)
    clearance = np.inf
    for ob in mission.map.obstacles:
        assert isinstance(ob, BoxObstacle | CylinderObstacle | SphereObstacle)
        d = min(distance_to_obstacle(ob, p) for p in pos[::5])
        clearance = min(clearance, d)
    assert clearance >= v.radius_m - 1e-9
    return clearance


@pytest.fixture(scope="module")
def forest_plan():
    mission = parse_mission(load_scenario("forest"))
    return mission, plan_mission(mission)


def test_forest_plan_is_certified(forest_plan):
    mission, plan = forest_plan
    vp = plan.vehicles[0]
    assert vp.certificate.feasible
    assert vp.certificate.method == "exact"
    assert vp.metrics.max_velocity_violation == 0.0
    assert vp.metrics.max_acceleration_violation == 0.0
    assert vp.metrics.max_corridor_violation_m == 0.0
    assert vp.metrics.max_speed <= vp.vehicle.v_max
    assert plan.feasible


def test_forest_trajectory_keeps_radius_from_every_primitive(forest_plan):
    mission, plan = forest_plan
    clearance = _dense_check(mission, plan.vehicles[0])
    assert clearance < 3.0  # it does fly through the forest, not around it


def test_forest_trajectory_ends_at_rest_on_the_goal(forest_plan):
    mission, plan = forest_plan
    traj = plan.vehicles[0].trajectory
    np.testing.assert_allclose(traj.evaluate(np.array([traj.end_time_s]))[0],
                               mission.vehicles[0].goal_m, atol=1e-6)
    np.testing.assert_allclose(traj.evaluate(np.array([traj.end_time_s - 1e-9]), 1)[0], 0,
                               atol=1e-5)
    # it is reasonably fast: no slower than 1.6x the straight line at v_max
    straight = np.linalg.norm(np.subtract(mission.vehicles[0].goal_m,
                                          mission.vehicles[0].start_m))
    assert traj.total_time_s < 1.6 * straight / mission.vehicles[0].v_max


@pytest.mark.parametrize("penalty", ["l2", "l1", "log"])
def test_every_penalty_ends_certified_on_narrow_passage(penalty):
    mission = parse_mission(load_scenario("narrow_passage"))
    planner = mission.planner.__class__(**{**mission.planner.__dict__,
                                           "corridor_penalty": penalty})
    vp = plan_vehicle(mission.map, mission.vehicles[0], planner)
    assert vp.certificate.feasible
    _dense_check(mission, vp)


def test_unrepaired_violation_is_repaired_or_reported():
    # a corridor-tight bend with weak weights: whatever STO gives, the final certificate is
    # either feasible or says exactly what is violated
    from planning_core.sto import StoParams

    mission = parse_mission(load_scenario("narrow_passage"))
    weak = StoParams(weight_corridor=1.0, weight_velocity=1.0, weight_acceleration=1.0,
                     max_phases=1, max_iterations_per_phase=20)
    vp = plan_vehicle(mission.map, mission.vehicles[2], mission.planner, weak)
    assert not vp.sto_certificate.feasible, "weak weights must leave STO infeasible"
    cert = vp.certificate
    if cert.feasible:
        assert vp.repairs
        _dense_check(mission, vp)
    else:
        assert max(cert.max_corridor_violation_m, cert.max_velocity_violation,
                   cert.max_acceleration_violation) > cert.tol


def test_committed_scenarios_match_their_generators():
    import json
    from importlib import resources

    from planning_core.scenarios.generators import forest, narrow_passage

    for name, fn in (("forest", forest), ("narrow_passage", narrow_passage)):
        ref = resources.files("planning_core.scenarios").joinpath(f"{name}.json")
        assert json.loads(ref.read_text(encoding="utf-8")) == json.loads(json.dumps(fn()))


def test_summary_rebuilt_from_the_document_equals_the_plan_summary(forest_plan):
    import json

    from planning_core.document import document_summary, plan_document, plan_summary

    _, plan = forest_plan
    doc = json.loads(json.dumps(plan_document(plan)))  # as it arrives over the wire
    assert document_summary(doc) == json.loads(json.dumps(plan_summary(plan)))
