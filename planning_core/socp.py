"""Fixed-assignment SOCP: the seed's exact control-point limits (4.25)/(4.28), with Clarabel.

The same problem as `planning_core.qp` — σ and T fixed, minimum jerk, the six position control
points of piece i in polytope σ(i) — but the speed and acceleration limits are the seed's own
second-order cones ‖v_{i,k}‖ ≤ v_max, ‖a_{i,k}‖ ≤ a_max on the Bézier control points instead of
inscribed polytopes. The polytopes reach only 92.3 % of the limit in their worst direction (32
facets), so a trajectory cruising at 0.97·v_max, as STO's does, is infeasible for the QP but not
for this problem. Clarabel (an interior-point conic solver) solves it to 1e-8 in about 20
interior-point iterations; its status is read, and the result is certified exactly.

`soft_corridor_weight` turns the position constraints into an exact L1 penalty: one slack
s_i ≥ 0 per piece, A r_{i,k} ≤ b + s_i, objective + w Σ s_i. Dynamics stay hard. This is the
inner step of `planning_core.assignment`, which moves pieces between polytopes until no slack
is left.

Variables are the shifted power coefficients in local time (as in the QP: their scale does not
depend on T_i, which keeps the problem well conditioned when short and long pieces mix).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import clarabel
import numpy as np
import scipy.sparse as sp

from planning_core.certify import certify_trajectory
from planning_core.fixed_time import CERT_TOL, FixedTimeResult
from planning_core.polytope import Polytopes
from planning_core.spline_space import (
    coefficient_basis,
    finish_solution,
    fixed_assignment_inputs,
    polytope_rows,
    spline_space,
)
from planning_core.trajectory import PiecewisePolynomial

__all__ = ["SocpResult", "solve_fixed_assignment_socp"]


_STATUS = {
    "Solved": "solved",
    "AlmostSolved": "solved_inaccurate",
    "PrimalInfeasible": "infeasible",
    "AlmostPrimalInfeasible": "infeasible",
    "DualInfeasible": "unbounded",
    "AlmostDualInfeasible": "unbounded",
    "MaxIterations": "max_iter",
    "MaxTime": "time_limit",
}


@dataclass(frozen=True, eq=False)
class SocpResult(FixedTimeResult):
    """`FixedTimeResult` of the SOCP, plus `slack_m` (N,): per-piece corridor slack (zeros
    when hard).

    Statuses: "solved", "solved_inaccurate", "infeasible", "max_iter", "time_limit",
    "not_certified" (solved, but the exact certificate still fails) or "unsolved".
    """

    slack_m: np.ndarray | None = None


def _soc_rows(D: sp.csr_matrix, keep: np.ndarray, limit: float
              ) -> tuple[sp.csr_matrix, np.ndarray, int]:
    """Clarabel rows for ‖D_k x‖ ≤ limit per kept 3-vector k: (A (4K, n), b (4K,), K),
    s = b − A x = (limit, D_k x) in the cone."""
    sel = np.flatnonzero(np.repeat(keep, 3))
    K = sel.size // 3
    rows = (4 * np.arange(K)[:, None] + 1 + np.arange(3)[None, :]).ravel()
    scatter = sp.csr_matrix((-np.ones(sel.size), (rows, sel)), shape=(4 * K, D.shape[0]))
    b = np.zeros(4 * K)
    b[0::4] = limit
    return sp.csr_matrix(scatter @ D), b, K


@lru_cache(maxsize=32)
def _time_blocks(durations: tuple[float, ...], v_lim: float, a_lim: float
                 ) -> tuple[Any, ...]:
    """Everything that depends on the times and limits only, reused across assignments:
    (space, S, E S, [Av; Aa] S, b_dyn, K_dyn, 2 Sᵀ H S)."""
    T = np.asarray(durations)
    space = spline_space(T, 4)
    S = coefficient_basis(T)
    Av, bv, Kv = _soc_rows(space.vel, space.vel_keep, v_lim)
    Aa, ba, Ka = _soc_rows(space.acc, space.acc_keep, a_lim)
    dyn = sp.csr_matrix(sp.vstack([Av, Aa]) @ S)
    return (space, S, sp.csr_matrix(space.E @ S), dyn, np.concatenate((bv, ba)), Kv + Ka,
            sp.csr_matrix(2.0 * (S.T @ space.H @ S)))


def solve_fixed_assignment_socp(
    start_m: np.ndarray, goal_m: np.ndarray, polytopes: Polytopes,
    segment_corridor: np.ndarray, durations_s: np.ndarray, v_max: float, a_max: float, *,
    margin_m: float = 0.0, limit_margin: float = 0.0, tighten: float = 1e-6,
    soft_corridor_weight: float | None = None, time_limit_s: float = 10.0,
    certify: bool = True, max_retries: int = 2,
) -> SocpResult:
    """Minimum-jerk pieces with σ and T fixed; exact cone limits on the control points.

    Args:
        start_m, goal_m: (3,) rest-to-rest boundary positions, metres.
        polytopes: P polytopes (A (m, 3), b (m,)), metres. segment_corridor: (N,) σ(i).
        durations_s: (N,) seconds. v_max, a_max: m/s, m/s².
        margin_m: shrink every polytope by this much, metres; limit_margin: relative shrink
            of both limits. tighten: extra absolute tightening (m, m/s, m/s²) so that the
            interior-point solution is exactly feasible; grown by twice the violation and
            re-solved (up to `max_retries`) when the certificate still finds one.
        soft_corridor_weight: None = hard corridor; else the L1 weight w (per metre of slack).
        time_limit_s: Clarabel's outer wall-clock net per solve (its iteration limit is the
            budget; a "time_limit" status says the net fired). certify: check the result exactly
            (hard mode only; soft results are never certified).
    """
    t_start = time.perf_counter()
    start, goal, T, sigma = fixed_assignment_inputs(start_m, goal_m, durations_s,
                                                    segment_corridor)
    n = T.size
    soft = soft_corridor_weight is not None
    space, S, ES, dyn, b_dyn, K_dyn, H = _time_blocks(
        tuple(T.tolist()), v_max * (1.0 - limit_margin), a_max * (1.0 - limit_margin))
    offset = 0.5 * (start + goal)
    e = space.eq_rhs(start - offset, goal - offset)
    Cp, dp = polytope_rows(polytopes, sigma, margin_m, offset)
    nx = 18 * n
    n_slack = n if soft else 0
    Cp_x = sp.csr_matrix(Cp @ S)
    if soft:
        rows = np.arange(Cp.shape[0])
        Sl = sp.csr_matrix((-np.ones(rows.size), (rows, _piece_of_rows(polytopes, sigma))),
                           shape=(rows.size, n_slack))
        Cp_full = sp.hstack([Cp_x, Sl], format="csr")
        slack_rows = sp.hstack([sp.csr_matrix((n_slack, nx)), -sp.eye(n_slack)], format="csr")
    else:
        Cp_full = Cp_x
        slack_rows = sp.csr_matrix((0, nx))

    def pad(M: sp.csr_matrix) -> sp.csr_matrix:
        if not n_slack:
            return M
        return sp.hstack([M, sp.csr_matrix((M.shape[0], n_slack))], format="csr")

    A = sp.vstack([pad(ES), Cp_full, slack_rows, pad(dyn)], format="csc")
    P = sp.triu(sp.block_diag([H, sp.csr_matrix((n_slack, n_slack))]) if soft else H,
                format="csc")
    q = np.concatenate((np.zeros(nx), np.full(n_slack, soft_corridor_weight or 0.0)))
    cones = [clarabel.ZeroConeT(ES.shape[0]), clarabel.NonnegativeConeT(Cp.shape[0] + n_slack)]
    cones += [clarabel.SecondOrderConeT(4)] * K_dyn
    polytope_list = list(polytopes)
    shrink = tighten
    for attempt in range(max_retries + 1):
        b_cone = b_dyn.copy()
        b_cone[0::4] -= shrink
        b = np.concatenate((e, dp - shrink, np.zeros(n_slack), b_cone))
        settings = clarabel.DefaultSettings()
        settings.verbose = False
        settings.time_limit = float(time_limit_s)
        if soft:  # a search step: 1e-6 is plenty (the hard solve keeps the 1e-8 defaults)
            settings.tol_gap_abs = settings.tol_gap_rel = settings.tol_feas = 1e-6
        sol = clarabel.DefaultSolver(P, q, A, b, cones, settings).solve()
        status = _STATUS.get(str(sol.status), "unsolved")
        if status not in ("solved", "solved_inaccurate"):
            return SocpResult(status, False, None, None, float("nan"),
                              time.perf_counter() - t_start, int(sol.iterations), None, T,
                              sigma, "socp")
        xs = np.asarray(sol.x)
        wps, coeffs, jerk = finish_solution(xs[:nx], offset, start, goal, T, 4, space)
        if soft or not certify:
            slack = np.maximum(xs[nx:], 0.0) if soft else np.zeros(n)
            return SocpResult(status, True, wps, coeffs, jerk, time.perf_counter() - t_start,
                              int(sol.iterations), None, T, sigma, "socp", slack_m=slack)
        cert = certify_trajectory(PiecewisePolynomial(T, coeffs), polytope_list, sigma, v_max,
                                  a_max, tol=CERT_TOL)
        if cert.feasible or attempt == max_retries:
            break
        shrink += 2.0 * max(cert.max_corridor_violation_m, cert.max_velocity_violation,
                            cert.max_acceleration_violation) + 1e-6
    return SocpResult(status if cert.feasible else "not_certified", bool(cert.feasible), wps,
                      coeffs, jerk, time.perf_counter() - t_start, int(sol.iterations), cert, T,
                      sigma, "socp", slack_m=np.zeros(n))


def _piece_of_rows(polytopes: Polytopes, sigma: np.ndarray) -> np.ndarray:
    """Piece index of every row of `polytope_rows` (order piece, k, face)."""
    counts = np.array([6 * np.asarray(polytopes[int(p)][0]).shape[0] for p in sigma])
    return np.repeat(np.arange(sigma.size), counts)
