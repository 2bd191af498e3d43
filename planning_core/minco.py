"""MINCO for s = 3 (minimum jerk): waypoints, durations, boundary states → quintic coefficients.

For N pieces of degree 5 with fixed start and goal position, velocity and acceleration and
interior waypoints q_1..q_{N-1}, the minimum-jerk trajectory is C⁴ at every interior waypoint;
its 6N coefficients solve one banded linear system M(T) c = b(q) (lower and upper bandwidth 6),
factorised in O(N) by an LU without pivoting (the diagonal is structurally non-zero).

Gradients flow back through the same factorisation (adjoint method): for any cost K(c, T),
    G = M⁻ᵀ ∂K/∂c,   dK/dq_j = G[row of q_j],   dK/dT_i = ∂K/∂T_i − Σ_rows G_row · ∂(M c)_row/∂T_i
and ∂(M c)_row/∂T_i is the (k+1)-th derivative of piece i at T_i for a row that evaluates its
k-th derivative there.

Internal layout: `c` is (6N, 3): row 6 i + k holds the t^k coefficient of piece i on x, y, z.
The public layout of `planning_core.trajectory.PiecewisePolynomial` is (N, 3, 6).

Row order per interior waypoint between pieces i and i+1 (rows 6 i + 3 .. 6 i + 8):
jerk continuity, snap continuity, position = q_{i+1}, position, velocity, acceleration
continuity. This order keeps every diagonal entry non-zero, as in GCOPTER's MINCO_S3NU.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from planning_core._jit import kernel, njit

BAND = 6  # lower and upper bandwidth of M
WIDTH = 2 * BAND + 1
# derivative order evaluated at T_i by the interior rows 6i+3 .. 6i+8
_ROW_DERIVATIVE = np.array([3, 4, 0, 0, 1, 2], dtype=np.int64)


@njit(cache=True)
def _set(ab: np.ndarray, i: int, j: int, v: float) -> None:
    ab[i, j - i + BAND] = v


@njit(cache=True)
def assemble_band(T: np.ndarray) -> np.ndarray:
    """Band storage (6N, 13) of M for durations `T` (N,): ab[i, j - i + 6] = M[i, j]."""
    n_pieces = T.shape[0]
    n = 6 * n_pieces
    ab = np.zeros((n, WIDTH))
    _set(ab, 0, 0, 1.0)
    _set(ab, 1, 1, 1.0)
    _set(ab, 2, 2, 2.0)
    for i in range(n_pieces - 1):
        t1 = T[i]
        t2 = t1 * t1
        t3 = t2 * t1
        t4 = t3 * t1
        t5 = t4 * t1
        r = 6 * i + 3
        c = 6 * i
        # jerk continuity
        _set(ab, r, c + 3, 6.0)
        _set(ab, r, c + 4, 24.0 * t1)
        _set(ab, r, c + 5, 60.0 * t2)
        _set(ab, r, c + 9, -6.0)
        # snap continuity
        _set(ab, r + 1, c + 4, 24.0)
        _set(ab, r + 1, c + 5, 120.0 * t1)
        _set(ab, r + 1, c + 10, -24.0)
        # position = waypoint
        _set(ab, r + 2, c, 1.0)
        _set(ab, r + 2, c + 1, t1)
        _set(ab, r + 2, c + 2, t2)
        _set(ab, r + 2, c + 3, t3)
        _set(ab, r + 2, c + 4, t4)
        _set(ab, r + 2, c + 5, t5)
        # position continuity
        _set(ab, r + 3, c, 1.0)
        _set(ab, r + 3, c + 1, t1)
        _set(ab, r + 3, c + 2, t2)
        _set(ab, r + 3, c + 3, t3)
        _set(ab, r + 3, c + 4, t4)
        _set(ab, r + 3, c + 5, t5)
        _set(ab, r + 3, c + 6, -1.0)
        # velocity continuity
        _set(ab, r + 4, c + 1, 1.0)
        _set(ab, r + 4, c + 2, 2.0 * t1)
        _set(ab, r + 4, c + 3, 3.0 * t2)
        _set(ab, r + 4, c + 4, 4.0 * t3)
        _set(ab, r + 4, c + 5, 5.0 * t4)
        _set(ab, r + 4, c + 7, -1.0)
        # acceleration continuity
        _set(ab, r + 5, c + 2, 2.0)
        _set(ab, r + 5, c + 3, 6.0 * t1)
        _set(ab, r + 5, c + 4, 12.0 * t2)
        _set(ab, r + 5, c + 5, 20.0 * t3)
        _set(ab, r + 5, c + 8, -2.0)
    t1 = T[n_pieces - 1]
    t2 = t1 * t1
    t3 = t2 * t1
    t4 = t3 * t1
    t5 = t4 * t1
    r = n - 3
    c = n - 6
    _set(ab, r, c, 1.0)
    _set(ab, r, c + 1, t1)
    _set(ab, r, c + 2, t2)
    _set(ab, r, c + 3, t3)
    _set(ab, r, c + 4, t4)
    _set(ab, r, c + 5, t5)
    _set(ab, r + 1, c + 1, 1.0)
    _set(ab, r + 1, c + 2, 2.0 * t1)
    _set(ab, r + 1, c + 3, 3.0 * t2)
    _set(ab, r + 1, c + 4, 4.0 * t3)
    _set(ab, r + 1, c + 5, 5.0 * t4)
    _set(ab, r + 2, c + 2, 2.0)
    _set(ab, r + 2, c + 3, 6.0 * t1)
    _set(ab, r + 2, c + 4, 12.0 * t2)
    _set(ab, r + 2, c + 5, 20.0 * t3)
    return ab


@njit(cache=True)
def assemble_rhs(head: np.ndarray, tail: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Right-hand side (6N, 3): head/tail (3, 3) rows p, v, a; interior waypoints q (N-1, 3)."""
    n_pieces = q.shape[0] + 1
    rhs = np.zeros((6 * n_pieces, 3))
    for k in range(3):
        rhs[k] = head[k]
        rhs[6 * n_pieces - 3 + k] = tail[k]
    for i in range(n_pieces - 1):
        rhs[6 * i + 5] = q[i]
    return rhs


@njit(cache=True)
def band_lu(ab: np.ndarray) -> None:
    """In-place LU (no pivoting) of band storage: unit-lower L below, U on and above."""
    n = ab.shape[0]
    for k in range(n):
        pivot = ab[k, BAND]
        i_end = min(k + BAND, n - 1)
        j_end = min(k + BAND, n - 1)
        for i in range(k + 1, i_end + 1):
            lik = ab[i, k - i + BAND] / pivot
            ab[i, k - i + BAND] = lik
            if lik != 0.0:
                for j in range(k + 1, j_end + 1):
                    ab[i, j - i + BAND] -= lik * ab[k, j - k + BAND]


@njit(cache=True)
def band_solve(lu: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """Solve M x = rhs from `band_lu` factors; rhs (n, m) is not modified."""
    n = lu.shape[0]
    m = rhs.shape[1]
    x = rhs.copy()
    for i in range(n):
        for j in range(max(0, i - BAND), i):
            f = lu[i, j - i + BAND]
            if f != 0.0:
                for k in range(m):
                    x[i, k] -= f * x[j, k]
    for i in range(n - 1, -1, -1):
        for j in range(i + 1, min(n - 1, i + BAND) + 1):
            f = lu[i, j - i + BAND]
            if f != 0.0:
                for k in range(m):
                    x[i, k] -= f * x[j, k]
        d = lu[i, BAND]
        for k in range(m):
            x[i, k] /= d
    return x


@njit(cache=True)
def band_solve_transpose(lu: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """Solve Mᵀ y = rhs from `band_lu` factors (Uᵀ forward, then Lᵀ backward)."""
    n = lu.shape[0]
    m = rhs.shape[1]
    y = rhs.copy()
    for i in range(n):
        for j in range(max(0, i - BAND), i):
            f = lu[j, i - j + BAND]
            if f != 0.0:
                for k in range(m):
                    y[i, k] -= f * y[j, k]
        d = lu[i, BAND]
        for k in range(m):
            y[i, k] /= d
    for i in range(n - 1, -1, -1):
        for j in range(i + 1, min(n - 1, i + BAND) + 1):
            f = lu[j, i - j + BAND]
            if f != 0.0:
                for k in range(m):
                    y[i, k] -= f * y[j, k]
    return y


@njit(cache=True)
def jerk_cost_grad(c: np.ndarray, T: np.ndarray, gc: np.ndarray, gT: np.ndarray,
                   weight: float) -> float:
    """Add weight·∂J/∂c to gc (6N, 3) and weight·∂J/∂T to gT (N,); return J = ∫‖p'''‖² dt."""
    total = 0.0
    for i in range(T.shape[0]):
        t1 = T[i]
        t2 = t1 * t1
        t3 = t2 * t1
        t4 = t3 * t1
        t5 = t4 * t1
        for ax in range(3):
            c3 = c[6 * i + 3, ax]
            c4 = c[6 * i + 4, ax]
            c5 = c[6 * i + 5, ax]
            total += (36.0 * c3 * c3 * t1 + 144.0 * c3 * c4 * t2 + 192.0 * c4 * c4 * t3
                      + 240.0 * c3 * c5 * t3 + 720.0 * c4 * c5 * t4 + 720.0 * c5 * c5 * t5)
            gc[6 * i + 3, ax] += weight * (72.0 * c3 * t1 + 144.0 * c4 * t2 + 240.0 * c5 * t3)
            gc[6 * i + 4, ax] += weight * (144.0 * c3 * t2 + 384.0 * c4 * t3 + 720.0 * c5 * t4)
            gc[6 * i + 5, ax] += weight * (240.0 * c3 * t3 + 720.0 * c4 * t4 + 1440.0 * c5 * t5)
            gT[i] += weight * (36.0 * c3 * c3 + 288.0 * c3 * c4 * t1 + 576.0 * c4 * c4 * t2
                               + 720.0 * c3 * c5 * t2 + 2880.0 * c4 * c5 * t3
                               + 3600.0 * c5 * c5 * t4)
    return total


@njit(cache=True)
def _derivative_dot(c: np.ndarray, piece: int, k: int, t: float, G: np.ndarray,
                    row: int) -> float:
    """G[row] · (k-th derivative of piece `piece` at local time t), k = 1..5."""
    acc = 0.0
    for m in range(k, 6):
        f = 1.0
        for r in range(m - k + 1, m + 1):
            f *= r
        w = f * t ** (m - k)
        for ax in range(3):
            acc += G[row, ax] * w * c[6 * piece + m, ax]
    return acc


@njit(cache=True)
def propagate_grad(lu: np.ndarray, c: np.ndarray, T: np.ndarray, gc: np.ndarray,
                   gT: np.ndarray, gq: np.ndarray) -> None:
    """Adjoint step: turn ∂K/∂c (gc) into total gradients gq (N-1, 3) and gT (N,), in place."""
    G = band_solve_transpose(lu, gc)
    n_pieces = T.shape[0]
    for i in range(n_pieces - 1):
        for ax in range(3):
            gq[i, ax] += G[6 * i + 5, ax]
        for r in range(6):
            gT[i] -= _derivative_dot(c, i, _ROW_DERIVATIVE[r] + 1, T[i], G, 6 * i + 3 + r)
    last = n_pieces - 1
    for k in range(3):
        gT[last] -= _derivative_dot(c, last, k + 1, T[last], G, 6 * n_pieces - 3 + k)


@njit(cache=True)
def solve_coefficients(head: np.ndarray, tail: np.ndarray, q: np.ndarray,
                       T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Return (c (6N, 3), LU band factors) for the MINCO s=3 problem."""
    lu = assemble_band(T)
    band_lu(lu)
    c = band_solve(lu, assemble_rhs(head, tail, q))
    return c, lu


@dataclass(frozen=True, eq=False)
class MincoResult:
    """Coefficients (N, 3, 6) ascending powers, and the jerk cost ∫‖p'''‖² dt (m²/s⁵)."""

    coefficients: np.ndarray
    jerk_cost: float


def to_public(c: np.ndarray) -> np.ndarray:
    """Internal (6N, 3) → public (N, 3, 6) coefficient layout."""
    return np.ascontiguousarray(c.reshape(-1, 6, 3).transpose(0, 2, 1))


def _boundary(p: np.ndarray, v: np.ndarray | None, a: np.ndarray | None) -> np.ndarray:
    out = np.zeros((3, 3))
    out[0] = p
    if v is not None:
        out[1] = v
    if a is not None:
        out[2] = a
    return out


def minco_trajectory(start_m: np.ndarray, goal_m: np.ndarray, waypoints_m: np.ndarray,
                     durations_s: np.ndarray, start_va: np.ndarray | None = None,
                     goal_va: np.ndarray | None = None) -> MincoResult:
    """Minimum-jerk pieces through `waypoints_m` (N-1, 3) with `durations_s` (N,).

    Start and goal at rest unless `start_va` / `goal_va` (2, 3) give velocity, acceleration.
    """
    sv, sa = start_va if start_va is not None else (None, None)
    gv, ga = goal_va if goal_va is not None else (None, None)
    head = _boundary(np.asarray(start_m, float), sv, sa)
    tail = _boundary(np.asarray(goal_m, float), gv, ga)
    q = np.ascontiguousarray(np.asarray(waypoints_m, float).reshape(-1, 3))
    T = np.ascontiguousarray(np.asarray(durations_s, float))
    c, _ = solve_coefficients(head, tail, q, T)
    gc = np.zeros_like(c)
    gT = np.zeros_like(T)
    J = jerk_cost_grad(c, T, gc, gT, 0.0)
    return MincoResult(to_public(c), float(J))


def minco_jerk_gradient(start_m: np.ndarray, goal_m: np.ndarray, waypoints_m: np.ndarray,
                        durations_s: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """Jerk cost J and its exact gradients dJ/dq (N-1, 3) and dJ/dT (N,), rest-to-rest."""
    head = _boundary(np.asarray(start_m, float), None, None)
    tail = _boundary(np.asarray(goal_m, float), None, None)
    q = np.ascontiguousarray(np.asarray(waypoints_m, float).reshape(-1, 3))
    T = np.ascontiguousarray(np.asarray(durations_s, float))
    c, lu = solve_coefficients(head, tail, q, T)
    gc = np.zeros_like(c)
    gT = np.zeros_like(T)
    gq = np.zeros_like(q)
    J = jerk_cost_grad(c, T, gc, gT, 1.0)
    propagate_grad(lu, c, T, gc, gT, gq)
    return float(J), gq, gT


# compiled entry points called from Python: ahead of time when built (planning_core._jit)
solve_coefficients = kernel("minco__solve_coefficients", solve_coefficients)
jerk_cost_grad = kernel("minco__jerk_cost_grad", jerk_cost_grad)
propagate_grad = kernel("minco__propagate_grad", propagate_grad)
