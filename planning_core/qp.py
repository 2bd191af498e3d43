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

import numpy as np
import osqp
import scipy.sparse as sp

from planning_core.certify import certify_trajectory
from planning_core.fixed_time import CERT_TOL, FixedTimeResult
from planning_core.minco import minco_trajectory
from planning_core.polytope import Polytopes
from planning_core.spline_space import (
    ball_rows,
    coefficient_basis,
    finish_solution,
    fixed_assignment_inputs,
    polytope_rows,
    spline_space,
)
from planning_core.trajectory import PiecewisePolynomial

__all__ = ["TIGHTEN", "solve_fixed_assignment_qp"]

#: absolute tightening of every inequality on top of the caller's margins (m, m/s, m/s²)
TIGHTEN = 1e-6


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



def solve_fixed_assignment_qp(
    start_m: np.ndarray, goal_m: np.ndarray, polytopes: Polytopes,
    segment_corridor: np.ndarray, durations_s: np.ndarray, v_max: float, a_max: float,
    warm_waypoints: np.ndarray | None = None, *, margin_m: float = 0.0,
    limit_margin: float = 0.0, n_facets: int = 32, continuity: int = 4,
    time_limit_s: float = 10.0, max_iter: int = 20000, eps: float = 1e-3,
    tighten: float = 5e-3, certify: bool = True, max_retries: int = 3,
) -> FixedTimeResult:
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
        max_iter, eps: OSQP's budget and eps_abs = eps_rel (per solve); time_limit_s its outer
            wall-clock net (a "time_limit" status says it fired: machine-dependent).
        tighten: every inequality is first tightened by this much (m, m/s, m/s²) so that an
            ADMM solution at tolerance `eps` (or a polished one) is exactly feasible; if the
            exact certificate still finds a violation, the tightening grows by twice that
            violation and OSQP re-solves warm (no refactorisation), up to `max_retries` times.
        certify: check the result with `certify_trajectory` (tol 1e-6) — the success criterion.
    """
    t_start = time.perf_counter()
    start, goal, T, sigma = fixed_assignment_inputs(start_m, goal_m, durations_s,
                                                    segment_corridor)
    n = T.size
    space = spline_space(T, continuity)
    S = coefficient_basis(T)
    offset = 0.5 * (start + goal)
    e = space.eq_rhs(start - offset, goal - offset)
    Cp, dp = polytope_rows(polytopes, sigma, margin_m, offset)
    Cv, dv = ball_rows(space.vel, space.vel_keep, v_max * (1.0 - limit_margin), n_facets)
    Ca, da = ball_rows(space.acc, space.acc_keep, a_max * (1.0 - limit_margin), n_facets)
    A = sp.csc_matrix(sp.vstack([space.E, Cp, Cv, Ca]) @ S)
    upper_base = np.concatenate((dp, dv, da))
    shrink = np.full(upper_base.size, tighten + TIGHTEN)
    lower = np.concatenate((e, np.full(upper_base.size, -np.inf)))
    P = sp.triu(2.0 * (S.T @ space.H @ S), format="csc")
    solver = osqp.OSQP()
    solver.setup(P, np.zeros(18 * n), A, lower, np.concatenate((e, upper_base - shrink)),
                 verbose=False, polishing=True, eps_abs=eps, eps_rel=eps, max_iter=max_iter,
                 time_limit=time_limit_s, warm_starting=True)
    if warm_waypoints is not None:
        c0 = minco_trajectory(start - offset, goal - offset,
                              np.asarray(warm_waypoints, float) - offset, T).coefficients
        solver.warm_start(x=c0.ravel())
    iterations = 0
    polytope_list = list(polytopes)
    for attempt in range(max_retries + 1):
        res = solver.solve(raise_error=False)
        iterations += int(res.info.iter)
        status = _OSQP_STATUS.get(res.info.status_val, "unsolved")
        if status not in ("solved", "solved_inaccurate"):
            return FixedTimeResult(status, False, None, None, float("nan"),
                                   time.perf_counter() - t_start, iterations, None, T, sigma,
                                   "qp")
        wps, coeffs, jerk = finish_solution(res.x, offset, start, goal, T, continuity, space)
        if not certify:
            return FixedTimeResult(status, True, wps, coeffs, jerk,
                                   time.perf_counter() - t_start, iterations, None, T, sigma,
                                   "qp")
        cert = certify_trajectory(PiecewisePolynomial(T, coeffs), polytope_list, sigma, v_max,
                                  a_max, tol=CERT_TOL)
        if cert.feasible or attempt == max_retries:
            break
        worst = max(cert.max_corridor_violation_m, cert.max_velocity_violation,
                    cert.max_acceleration_violation)
        shrink = shrink + 2.0 * worst + TIGHTEN
        solver.update(u=np.concatenate((e, upper_base - shrink)))
        solver.warm_start(x=res.x, y=res.y)
    final_status = status if cert.feasible else "not_certified"
    return FixedTimeResult(final_status, bool(cert.feasible), wps, coeffs, jerk,
                           time.perf_counter() - t_start, iterations, cert, T, sigma, "qp")
