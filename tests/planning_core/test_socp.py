"""Fixed-assignment SOCP (Clarabel) and the assignment search: optimum, infeasible, forest."""

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from planning_core.assignment import (
    SearchOptions,
    _best_sequence,
    meets_matrix,
    resample_assignment,
    search_assignment,
)
from planning_core.certify import certify_trajectory
from planning_core.fixed_time import FixedTimeProblem
from planning_core.miqp import (
    miqp_from_sto,
    uniform_durations,
)
from planning_core.mission import parse_mission
from planning_core.pipeline import plan_vehicle
from planning_core.qp import solve_fixed_assignment_qp
from planning_core.scenarios import load_scenario
from planning_core.socp import solve_fixed_assignment_socp
from planning_core.spline_space import inscribed_ball_polytope
from planning_core.sto import StoParams
from planning_core.trajectory import PiecewisePolynomial
from tests.planning_core.corridors import GOAL, L_BOXES, L_GOAL, L_START, START, WIDE, box


def _cert(res, polys, sigma, v_max, a_max):
    return certify_trajectory(PiecewisePolynomial(res.durations_s, res.coefficients), polys,
                              sigma, v_max, a_max, tol=1e-6)


def test_known_optimum_is_the_rest_to_rest_quintic():
    T = uniform_durations(10.0, 4)
    res = solve_fixed_assignment_socp(START, GOAL, WIDE, np.array([0, 0, 1, 1]), T, 4.0, 4.0)
    assert res.success and res.status == "solved"
    # the global minimum-jerk rest-to-rest curve over 10 m in 10 s: J = 720 L² / T⁵
    assert res.jerk_cost == pytest.approx(720 * 100 / 10.0**5, rel=1e-6)


def test_infeasible_for_its_fixed_time_is_a_status():
    T = uniform_durations(2.0, 4)  # 10 m in 2 s with v_max = 1 m/s
    res = solve_fixed_assignment_socp(START, GOAL, WIDE, np.array([0, 0, 1, 1]), T, 1.0, 4.0)
    assert res.status == "infeasible" and not res.success and res.coefficients is None


def test_cones_admit_what_the_inscribed_polytope_refuses():
    # 12 m in 7.5 s: the min-jerk quintic peaks at 15/8 · 12/7.5 = 3.0 m/s; v_max 3.1 leaves
    # 3 % — inside the ball, outside the 32-facet inscribed polytope along a facet normal
    # (92.3 % of the limit there)
    normals, h = inscribed_ball_polytope(32)
    goal = 12.0 * normals[int(np.argmin(h))]
    room = [box(np.minimum(goal, 0) - 1, np.maximum(goal, 0) + 1)]
    T = uniform_durations(7.5, 8)
    sigma = np.zeros(8, dtype=np.int64)
    socp = solve_fixed_assignment_socp(START, goal, room, sigma, T, 3.1, 10.0)
    assert socp.success
    assert socp.jerk_cost == pytest.approx(720 * 144 / 7.5**5, rel=1e-6)  # the free optimum
    cert = _cert(socp, room, sigma, 3.1, 10.0)
    assert cert.feasible and cert.max_speed == pytest.approx(3.0, rel=1e-6)
    qp = solve_fixed_assignment_qp(START, goal, room, sigma, T, 3.1, 10.0, None)
    assert not qp.success or qp.jerk_cost > 1.01 * socp.jerk_cost  # the polytope bends it


def test_soft_corridor_reports_the_slack_of_a_wrong_assignment():
    T = uniform_durations(14.0, 6)
    wrong = np.zeros(6, dtype=np.int64)  # the goal is not in box 0
    hard = solve_fixed_assignment_socp(L_START, L_GOAL, L_BOXES, wrong, T, 2.0, 2.0)
    assert hard.status == "infeasible" and not hard.success
    soft = solve_fixed_assignment_socp(L_START, L_GOAL, L_BOXES, wrong, T, 2.0, 2.0,
                                       soft_corridor_weight=100.0)
    assert soft.success and soft.slack_m is not None
    assert soft.slack_m[-1] >= 7.0 - 1e-6  # the goal is 7 m outside box 0
    right = solve_fixed_assignment_socp(L_START, L_GOAL, L_BOXES, np.array([0, 0, 0, 1, 1, 1]),
                                        T, 2.0, 2.0, soft_corridor_weight=100.0)
    assert right.slack_m is not None and right.slack_m.max() <= 1e-6


def test_best_sequence_matches_enumeration():
    rng = np.random.default_rng(3)
    for _ in range(20):
        n, P = 5, 4
        cost = rng.uniform(0, 1, (n, P))
        cost[rng.uniform(size=(n, P)) < 0.2] = np.inf
        meets = rng.uniform(size=(P, P)) < 0.6
        meets = meets | meets.T | np.eye(P, dtype=bool)
        prev = rng.integers(0, P, n)
        best = min((float(sum(cost[i, s[i]] for i in range(n))), s)
                   for s in itertools.product(range(P), repeat=n)
                   if all(meets[s[i], s[i + 1]] for i in range(n - 1)))
        seq = _best_sequence(cost, meets, prev)
        got = float(sum(cost[i, seq[i]] for i in range(n)))
        if np.isfinite(best[0]):
            assert got == pytest.approx(best[0], abs=1e-6)
            assert all(meets[seq[i], seq[i + 1]] for i in range(n - 1))


def test_meets_matrix_excludes_touching_boxes():
    boxes = [box([0, 0, 0], [1, 1, 1]), box([1, 0, 0], [2, 1, 1]), box([0.5, 0, 0], [3, 1, 1])]
    m = meets_matrix(boxes, 1e-4)
    assert m.tolist() == [[True, False, True], [False, True, True], [True, True, True]]


def test_search_moves_pieces_until_no_slack():
    T = uniform_durations(14.0, 6)
    bad = np.array([0, 0, 0, 0, 0, 1])  # too few pieces for the second leg
    meets = meets_matrix(L_BOXES)
    found = search_assignment(FixedTimeProblem(L_START, L_GOAL, L_BOXES, T, 2.0, 2.0, bad), meets)
    assert found.success and found.result is not None
    assert _cert(found.result, L_BOXES, found.sigma, 2.0, 2.0).feasible
    assert found.sigma[0] == 0 and found.sigma[-1] == 1


@pytest.fixture(scope="module")
def forest():
    mission = parse_mission(load_scenario("forest"))
    # the seed's STO (limit margin 0.03, time weight 1): the setup issue 3's numbers refer to
    params = StoParams(penalty=mission.planner.corridor_penalty)
    vp = plan_vehicle(mission.map, mission.vehicles[0], mission.planner, params)
    return vp, vp.corridor.halfspace_list()


def test_forest_socp_is_feasible_at_sto_times_and_within_ten_percent(forest):
    vp, polys = forest
    v = vp.vehicle
    res = solve_fixed_assignment_socp(v.start_m, v.goal_m, polys, vp.segment_corridor,
                                      vp.sto.durations_s, v.v_max, v.a_max)
    assert res.success and res.certificate is not None and res.certificate.feasible
    assert res.certificate.max_corridor_violation_m == 0.0
    assert res.jerk_cost <= 1.1 * vp.sto.jerk_cost  # issue 3: within 10 % of unrepaired STO


def test_forest_uniform_times_search_finds_a_certified_assignment(forest):
    vp, polys = forest
    v = vp.vehicle
    T = uniform_durations(float(vp.sto.durations_s.sum()), vp.sto.durations_s.size)
    ref = resample_assignment(vp.sto.durations_s, vp.segment_corridor, T)
    problem = FixedTimeProblem(np.asarray(v.start_m), np.asarray(v.goal_m), polys, T, v.v_max,
                               v.a_max, ref, margin_m=4e-5, limit_margin=4e-5)
    found = search_assignment(problem, meets_matrix(polys, 1e-4))
    assert found.success and found.result is not None
    cert = _cert(found.result, polys, found.sigma, v.v_max, v.a_max)
    assert cert.feasible and cert.max_velocity_violation == 0.0


@pytest.mark.slow
def test_forest_miqp_seed_setup_is_certified_within_its_budgets(forest):
    """Issue 3: SCIP on the seed's setup (STO's total time, uniform) returns a certified plan
    no worse than its incumbent, with a gap. Issue 13 item 7: it ends on its deterministic
    budgets (search solves, SCIP nodes), never on the wall clock, on any machine or load."""
    vp, polys = forest
    v = vp.vehicle
    res, seed = miqp_from_sto(v.start_m, v.goal_m, polys, vp.sto.durations_s,
                              vp.segment_corridor, vp.sto.coefficients, v.v_max, v.a_max,
                              time_limit_s=600.0)
    assert res.search_stop in (None, "found"), res.search_stop
    assert seed.success and res.incumbent_accepted
    assert res.success and res.status in ("optimal", "time_limit")
    assert res.certificate is not None and res.certificate.feasible
    assert res.certificate.max_corridor_violation_m == 0.0
    assert res.jerk_cost <= seed.jerk_cost * (1 + 1e-6)
    assert np.isfinite(res.gap) and res.gap >= 0.0
    assert np.sum(res.durations_s) == pytest.approx(np.sum(vp.sto.durations_s))
    assert np.ptp(res.durations_s) < 1e-9  # uniform


STATUSES = {"solved", "solved_inaccurate", "infeasible", "max_iter", "time_limit",
            "not_certified", "unsolved", "unbounded"}


@settings(max_examples=40, deadline=None)
@given(st.integers(2, 4), st.integers(2, 8), st.floats(2.0, 30.0), st.integers(0, 2**31 - 1))
def test_random_box_chains_give_a_status_and_certified_plans_only(n_boxes, n_pieces, total_s,
                                                                  seed):
    rng = np.random.default_rng(seed)
    boxes, lo = [], np.zeros(3)
    for _ in range(n_boxes):  # each box overlaps the previous one
        size = rng.uniform(1.0, 4.0, 3)
        boxes.append(box(lo, lo + size))
        lo = lo + size * rng.uniform(0.3, 0.8, 3) * np.array([1.0, 1.0, 0.0])
    start = -boxes[0][1][3:] + 0.3 * (boxes[0][1][:3] + boxes[0][1][3:])
    goal = boxes[-1][1][:3] - 0.3 * (boxes[-1][1][:3] + boxes[-1][1][3:])
    T = uniform_durations(total_s, n_pieces)
    sigma = (np.arange(n_pieces) * n_boxes) // n_pieces
    res = solve_fixed_assignment_socp(start, goal, boxes, sigma, T, 2.0, 2.0)
    assert res.status in STATUSES
    if res.success:
        cert = _cert(res, boxes, sigma, 2.0, 2.0)
        assert cert.feasible
        traj = PiecewisePolynomial(res.durations_s, res.coefficients)
        np.testing.assert_allclose(traj.evaluate(np.array([0.0, total_s])), [start, goal],
                                   atol=1e-6)
    else:
        assert res.coefficients is None
    found = search_assignment(FixedTimeProblem(start, goal, boxes, T, 2.0, 2.0, sigma),
                              meets_matrix(boxes), SearchOptions(max_solves=60))
    assert found.stop in ("found", "exhausted", "solve_budget") and found.solves <= 60
    if found.success:
        assert found.result is not None
        assert _cert(found.result, boxes, found.sigma, 2.0, 2.0).feasible
