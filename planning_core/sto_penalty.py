"""STO's sampled penalties (seed §4.2): corridor, speed and acceleration, with exact gradients.

Each piece is sampled K+1 times (s = j/K, trapezoidal weights, mean per piece or, with
`integral`, its time integral). Corridor penalty on d = n·p − (b − margin) over the faces of the
piece's polytope (unit rows): L2 Σ[d]₊², L1 Σ[d]₊ or log Σlog(1+[d]₊); speed and acceleration
[‖v‖ − v_lim]₊², [‖a‖ − a_lim]₊².

A piece's samples only add where some constraint is violated, so before sampling a piece the
kernel bounds it from its Bézier (Bernstein) control points: the curve lies in their convex
hull, so max_k n·P_k bounds n·p on the whole piece, and the largest control point of the
hodograph bounds the speed (likewise the acceleration). A face, or the speed or acceleration
term, whose bound is inside its limit by more than `_SLACK` cannot contribute on any sample and
is skipped; a piece with nothing left is not sampled at all. The skipped terms are exactly zero,
so the penalty and its gradient are the same, bit for bit, as sampling everything.
"""

from __future__ import annotations

import numpy as np

from planning_core._jit import njit

PENALTY_KINDS = {"l2": 0, "l1": 1, "log": 2}
_SLACK = 1e-7  # how far inside its limit a bound must be to skip a term (m, m/s, m/s²)
# Bernstein coefficients of a quintic from its power coefficients on s ∈ [0, 1]:
# β_k = Σ_{m ≤ k} C(k, m) / C(5, m) · a_m (row k)
_BERNSTEIN = np.array([
    [1.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    [1.0, 0.2, 0.0, 0.0, 0.0, 0.0],
    [1.0, 0.4, 0.1, 0.0, 0.0, 0.0],
    [1.0, 0.6, 0.3, 0.1, 0.0, 0.0],
    [1.0, 0.8, 0.6, 0.4, 0.2, 0.0],
    [1.0, 1.0, 1.0, 1.0, 1.0, 1.0],
])


@njit(cache=True)
def _control_points(c: np.ndarray, base: int, Ti: float, P: np.ndarray) -> None:
    """P (6, 3): the Bézier control points of piece rows c[base:base+6] (power basis in t)
    on t ∈ [0, Ti]."""
    for ax in range(3):
        scale = 1.0
        for m in range(6):
            P[m, ax] = 0.0
        for m in range(6):
            am = c[base + m, ax] * scale
            scale *= Ti
            for k in range(m, 6):
                P[k, ax] += _BERNSTEIN[k, m] * am


@njit(cache=True)
def _max_norm_diff(P: np.ndarray, order: int, factor: float) -> float:
    """max_k ‖factor · Δ^order P_k‖: the largest control point of the first (order 1) or second
    (order 2) hodograph, with factor 5/T or 20/T²."""
    best = 0.0
    for k in range(6 - order):
        s2 = 0.0
        for ax in range(3):
            if order == 1:
                dk = P[k + 1, ax] - P[k, ax]
            else:
                dk = P[k + 2, ax] - 2.0 * P[k + 1, ax] + P[k, ax]
            dk *= factor
            s2 += dk * dk
        if not s2 <= best:  # NaN propagates
            best = s2
    return float(np.sqrt(best))


@njit(cache=True)
def penalties(c: np.ndarray, T: np.ndarray, A: np.ndarray, b: np.ndarray, sigma: np.ndarray,
              K: int, w_c: float, w_v: float, w_a: float, v_lim: float, a_lim: float,
              kind: int, margin: float, gc: np.ndarray, gT: np.ndarray, viol: np.ndarray,
              integral: int) -> float:
    """Add sampled penalty gradients to gc (6N, 3), gT (N,); return the penalty sum.

    c (6N, 3) internal MINCO coefficients, T (N,) durations s, A (P, m, 3), b (P, m) the
    polytopes (zero rows are padding), sigma (N,) polytope per piece, kind an index of
    PENALTY_KINDS. viol (3,) receives the max sampled violation of velocity, acceleration,
    corridor. integral = 1 weights each piece's sample mean by its duration (a time integral,
    as in GCOPTER); 0 keeps the seed's plain mean per piece.
    """
    total = 0.0
    n_pieces = T.shape[0]
    m_faces = A.shape[1]
    b0 = np.empty(6)
    b1 = np.empty(6)
    b2 = np.empty(6)
    b3 = np.empty(6)
    p = np.empty(3)
    v = np.empty(3)
    a = np.empty(3)
    jk = np.empty(3)
    gp = np.empty(3)
    gv = np.empty(3)
    ga = np.empty(3)
    P = np.empty((6, 3))
    faces = np.empty(m_faces, dtype=np.int64)
    for i in range(n_pieces):
        Ti = T[i]
        poly = sigma[i]
        base = 6 * i
        # bounds from the control points: which terms can be non-zero on this piece
        _control_points(c, base, Ti, P)
        n_faces = 0
        for h in range(m_faces):
            nx = A[poly, h, 0]
            ny = A[poly, h, 1]
            nz = A[poly, h, 2]
            if nx == 0.0 and ny == 0.0 and nz == 0.0:
                continue
            lim = b[poly, h] - margin - _SLACK
            hi = -np.inf
            for k in range(6):
                dk = nx * P[k, 0] + ny * P[k, 1] + nz * P[k, 2]
                if not dk <= hi:
                    hi = dk
            if not hi <= lim:
                faces[n_faces] = h
                n_faces += 1
        need_v = not _max_norm_diff(P, 1, 5.0 / Ti) <= v_lim - _SLACK
        need_a = not _max_norm_diff(P, 2, 20.0 / (Ti * Ti)) <= a_lim - _SLACK
        if n_faces == 0 and not need_v and not need_a:
            continue
        piece_start = total
        scale = Ti if integral == 1 else 1.0
        for j in range(K + 1):
            s = j / K
            t = s * Ti
            w = (0.5 if (j == 0 or j == K) else 1.0) / K * scale
            b0[0] = 1.0
            for m in range(1, 6):
                b0[m] = b0[m - 1] * t
            b1[0] = 0.0
            b2[0] = 0.0
            b2[1] = 0.0
            b3[0] = 0.0
            b3[1] = 0.0
            b3[2] = 0.0
            for m in range(1, 6):
                b1[m] = m * b0[m - 1]
            for m in range(2, 6):
                b2[m] = m * (m - 1) * b0[m - 2]
            for m in range(3, 6):
                b3[m] = m * (m - 1) * (m - 2) * b0[m - 3]
            for ax in range(3):
                p[ax] = 0.0
                v[ax] = 0.0
                a[ax] = 0.0
                jk[ax] = 0.0
                gp[ax] = 0.0
                gv[ax] = 0.0
                ga[ax] = 0.0
            for m in range(6):
                for ax in range(3):
                    cm = c[base + m, ax]
                    p[ax] += b0[m] * cm
                    v[ax] += b1[m] * cm
                    a[ax] += b2[m] * cm
                    jk[ax] += b3[m] * cm
            for f_idx in range(n_faces):
                h = faces[f_idx]
                nx = A[poly, h, 0]
                ny = A[poly, h, 1]
                nz = A[poly, h, 2]
                d = nx * p[0] + ny * p[1] + nz * p[2] - (b[poly, h] - margin)
                if d > 0.0:
                    if d > viol[2]:
                        viol[2] = d
                    if kind == 0:
                        total += w_c * w * d * d
                        f = w_c * w * 2.0 * d
                    elif kind == 1:
                        total += w_c * w * d
                        f = w_c * w
                    else:
                        total += w_c * w * np.log1p(d)
                        f = w_c * w / (1.0 + d)
                    gp[0] += f * nx
                    gp[1] += f * ny
                    gp[2] += f * nz
            if need_v:
                vn = np.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
                dv = vn - v_lim
                if dv > 0.0:
                    if dv > viol[0]:
                        viol[0] = dv
                    total += w_v * w * dv * dv
                    f = w_v * w * 2.0 * dv / vn
                    for ax in range(3):
                        gv[ax] += f * v[ax]
            if need_a:
                an = np.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2])
                da = an - a_lim
                if da > 0.0:
                    if da > viol[1]:
                        viol[1] = da
                    total += w_a * w * da * da
                    f = w_a * w * 2.0 * da / an
                    for ax in range(3):
                        ga[ax] += f * a[ax]
            dT = 0.0
            for ax in range(3):
                dT += gp[ax] * v[ax] + gv[ax] * a[ax] + ga[ax] * jk[ax]
            gT[i] += s * dT
            for m in range(6):
                for ax in range(3):
                    gc[base + m, ax] += b0[m] * gp[ax] + b1[m] * gv[ax] + b2[m] * ga[ax]
        if integral == 1:
            gT[i] += (total - piece_start) / Ti
    return total
