"""Fixed-assignment hard QP: STO's corridor assignment and times, hard constraints, OSQP.

This is the repair step of the STO certificate (issue 3): with the piece→polytope assignment σ
and the durations T fixed, minimising the jerk cost under control-point constraints is convex,
and with the speed and acceleration balls replaced by inscribed polytopes it is a QP.

Formulation (sparse, not condensed). Variables are the Bernstein (Bézier) coefficients of every
piece, x[18 i + 6 axis + k] = r_{i,k,axis}, k = 0..5, in metres, shifted by an offset so that
they are O(map size) around 0. A piece p_i(t) = Σ_k r_{i,k} B_k^5(t / T_i), t ∈ [0, T_i].
- Equalities: rest-to-rest boundary (r_{0,0..2} = start, r_{N-1,3..5} = goal) and continuity of
  the derivatives 0..`continuity` at every interior joint,
      T_i^{-d} Δ^d r_{i,5-d} = T_{i+1}^{-d} Δ^d r_{i+1,0},  d = 0..continuity.
  With continuity = 4 (default) the feasible set is exactly the image of the MINCO map of the
  interior waypoints (a C⁴ quintic spline is fixed by its waypoints: 6N − (5N + 1) = N − 1 free
  points per axis), so this is the seed's problem over q, written sparse.
- Objective: the exact jerk cost J = Σ_i 3600 T_i^{-5} Σ_axis (Δ³r)ᵀ G (Δ³r), G the Gram matrix
  of the quadratic Bernstein basis on [0, 1] (`jerk_hessian`).
- Position: the six control points of piece i in polytope σ(i): A r_{i,k} ≤ b − margin.
- Velocity control points v_{i,k} = 5/T_i Δr_{i,k} (5) and acceleration control points
  a_{i,k} = 20/T_i² Δ²r_{i,k} (4) inside the inscribed polytope of the ball of radius v_max
  (a_max), see `inscribed_ball_polytope`. Joint copies (v_{i,0} = v_{i-1,4} …) are skipped.

By the convex-hull property every piece then lies in its polytope and below both limits, and the
result is checked with the exact `certify_trajectory`; if solver tolerance leaves a violation
above 1e-6 the constraints are tightened by it and the QP is re-solved (warm, no refactoring).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache
from math import comb

import numpy as np
import osqp
import scipy.sparse as sp
from scipy.spatial import ConvexHull, HalfspaceIntersection

from planning_core.certify import TrajectoryCertificate, certify_trajectory
from planning_core.minco import minco_trajectory
from planning_core.trajectory import PiecewisePolynomial, power_to_bernstein

__all__ = [
    "QpResult",
    "SplineSpace",
    "control_points_to_coefficients",
    "inscribed_ball_polytope",
    "jerk_hessian",
    "solve_fixed_assignment_qp",
    "spline_space",
    "waypoints_to_control_points",
]

Polytopes = Sequence[tuple[np.ndarray, np.ndarray]]
#: absolute tightening of every inequality on top of the caller's margins (m, m/s, m/s²)
TIGHTEN = 1e-6
CERT_TOL = 1e-6


# --------------------------------------------------------------------------- Bézier algebra
def _diff(order: int, n: int = 6) -> np.ndarray:
    """Forward-difference matrix (n − order, n): (Δ^order r)_k = Σ_j (−1)^{order−j} C(order, j) r_{k+j}."""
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
    return (F.T @ F) * duration_s ** -5.0


def jerk_factor(duration_s: float) -> np.ndarray:
    """F (3, 6) with ∫₀ᵀ (p_axis''')² dt = ‖F r‖² for one axis: the Cholesky-factored jerk."""
    return _jerk_gram_factor() @ _diff(3) * duration_s ** -2.5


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


def _index(i: int, axis: int, k: int) -> int:
    return 18 * i + 6 * axis + k


@lru_cache(maxsize=32)
def _spline_space_cached(durations: tuple[float, ...], continuity: int) -> SplineSpace:
    T = np.array(durations)
    n = T.size
    rows: list[int] = []
    cols: list[int] = []
    vals: list[float] = []
    r = 0
    for axis in range(3):  # boundary: r_{0,0..2} = start
        for k in range(3):
            rows.append(r)
            cols.append(_index(0, axis, k))
            vals.append(1.0)
            r += 1
    for axis in range(3):  # r_{N-1,3..5} = goal
        for k in range(3, 6):
            rows.append(r)
            cols.append(_index(n - 1, axis, k))
            vals.append(1.0)
            r += 1
    n_boundary = r
    for i in range(n - 1):
        scale = min(T[i], T[i + 1])
        for d in range(continuity + 1):
            Dd = _diff(d)
            for axis in range(3):
                for j in range(d + 1):
                    rows += [r, r]
                    cols += [_index(i, axis, 5 - d + j), _index(i + 1, axis, j)]
                    vals += [Dd[0, j] * (scale / T[i]) ** d, -Dd[0, j] * (scale / T[i + 1]) ** d]
                r += 1
    E = sp.csr_matrix((vals, (rows, cols)), shape=(r, 18 * n))
    blocks = [sp.csr_matrix(jerk_hessian(t)) for t in T for _ in range(3)]
    H = sp.block_diag(blocks, format="csc")
    D1, D2 = _diff(1), _diff(2)
    vel = sp.block_diag([sp.csr_matrix(5.0 / t * D1) for t in T for _ in range(3)])
    acc = sp.block_diag([sp.csr_matrix(20.0 / t**2 * D2) for t in T for _ in range(3)])
    # reorder rows from (i, axis, k) to (i, k, axis)
    vperm = np.array([15 * i + 5 * a + k for i in range(n) for k in range(5) for a in range(3)])
    aperm = np.array([12 * i + 4 * a + k for i in range(n) for k in range(4) for a in range(3)])
    vel = sp.csr_matrix(vel)[vperm]
    acc = sp.csr_matrix(acc)[aperm]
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
    return a / T[:, None, None] ** np.arange(6)


def polytope_rows(polytopes: Polytopes, sigma: np.ndarray, margin: float,
                  offset: np.ndarray) -> tuple[sp.csr_matrix, np.ndarray]:
    """Rows C x ≤ d putting the six control points of piece i in polytope σ(i) (unit normals)."""
    mats = []
    rhs = []
    for i, p in enumerate(np.asarray(sigma).tolist()):
        A = np.asarray(polytopes[p][0], float)
        b = np.asarray(polytopes[p][1], float)
        nrm = np.linalg.norm(A, axis=1)
        A, b = A / nrm[:, None], b / nrm - A @ offset / nrm - margin
        # rows (k, face) over the piece's columns (axis, k)
        block = np.kron(np.eye(6), A)  # (6 m, 18) in column order (k, axis)
        perm = np.array([6 * a + k for k in range(6) for a in range(3)])
        local = np.zeros_like(block)
        local[:, perm] = block
        M = sp.csr_matrix(local)
        mats.append(sp.hstack([sp.csr_matrix((M.shape[0], 18 * i)), M,
                               sp.csr_matrix((M.shape[0], 18 * (len(sigma) - i - 1)))]))
        rhs.append(np.tile(b, 6))
    C = sp.vstack(mats, format="csr")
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


# --------------------------------------------------------------------------- the QP
@dataclass(frozen=True, eq=False)
class QpResult:
    """Outcome of `solve_fixed_assignment_qp`; arrays are None when there is no solution.

    status: "solved", "solved_inaccurate", "infeasible", "max_iter", "time_limit", "unbounded",
    "non_convex", "not_certified" (solved, but the exact certificate still fails) or "unsolved".
    success: a trajectory came back and passes the exact certificate (tol 1e-6).
    waypoints_m (N-1, 3), coefficients (N, 3, 6) ascending powers (MINCO layout), jerk_cost m²/s⁵,
    runtime_s wall time including set-up and certificate, iterations OSQP's (summed).
    """

    status: str
    success: bool
    waypoints_m: np.ndarray | None
    coefficients: np.ndarray | None
    jerk_cost: float
    runtime_s: float
    iterations: int
    certificate: TrajectoryCertificate | None = None
    durations_s: np.ndarray | None = None

    def trajectory(self, t0_s: float = 0.0) -> PiecewisePolynomial | None:
        """The result as a trajectory starting at mission time `t0_s`."""
        if self.coefficients is None or self.durations_s is None:
            return None
        return PiecewisePolynomial(self.durations_s, self.coefficients, t0_s)


_OSQP_STATUS = {
    osqp.SolverStatus.OSQP_SOLVED: "solved",
    osqp.SolverStatus.OSQP_SOLVED_INACCURATE: "solved_inaccurate",
    osqp.SolverStatus.OSQP_PRIMAL_INFEASIBLE: "infeasible",
    osqp.SolverStatus.OSQP_PRIMAL_INFEASIBLE_INACCURATE: "infeasible",
    osqp.SolverStatus.OSQP_DUAL_INFEASIBLE: "unbounded",
    osqp.SolverStatus.OSQP_DUAL_INFEASIBLE_INACCURATE: "unbounded",
    osqp.SolverStatus.OSQP_MAX_ITER_REACHED: "max_iter",
    osqp.SolverStatus.OSQP_TIME_LIMIT_REACHED: "time_limit",
    osqp.SolverStatus.OSQP_NON_CVX: "non_convex",
}


def finish_solution(x: np.ndarray, offset: np.ndarray, start: np.ndarray, goal: np.ndarray,
                    T: np.ndarray, continuity: int) -> tuple[np.ndarray, np.ndarray, float]:
    """(waypoints (N-1, 3), coefficients (N, 3, 6), jerk) from shifted control points x.

    With C⁴ joints the spline is rebuilt by MINCO from its waypoints, which removes the solver's
    equality residual exactly; otherwise the control points are converted directly.
    """
    r = x.reshape(-1, 3, 6)
    wps = r[:-1, :, 5] + offset
    if continuity == 4:
        res = minco_trajectory(start, goal, wps, T)
        return wps, res.coefficients, res.jerk_cost
    xs = (r + offset[None, :, None]).ravel()
    coeffs = control_points_to_coefficients(xs, T)
    return wps, coeffs, PiecewisePolynomial(T, coeffs).jerk_cost()


def solve_fixed_assignment_qp(
    start_m: np.ndarray, goal_m: np.ndarray, polytopes: Polytopes,
    segment_corridor: np.ndarray, durations_s: np.ndarray, v_max: float, a_max: float,
    warm_waypoints: np.ndarray | None = None, *, margin_m: float = 0.0,
    limit_margin: float = 0.0, n_facets: int = 32, continuity: int = 4,
    time_limit_s: float = 1.0, max_iter: int = 20000, eps: float = 1e-7,
    certify: bool = True, max_retries: int = 2,
) -> QpResult:
    """Minimum-jerk pieces with σ and T fixed, hard corridor/speed/acceleration constraints.

    Args:
        start_m, goal_m: (3,) rest-to-rest boundary positions, metres.
        polytopes: P polytopes (A (m, 3), b (m,)) {x : A x ≤ b}, metres.
        segment_corridor: (N,) polytope index σ(i) of each piece.
        durations_s: (N,) fixed piece durations, seconds.
        v_max, a_max: limits, m/s and m/s².
        warm_waypoints: (N-1, 3) interior waypoints to warm-start from (e.g. STO's), metres.
        margin_m: shrink every polytope by this distance, metres.
        limit_margin: relative shrink of v_max and a_max (limits × (1 − limit_margin)).
        n_facets: facets of the inscribed polytope of the speed/acceleration balls (6, 32, 42).
        continuity: joint smoothness C^k, 4 = the MINCO space (default), 2 = more freedom.
        time_limit_s, max_iter, eps: OSQP limits and eps_abs = eps_rel.
        certify: run `certify_trajectory` (and tighten + re-solve on tiny violations).
    """
    t_start = time.perf_counter()
    start = np.asarray(start_m, float)
    goal = np.asarray(goal_m, float)
    T = np.asarray(durations_s, float)
    sigma = np.asarray(segment_corridor, dtype=np.int64)
    n = T.size
    if sigma.shape != (n,):
        raise ValueError(f"segment_corridor: expected shape ({n},), got {sigma.shape}")
    space = spline_space(T, continuity)
    offset = 0.5 * (start + goal)
    e = space.eq_rhs(start - offset, goal - offset)
    Cp, dp = polytope_rows(polytopes, sigma, margin_m, offset)
    v_lim = v_max * (1.0 - limit_margin)
    a_lim = a_max * (1.0 - limit_margin)
    Cv, dv = ball_rows(space.vel, space.vel_keep, v_lim, n_facets)
    Ca, da = ball_rows(space.acc, space.acc_keep, a_lim, n_facets)
    A = sp.vstack([space.E, Cp, Cv, Ca], format="csc")
    n_eq = space.E.shape[0]
    tighten = np.full(A.shape[0] - n_eq, TIGHTEN)
    upper_base = np.concatenate((dp, dv, da))
    lower = np.concatenate((e, np.full(upper_base.size, -np.inf)))
    P = sp.triu(2.0 * space.H, format="csc")
    solver = osqp.OSQP()
    solver.setup(P, np.zeros(18 * n), A, lower, np.concatenate((e, upper_base - tighten)),
                 verbose=False, polishing=True, eps_abs=eps, eps_rel=eps, max_iter=max_iter,
                 time_limit=time_limit_s, polish_refine_iter=10, warm_starting=True)
    if warm_waypoints is not None:
        x0 = waypoints_to_control_points(start, goal, warm_waypoints, T)
        x0 = (x0.reshape(-1, 3, 6) - offset[None, :, None]).ravel()
        solver.warm_start(x=x0)
    iterations = 0
    polytope_list = list(polytopes)
    for attempt in range(max_retries + 1):
        res = solver.solve(raise_error=False)
        iterations += int(res.info.iter)
        status = _OSQP_STATUS.get(res.info.status_val, "unsolved")
        if status not in ("solved", "solved_inaccurate"):
            return QpResult(status, False, None, None, float("nan"),
                            time.perf_counter() - t_start, iterations, None, T)
        wps, coeffs, jerk = finish_solution(res.x, offset, start, goal, T, continuity)
        if not certify:
            return QpResult(status, True, wps, coeffs, jerk, time.perf_counter() - t_start,
                            iterations, None, T)
        cert = certify_trajectory(PiecewisePolynomial(T, coeffs), polytope_list, sigma, v_max,
                                  a_max, tol=CERT_TOL)
        if cert.feasible or attempt == max_retries:
            break
        worst = max(cert.max_corridor_violation_m, cert.max_velocity_violation,
                    cert.max_acceleration_violation)
        tighten = tighten + 2.0 * worst + TIGHTEN
        solver.update(u=np.concatenate((e, upper_base - tighten)))
        solver.warm_start(x=res.x, y=res.y)
    final_status = status if cert.feasible else "not_certified"
    return QpResult(final_status, bool(cert.feasible), wps, coeffs, jerk,
                    time.perf_counter() - t_start, iterations, cert, T)
