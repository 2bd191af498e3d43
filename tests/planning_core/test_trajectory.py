"""PiecewisePolynomial: evaluation, clamping, Bézier control points, jerk cost, JSON."""

from __future__ import annotations

import json
from math import comb

import numpy as np
import numpy.polynomial.polynomial as P
import pytest

from planning_core.errors import PlanningError
from planning_core.trajectory import PiecewisePolynomial, TrajectoryError


def random_traj(rng: np.random.Generator, n: int = 4, degree: int = 5, t0: float = 0.0):
    return PiecewisePolynomial(
        rng.uniform(0.3, 2.5, n), rng.normal(size=(n, 3, degree + 1)), t0
    )


def hermite_traj(rng: np.random.Generator, n: int = 4, t0: float = 1.5) -> PiecewisePolynomial:
    """Quintic pieces matching random position/velocity/acceleration at knots: C² overall,
    at rest (v = a = 0) at both ends."""
    durations = rng.uniform(0.5, 2.0, n)
    states = rng.normal(size=(n + 1, 3, 3))  # knot, derivative order, axis
    states[0, 1:] = 0.0
    states[-1, 1:] = 0.0
    coeffs = np.zeros((n, 3, 6))
    for i, T in enumerate(durations):
        rows = []
        for t in (0.0, T):
            for k in range(3):
                rows.append(
                    [0.0 if j < k else np.prod(np.arange(j - k + 1, j + 1)) * t ** (j - k)
                     for j in range(6)]
                )
        M = np.array(rows)
        rhs = np.concatenate([states[i], states[i + 1]])  # (6, 3)
        coeffs[i] = np.linalg.solve(M, rhs).T
    return PiecewisePolynomial(durations, coeffs, t0)


def de_casteljau(ctrl: np.ndarray, s: float) -> np.ndarray:
    pts = ctrl.copy()
    while pts.shape[0] > 1:
        pts = (1.0 - s) * pts[:-1] + s * pts[1:]
    return pts[0]


def test_evaluate_matches_numpy_polynomial():
    rng = np.random.default_rng(1)
    tr = random_traj(rng, n=5, t0=2.0)
    breaks = tr.breakpoints_s
    assert breaks.shape == (6,)
    assert breaks[0] == 2.0 and np.isclose(breaks[-1], tr.end_time_s)
    assert np.isclose(tr.total_time_s, tr.durations_s.sum())
    t = rng.uniform(breaks[0], breaks[-1], 200)
    for k in range(4):
        got = tr.evaluate(t, derivative=k)
        assert got.shape == (200, 3)
        for m, tm in enumerate(t):
            i = int(np.searchsorted(breaks, tm, side="right") - 1)
            for a in range(3):
                c = P.polyder(tr.coefficients[i, a], k) if k else tr.coefficients[i, a]
                assert np.isclose(got[m, a], P.polyval(tm - breaks[i], c), rtol=1e-10, atol=1e-10)


def test_derivative_coefficients_match_polyder():
    rng = np.random.default_rng(2)
    tr = random_traj(rng, n=3)
    for k in range(8):
        dc = tr.derivative_coefficients(k)
        assert dc.shape == (3, 3, max(6 - k, 1))
        for i in range(3):
            for a in range(3):
                ref = P.polyder(tr.coefficients[i, a], k)
                np.testing.assert_allclose(dc[i, a, : ref.size], ref)


def test_clamping_before_start_and_after_end():
    rng = np.random.default_rng(3)
    tr = hermite_traj(rng, t0=1.5)
    before = np.array([-100.0, 0.0, 1.5 - 1e-9])
    after = np.array([tr.end_time_s + 1e-9, tr.end_time_s + 50.0])
    np.testing.assert_allclose(tr.evaluate(before), np.tile(tr.start_m, (3, 1)))
    np.testing.assert_allclose(tr.evaluate(after), np.tile(tr.end_m, (2, 1)))
    for k in (1, 2, 3):
        assert np.all(tr.evaluate(before, k) == 0.0)
        assert np.all(tr.evaluate(after, k) == 0.0)
    # the curve joins the wait and the hover continuously
    np.testing.assert_allclose(tr.evaluate([1.5, tr.end_time_s]), [tr.start_m, tr.end_m])
    np.testing.assert_allclose(tr.evaluate(tr.end_time_s - 1e-7), [tr.end_m], atol=1e-6)


def test_continuity_at_breakpoints():
    rng = np.random.default_rng(4)
    tr = hermite_traj(rng, n=5)
    inner = tr.breakpoints_s[1:-1]
    eps = 1e-7
    for k in range(3):
        left = tr.evaluate(inner - eps, k)
        right = tr.evaluate(inner + eps, k)
        at = tr.evaluate(inner, k)
        np.testing.assert_allclose(left, right, atol=1e-4)
        np.testing.assert_allclose(at, right, atol=1e-4)
    # the jerk is not continuous for generic Hermite data: this check can fail
    jl, jr = tr.evaluate(inner - eps, 3), tr.evaluate(inner + eps, 3)
    assert np.max(np.abs(jl - jr)) > 1e-3


@pytest.mark.parametrize("derivative", [0, 1, 2, 3])
def test_bezier_control_points_reproduce_curve_and_hull(derivative: int):
    rng = np.random.default_rng(5 + derivative)
    tr = random_traj(rng, n=4, t0=0.7)
    ctrl = tr.bezier_control_points(derivative)
    assert ctrl.shape == (4, 6 - derivative, 3)
    breaks = tr.breakpoints_s
    dirs = rng.normal(size=(20, 3))
    for i in range(4):
        s = np.linspace(0.0, 1.0, 41)
        curve = tr.evaluate(breaks[i] + s * tr.durations_s[i] * (1 - 1e-12), derivative)
        casteljau = np.array([de_casteljau(ctrl[i], sv) for sv in s])
        np.testing.assert_allclose(casteljau, curve, rtol=1e-9, atol=1e-9)
        n = ctrl.shape[1] - 1
        bern = np.array([[comb(n, j) * sv**j * (1 - sv) ** (n - j) for j in range(n + 1)]
                         for sv in s])
        np.testing.assert_allclose(bern @ ctrl[i], curve, rtol=1e-9, atol=1e-9)
        # convex hull: the support function of the curve never exceeds the control polygon's
        dense = tr.evaluate(breaks[i] + np.linspace(0, 1, 2001) * tr.durations_s[i] * (1 - 1e-12),
                            derivative)
        assert np.all((dense @ dirs.T).max(axis=0) <= (ctrl[i] @ dirs.T).max(axis=0) + 1e-9)


def test_jerk_cost_matches_quadrature():
    rng = np.random.default_rng(6)
    tr = random_traj(rng, n=3, t0=-1.0)
    total = 0.0
    for i, T in enumerate(tr.durations_s):
        t = np.linspace(tr.breakpoints_s[i], tr.breakpoints_s[i + 1], 20001)
        j = tr.evaluate(t[:-1] + 0.5 * np.diff(t), 3)  # midpoint rule
        total += np.sum(np.sum(j**2, axis=1)) * (T / 20000)
    assert np.isclose(tr.jerk_cost(), total, rtol=1e-6)
    low = PiecewisePolynomial([1.0], np.ones((1, 3, 3)))
    assert low.jerk_cost() == 0.0


def test_json_round_trip_and_with_t0():
    rng = np.random.default_rng(7)
    tr = random_traj(rng, n=3, t0=4.25)
    doc = json.loads(json.dumps(tr.to_json()))
    assert set(doc) == {"t0_s", "durations_s", "coefficients"}
    assert len(doc["coefficients"]) == 3 and len(doc["coefficients"][0]) == 3
    assert len(doc["coefficients"][0][0]) == 6
    back = PiecewisePolynomial.from_json(doc)
    assert back.t0_s == tr.t0_s
    np.testing.assert_array_equal(back.durations_s, tr.durations_s)
    np.testing.assert_array_equal(back.coefficients, tr.coefficients)
    shifted = tr.with_t0(10.0)
    assert shifted.t0_s == 10.0 and np.isclose(shifted.end_time_s, 10.0 + tr.total_time_s)
    np.testing.assert_allclose(shifted.evaluate([10.5]), tr.evaluate([4.75]))


@pytest.mark.parametrize(
    ("durations", "coefficients"),
    [
        ([1.0, 0.0], np.zeros((2, 3, 6))),
        ([1.0, -1.0], np.zeros((2, 3, 6))),
        ([1.0, np.inf], np.zeros((2, 3, 6))),
        ([1.0], np.full((1, 3, 6), np.nan)),
        ([1.0, 2.0], np.zeros((3, 3, 6))),
        ([1.0], np.zeros((1, 2, 6))),
        ([], np.zeros((0, 3, 6))),
        ([[1.0]], np.zeros((1, 3, 6))),
    ],
)
def test_validation(durations, coefficients):
    with pytest.raises(TrajectoryError) as err:
        PiecewisePolynomial(np.asarray(durations, dtype=float), coefficients)
    assert isinstance(err.value, PlanningError)


def test_from_json_rejects_bad_documents():
    good = {"t0_s": 0.0, "durations_s": [1.0], "coefficients": np.zeros((1, 3, 6)).tolist()}
    for bad in (
        {**good, "extra": 1},
        {"t0_s": 0.0, "durations_s": [1.0]},
        {**good, "t0_s": "zero"},
        {**good, "coefficients": [[[0, 0], [0]]]},
        [1, 2],
    ):
        with pytest.raises(TrajectoryError):
            PiecewisePolynomial.from_json(bad)  # type: ignore[arg-type]


def test_general_degree_and_start_end():
    tr = PiecewisePolynomial([2.0], np.array([[[1.0, 1.0], [0.0, -1.0], [3.0, 0.0]]]))
    assert tr.degree == 1 and tr.num_pieces == 1
    np.testing.assert_allclose(tr.start_m, [1.0, 0.0, 3.0])
    np.testing.assert_allclose(tr.end_m, [3.0, -2.0, 3.0])
    np.testing.assert_allclose(tr.evaluate([1.0], 1), [[1.0, -1.0, 0.0]])
    assert tr.bezier_control_points().shape == (1, 2, 3)
    assert np.all(tr.evaluate([0.5], 2) == 0.0)
