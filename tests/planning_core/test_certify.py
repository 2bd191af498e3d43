"""Exact certificates: polynomial maxima, dynamic/corridor feasibility, pair separation."""

from __future__ import annotations

import numpy as np
import numpy.polynomial.polynomial as P
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from planning_core.certify import (
    certify_trajectory,
    max_on_intervals,
    min_separation,
    min_separation_matrix,
    poly_square_sum,
)
from planning_core.errors import CertificateError
from planning_core.trajectory import PiecewisePolynomial

# ----------------------------------------------------------------------------- max_on_intervals

DENSE = 20001


def check_max(p: np.ndarray, T: float) -> None:
    """The exact max is ≥ every dense sample and within a second-order bound of the best one."""
    value, arg = max_on_intervals(p[None, :], np.array([T]))
    value, arg = float(value[0]), float(arg[0])
    assert 0.0 <= arg <= T
    q = p * T ** np.arange(p.size)  # the same polynomial in s = t / T
    scale = float(np.sum(np.abs(q)))  # bounds |q| on [0, 1]
    rnd = 1e-11 * scale + 1e-300
    assert abs(value - P.polyval(arg, p)) <= rnd
    s = np.linspace(0.0, 1.0, DENSE)
    dense = P.polyval(s * T, p)
    assert np.all(dense <= value + rnd)
    # at an interior maximum q' = 0, so the nearest sample is within max|q''| h²/2 of it
    m2 = float(np.sum(np.abs(q[2:]) * np.arange(2, p.size) * np.arange(1, p.size - 1)))
    h = 0.5 / (DENSE - 1)
    assert value <= dense.max() + 0.5 * m2 * h * h + rnd


lengths_st = st.floats(-3.0, 3.0).map(lambda e: 10.0**e)
coef_st = st.floats(-10.0, 10.0, allow_nan=False, allow_infinity=False)


@st.composite
def polynomial_cases(draw: st.DrawFn) -> tuple[np.ndarray, float]:
    """Random polynomials (power coefficients in t, interval length T), incl. degenerate ones."""
    T = draw(lengths_st)
    kind = draw(st.sampled_from(["generic", "leading_zero", "tiny_lead", "constant", "roots"]))
    degree = draw(st.integers(0, 10))
    if kind == "constant":
        q = np.zeros(degree + 1)
        q[0] = draw(coef_st)
    elif kind == "roots":  # repeated roots of q or q' inside [0, 1]: flat maxima and inflections
        r = draw(st.lists(st.floats(0.0, 1.0), min_size=1, max_size=3))
        mult = draw(st.lists(st.integers(1, 3), min_size=len(r), max_size=len(r)))
        roots = np.repeat(r, mult)
        q = P.polyfromroots(roots) * draw(st.sampled_from([-1.0, 1.0]))
        if draw(st.booleans()):
            q = P.polyint(q, k=draw(coef_st))
    else:
        q = np.array(draw(st.lists(coef_st, min_size=degree + 1, max_size=degree + 1)))
        if kind == "leading_zero":
            q[max(1, degree - draw(st.integers(0, 3))) :] = 0.0
        elif kind == "tiny_lead":
            q[-1] = draw(st.sampled_from([1e-13, -1e-12, 1e-15, 3e-14])) * (1 + abs(q).max())
    in_s = draw(st.booleans())  # shape fixed on [0, 1] or fixed in t (dominated by high powers)
    p = q / T ** np.arange(q.size) if in_s else q
    return p, T


@settings(max_examples=300, deadline=None)
@given(polynomial_cases())
def test_max_on_intervals_against_dense_sampling(case: tuple[np.ndarray, float]):
    check_max(*case)


def test_max_on_intervals_known_values():
    # -(t - 0.3)^2 on [0, 1]: max 0 at 0.3;  t^3 - t on [0, 2]: max 6 at 2;  constant 4
    c = np.array([[-0.09, 0.6, -1.0, 0.0], [0.0, -1.0, 0.0, 1.0], [4.0, 0.0, 0.0, 0.0]])
    v, t = max_on_intervals(c, np.array([1.0, 2.0, 5.0]))
    np.testing.assert_allclose(v, [0.0, 6.0, 4.0], atol=1e-14)
    np.testing.assert_allclose(t[:2], [0.3, 2.0])
    # a flat maximum at a triple critical point: 1 - (t - 2)^4 on [0, 3]
    p = P.polyadd([1.0], -P.polypow([-2.0, 1.0], 4))
    v, t = max_on_intervals(p[None], np.array([3.0]))
    assert abs(v[0] - 1.0) < 1e-12 and abs(t[0] - 2.0) < 1e-3


def test_max_on_intervals_batch_equals_single():
    rng = np.random.default_rng(11)
    c = rng.normal(size=(40, 9))
    for b in range(40):  # mixed effective degrees in one batch
        c[b, 9 - b % 9 :] = 0.0
    T = 10.0 ** rng.uniform(-2, 2, 40)
    v, t = max_on_intervals(c, T)
    for b in range(40):
        vb, _ = max_on_intervals(c[b : b + 1], T[b : b + 1])
        assert v[b] == pytest.approx(vb[0], rel=1e-12, abs=1e-12)
        assert P.polyval(t[b], c[b]) == pytest.approx(v[b], rel=1e-9, abs=1e-9)
    assert max_on_intervals(np.zeros((0, 6)), np.zeros(0))[0].shape == (0,)


@pytest.mark.parametrize(
    ("coeffs", "lengths"),
    [(np.ones(6), np.ones(1)), (np.ones((2, 6)), np.ones(3)), (np.ones((1, 3)), -np.ones(1)),
     (np.full((1, 3), np.nan), np.ones(1)), (np.ones((1, 0)), np.ones(1))],
)
def test_max_on_intervals_rejects_bad_input(coeffs, lengths):
    with pytest.raises(CertificateError):
        max_on_intervals(coeffs, lengths)


# ----------------------------------------------------------------------------- certify_trajectory

BOX = (np.vstack([np.eye(3), -np.eye(3)]), np.array([1.0, 1.0, 1.0, 0.0, 0.0, 0.0]))


def min_jerk_piece(a: np.ndarray, b: np.ndarray, T: float) -> np.ndarray:
    """(3, 6) rest-to-rest quintic from a to b: a + (b - a)(10s³ − 15s⁴ + 6s⁵), s = t / T."""
    shape = np.array([0.0, 0.0, 0.0, 10.0, -15.0, 6.0]) / T ** np.arange(6)
    return a[:, None] * np.eye(6)[0] + (b - a)[:, None] * shape


def test_min_jerk_speed_and_acceleration_are_exact():
    a, b, c = np.array([0.1, 0.1, 0.5]), np.array([0.9, 0.5, 0.5]), np.array([0.9, 0.9, 0.9])
    T = np.array([2.0, 0.5])
    pieces = np.stack([min_jerk_piece(a, b, T[0]), min_jerk_piece(b, c, T[1])])
    traj = PiecewisePolynomial(T, pieces)
    cert = certify_trajectory(traj, [BOX], [0, 0], v_max=1.0, a_max=2.0)
    L = np.array([np.linalg.norm(b - a), np.linalg.norm(c - b)])
    np.testing.assert_allclose(cert.piece_speed_max, 1.875 * L / T, rtol=1e-12)
    np.testing.assert_allclose(cert.piece_acc_max, 10 / np.sqrt(3) * L / T**2, rtol=1e-10)
    assert cert.max_speed == pytest.approx(1.875 * L[1] / T[1], rel=1e-12)
    assert cert.max_velocity_violation == pytest.approx(1.875 * L[1] / T[1] - 1.0, rel=1e-10)
    assert cert.max_acceleration_violation == pytest.approx(
        10 / np.sqrt(3) * L[1] / T[1] ** 2 - 2.0, rel=1e-10
    )
    assert cert.max_corridor_violation_m == 0.0 and not cert.feasible
    assert cert.method == "exact" and cert.violating_pieces.tolist() == [1]
    slower = PiecewisePolynomial(
        4 * T, np.stack([min_jerk_piece(a, b, 4 * T[0]), min_jerk_piece(b, c, 4 * T[1])])
    )
    slow = certify_trajectory(slower, [BOX], [0, 0], 1.0, 2.0)
    assert slow.feasible and slow.violating_pieces.size == 0
    assert slow.to_json() == {"method": "exact", "feasible": True}
    assert set(slow.metrics()) == {"max_speed", "max_acceleration", "max_velocity_violation",
                                   "max_acceleration_violation", "max_corridor_violation_m"}


def test_corridor_violation_of_a_curve_poking_out_of_a_box():
    T = 1.0
    poke = np.zeros((3, 6))
    poke[0, :3] = [0.5, 2.4, -2.4]  # x = 0.5 + 2.4 t (1 - t): peaks at 1.1 when t = 0.5
    poke[1, 0] = poke[2, 0] = 0.5
    inside = np.zeros((3, 6))
    inside[:, 0] = 0.5
    inside[1, 1:3] = [0.8, -0.8]
    traj = PiecewisePolynomial([T, 1.0], np.stack([poke, inside]))
    scaled_box = (BOX[0] * np.array([[2.0], [1.0], [3.0], [1.0], [0.5], [1.0]]),
                  BOX[1] * np.array([2.0, 1.0, 3.0, 1.0, 0.5, 1.0]))
    big_box = (BOX[0], np.array([2.0, 2.0, 2.0, 1.0, 1.0, 1.0]))
    cert = certify_trajectory(traj, [scaled_box, big_box], [0, 0], v_max=10.0, a_max=10.0)
    np.testing.assert_allclose(cert.piece_corridor_violation_m, [0.1, 0.0], atol=1e-12)
    assert cert.max_corridor_violation_m == pytest.approx(0.1, abs=1e-12)
    assert not cert.feasible and cert.violating_pieces.tolist() == [0]
    ok = certify_trajectory(traj, [scaled_box, big_box], [1, 0], v_max=10.0, a_max=10.0)
    assert ok.feasible and ok.max_corridor_violation_m == 0.0
    assert certify_trajectory(traj, [scaled_box], [0, 0], 10.0, 10.0, tol=0.11).feasible
    # a tilted face x + y ≤ 1 (unnormalised) and the line (t, t, 0): leaves it by 1/√2 at t = 1
    line = np.zeros((1, 3, 6))
    line[0, :2, 1] = 1.0
    cert = certify_trajectory(PiecewisePolynomial([1.0], line), [(np.array([[3.0, 3.0, 0.0]]),
                              np.array([3.0]))], [0], 10.0, 10.0)
    assert cert.max_corridor_violation_m == pytest.approx(1 / np.sqrt(2), rel=1e-12)


@pytest.mark.parametrize("seed", range(6))
def test_certificate_against_dense_sampling(seed: int):
    rng = np.random.default_rng(seed)
    n = 5
    traj = PiecewisePolynomial(rng.uniform(0.2, 3.0, n), rng.normal(size=(n, 3, 6)) * 0.5)
    polys = [(rng.normal(size=(m, 3)), rng.uniform(0.5, 2.0, m)) for m in (4, 6, 7)]
    sigma = rng.integers(0, 3, n)
    cert = certify_trajectory(traj, polys, sigma.tolist(), v_max=1.0, a_max=1.0)
    for i in range(n):
        t = traj.breakpoints_s[i] + np.linspace(0, 1, 40001) * traj.durations_s[i] * (1 - 1e-13)
        speed = np.linalg.norm(traj.evaluate(t, 1), axis=1)
        acc = np.linalg.norm(traj.evaluate(t, 2), axis=1)
        A, b = polys[sigma[i]]
        dist = ((traj.evaluate(t) @ A.T - b) / np.linalg.norm(A, axis=1)).max()
        for exact, dense in ((cert.piece_speed_max[i], speed.max()),
                             (cert.piece_acc_max[i], acc.max()),
                             (cert.piece_corridor_violation_m[i], max(dist, 0.0))):
            assert dense <= exact + 1e-9 * (1 + exact)
            assert exact <= dense + 1e-7 * (1 + exact)
    assert cert.max_speed == cert.piece_speed_max.max()
    assert cert.max_velocity_violation == max(0.0, cert.max_speed - 1.0)


def test_certificate_rejects_bad_corridors():
    traj = PiecewisePolynomial([1.0, 1.0], np.zeros((2, 3, 6)))
    for polys, sigma in (
        ([BOX], [0]),
        ([BOX], [0, 1]),
        ([BOX], [0.0, 0.0]),
        ([(np.zeros((1, 3)), np.ones(1))], [0, 0]),
        ([(np.ones((2, 2)), np.ones(2))], [0, 0]),
        ([(np.ones((2, 3)), np.ones(3))], [0, 0]),
        ([(np.ones((1, 3)), np.array([np.inf]))], [0, 0]),
    ):
        with pytest.raises(CertificateError):
            certify_trajectory(traj, polys, sigma, 1.0, 1.0)


# ----------------------------------------------------------------------------- separation


def line(start, velocity, T: float, t0: float = 0.0) -> PiecewisePolynomial:
    c = np.zeros((1, 3, 6))
    c[0, :, 0], c[0, :, 1] = start, velocity
    return PiecewisePolynomial([T], c, t0)


def test_crossing_lines_analytic():
    a = line([-1, 0, 0], [1, 0, 0], 2.0)
    b = line([0, -1, 0.5], [0, 1, 0], 2.0)
    d, t = min_separation(a, b)
    assert d == pytest.approx(0.5, abs=1e-12) and t == pytest.approx(1.0, abs=1e-9)
    # b starts late (waits at (0, -2, 0.3) until 0.5 s) and is twice as fast:
    # |Δ|² = (t-1)² + (3-2t)² + 0.09 on [0.5, 2], minimal at t = 1.4
    b = line([0, -2, 0.3], [0, 2, 0], 2.0, t0=0.5)
    d, t = min_separation(a, b)
    assert d == pytest.approx(np.sqrt(0.29), abs=1e-12) and t == pytest.approx(1.4, abs=1e-9)
    d2, t2 = min_separation(b, a)
    assert d2 == pytest.approx(d, abs=1e-14) and t2 == pytest.approx(t, abs=1e-12)


def test_separation_while_waiting_and_hovering():
    waiting = line([0, 0, 0], [0, 0, 1], 1.0, t0=10.0)  # waits at the origin until 10 s
    passing = line([-2, 0.25, 0], [1, 0, 0], 4.0)  # passes it at 2 s, hovers at (2, .25, 0)
    for pair in ((waiting, passing), (passing, waiting)):
        d, t = min_separation(*pair)
        assert d == pytest.approx(0.25, abs=1e-12) and t == pytest.approx(2.0, abs=1e-9)
    # the late climber passes right next to the hovering vehicle
    climber = line([2, 0.0, -1], [0, 0, 1], 2.0, t0=10.0)
    d, t = min_separation(climber, passing)
    assert d == pytest.approx(0.25, abs=1e-12) and t == pytest.approx(11.0, abs=1e-9)
    # a window that ends before the climb sees only the waiting start (distance √(1+.0625))
    d, _ = min_separation(climber, passing, t_end_s=9.0)
    assert d == pytest.approx(np.hypot(0.25, 1.0), abs=1e-12)


@pytest.mark.parametrize("seed", range(10))
def test_min_separation_against_dense_sampling(seed: int):
    rng = np.random.default_rng(100 + seed)
    trajs = []
    for _ in range(2):
        n = int(rng.integers(1, 5))
        c = rng.normal(size=(n, 3, 6)) * 0.3
        trajs.append(PiecewisePolynomial(rng.uniform(0.2, 2.0, n), c, rng.uniform(-2.0, 3.0)))
    a, b = trajs
    t_end = None if seed % 3 else float(rng.uniform(0.0, 6.0))
    d, t = min_separation(a, b, t_end)
    lo = min(a.t0_s, b.t0_s)
    hi = max(a.end_time_s, b.end_time_s) if t_end is None else t_end
    grid = np.linspace(lo - 1.0 if t_end is None else lo, hi + 1.0 if t_end is None else hi,
                       200001)
    dense = np.linalg.norm(a.evaluate(grid) - b.evaluate(grid), axis=1)
    assert min(lo, hi) <= t <= max(hi, lo)  # a window ending before both t0: t = t_end
    assert d <= dense.min() + 1e-9
    # the minimum may sit at a jump between random pieces: allow the grid's first-order error
    rel_speed = np.linalg.norm(a.evaluate(grid, 1) - b.evaluate(grid, 1), axis=1).max()
    assert d >= dense.min() - rel_speed * abs(grid[1] - grid[0]) - 1e-9
    # attained at t, or as t is approached from the left (the end of a piece before a jump)
    near = np.array([t, t - 1e-10])
    at_t = np.linalg.norm(a.evaluate(near) - b.evaluate(near), axis=1)
    assert at_t[0] >= d - 1e-9
    assert at_t.min() == pytest.approx(d, abs=1e-7)


def test_min_separation_matrix():
    rng = np.random.default_rng(5)
    trajs = [PiecewisePolynomial(rng.uniform(0.5, 1.5, 3), rng.normal(size=(3, 3, 6)), t0)
             for t0 in (0.0, 1.0, 2.5)]
    dist, times = min_separation_matrix(trajs)
    assert dist.shape == times.shape == (3, 3)
    assert np.all(np.isinf(np.diag(dist))) and np.all(np.isnan(np.diag(times)))
    np.testing.assert_array_equal(dist, dist.T)
    assert dist[0, 2] == min_separation(trajs[0], trajs[2])[0]


def test_poly_square_sum():
    rng = np.random.default_rng(9)
    c = rng.normal(size=(4, 3, 5))
    out = poly_square_sum(c)
    for b in range(4):
        ref = sum(P.polymul(c[b, a], c[b, a]) for a in range(3))
        np.testing.assert_allclose(out[b], ref, rtol=1e-12, atol=1e-12)
