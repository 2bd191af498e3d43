"""Exact feasibility and separation certificates for piecewise-polynomial trajectories.

No sampling: on a piece, every constraint is a polynomial in local time — aᵀp(t) − b a quintic,
‖v‖² degree 8, ‖a‖² degree 6, the squared distance of two vehicles degree 10 — and its maximum on
[0, T] is attained at an endpoint or at a real root of its derivative. The roots come from
companion-matrix eigenvalues, batched over all pieces and faces at once (`max_on_intervals`).

Accuracy: the reported maximum is the polynomial's value at a candidate point, so it never
exceeds the true maximum by more than the rounding of one evaluation, and falls short of it only
by the floating-point error of the roots (relative ~1e-12 of the polynomial's scale on the
interval) — far below any tolerance a certificate is checked against.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from math import comb
from typing import Any

import numpy as np

from planning_core.errors import CertificateError
from planning_core.trajectory import PiecewisePolynomial

__all__ = [
    "TrajectoryCertificate",
    "certify_trajectory",
    "max_on_intervals",
    "min_separation",
    "min_separation_matrix",
    "poly_square_sum",
]

#: A derivative coefficient below this fraction of the largest one (after rescaling the interval
#: to [0, 1]) is treated as zero; it changes the polynomial on [0, 1] by at most that fraction.
_TRIM_REL = 1e-13


def max_on_intervals(
    coeffs: np.ndarray, lengths: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Exact maximum of each polynomial p_b on [0, lengths[b]].

    Time is first rescaled, q(s) = p(s·T) with s ∈ [0, 1], so intervals from 1e-3 s to 1e3 s are
    equally well conditioned. Candidates are s = 0, s = 1 and the real parts (clipped to [0, 1])
    of all roots of q' — a superset of the critical points, which can only help. The derivative
    is trimmed per polynomial relative to its own scale, so vanishing leading coefficients and
    constants are handled; polynomials are grouped by effective degree and each group's
    companion matrices go through one batched `np.linalg.eigvals`.

    Args:
        coeffs: (B, D+1) ascending-power coefficients in the interval's local time.
        lengths: (B,) interval lengths T_b ≥ 0, seconds.

    Returns:
        values (B,): max of p_b on [0, T_b]; argmax_t (B,): a local time in [0, T_b] attaining it.
    """
    c = np.asarray(coeffs, dtype=float)
    T = np.asarray(lengths, dtype=float)
    if c.ndim != 2 or c.shape[1] < 1 or T.shape != (c.shape[0],):
        raise CertificateError(
            f"max_on_intervals: expected coeffs (B, D+1) and lengths (B,), "
            f"got {c.shape} and {T.shape}"
        )
    if not (np.all(np.isfinite(c)) and np.all(np.isfinite(T)) and np.all(T >= 0.0)):
        raise CertificateError("max_on_intervals: coefficients and lengths must be finite, T ≥ 0")
    B, K = c.shape
    if B == 0:
        return np.zeros(0), np.zeros(0)
    q = c * T[:, None] ** np.arange(K)
    nroot = max(K - 2, 0)
    cand = np.zeros((B, 2 + 2 * nroot))  # 0, 1, raw roots, Newton-polished roots
    cand[:, 1] = 1.0
    if K >= 3:  # degree ≥ 2: the derivative may have interior roots
        d = q[:, 1:] * np.arange(1, K)  # (B, K-1), degree K-2
        absd = np.abs(d)
        significant = absd > _TRIM_REL * absd.max(axis=1, keepdims=True)
        deg = np.where(
            significant.any(axis=1), K - 2 - np.argmax(significant[:, ::-1], axis=1), 0
        )
        for n in sorted(set(deg.tolist())):  # not np.unique: it imports numpy.ma (~30 ms)
            if n < 1:
                continue
            rows = np.flatnonzero(deg == n)
            dn = d[rows, : n + 1]
            if n == 1:
                roots = -dn[:, :1] / dn[:, 1:2]
            else:
                comp = np.zeros((rows.size, n, n))
                comp[:, np.arange(1, n), np.arange(n - 1)] = 1.0
                comp[:, :, -1] = -dn[:, :n] / dn[:, n : n + 1]
                roots = np.linalg.eigvals(comp).real
            roots = np.clip(roots, 0.0, 1.0)
            cand[rows[:, None], 2 + np.arange(n)] = roots
            cand[rows[:, None], 2 + nroot + np.arange(n)] = _polish(dn, roots)
    vals = np.broadcast_to(q[:, -1:], cand.shape).copy()
    for j in range(K - 2, -1, -1):
        vals = vals * cand + q[:, j : j + 1]
    best = np.argmax(vals, axis=1)
    rows_all = np.arange(B)
    return vals[rows_all, best], cand[rows_all, best] * T


def _polish(d: np.ndarray, roots: np.ndarray, steps: int = 3) -> np.ndarray:
    """Newton steps on d(s) = 0 from `roots` (G, n), kept in [0, 1]; d (G, n+1) ascending.

    Eigenvalues of a badly scaled companion matrix (a tiny but kept leading coefficient) can
    carry absolute errors far above rounding; a few Newton steps restore simple roots. The raw
    roots stay candidates too, so a step that goes astray cannot lose anything.
    """
    dd = d[:, 1:] * np.arange(1, d.shape[1])
    # skip steps where |d'| is tiny against its scale on [0, 1] (no overflow, no wild jumps)
    floor = 1e-12 * np.abs(dd).sum(axis=1, keepdims=True)
    r = roots.copy()
    for _ in range(steps):
        num = np.zeros_like(r)
        den = np.zeros_like(r)
        for j in range(d.shape[1] - 1, -1, -1):
            num = num * r + d[:, j : j + 1]
        for j in range(dd.shape[1] - 1, -1, -1):
            den = den * r + dd[:, j : j + 1]
        step = np.divide(num, den, out=np.zeros_like(r), where=np.abs(den) > floor)
        r = np.clip(r - np.nan_to_num(step, nan=0.0, posinf=0.0, neginf=0.0), 0.0, 1.0)
    return r


def poly_square_sum(c: np.ndarray) -> np.ndarray:
    """Σ_axis c_axis(t)², the squared norm of a vector polynomial.

    Args:
        c: (B, 3, K) ascending-power coefficients per axis.

    Returns:
        (B, 2K-1) ascending-power coefficients of ‖c(t)‖².
    """
    B, _, K = c.shape
    out = np.zeros((B, 2 * K - 1))
    for i in range(K):
        out[:, i : i + K] += np.einsum("ba,bak->bk", c[:, :, i], c)
    return out


@dataclass(frozen=True, eq=False)
class TrajectoryCertificate:
    """Exact dynamic and corridor feasibility of one trajectory (plan document metrics).

    Speeds in m/s, accelerations in m/s², distances in metres; per-piece arrays have shape (N,).
    """

    max_speed: float
    max_acceleration: float
    max_velocity_violation: float
    max_acceleration_violation: float
    max_corridor_violation_m: float
    piece_speed_max: np.ndarray
    piece_acc_max: np.ndarray
    piece_corridor_violation_m: np.ndarray
    feasible: bool
    v_max: float
    a_max: float
    tol: float
    method: str = "exact"

    @property
    def violating_pieces(self) -> np.ndarray:
        """Indices of the pieces whose speed, acceleration or corridor bound fails by > tol."""
        bad = (
            (self.piece_speed_max - self.v_max > self.tol)
            | (self.piece_acc_max - self.a_max > self.tol)
            | (self.piece_corridor_violation_m > self.tol)
        )
        return np.flatnonzero(bad)

    def metrics(self) -> dict[str, float]:
        """The certificate's share of a plan's `metrics` object (CONTRACTS.md §2)."""
        return {
            "max_speed": self.max_speed,
            "max_acceleration": self.max_acceleration,
            "max_velocity_violation": self.max_velocity_violation,
            "max_acceleration_violation": self.max_acceleration_violation,
            "max_corridor_violation_m": self.max_corridor_violation_m,
        }

    def to_json(self) -> dict[str, Any]:
        """{"method", "feasible"} as in the plan document's `certificate`."""
        return {"method": self.method, "feasible": bool(self.feasible)}


def _stack_faces(
    polytopes: Sequence[tuple[np.ndarray, np.ndarray]],
    segment_corridor: Sequence[int] | np.ndarray,
    n: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Unit-normal faces of every piece's polytope: A (F, 3), b (F,), piece of each face (F,)."""
    sigma = np.asarray(segment_corridor)
    if sigma.shape != (n,) or (n and not np.issubdtype(sigma.dtype, np.integer)):
        raise CertificateError(f"segment_corridor: expected {n} integer indices, got {sigma!r}")
    if n and (sigma.min() < 0 or sigma.max() >= len(polytopes)):
        raise CertificateError(
            f"segment_corridor: indices must lie in [0, {len(polytopes)}), got {sigma.tolist()}"
        )
    normed: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    for k in sorted(set(sigma.tolist())):  # not np.unique: it imports numpy.ma (~30 ms)
        A = np.asarray(polytopes[k][0], dtype=float)
        b = np.asarray(polytopes[k][1], dtype=float)
        if A.ndim != 2 or A.shape[1] != 3 or b.shape != (A.shape[0],):
            raise CertificateError(f"corridor[{k}]: expected A (m, 3) and b (m,)")
        if not (np.all(np.isfinite(A)) and np.all(np.isfinite(b))):
            raise CertificateError(f"corridor[{k}]: A and b must be finite")
        norms = np.linalg.norm(A, axis=1)
        if np.any(norms <= 0.0):
            raise CertificateError(f"corridor[{k}].A[{int(np.argmin(norms))}]: zero normal")
        normed[k] = (A / norms[:, None], b / norms)
    A_all = [normed[k][0] for k in sigma.tolist()]
    b_all = [normed[k][1] for k in sigma.tolist()]
    counts = np.array([a.shape[0] for a in A_all], dtype=int)
    piece = np.repeat(np.arange(n), counts)
    return np.concatenate(A_all), np.concatenate(b_all), piece


def certify_trajectory(
    traj: PiecewisePolynomial,
    polytopes: Sequence[tuple[np.ndarray, np.ndarray]],
    segment_corridor: Sequence[int] | np.ndarray,
    v_max: float,
    a_max: float,
    tol: float = 1e-6,
) -> TrajectoryCertificate:
    """Exact maxima of speed, acceleration and corridor violation of `traj`, piece by piece.

    Args:
        traj: N pieces, degree D.
        polytopes: corridor polytopes {x : A x ≤ b}, A (m, 3), b (m,), metres.
        segment_corridor: (N,) index into `polytopes` of the polytope piece i must stay inside.
        v_max: speed limit, m/s. a_max: acceleration limit, m/s².
        tol: a violation up to `tol` (m/s, m/s², m) still counts as feasible.

    The corridor violation of a piece is max over t and faces of (aᵀp(t) − b)/‖a‖, clipped at
    0: the distance by which the piece leaves its polytope through a face's plane. Waiting and
    hovering add nothing (zero velocity, positions already covered by the pieces' endpoints).
    """
    n = traj.num_pieces
    T = traj.durations_s
    vel = traj.derivative_coefficients(1)
    acc = traj.derivative_coefficients(2)
    v2, _ = max_on_intervals(poly_square_sum(vel), T)
    a2, _ = max_on_intervals(poly_square_sum(acc), T)
    piece_speed = np.sqrt(np.maximum(v2, 0.0))
    piece_acc = np.sqrt(np.maximum(a2, 0.0))
    A, b, piece = _stack_faces(polytopes, segment_corridor, n)
    piece_corr = np.zeros(n)
    if piece.size:
        g = np.einsum("fa,fak->fk", A, traj.coefficients[piece])
        g[:, 0] -= b
        gmax, _ = max_on_intervals(g, T[piece])
        np.maximum.at(piece_corr, piece, gmax)
    max_speed = float(piece_speed.max())
    max_acc = float(piece_acc.max())
    v_viol = max(0.0, max_speed - float(v_max))
    a_viol = max(0.0, max_acc - float(a_max))
    c_viol = float(piece_corr.max())
    return TrajectoryCertificate(
        max_speed=max_speed,
        max_acceleration=max_acc,
        max_velocity_violation=v_viol,
        max_acceleration_violation=a_viol,
        max_corridor_violation_m=c_viol,
        piece_speed_max=piece_speed,
        piece_acc_max=piece_acc,
        piece_corridor_violation_m=piece_corr,
        feasible=bool(v_viol <= tol and a_viol <= tol and c_viol <= tol),
        v_max=float(v_max),
        a_max=float(a_max),
        tol=float(tol),
    )


def _shift_matrix(h: np.ndarray, degree: int) -> np.ndarray:
    """(K, D+1, D+1) Taylor-shift matrices S with c'(u) = S c for c'(u) = c(u + h)."""
    D = degree
    binom = np.array([[comb(j, m) for j in range(D + 1)] for m in range(D + 1)], dtype=float)
    expo = np.arange(D + 1)[None, :] - np.arange(D + 1)[:, None]  # j - m
    upper = expo >= 0
    powers = np.where(upper, h[:, None, None] ** np.where(upper, expo, 0), 0.0)
    return binom * powers


def _local_polys(traj: PiecewisePolynomial, starts: np.ndarray, mids: np.ndarray) -> np.ndarray:
    """(K, 3, D+1) coefficients of traj on sub-intervals, in local time u = t − starts[k].

    Each sub-interval lies within one piece, or entirely in the wait before t0_s (constant
    start), or entirely in the hover after the end (constant goal); `mids` decides which.
    """
    breaks = traj.breakpoints_s
    idx = np.clip(np.searchsorted(breaks, mids, side="right") - 1, 0, traj.num_pieces - 1)
    h = starts - breaks[idx]
    out: np.ndarray = np.einsum("kmj,kaj->kam", _shift_matrix(h, traj.degree),
                                traj.coefficients[idx])
    before = mids < breaks[0]
    after = mids > breaks[-1]
    out[before | after] = 0.0
    out[before, :, 0] = traj.start_m
    out[after, :, 0] = traj.end_m
    return out


def _pad(c: np.ndarray, K: int) -> np.ndarray:
    return c if c.shape[-1] == K else np.concatenate(
        [c, np.zeros((*c.shape[:-1], K - c.shape[-1]))], axis=-1
    )


def min_separation(
    traj_a: PiecewisePolynomial, traj_b: PiecewisePolynomial, t_end_s: float | None = None,
    t_start_s: float | None = None,
) -> tuple[float, float]:
    """Exact minimum distance ‖p_a(t) − p_b(t)‖ over the whole mission.

    The window is [min(t0_a, t0_b), max(end_a, end_b)] — or from `t_start_s` / to `t_end_s`
    where given — and includes each vehicle waiting at its start before its t0 and hovering at
    its goal after its end (outside the default window the distance is constant). Both
    breakpoint sets are merged; on each sub-interval both trajectories are single polynomials
    and ‖Δp‖² (degree ≤ 2D) is minimised exactly with `max_on_intervals`.

    Returns:
        (distance_m, time_s): the minimum distance, metres, and a mission time attaining it.
    """
    lo = min(traj_a.t0_s, traj_b.t0_s) if t_start_s is None else float(t_start_s)
    hi = max(traj_a.end_time_s, traj_b.end_time_s) if t_end_s is None else float(t_end_s)
    if not (np.isfinite(hi) and np.isfinite(lo)):
        raise CertificateError("min_separation: t_start_s and t_end_s must be finite")
    if hi <= lo:
        d = traj_a.evaluate(np.asarray([hi]))[0] - traj_b.evaluate(np.asarray([hi]))[0]
        return float(np.linalg.norm(d)), float(hi)
    knots = np.concatenate(([lo, hi], traj_a.breakpoints_s, traj_b.breakpoints_s))
    knots = np.unique(knots[(knots >= lo) & (knots <= hi)])
    starts = knots[:-1]
    lengths = np.diff(knots)
    mids = starts + 0.5 * lengths
    K = max(traj_a.degree, traj_b.degree) + 1
    delta = _pad(_local_polys(traj_a, starts, mids), K)
    delta -= _pad(_local_polys(traj_b, starts, mids), K)
    neg, t_loc = max_on_intervals(-poly_square_sum(delta), lengths)
    k = int(np.argmax(neg))
    t_star = float(starts[k] + t_loc[k])
    d_poly = float(np.sqrt(max(-neg[k], 0.0)))
    t_arr = np.asarray([t_star])
    d_direct = float(np.linalg.norm(traj_a.evaluate(t_arr)[0] - traj_b.evaluate(t_arr)[0]))
    return min(d_poly, d_direct), t_star


def min_separation_matrix(
    trajs: Sequence[PiecewisePolynomial],
) -> tuple[np.ndarray, np.ndarray]:
    """Pairwise `min_separation` of n trajectories.

    Returns:
        distances (n, n) metres and times (n, n) seconds, symmetric; the diagonal holds inf
        and nan.
    """
    n = len(trajs)
    dist = np.full((n, n), np.inf)
    times = np.full((n, n), np.nan)
    for i in range(n):
        for j in range(i + 1, n):
            d, t = min_separation(trajs[i], trajs[j])
            dist[i, j] = dist[j, i] = d
            times[i, j] = times[j, i] = t
    return dist, times
