"""Fixed-assignment QP (OSQP) and MIQP (SCIP): known optimum, infeasible, timeout, certificate."""

import numpy as np
import pytest

from planning_core.assignment import resample_assignment
from planning_core.certify import certify_trajectory
from planning_core.minco import minco_trajectory
from planning_core.miqp import (
    pieces_for_miqp,
    solve_miqp,
    uniform_durations,
)
from planning_core.qp import solve_fixed_assignment_qp
from planning_core.spline_space import (
    inscribed_ball_polytope,
    spline_space,
    waypoints_to_control_points,
)
from planning_core.trajectory import PiecewisePolynomial
from tests.planning_core.corridors import GOAL, L_BOXES, L_GOAL, L_START, START, WIDE, box


def _quintic_waypoints(n, total):
    """Interior waypoints of the single rest-to-rest minimum-jerk quintic, START → GOAL."""
    s = np.arange(1, n) / n
    blend = 10 * s**3 - 15 * s**4 + 6 * s**5
    return START + blend[:, None] * (GOAL - START)


def _certify(res, polys, sigma, v_max, a_max):
    traj = PiecewisePolynomial(res.durations_s, res.coefficients)
    return certify_trajectory(traj, polys, sigma, v_max, a_max, tol=1e-6)


def test_spline_space_matches_minco_and_jerk():
    rng = np.random.default_rng(1)
    T = rng.uniform(0.3, 2.0, 5)
    q = rng.uniform(-3, 3, (4, 3))
    goal = np.array([4.0, 1.0, -2.0])
    space = spline_space(T)
    x = waypoints_to_control_points(START, goal, q, T)
    assert np.abs(space.E @ x - space.eq_rhs(START, goal)).max() < 1e-9
    J = minco_trajectory(START, goal, q, T).jerk_cost
    assert x @ space.H @ x == pytest.approx(J, rel=1e-9)


@pytest.mark.parametrize("n_facets", [6, 32, 42])
def test_inscribed_polytope_is_inside_the_ball(n_facets):
    from scipy.spatial import HalfspaceIntersection

    N, h = inscribed_ball_polytope(n_facets)
    hs = HalfspaceIntersection(np.hstack((N, -h[:, None])), np.zeros(3))
    assert np.linalg.norm(hs.intersections, axis=1).max() <= 1.0


def test_known_optimum_straight_wide_corridor():
    n, total = 4, 10.0
    T = uniform_durations(total, n)
    sigma = np.array([0, 0, 1, 1])
    expected = minco_trajectory(START, GOAL, _quintic_waypoints(n, total), T)
    assert expected.jerk_cost == pytest.approx(720 * 100 / total**5)
    qp = solve_fixed_assignment_qp(START, GOAL, WIDE, sigma, T, 4.0, 4.0, None)
    assert qp.success and qp.status == "solved"
    np.testing.assert_allclose(qp.coefficients, expected.coefficients, atol=1e-4)
    assert qp.jerk_cost == pytest.approx(expected.jerk_cost, rel=1e-4)
    mi = solve_miqp(START, GOAL, WIDE, T, 4.0, 4.0, time_limit_s=20.0)
    assert mi.success and mi.optimal
    np.testing.assert_allclose(mi.coefficients, expected.coefficients, atol=1e-4)
    assert mi.jerk_cost == pytest.approx(expected.jerk_cost, rel=1e-4)
    assert mi.segment_corridor[0] == 0 and mi.segment_corridor[-1] == 1


def test_infeasible_for_its_fixed_time():
    T = uniform_durations(2.0, 4)  # 10 m in 2 s with v_max = 1 m/s
    qp = solve_fixed_assignment_qp(START, GOAL, WIDE, np.array([0, 0, 1, 1]), T, 1.0, 4.0, None)
    assert qp.status == "infeasible" and not qp.success and qp.coefficients is None
    mi = solve_miqp(START, GOAL, WIDE, T, 1.0, 4.0, time_limit_s=20.0)
    assert mi.status == "infeasible" and not mi.success and mi.coefficients is None




def test_qp_passes_exact_certificate_on_l_corner():
    T = uniform_durations(14.0, 6)
    sigma = np.array([0, 0, 0, 1, 1, 1])
    warm = np.array([[3, 1, 1], [6, 1, 1.0], [9, 1, 1], [9, 4, 1], [9, 6.5, 1]])
    qp = solve_fixed_assignment_qp(L_START, L_GOAL, L_BOXES, sigma, T, 2.0, 2.0, warm)
    assert qp.success
    cert = _certify(qp, L_BOXES, sigma, 2.0, 2.0)
    assert cert.feasible and cert.max_corridor_violation_m == 0.0
    assert cert.max_velocity_violation == 0.0 and cert.max_acceleration_violation == 0.0
    d2 = float(np.sum((L_GOAL - L_START) ** 2))
    assert qp.jerk_cost > 720 * d2 / 14.0**5  # the unconstrained straight quintic cuts the corner


def test_miqp_l_shape_picks_assignment_and_certifies():
    T = uniform_durations(14.0, 6)
    mi = solve_miqp(L_START, L_GOAL, L_BOXES, T, 2.0, 2.0, time_limit_s=20.0)
    assert mi.success and mi.optimal, mi.status
    assert mi.segment_corridor[0] == 0 and mi.segment_corridor[-1] == 1
    assert np.all(np.diff(mi.segment_corridor) >= 0)
    assert _certify(mi, L_BOXES, mi.segment_corridor, 2.0, 2.0).feasible
    qp = solve_fixed_assignment_qp(L_START, L_GOAL, L_BOXES, mi.segment_corridor, T, 2.0, 2.0, None)
    assert mi.jerk_cost <= qp.jerk_cost * (1 + 1e-3)  # SOC limits are looser than polytopes


def _zigzag(k):
    boxes = []
    for j in range(k):
        x0 = 3.0 * j
        y0 = 0.0 if j % 2 == 0 else 1.5
        boxes.append(box([x0, y0, 0], [x0 + 4.0, y0 + 2.0, 2]))
    return boxes


def test_timeout_returns_a_status_and_the_incumbent():
    boxes = _zigzag(6)
    goal = np.array([3.0 * 5 + 2.0, 2.5, 1.0])
    start = np.array([1.0, 1.0, 1.0])
    n = pieces_for_miqp(len(boxes))
    T = uniform_durations(16.0, n)
    sigma = resample_assignment(np.ones(6), np.arange(6), T)
    qp = solve_fixed_assignment_qp(start, goal, boxes, sigma, T, 2.0, 2.0, None,
                                   margin_m=4e-5, limit_margin=4e-5)
    assert qp.success
    bare = solve_miqp(start, goal, boxes, T, 2.0, 2.0, time_limit_s=0.01)
    assert bare.status.startswith("time_limit") and not bare.optimal
    if bare.status == "time_limit_no_solution":
        assert bare.coefficients is None and not bare.success
    seeded = solve_miqp(start, goal, boxes, T, 2.0, 2.0, time_limit_s=0.01,
                        incumbent=(qp.waypoints_m, sigma))
    assert seeded.incumbent_accepted
    assert seeded.status in ("time_limit", "optimal") and seeded.success
    assert seeded.jerk_cost <= qp.jerk_cost * (1 + 1e-6)
    assert seeded.gap >= 0.0


def test_gurobi_backend_finds_the_known_optimum():
    pytest.importorskip("gurobipy")
    n, total = 4, 10.0  # 72 + 8 variables: inside the pip licence's 200-variable limit
    T = uniform_durations(total, n)
    expected = minco_trajectory(START, GOAL, _quintic_waypoints(n, total), T)
    mi = solve_miqp(START, GOAL, WIDE, T, 4.0, 4.0, time_limit_s=20.0, solver="gurobi")
    assert mi.success and mi.optimal, mi.status
    np.testing.assert_allclose(mi.coefficients, expected.coefficients, atol=1e-4)
    assert mi.jerk_cost == pytest.approx(expected.jerk_cost, rel=1e-4)
    slow = solve_miqp(START, GOAL, WIDE, T, 1.0, 4.0, time_limit_s=20.0, solver="gurobi")
    assert slow.status == "infeasible" and not slow.success and slow.coefficients is None


def test_gurobi_over_the_licence_is_a_status_not_an_exception():
    pytest.importorskip("gurobipy")
    boxes = _zigzag(6)
    T = uniform_durations(16.0, pieces_for_miqp(len(boxes)))
    mi = solve_miqp(np.array([1.0, 1.0, 1.0]), np.array([17.0, 2.5, 1.0]), boxes, T, 2.0, 2.0,
                    time_limit_s=5.0, solver="gurobi")
    assert mi.status in ("licence_limit", "optimal", "time_limit"), mi.status
    if mi.status == "licence_limit":  # the pip wheel's size-limited licence
        assert not mi.success and mi.coefficients is None
    else:  # a full licence
        assert mi.success


def test_unknown_solver_is_refused():
    with pytest.raises(ValueError, match="solver"):
        solve_miqp(START, GOAL, WIDE, uniform_durations(10.0, 4), 4.0, 4.0, solver="cplex")
