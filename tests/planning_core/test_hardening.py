"""Issue 13, planner items 1-4 and 6: each class of defect, its example and its neighbours."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

import planning_core.pipeline as pipeline
import planning_core.sto as sto
from planning_core.document import plan_document
from planning_core.errors import InternalPlanningError, NoPathError, PlanningError
from planning_core.mission import MissionError, parse_mission
from planning_core.pipeline import plan_mission
from planning_core.timing import initial_durations, stop_and_go
from tests.planning_core.hardening_util import dense_check, mission_doc, vehicle


def _plan(doc: dict):
    plan = plan_mission(parse_mission(doc))
    return plan, plan_document(plan)


# ------------------------------------------------------------------ 1. start and goal in one voxel


@pytest.mark.parametrize("offset", [0.0, 1e-6, 1e-3, 0.05, 0.099])
@pytest.mark.parametrize("axis", [0, 1, 2])
def test_start_and_goal_in_one_voxel_plan_a_certified_short_move(offset, axis):
    start = np.array([5.1, 5.1, 2.1])  # 0.2 m voxels: [5.0, 5.2] on every axis
    goal = start.copy()
    goal[axis] += offset
    doc = mission_doc([vehicle("uav_0", start.tolist(), goal.tolist(), v_max=6, a_max=10)])
    plan, pdoc = _plan(doc)
    vp = plan.vehicles[0]
    assert vp.certificate.feasible and plan.feasible
    assert vp.trajectory.num_pieces == 1
    assert vp.trajectory.total_time_s >= pipeline.MIN_PIECE_TIME_S
    dense_check(doc, pdoc)


def test_start_equal_goal_is_a_hover_of_the_shortest_piece():
    doc = mission_doc([vehicle("uav_0", [3, 3, 2], [3, 3, 2])])
    plan, _ = _plan(doc)
    traj = plan.vehicles[0].trajectory
    assert traj.total_time_s == pytest.approx(pipeline.MIN_PIECE_TIME_S)
    assert np.allclose(traj.coefficients[0, :, 1:], 0.0)  # it does not move at all


@pytest.mark.parametrize("gap", [1e-7, 1e-4, 0.05])
def test_start_and_goal_across_a_voxel_face(gap):
    # neighbouring voxels: the ordinary pipeline, one tiny piece
    doc = mission_doc([vehicle("uav_0", [5.2 - gap, 5.1, 2.1], [5.2 + gap, 5.1, 2.1])])
    plan, pdoc = _plan(doc)
    assert plan.feasible
    dense_check(doc, pdoc)


@pytest.mark.parametrize("rule", ["seed", "clearing"])
def test_a_hovering_vehicle_in_a_fleet_is_planned(rule):
    doc = mission_doc([vehicle("uav_0", [2, 2, 2], [18, 18, 2]),
                       vehicle("uav_1", [16, 4, 2], [16, 4, 2]),
                       vehicle("uav_2", [4, 16, 2], [4.05, 16, 2])],
                      planner={"delay_rule": rule})
    plan, pdoc = _plan(doc)
    assert plan.feasible
    assert pdoc["deconfliction"]["conflict_free"]
    dense_check(doc, pdoc)


def test_a_one_voxel_move_with_the_miqp_method_keeps_its_single_piece():
    doc = mission_doc([vehicle("uav_0", [4, 16, 2], [4.05, 16, 2]),
                       vehicle("uav_1", [16, 4, 2], [16, 4, 2])], planner={"method": "miqp"})
    plan, pdoc = _plan(doc)
    assert plan.feasible and pdoc["deconfliction"]["conflict_free"]
    for vp in plan.vehicles:
        assert vp.trajectory.num_pieces == 1
        assert any("miqp not run" in r for r in vp.repairs)
    dense_check(doc, pdoc)


# ------------------------------------------------------------------ 2. divergent iterates


def _corridor_problem(weight: float):
    A = np.broadcast_to(np.vstack((np.eye(3), -np.eye(3))), (2, 6, 3)).copy()
    lo = np.array([[0.0, 0.0, 0.0], [3.0, 0.0, 0.0]])
    hi = np.array([[4.0, 1.0, 1.0], [8.0, 1.0, 1.0]])
    b = np.hstack((hi, -lo))
    problem = sto.StoProblem(np.array([0.5, 0.5, 0.5]), np.array([7.5, 0.5, 0.5]), A, b,
                             np.array([0, 1, 1]), 6.0, 2.0)
    params = sto.StoParams(weight_corridor=weight, corridor_margin_m=0.12)
    return problem, params


def test_sto_iterates_stay_in_their_guard_box_under_huge_weights():
    problem, params = _corridor_problem(1e10)
    q0 = np.array([[3.5, 0.9, 0.9], [5.5, 0.5, 0.5]])
    T0 = np.array([0.05, 20.0, 0.05])
    res = sto.optimise_sto(problem, q0, T0, params, free_waypoints=np.array([True, False]),
                           free_durations=np.array([False, True, True]))
    lo, hi, t_hi = sto.iterate_bounds(problem, q0, T0)
    assert np.all(np.isfinite(res.coefficients))
    assert np.all(res.durations_s <= t_hi) and np.all(res.durations_s >= sto.MIN_DURATION_S)
    assert np.all(res.waypoints_m >= lo) and np.all(res.waypoints_m <= hi)
    assert res.status in ("converged", "violations")


def test_a_non_finite_objective_is_a_failed_status_not_an_exception():
    # a NaN weight makes every evaluation non-finite (STO runs wholly compiled: the objective
    # cannot be monkeypatched from Python any more)
    problem, params = _corridor_problem(1e4)
    params = replace(params, weight_time=float("nan"))
    q0 = np.array([[3.5, 0.5, 0.5], [5.5, 0.5, 0.5]])
    res = sto.optimise_sto(problem, q0, np.array([1.0, 1.0, 1.0]), params)
    assert res.status == "failed" and not res.success
    assert "non-finite" in res.message
    assert np.allclose(res.waypoints_m, q0)  # the last finite iterate: the initial guess
    assert np.all(np.isfinite(res.coefficients))


def test_an_unexpected_exception_in_planning_names_the_vehicle(monkeypatch):
    def broken(*args, **kwargs):
        raise ValueError("need at least one array to concatenate")

    monkeypatch.setattr(pipeline, "plan_vehicle", broken)
    doc = mission_doc([vehicle("uav_0", [2, 2, 2], [18, 18, 2]),
                       vehicle("uav_7", [2, 18, 2], [18, 2, 2])])
    with pytest.raises(InternalPlanningError, match=r"^vehicles\[0\] \(uav_0\): internal error"):
        plan_mission(parse_mission(doc))


def test_a_failing_deconfliction_reoptimisation_names_the_loser(monkeypatch):
    import planning_core.seed_rule as seed_rule  # the seed's loop (split out of deconflict)

    def broken(*args, **kwargs):
        raise ZeroDivisionError("division by zero")

    monkeypatch.setattr(seed_rule, "optimise_and_certify", broken)
    doc = mission_doc([vehicle("uav_0", [2, 10, 2], [18, 10, 2]),
                       vehicle("uav_1", [18, 10.2, 2], [2, 10.2, 2])],
                      planner={"delay_rule": "seed"})
    with pytest.raises(InternalPlanningError, match=r"vehicles\[\d\] \(uav_\d\): deconfliction"):
        plan_mission(parse_mission(doc))


def test_cli_prints_one_line_for_an_internal_error(monkeypatch, capsys, tmp_path):
    import json

    from planning_core.__main__ import main

    def broken(*args, **kwargs):
        raise RuntimeError("boom")

    monkeypatch.setattr(pipeline, "plan_mission", broken)
    path = tmp_path / "m.json"
    path.write_text(json.dumps(mission_doc([vehicle("uav_0", [2, 2, 2], [18, 18, 2])])))
    assert main(["plan", str(path)]) == 3
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1] == "error: internal error (RuntimeError: boom)"
    assert not any("Traceback" in line for line in err)


@pytest.mark.slow
def test_fast_fleet_with_the_seed_delay_rule_plans_without_a_traceback():
    """The issue's example: 16 wall_gap vehicles at 6 m/s, delay_rule seed, Δt_cd 2 s (the STO
    of a repair diverged to T = 1e17 s and a zero MINCO pivot)."""
    from planning_core.scenarios.generators import wall_gap

    doc = wall_gap(16)
    for v in doc["vehicles"]:
        v["v_max"] = 6.0
    doc["planner"].update({"delay_rule": "seed", "conflict_dt_s": 2.0})
    plan, pdoc = _plan(doc)
    for vp in plan.vehicles:
        assert np.all(np.isfinite(vp.trajectory.coefficients))
        assert vp.trajectory.total_time_s < 200.0
    if plan.feasible:
        dense_check(doc, {"vehicles": [v for v in pdoc["vehicles"]]}, dt_s=0.01)


# ------------------------------------------------------------------ 3. easy fast missions


@pytest.mark.parametrize("v_max", [2.5, 4.0, 6.0])
def test_a_straight_16m_flight_in_every_direction_is_certified(v_max):
    centre = np.array([10.0, 10.0, 2.0])
    for k in range(16):
        ang = 2 * np.pi * k / 16
        d = 8.0 * np.array([np.cos(ang), np.sin(ang), 0.0])
        doc = mission_doc([vehicle("uav_0", (centre - d).tolist(), (centre + d).tolist(),
                                   v_max=v_max, a_max=10.0)])
        plan, pdoc = _plan(doc)
        vp = plan.vehicles[0]
        assert vp.certificate.feasible, (k, vp.repairs)
        assert not any("stop-and-go" in r for r in vp.repairs), (k, vp.repairs)  # STO did it
        assert vp.metrics.total_time_s < 16.0 / (0.5 * v_max) + 5.0  # no crawling either
        dense_check(doc, pdoc, dt_s=0.01)


def test_the_last_corridor_repair_rescues_a_poor_initial_guess(monkeypatch):
    """With the seed's length / v_max times (the old cause) STO still ends outside the corridor
    on these directions; the repair along the initial pieces must certify them."""
    def seed_rule(points, v_max, a_max):
        lengths = np.linalg.norm(np.diff(points, axis=0), axis=1)
        return np.maximum(lengths / v_max, 0.05)

    monkeypatch.setattr(pipeline, "initial_durations", seed_rule)
    centre = np.array([10.0, 10.0, 2.0])
    rescued = 0
    for k in (6, 7, 9, 11):
        ang = 2 * np.pi * k / 16
        d = 8.0 * np.array([np.cos(ang), np.sin(ang), 0.0])
        doc = mission_doc([vehicle("uav_0", (centre - d).tolist(), (centre + d).tolist(),
                                   v_max=6.0, a_max=10.0)])
        plan, pdoc = _plan(doc)
        vp = plan.vehicles[0]
        assert vp.certificate.feasible
        rescued += any("stop-and-go" in r for r in vp.repairs)
        dense_check(doc, pdoc, dt_s=0.01)
    assert rescued >= 1  # the repair was needed, and it worked


def test_initial_durations_start_and_end_at_rest():
    pts = np.array([[0.0, 0, 0], [0.2, 0, 0], [8.0, 0, 0], [16.0, 0, 0]])
    T = initial_durations(pts, 6.0, 10.0)
    assert T[0] == pytest.approx(np.sqrt(2 * 0.2 / 10.0))  # from rest at a_max, not 0.2 / 6
    assert T.sum() == pytest.approx(16.0 / 6.0 + 6.0 / 10.0)  # trapezoid: L/v + v/a


@pytest.mark.parametrize("stretch", [1.0, 1.7])
def test_stop_and_go_stays_on_its_segments_within_the_limits(stretch):
    from planning_core.certify import certify_trajectory

    pts = np.array([[0.5, 0.5, 0.5], [3.5, 0.5, 0.5], [3.5, 0.5, 0.5], [7.5, 0.9, 0.5]])
    traj = stop_and_go(pts, 3.0, 2.0, stretch=stretch)
    A = np.vstack((np.eye(3), -np.eye(3)))
    boxes = [(A, np.array([4.0, 1, 1, 0, 0, 0])), (A, np.array([4.0, 1, 1, 0, 0, 0])),
             (A, np.array([8.0, 1, 1, -3, 0, 0]))]
    cert = certify_trajectory(traj, boxes, np.array([0, 1, 2]), 3.0, 2.0)
    assert cert.feasible
    # the shortest duration within the limits reaches one of them (on the longest piece)
    tight = max(cert.max_speed / 3.0, np.sqrt(cert.max_acceleration / 2.0))
    assert tight == pytest.approx(1.0 / stretch, rel=1e-4)


# ------------------------------------------------------------------ 4. goal exactly radius_m away


@pytest.mark.parametrize("eps", [0.0, 1e-6, 1e-3])
@pytest.mark.parametrize("cx", [10.0, 10.05, 10.03, 9.97])
def test_goal_exactly_radius_from_a_cylinder_plans_or_is_refused_clearly(cx, eps):
    cyl = {"type": "cylinder", "center": [cx, 10], "radius": 0.5, "z_min": 0, "z_max": 4}
    for g in ([cx + 0.8 + eps, 10, 2.0], [cx - 0.8 - eps, 10, 2.0], [cx, 10.8 + eps, 2.0],
              [cx, 9.2 - eps, 2.0]):
        for s in ([3, 3, 2], [17, 17, 2]):
            for doc in (mission_doc([vehicle("uav_0", s, g)], [cyl], resolution_m=0.1),
                        mission_doc([vehicle("uav_0", g, s)], [cyl], resolution_m=0.1)):
                try:
                    mission = parse_mission(doc)
                except MissionError as exc:
                    assert exc.field in ("vehicles[0].goal", "vehicles[0].start")
                    continue
                try:
                    plan = plan_mission(mission)
                except NoPathError as exc:
                    assert "voxel" in str(exc) and "resolution" in str(exc)
                    assert "internal" not in str(exc)
                    continue
                assert plan.feasible
                dense_check(doc, plan_document(plan), dt_s=0.01)


@pytest.mark.parametrize("kind", ["box", "sphere"])
def test_goal_exactly_radius_from_a_box_or_sphere(kind):
    ob = ({"type": "box", "min": [9.5, 9.5, 0], "max": [10.5, 10.5, 4]} if kind == "box"
          else {"type": "sphere", "center": [10, 10, 2], "radius": 0.5})
    for g in ([10.8, 10, 2.0], [10, 9.2, 2.0], [10.8, 10.8, 2.0]):
        doc = mission_doc([vehicle("uav_0", [3, 3, 2], g)], [ob], resolution_m=0.1)
        try:
            plan = plan_mission(parse_mission(doc))
        except MissionError as exc:
            assert exc.field == "vehicles[0].goal"
            continue
        except PlanningError as exc:
            assert "internal" not in str(exc)
            continue
        assert plan.feasible
        dense_check(doc, plan_document(plan), dt_s=0.01)


# ------------------------------------------------------------------ 6. resolution-limited refusals


def _wall_with_gap(width: float) -> list[dict]:
    return [{"type": "box", "min": [0, 9, 0], "max": [10 - width / 2, 11, 4]},
            {"type": "box", "min": [10 + width / 2, 9, 0], "max": [20, 11, 4]}]


@pytest.mark.parametrize(("width", "res", "finer"), [(0.9, 0.2, "0.1"), (0.7, 0.2, "0.05"),
                                                     (1.0, 0.4, "0.2")])
def test_no_path_names_the_resolution_that_opens_the_gap(width, res, finer):
    doc = mission_doc([vehicle("uav_0", [10, 3, 2], [10, 17, 2])], _wall_with_gap(width),
                      resolution_m=res)
    with pytest.raises(NoPathError, match=rf"map.resolution_m {finer} \(now {res:g}\)"):
        plan_mission(parse_mission(doc))
    doc["map"]["resolution_m"] = float(finer)
    assert plan_mission(parse_mission(doc)).feasible  # and the hint is right


def test_no_path_says_when_a_finer_resolution_does_not_help():
    doc = mission_doc([vehicle("uav_0", [10, 3, 2], [10, 17, 2])], _wall_with_gap(0.5))
    with pytest.raises(NoPathError, match=r"none at map.resolution_m 0.1 or 0.05 either"):
        plan_mission(parse_mission(doc))


def test_start_voxel_refusal_names_a_finer_resolution():
    doc = mission_doc([vehicle("uav_0", [5.36, 3, 2], [15, 17, 2])],
                      [{"type": "box", "min": [0, 0, 0], "max": [5.05, 20, 4]}])
    with pytest.raises(NoPathError, match=r"start voxel .* map.resolution_m 0.05 \(now 0.2\)"):
        plan_mission(parse_mission(doc))
