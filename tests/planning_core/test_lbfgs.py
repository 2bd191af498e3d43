"""Our L-BFGS: converges where it should, reports why it stopped, never trusts a NaN."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import rosen, rosen_der

from planning_core.lbfgs import minimize_lbfgs


def _rosen(x: np.ndarray) -> tuple[float, np.ndarray]:
    return float(rosen(x)), rosen_der(x)


@pytest.mark.parametrize("n", [2, 5, 10])
def test_rosenbrock_reaches_the_minimum(n):
    res = minimize_lbfgs(_rosen, np.full(n, -1.2), max_iterations=2000, ftol=0.0, gtol=1e-9)
    assert res.status == "converged" and res.success
    np.testing.assert_allclose(res.x, np.ones(n), atol=1e-6)
    assert res.f < 1e-12 and res.nfev >= res.nit > 0


def test_convex_quadratic_matches_the_linear_solve():
    rng = np.random.default_rng(3)
    M = rng.normal(size=(8, 8))
    H = M @ M.T + 8 * np.eye(8)
    c = rng.normal(size=8)

    def fun(x: np.ndarray) -> tuple[float, np.ndarray]:
        return float(0.5 * x @ H @ x - c @ x), H @ x - c

    res = minimize_lbfgs(fun, np.zeros(8), ftol=0.0, gtol=1e-7, max_iterations=500)
    assert res.success
    np.testing.assert_allclose(res.x, np.linalg.solve(H, c), atol=1e-7)


def test_non_finite_trial_points_shrink_the_step():
    """A barrier that is NaN beyond x = 1: the line search must back off, not accept it."""
    def fun(x: np.ndarray) -> tuple[float, np.ndarray]:
        if x[0] >= 1.0:
            return math.nan, np.full(1, math.nan)
        return float(-math.log(1.0 - x[0]) + 0.1 * x[0] ** 2 - 5 * x[0]), \
            np.array([1.0 / (1.0 - x[0]) + 0.2 * x[0] - 5.0])

    res = minimize_lbfgs(fun, np.array([-3.0]), gtol=1e-10, ftol=0.0, max_iterations=200)
    assert res.success and math.isfinite(res.f) and res.x[0] < 1.0
    assert abs(res.g[0]) < 1e-8


def test_non_finite_start_is_a_status():
    res = minimize_lbfgs(lambda x: (math.inf, np.zeros_like(x)), np.zeros(3))
    assert res.status == "non_finite" and not res.success and res.nfev == 1


def test_iteration_limit_is_a_status():
    res = minimize_lbfgs(_rosen, np.full(4, -1.2), max_iterations=3, ftol=0.0, gtol=0.0)
    assert res.status == "max_iterations" and res.nit == 3


def test_same_input_same_iterates():
    a = minimize_lbfgs(_rosen, np.full(6, -1.2), max_iterations=50)
    b = minimize_lbfgs(_rosen, np.full(6, -1.2), max_iterations=50)
    assert a.nfev == b.nfev and np.array_equal(a.x, b.x)
