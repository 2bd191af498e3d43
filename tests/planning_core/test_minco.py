"""MINCO s=3: continuity, the analytic one-piece solution, banded solve, exact gradients."""

import numpy as np
import pytest
from numpy.polynomial import polynomial as P

from planning_core.minco import (
    assemble_band,
    band_lu,
    band_solve,
    band_solve_transpose,
    minco_jerk_gradient,
    minco_trajectory,
)


def _dense(ab: np.ndarray) -> np.ndarray:
    n = ab.shape[0]
    M = np.zeros((n, n))
    for i in range(n):
        for j in range(max(0, i - 6), min(n, i + 7)):
            M[i, j] = ab[i, j - i + 6]
    return M


def _random_problem(rng, n_pieces):
    q = rng.normal(size=(n_pieces - 1, 3)) * 3
    T = rng.uniform(0.3, 4.0, size=n_pieces)
    return np.zeros(3), np.array([10.0, -4.0, 2.0]), q, T


def test_one_piece_is_the_analytic_minimum_jerk_curve():
    L, T = 5.0, 2.5
    res = minco_trajectory(np.zeros(3), np.array([L, 0, 0]), np.zeros((0, 3)), np.array([T]))
    # p(t) = L (10 s^3 - 15 s^4 + 6 s^5), s = t / T
    expected = np.array([0, 0, 0, 10 * L / T**3, -15 * L / T**4, 6 * L / T**5])
    np.testing.assert_allclose(res.coefficients[0, 0], expected, atol=1e-12)
    np.testing.assert_allclose(res.coefficients[0, 1:], 0.0, atol=1e-12)
    assert res.jerk_cost == pytest.approx(720 * L**2 / T**5, rel=1e-12)


@pytest.mark.parametrize("seed", range(5))
def test_pieces_pass_waypoints_with_c4_continuity(seed):
    rng = np.random.default_rng(seed)
    start, goal, q, T = _random_problem(rng, 2 + seed)
    C = minco_trajectory(start, goal, q, T).coefficients
    for i in range(len(T) - 1):
        np.testing.assert_allclose([P.polyval(T[i], C[i, a]) for a in range(3)], q[i], atol=1e-9)
        for k in range(5):
            left = [P.polyval(T[i], P.polyder(C[i, a], k)) for a in range(3)]
            right = [P.polyval(0.0, P.polyder(C[i + 1, a], k)) for a in range(3)]
            np.testing.assert_allclose(left, right, atol=1e-7 * (1 + np.abs(left).max()))
    # rest to rest
    for k in (1, 2):
        np.testing.assert_allclose([P.polyval(0, P.polyder(C[0, a], k)) for a in range(3)], 0,
                                   atol=1e-12)
        end = [P.polyval(T[-1], P.polyder(C[-1, a], k)) for a in range(3)]
        np.testing.assert_allclose(end, 0, atol=1e-7)


def test_banded_lu_matches_dense_solves():
    rng = np.random.default_rng(3)
    T = rng.uniform(0.05, 20.0, size=12)
    ab = assemble_band(T)
    M = _dense(ab)
    lu = ab.copy()
    band_lu(lu)
    rhs = rng.normal(size=(M.shape[0], 3))
    np.testing.assert_allclose(M @ band_solve(lu, rhs), rhs, atol=1e-8 * np.abs(M).max())
    np.testing.assert_allclose(M.T @ band_solve_transpose(lu, rhs), rhs,
                               atol=1e-8 * np.abs(M).max())


@pytest.mark.parametrize("seed", range(4))
def test_jerk_gradient_matches_finite_differences(seed):
    rng = np.random.default_rng(10 + seed)
    start, goal, q, T = _random_problem(rng, 3 + 2 * seed)
    J, gq, gT = minco_jerk_gradient(start, goal, q, T)
    eps = 1e-6
    for i in range(q.shape[0]):
        for a in range(3):
            qp, qm = q.copy(), q.copy()
            qp[i, a] += eps
            qm[i, a] -= eps
            fd = (minco_jerk_gradient(start, goal, qp, T)[0]
                  - minco_jerk_gradient(start, goal, qm, T)[0]) / (2 * eps)
            assert gq[i, a] == pytest.approx(fd, rel=1e-5, abs=1e-6 * max(1.0, abs(J)))
    for i in range(len(T)):
        Tp, Tm = T.copy(), T.copy()
        Tp[i] += eps
        Tm[i] -= eps
        fd = (minco_jerk_gradient(start, goal, q, Tp)[0]
              - minco_jerk_gradient(start, goal, q, Tm)[0]) / (2 * eps)
        assert gT[i] == pytest.approx(fd, rel=1e-5, abs=1e-6 * max(1.0, abs(J)))


def test_jerk_cost_matches_the_trajectory_integral():
    from planning_core.trajectory import PiecewisePolynomial

    rng = np.random.default_rng(5)
    start, goal, q, T = _random_problem(rng, 6)
    res = minco_trajectory(start, goal, q, T)
    assert PiecewisePolynomial(T, res.coefficients).jerk_cost() == pytest.approx(res.jerk_cost,
                                                                                  rel=1e-9)
