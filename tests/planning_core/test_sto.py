"""STO: exact gradients of every penalty, the time map, frozen variables, convergence."""

import numpy as np
import pytest

from planning_core.sto import (
    PENALTY_KINDS,
    StoParams,
    StoProblem,
    T_to_tau,
    optimise_sto,
    sto_objective,
    tau_to_T,
)
from planning_core.time_map import dT_dtau as _dT_dtau


def _box(lo, hi):
    A = np.vstack((np.eye(3), -np.eye(3)))
    return A, np.concatenate((hi, -np.asarray(lo, float)))


def _two_box_problem(v_max=2.0, a_max=2.0):
    A0, b0 = _box([0, 0, 0], [6, 2, 2])
    A1, b1 = _box([4, 0, 0], [6, 8, 2])
    A = np.stack((A0, A1))
    b = np.stack((b0, b1))
    return StoProblem(np.array([1.0, 1, 1]), np.array([5.0, 7, 1]), A, b,
                      np.array([0, 0, 1, 1]), v_max, a_max)


def _objective(problem, q, T, kind, weights=(1.0, 0.5, 30.0, 20.0, 10.0), integral=0):
    head = np.zeros((3, 3))
    head[0] = problem.start_m
    tail = np.zeros((3, 3))
    tail[0] = problem.goal_m
    gq = np.zeros_like(q)
    gT = np.zeros_like(T)
    viol = np.zeros(3)
    f, _ = sto_objective(q, T, head, tail, problem.polytope_A, problem.polytope_b,
                         problem.segment_corridor, 12, *weights, 1.0, 1.0, kind, 0.05, gq, gT,
                         viol, integral)
    return f, gq, gT, viol


@pytest.mark.parametrize("integral", [0, 1])
@pytest.mark.parametrize("penalty", sorted(PENALTY_KINDS))
def test_objective_gradient_matches_finite_differences(penalty, integral):
    problem = _two_box_problem()
    kind = PENALTY_KINDS[penalty]
    # waypoints pushed outside the corridor and short times, so every penalty is active
    q = np.array([[3.0, 2.3, 1.0], [5.5, 1.0, 2.2], [6.4, 4.0, 1.0]])
    T = np.array([0.9, 1.1, 1.0, 1.3])
    f, gq, gT, viol = _objective(problem, q, T, kind, integral=integral)
    assert np.all(viol > 0), "test point must activate all three penalties"
    eps = 1e-7
    for i in range(q.shape[0]):
        for a in range(3):
            qp, qm = q.copy(), q.copy()
            qp[i, a] += eps
            qm[i, a] -= eps
            fd = (_objective(problem, qp, T, kind, integral=integral)[0]
                  - _objective(problem, qm, T, kind, integral=integral)[0]) / (2 * eps)
            assert gq[i, a] == pytest.approx(fd, rel=2e-4, abs=2e-4)
    for i in range(len(T)):
        Tp, Tm = T.copy(), T.copy()
        Tp[i] += eps
        Tm[i] -= eps
        fd = (_objective(problem, q, Tp, kind, integral=integral)[0]
              - _objective(problem, q, Tm, kind, integral=integral)[0]) / (2 * eps)
        assert gT[i] == pytest.approx(fd, rel=2e-4, abs=2e-4)


def test_time_map_is_smooth_positive_and_invertible():
    tau = np.linspace(-8, 8, 1601)
    T = tau_to_T(tau)
    assert np.all(T > 0)
    np.testing.assert_allclose(T_to_tau(T), tau, atol=1e-9)
    h = 1e-6
    fd = (tau_to_T(tau + h) - tau_to_T(tau - h)) / (2 * h)
    np.testing.assert_allclose(_dT_dtau(tau), fd, rtol=1e-6, atol=1e-8)
    # C2 at 0: second differences from both sides agree
    d2 = lambda x: (tau_to_T(np.array([x + 1e-4]))[0] - 2 * tau_to_T(np.array([x]))[0]  # noqa: E731
                    + tau_to_T(np.array([x - 1e-4]))[0]) / 1e-8
    assert d2(-1e-3) == pytest.approx(d2(1e-3), rel=1e-2)


def test_sto_reaches_sampled_feasibility_in_a_bent_corridor():
    problem = _two_box_problem()
    q0 = np.array([[3.0, 1.0, 1.0], [5.0, 1.0, 1.0], [5.0, 4.0, 1.0]])
    res = optimise_sto(problem, q0, np.full(4, 1.5), StoParams())
    assert res.success, res
    assert max(res.sampled_violation) <= 1e-4
    assert res.durations_s.sum() > 4.0  # 8 m of corridor at <= 2 m/s


def test_frozen_variables_keep_their_values():
    problem = _two_box_problem()
    q0 = np.array([[3.0, 1.0, 1.0], [5.0, 1.0, 1.0], [5.0, 4.0, 1.0]])
    T0 = np.array([2.0, 1.5, 1.5, 2.0])
    free_q = np.array([True, False, False])
    free_T = np.array([False, False, True, True])
    res = optimise_sto(problem, q0, T0, StoParams(), free_waypoints=free_q, free_durations=free_T)
    np.testing.assert_array_equal(res.waypoints_m[1:], q0[1:])
    np.testing.assert_allclose(res.durations_s[:2], T0[:2], rtol=1e-12)
    assert not np.allclose(res.waypoints_m[0], q0[0])


def _python_reference_sto(problem, q0, T0, params):
    """STO as it ran before the compiled driver: the Python L-BFGS (`minimize_lbfgs`) over a
    Python objective wrapper, phase by phase. Returns (waypoints, durations, evaluations)."""
    import math

    from planning_core.lbfgs import minimize_lbfgs
    from planning_core.sto import _HUGE, WALL_WEIGHT, iterate_bounds

    n = T0.shape[0]
    head = np.zeros((3, 3))
    head[0] = problem.start_m
    tail = np.zeros((3, 3))
    tail[0] = problem.goal_m
    q = q0.copy()
    tau = T_to_tau(T0)
    gq, gT, viol = np.zeros_like(q), np.zeros(n), np.zeros(3)
    weights = [params.weight_corridor, params.weight_velocity, params.weight_acceleration]
    q_lo, q_hi, t_hi = iterate_bounds(problem, q0, T0)
    x_lo = np.concatenate((np.tile(q_lo, n - 1), np.full(n, T_to_tau(np.array([1e-3]))[0])))
    x_hi = np.concatenate((np.tile(q_hi, n - 1), np.full(n, T_to_tau(np.array([t_hi]))[0])))
    v_lim = problem.v_max * (1 - params.limit_margin)
    a_lim = problem.a_max * (1 - params.limit_margin)
    nfev = [0]

    def fun(x):
        xc = np.clip(x, x_lo, x_hi)
        q.reshape(-1)[:] = xc[: 3 * (n - 1)]
        tau[:] = xc[3 * (n - 1):]
        viol[:] = 0.0
        nfev[0] += 1
        f, _ = sto_objective(q, tau_to_T(tau), head, tail, problem.polytope_A,
                             problem.polytope_b, problem.segment_corridor,
                             params.samples_per_piece, params.weight_jerk, params.weight_time,
                             *weights, v_lim, a_lim, PENALTY_KINDS[params.penalty],
                             params.corridor_margin_m, gq, gT, viol, 0)
        grad = np.concatenate((gq.reshape(-1), gT * _dT_dtau(tau)))
        if not (np.isfinite(f) and np.all(np.isfinite(grad))):
            return _HUGE, np.zeros_like(x)
        outside = x - xc
        if np.any(outside):
            grad[outside != 0] = 0.0
            f += WALL_WEIGHT * math.fsum(outside * outside)
            grad += 2.0 * WALL_WEIGHT * outside
        return f, grad

    x = np.concatenate((q.reshape(-1), tau))
    for _ in range(params.max_phases):
        res = minimize_lbfgs(fun, x, memory=params.memory,
                             max_iterations=params.max_iterations_per_phase,
                             ftol=params.ftol, gtol=params.gtol)
        fun(res.x)
        x = np.clip(res.x, x_lo, x_hi)
        fun(x)
        if max(viol) <= params.tolerance:
            break
        weights = [w * params.weight_growth for w in weights]
    fun(x)
    return q.copy(), tau_to_T(tau), nfev[0]


def test_compiled_sto_driver_matches_the_python_lbfgs_bit_for_bit():
    """The whole-phase compiled L-BFGS is the Python `minimize_lbfgs` moved into numba: same
    iterates, same evaluations, to the last bit."""
    problem = _two_box_problem()
    q0 = np.array([[3.0, 1.0, 1.0], [5.0, 1.0, 1.0], [5.0, 4.0, 1.0]])
    T0 = np.full(4, 1.5)
    params = StoParams()
    res = optimise_sto(problem, q0, T0, params)
    q_ref, T_ref, nfev_ref = _python_reference_sto(problem, q0, T0, params)
    assert res.evaluations == nfev_ref
    np.testing.assert_array_equal(res.waypoints_m, q_ref)
    np.testing.assert_array_equal(res.durations_s, T_ref)
