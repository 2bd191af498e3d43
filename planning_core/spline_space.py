"""The spline space of the fixed-time problems: N quintic pieces as Bézier control points.

Shared by every fixed-time backend (the QP in `planning_core.qp`, the SOCP in
`planning_core.socp`, the MIQP in `planning_core.miqp_model` and its SCIP and Gurobi backends):

- Variables are the Bernstein (Bézier) coefficients of every piece, x[18 i + 6 axis + k] =
  r_{i,k,axis}, k = 0..5, in metres. A piece p_i(t) = Σ_k r_{i,k} B_k^5(t / T_i), t ∈ [0, T_i].
- `SplineSpace` holds the sparse equalities (rest-to-rest boundary, C^continuity joints), the
  exact jerk Hessian and the velocity / acceleration control-point maps of fixed durations.
- `polytope_rows` puts a piece's six control points in its polytope; `ball_rows` puts the
  velocity or acceleration control points in the inscribed polytope of the limit's ball
  (`inscribed_ball_polytope`).
- `coefficient_basis`, `finish_solution`: the solvers' variables are shifted power coefficients
  (better conditioned); the result is rebuilt exactly as a MINCO spline through its waypoints.

By the convex-hull property of the Bézier basis, control points inside a convex set keep the
whole piece (or its derivative) inside it.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from math import comb

import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import splu
from scipy.spatial import ConvexHull, HalfspaceIntersection

from planning_core.minco import minco_trajectory
from planning_core.polytope import Polytopes
from planning_core.trajectory import PiecewisePolynomial, power_to_bernstein

__all__ = [
    "SplineSpace",
    "ball_rows",
    "coefficient_basis",
    "control_points_to_coefficients",
    "finish_solution",
    "fixed_assignment_inputs",
    "inscribed_ball_polytope",
    "jerk_factor",
    "jerk_hessian",
    "polytope_rows",
    "spline_space",
    "waypoints_to_control_points",
]


# --------------------------------------------------------------------------- Bézier algebra
def _diff(order: int, n: int = 6) -> np.ndarray:
    """Forward differences (n − order, n): (Δ^d r)_k = Σ_j (−1)^{d−j} C(d, j) r_{k+j}, d = order."""
    D = np.zeros((n - order, n))
    for k in range(n - order):
        for j in range(order + 1):
            D[k, k + j] = (-1) ** (order - j) * comb(order, j)
    return D


@lru_cache(maxsize=1)
def _jerk_gram_factor() -> np.ndarray:
    """L (3, 3) with 3600 D3ᵀ G D3 = (L D3)ᵀ (L D3): per unit duration (T = 1)."""
    n = 2
    G = np.array([[comb(n, i) * comb(n, j) / ((2 * n + 1) * comb(2 * n, i + j))
                   for j in range(n + 1)] for i in range(n + 1)])
    return 60.0 * np.linalg.cholesky(G).T


def jerk_hessian(duration_s: float) -> np.ndarray:
    """H (6, 6) with ∫₀ᵀ ‖p'''‖² dt = Σ_axis rᵀ H r for one axis' six control points r (m)."""
    F = _jerk_gram_factor() @ _diff(3)
    return np.asarray((F.T @ F) * duration_s ** -5.0)


def jerk_factor(duration_s: float) -> np.ndarray:
    """F (3, 6) with ∫₀ᵀ (p_axis''')² dt = ‖F r‖² for one axis: the Cholesky-factored jerk."""
    return np.asarray(_jerk_gram_factor() @ _diff(3) * duration_s ** -2.5)


@lru_cache(maxsize=8)
def inscribed_ball_polytope(n_facets: int = 32) -> tuple[np.ndarray, np.ndarray]:
    """A polytope {u : N u ≤ h} inside the unit ball: N (F, 3) unit normals, h (F,).

    Normals: 6 → the cube (per-axis box |u_k| ≤ 1/√3, the worst); 32 (default) → the 12
    icosahedron vertices plus the 20 dodecahedron vertices (the pentakis-dodecahedron dual);
    42 → the once-subdivided icosahedron. The offset is h = 1 / max‖vertex‖ of {N u ≤ 1}, so every
    vertex lies in the ball and, by convexity, the whole polytope does — correct by construction.
    The guaranteed speed fraction in the worst direction is h: 0.577 (6), 0.923 (32), 0.934 (42),
    while along a vertex direction it is 1. 32 facets is the least conservative choice whose row
    count (9 control points × 32 per piece) keeps OSQP within budget; a box would cost 42 % of
    the speed along a diagonal, which at a 0.7·v_max cruise makes many corridors infeasible.
    """
    g = (1.0 + 5.0 ** 0.5) / 2.0
    ico = np.array([[0, s1, s2 * g] for s1 in (-1, 1) for s2 in (-1, 1)]
                   + [[s1, s2 * g, 0] for s1 in (-1, 1) for s2 in (-1, 1)]
                   + [[s2 * g, 0, s1] for s1 in (-1, 1) for s2 in (-1, 1)], dtype=float)
    ico /= np.linalg.norm(ico, axis=1, keepdims=True)
    if n_facets == 6:
        normals = np.vstack((np.eye(3), -np.eye(3)))
    elif n_facets == 32:
        dode = ConvexHull(ico).equations[:, :3]
        normals = np.vstack((ico, dode))
    elif n_facets == 42:
        hull = ConvexHull(ico)
        mids = [ico[s[a]] + ico[s[b]] for s in hull.simplices for a, b in ((0, 1), (1, 2), (0, 2))]
        pts = np.vstack((ico, np.array(mids) / np.linalg.norm(mids, axis=1, keepdims=True)))
        normals = np.unique(np.round(pts, 12), axis=0)
    else:
        raise ValueError(f"n_facets: choose 6, 32 or 42, got {n_facets}")
    normals = normals / np.linalg.norm(normals, axis=1, keepdims=True)
    hs = HalfspaceIntersection(np.hstack((normals, -np.ones((len(normals), 1)))), np.zeros(3))
    h = (1.0 - 1e-12) / float(np.linalg.norm(hs.intersections, axis=1).max())
    return normals, np.full(len(normals), h)


# --------------------------------------------------------------------------- the spline space
@dataclass(frozen=True, eq=False)
class SplineSpace:
    """Sparse linear description of N rest-to-rest quintic pieces with fixed durations.

    Attributes:
        durations_s: (N,) seconds.
        E, e_rhs: equalities E x = e (boundary rows depend on start/goal: see `eq_rhs`).
        H: (18N, 18N) jerk Hessian, J = xᵀ H x (block diagonal, 6×6 per piece and axis).
        vel: (15N, 18N) velocity control points, row 15 i + 3 k + axis, m/s.
        acc: (12N, 18N) acceleration control points, row 12 i + 3 k + axis, m/s².
        vel_keep, acc_keep: (5N,), (4N,) bool: control points not forced equal to another one
            (joint copies) or to zero (rest boundary); only these get constraints.
        n_boundary: number of leading rows of E that are boundary rows.
    """

    durations_s: np.ndarray
    E: sp.csr_matrix
    H: sp.csc_matrix
    vel: sp.csr_matrix
    acc: sp.csr_matrix
    vel_keep: np.ndarray
    acc_keep: np.ndarray
    n_boundary: int

    @property
    def n_pieces(self) -> int:
        return int(self.durations_s.size)

    def eq_rhs(self, start: np.ndarray, goal: np.ndarray) -> np.ndarray:
        """Right-hand side of E x = e for (shifted) start and goal positions (3,)."""
        e = np.zeros(self.E.shape[0])
        e[: self.n_boundary] = np.concatenate((np.repeat(start, 3), np.repeat(goal, 3)))
        return e


def block_diag_dense(blocks: np.ndarray) -> sp.csr_matrix:
    """Sparse block-diagonal matrix of K dense blocks (K, r, c), vectorised."""
    K, r, c = blocks.shape
    rows = (np.arange(K)[:, None, None] * r + np.arange(r)[None, :, None]).repeat(c, axis=2)
    cols = (np.arange(K)[:, None, None] * c + np.arange(c)[None, None, :]).repeat(r, axis=1)
    M = sp.csr_matrix((blocks.ravel(), (rows.ravel(), cols.ravel())), shape=(K * r, K * c))
    M.eliminate_zeros()
    return M


def _difference_rows(T: np.ndarray, order: int, factor: float) -> sp.csr_matrix:
    """Rows (n (6−order) 3, 18N), order (i, k, axis): factor/T_i^order · Δ^order r_{i,k,axis}."""
    n = T.size
    Dd = _diff(order)
    kk, jj = np.nonzero(Dd)
    i = np.arange(n)[:, None, None, None]
    ax = np.arange(3)[None, None, :, None]
    npts = 6 - order
    # entry for (i, kk[t], axis) at column (i, axis, kk[t] + jj[t] - kk[t]) = jj[t]
    rows = (i * npts * 3 + kk[None, None, None, :] * 3 + ax).astype(np.int64)
    cols = (18 * i + 6 * ax + jj[None, None, None, :]).astype(np.int64)
    vals = (factor / T[:, None, None, None] ** order) * Dd[kk, jj][None, None, None, :]
    shape = (n, 1, 3, kk.size)
    rows, cols, vals = (np.broadcast_to(x, shape).ravel() for x in (rows, cols, vals))
    return sp.csr_matrix((vals, (rows, cols)), shape=(n * npts * 3, 18 * n))


@lru_cache(maxsize=32)
def _spline_space_cached(durations: tuple[float, ...], continuity: int) -> SplineSpace:
    T = np.array(durations)
    n = T.size
    # boundary rows: r_{0,0..2} = start (rows axis-major), r_{N-1,3..5} = goal
    b_cols = np.concatenate([18 * 0 + 6 * a + np.arange(3) for a in range(3)]
                            + [18 * (n - 1) + 6 * a + np.arange(3, 6) for a in range(3)])
    rows = [np.arange(18)]
    cols = [b_cols]
    vals = [np.ones(18)]
    r0 = 18
    n_boundary = 18
    if n > 1:
        i = np.arange(n - 1)
        scale = np.minimum(T[:-1], T[1:])
        for d in range(continuity + 1):
            Dd = _diff(d)[0]
            for axis in range(3):
                row = r0 + i
                for j in range(d + 1):
                    rows += [row, row]
                    cols += [18 * i + 6 * axis + 5 - d + j, 18 * (i + 1) + 6 * axis + j]
                    vals += [Dd[j] * (scale / T[:-1]) ** d, -Dd[j] * (scale / T[1:]) ** d]
                r0 += n - 1
    E = sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                      shape=(r0, 18 * n))
    Hb = jerk_hessian(1.0)[None] * (T ** -5.0)[:, None, None]
    H = sp.csc_matrix(block_diag_dense(np.repeat(Hb, 3, axis=0)))
    vel = _difference_rows(T, 1, 5.0)
    acc = _difference_rows(T, 2, 20.0)
    vel_keep = np.ones((n, 5), bool)
    acc_keep = np.ones((n, 4), bool)
    vel_keep[0, :2] = acc_keep[0, 0] = False  # rest at the start: r0 = r1 = r2
    vel_keep[-1, 3:] = acc_keep[-1, 3] = False  # rest at the goal
    if continuity >= 1:
        vel_keep[1:, 0] = False
    if continuity >= 2:
        acc_keep[1:, 0] = False
    return SplineSpace(T, E, H, vel, acc, vel_keep.ravel(), acc_keep.ravel(), n_boundary)


def spline_space(durations_s: np.ndarray, continuity: int = 4) -> SplineSpace:
    """The `SplineSpace` of N pieces with `durations_s` (N,) and C^continuity joints (2..4)."""
    if not 2 <= continuity <= 4:
        raise ValueError(f"continuity: must lie in 2..4, got {continuity}")
    T = np.asarray(durations_s, float).ravel()
    if T.size == 0 or not np.all(np.isfinite(T) & (T > 0)):
        raise ValueError("durations_s: need N ≥ 1 positive finite durations")
    return _spline_space_cached(tuple(T.tolist()), continuity)


def waypoints_to_control_points(start_m: np.ndarray, goal_m: np.ndarray, waypoints_m: np.ndarray,
                                durations_s: np.ndarray) -> np.ndarray:
    """x (18N,): control points of the MINCO spline through `waypoints_m` (N-1, 3), metres."""
    res = minco_trajectory(start_m, goal_m, waypoints_m, durations_s)
    cps = PiecewisePolynomial(durations_s, res.coefficients).bezier_control_points()  # (N, 6, 3)
    return np.ascontiguousarray(cps.transpose(0, 2, 1)).ravel()


def control_points_to_coefficients(x: np.ndarray, durations_s: np.ndarray) -> np.ndarray:
    """Power coefficients (N, 3, 6) in local time from control points x (18N,), metres."""
    T = np.asarray(durations_s, float)
    r = np.asarray(x, float).reshape(-1, 3, 6)
    a = np.einsum("jk,nak->naj", np.linalg.inv(power_to_bernstein(5)), r)
    return np.asarray(a / T[:, None, None] ** np.arange(6))


def polytope_rows(polytopes: Polytopes, sigma: np.ndarray, margin: float,
                  offset: np.ndarray) -> tuple[sp.csr_matrix, np.ndarray]:
    """Rows C x ≤ d putting the six control points of piece i in polytope σ(i) (unit normals).

    Row order (piece, k, face); the polytopes are shifted by −offset and shrunk by `margin`.
    """
    normed = {}
    for p in np.unique(sigma).tolist():
        A = np.asarray(polytopes[p][0], float)
        b = np.asarray(polytopes[p][1], float)
        nrm = np.linalg.norm(A, axis=1)
        normed[p] = (A / nrm[:, None], b / nrm - (A @ offset) / nrm - margin)
    rows, cols, vals, rhs = [], [], [], []
    r0 = 0
    for i, p in enumerate(np.asarray(sigma).tolist()):
        A, b = normed[p]
        m = A.shape[0]
        k = np.arange(6)[:, None, None]
        h = np.arange(m)[None, :, None]
        ax = np.arange(3)[None, None, :]
        shape = (6, m, 3)
        rows.append(np.broadcast_to(r0 + k * m + h, shape).ravel())
        cols.append(np.broadcast_to(18 * i + 6 * ax + k, shape).ravel())
        vals.append(np.broadcast_to(A[None], shape).ravel())
        rhs.append(np.tile(b, 6))
        r0 += 6 * m
    C = sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                      shape=(r0, 18 * len(sigma)))
    C.eliminate_zeros()
    return C, np.concatenate(rhs)


def ball_rows(D: sp.csr_matrix, keep: np.ndarray, limit: float,
              n_facets: int) -> tuple[sp.csr_matrix, np.ndarray]:
    """Rows C x ≤ d putting every kept 3-vector (rows of D in (point, axis) order) in the
    inscribed polytope of the ball of radius `limit`."""
    Nf, h = inscribed_ball_polytope(n_facets)
    sel = np.flatnonzero(np.repeat(keep, 3))
    Dk = D[sel]
    C = sp.kron(sp.eye(int(keep.sum())), sp.csr_matrix(Nf), format="csr") @ Dk
    return sp.csr_matrix(C), np.tile(h * limit, int(keep.sum()))



def coefficient_basis(durations_s: np.ndarray) -> sp.csr_matrix:
    """S (18N, 18N) with control points x = S c for power coefficients c (N, 3, 6) raveled.

    The QP's variables are the power coefficients in local time: physical derivatives at each
    piece start, whose scale does not depend on T_i. In control points a 0.07 s piece next to a
    3 s one makes the reduced Hessian ~1e9-conditioned (T⁻⁵) and ADMM stalls; in coefficients
    OSQP's equilibration copes (measured on the forest: eq-only QP 50 vs > 10⁴ iterations).
    """
    Mb = power_to_bernstein(5)
    T = np.asarray(durations_s, float)
    blocks = Mb[None] * (T[:, None, None] ** np.arange(6)[None, None, :])
    return block_diag_dense(np.repeat(blocks, 3, axis=0))


def finish_solution(c: np.ndarray, offset: np.ndarray, start: np.ndarray, goal: np.ndarray,
                    T: np.ndarray, continuity: int,
                    space: SplineSpace) -> tuple[np.ndarray, np.ndarray, float]:
    """(waypoints (N-1, 3), coefficients (N, 3, 6), jerk) from shifted power coefficients c.

    The solver leaves an equality residual; it is removed exactly. With C⁴ joints the spline is
    rebuilt by MINCO through the solution's waypoints (the C⁴ spline is unique given them);
    otherwise the control points are projected onto {E x = e} (least change in metres).
    """
    coeffs = np.asarray(c, float).reshape(-1, 3, 6).copy()
    ends = np.einsum("naj,nj->na", coeffs, T[:, None] ** np.arange(6))
    wps = ends[:-1] + offset
    if continuity == 4:
        res = minco_trajectory(start, goal, wps, T)
        return wps, res.coefficients, res.jerk_cost
    x = coefficient_basis(T) @ coeffs.ravel()
    E = space.E
    resid = E @ x - space.eq_rhs(start - offset, goal - offset)
    x = x - E.T @ splu(sp.csc_matrix(E @ E.T)).solve(resid)
    r = x.reshape(-1, 3, 6) + offset[None, :, None]
    coeffs = control_points_to_coefficients(r.ravel(), T)
    ends = np.einsum("naj,nj->na", coeffs, T[:, None] ** np.arange(6))
    return ends[:-1], coeffs, PiecewisePolynomial(T, coeffs).jerk_cost()


def fixed_assignment_inputs(start_m: np.ndarray, goal_m: np.ndarray, durations_s: np.ndarray,
                            segment_corridor: np.ndarray
                            ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(start (3,), goal (3,), T (N,), σ (N,) int) as arrays; ValueError if σ's shape is wrong."""
    T = np.asarray(durations_s, float)
    sigma = np.asarray(segment_corridor, dtype=np.int64)
    if sigma.shape != (T.size,):
        raise ValueError(f"segment_corridor: expected shape ({T.size},), got {sigma.shape}")
    return np.asarray(start_m, float), np.asarray(goal_m, float), T, sigma

