"""The seed's MIQP (§4.3) with SCIP: corridor assignment as binaries, fixed times, hard limits.

Variables: the Bernstein control points of every piece (the same sparse spline space as the QP,
`planning_core.qp.spline_space`, C⁴ joints = the MINCO image of the waypoints), bounded by the
bounding box of the corridor (every feasible control point lies in some polytope), and binaries
z_{i,p} for the polytopes p allowed for piece i (all, or a window around a reference σ).
- Σ_p z_{i,p} = 1 (set partitioning; equivalent to the seed's ≥ 1 since dropping a surplus
  assignment only relaxes, and it propagates better).
- Position (4.23), big-M: a_hᵀ r_{i,k} ≤ b_h + M_{p,h} (1 − z_{i,p}), M_{p,h} = max over the
  box of a_hᵀx − b_h (the tightest M valid for every control point); rows with M ≤ 0 vanish.
- Consecutive pieces share a control point, so z_{i,p} + z_{i+1,q} ≤ 1 when p ∩ q = ∅ (a valid
  cut that removes most of the weak relaxation's fractional assignments).
- Velocity (4.26) and acceleration (4.29): ‖v_{i,k}‖² ≤ v_max², ‖a_{i,k}‖² ≤ a_max² on auxiliary
  variables (dynamics="soc", the seed's choice), or the QP's inscribed polytopes ("polytope").
- Objective (4.21) through epigraphs: t_i ≥ ‖F_i r_i‖² with F_i the Cholesky-factored jerk of
  piece i (SCIP rejects a quadratic objective; a dense one was 30× slower in the issue's probe);
  minimise Σ t_i. The `nlpdiving` and `mpec` heuristics are off (halved the time in the probe).
Every inequality is tightened by 2e-5 (m, relative for the limits) and SCIP's feasibility
tolerance set to 1e-7 so that the returned plan passes the exact certificate at 1e-6; the
spline is rebuilt by MINCO through the solution's waypoints (exact continuity).

SCIP's relaxation says little about which assignment is feasible at the seed's uniform times
(on the forest it found none in 10 s, and one in ~10 s with the objective dropped), so
`miqp_from_sto` gives it an incumbent from `planning_core.assignment` and lets it search
within ±1 polytope of it, where it closes the gap within the limit. A convex-hull
(perspective) formulation of the position disjunction was tried and was slower than big-M
here (N = 16: 11.9 s against 6.0 s to optimality), so it is not offered.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace
from functools import partial

import numpy as np
from pyscipopt import Model, Variable, quicksum
from scipy.optimize import linprog

from planning_core.assignment import (
    covering_assignment,
    meets_matrix,
    resample_assignment,
    search_assignment,
)
from planning_core.certify import TrajectoryCertificate, certify_trajectory
from planning_core.minco import minco_trajectory
from planning_core.polytope import Polytopes, axis_bounds, unit_rows
from planning_core.qp import (
    CERT_TOL,
    SplineSpace,
    inscribed_ball_polytope,
    jerk_factor,
    spline_space,
    waypoints_to_control_points,
)
from planning_core.socp import SocpResult, solve_fixed_assignment_socp
from planning_core.trajectory import PiecewisePolynomial

__all__ = [
    "MiqpResult",
    "PreparedMiqp",
    "miqp_from_sto",
    "pieces_for_miqp",
    "solve_miqp",
    "uniform_durations",
]

MIQP_TIGHTEN = 2e-5
# Deterministic budgets (the answer is a function of the input, not of the machine's load):
MIQP_SEARCH_SOLVES = 400  # SOCP solves the incumbent's assignment search may make
MIQP_NODE_LIMIT = 2000  # SCIP branch-and-bound nodes
# The outer wall-clock net: only when it, not a budget, ends a solve does the result depend
# on the machine — and its status says so ("time_limit", the search's stop "wall_clock").
MIQP_WALL_CLOCK_S = 120.0


def uniform_durations(total_time_s: float, n: int) -> np.ndarray:
    """(n,) equal piece durations summing to `total_time_s` (seed §4.1: STO's total time)."""
    if n < 1 or not total_time_s > 0:
        raise ValueError("uniform_durations: need n ≥ 1 and a positive total time")
    return np.full(int(n), float(total_time_s) / int(n))


def pieces_for_miqp(num_polytopes: int, per_polytope: float = 2.0, minimum: int = 2) -> int:
    """Number of MIQP pieces: about two per polytope.

    With one piece per polytope the Bézier velocity bounds are too conservative for a 0.7·v_max
    cruise (issue 3's probe); two per polytope leave room to accelerate inside each box.
    """
    return max(int(minimum), int(np.ceil(per_polytope * num_polytopes)))


@dataclass(frozen=True, eq=False)
class MiqpResult:
    """Outcome of `solve_miqp`; the arrays are None when no solution was found.

    status: "optimal", "node_limit" (the node budget ended it: an incumbent, with its gap),
    "node_limit_no_solution", "time_limit" / "time_limit_no_solution" (the outer wall-clock
    net ended it: machine-dependent),
    "infeasible", "not_certified" (SCIP's solution fails the exact certificate) or SCIP's own
    status string. success: a plan came back and passes the exact certificate (tol 1e-6).
    gap: SCIP's relative primal-dual gap (inf without a solution); objective: SCIP's Σ t_i;
    jerk_cost: exact ∫‖p'''‖² of the returned spline, m²/s⁵; sigma (N,) the chosen polytopes;
    runtime_s wall time including model build (and, from `miqp_from_sto`, the incumbent
    search, heuristic_s alone); build_s the build alone; nodes B&B nodes. window: the ±window
    of polytopes around the reference σ the search was restricted to (None: every polytope),
    so "optimal" and the gap are relative to that restriction. search_stop: how the
    incumbent's assignment search ended (`AssignmentSearch.stop`; None when not run).
    """

    status: str
    success: bool
    optimal: bool
    gap: float
    objective: float
    jerk_cost: float
    waypoints_m: np.ndarray | None
    coefficients: np.ndarray | None
    sigma: np.ndarray | None
    runtime_s: float
    nodes: int
    durations_s: np.ndarray
    build_s: float = 0.0
    dual_bound: float = float("nan")
    incumbent_accepted: bool | None = None
    certificate: TrajectoryCertificate | None = None
    heuristic_s: float = 0.0
    window: int | None = None
    search_stop: str | None = None

    def trajectory(self, t0_s: float = 0.0) -> PiecewisePolynomial | None:
        """The result as a trajectory starting at mission time `t0_s`."""
        if self.coefficients is None:
            return None
        return PiecewisePolynomial(self.durations_s, self.coefficients, t0_s)


def _intersects(p: tuple[np.ndarray, np.ndarray], q: tuple[np.ndarray, np.ndarray],
                box_p: tuple[np.ndarray, np.ndarray], box_q: tuple[np.ndarray, np.ndarray],
                is_box: bool) -> bool:
    if np.any(np.maximum(box_p[0], box_q[0]) > np.minimum(box_p[1], box_q[1]) + 1e-9):
        return False
    if is_box:
        return True
    res = linprog(np.zeros(3), A_ub=np.vstack((p[0], q[0])), b_ub=np.concatenate((p[1], q[1])),
                  bounds=[(None, None)] * 3, method="highs")
    return res.status == 0


def _allowed(n: int, n_poly: int, polys: list, start: np.ndarray, goal: np.ndarray,
             window: int | None, reference: np.ndarray | None) -> list[list[int]]:
    if window is None:
        allowed = [list(range(n_poly)) for _ in range(n)]
    else:
        ref = (np.asarray(reference, dtype=np.int64) if reference is not None
               else (np.arange(n) * n_poly) // n)
        allowed = [[p for p in range(n_poly) if abs(p - int(ref[i])) <= window]
                   for i in range(n)]
    for i, point in ((0, start), (n - 1, goal)):
        allowed[i] = [p for p in allowed[i] if np.all(polys[p][0] @ point <= polys[p][1] + 1e-9)]
    return allowed


def solve_miqp(
    start_m: np.ndarray, goal_m: np.ndarray, polytopes: Polytopes, durations_s: np.ndarray,
    v_max: float, a_max: float, *, window: int | None = None,
    reference_sigma: np.ndarray | None = None, time_limit_s: float = MIQP_WALL_CLOCK_S,
    node_limit: int | None = MIQP_NODE_LIMIT, threads: int = 1,
    incumbent: tuple[np.ndarray, np.ndarray] | None = None, dynamics: str = "soc",
    n_facets: int = 32, bounds_m: tuple[np.ndarray, np.ndarray] | None = None,
    gap_limit: float = 1e-4, verbose: bool = False, solver: str = "scip",
) -> MiqpResult:
    """Minimum-jerk rest-to-rest pieces with fixed `durations_s` (N,) and free assignment.

    Args:
        start_m, goal_m: (3,) metres. polytopes: P × (A (m, 3), b (m,)), bounded.
        durations_s: (N,) fixed piece durations, seconds (e.g. `uniform_durations`).
        v_max, a_max: m/s, m/s².
        window: restrict piece i to polytopes |p − reference_sigma[i]| ≤ window (reference
            default: i·P/N); None allows every polytope.
        time_limit_s: the outer wall-clock net (the build is not counted in it, but is in
            runtime_s); node_limit: the deterministic budget, B&B nodes (None: unbounded).
        threads: SCIP's `parallel/maxnthreads`.
        incumbent: (waypoints (N-1, 3), sigma (N,)) a feasible start solution, e.g. the
            fixed-assignment SOCP's; SCIP then returns a plan no worse than it.
        dynamics: "soc" (‖·‖² ≤ limit², the seed's) or "polytope" (the QP's inscribed polytope).
        bounds_m: (lo (3,), hi (3,)) box for the control points; default the corridor's.
        gap_limit: SCIP's relative gap at which it stops as optimal.
        solver: "scip" (pyscipopt, the default) or "gurobi" (gurobipy, the seed's solver; the
            same model with the quadratic objective and cones written directly — see
            `planning_core.miqp_gurobi` for its licence limits).
    """
    t0 = time.perf_counter()
    if solver not in ("scip", "gurobi"):
        raise ValueError(f"solver: 'scip' or 'gurobi', got {solver!r}")
    if dynamics not in ("soc", "polytope"):
        raise ValueError(f"dynamics: 'soc' or 'polytope', got {dynamics!r}")
    prep = _prepare(start_m, goal_m, polytopes, durations_s, window, reference_sigma, bounds_m)
    T = prep.durations_s
    if any(not a for a in prep.allowed):
        elapsed = time.perf_counter() - t0
        return MiqpResult("infeasible", False, False, float("inf"), float("nan"), float("nan"),
                          None, None, None, elapsed, 0, T, elapsed)
    if solver == "gurobi":
        from planning_core.miqp_gurobi import solve_prepared_gurobi

        return solve_prepared_gurobi(prep, v_max, a_max, t0=t0, time_limit_s=time_limit_s,
                                     node_limit=node_limit,
                                     threads=threads, incumbent=incumbent, dynamics=dynamics,
                                     n_facets=n_facets, gap_limit=gap_limit, verbose=verbose)
    start, goal, polys, n = prep.start_m, prep.goal_m, prep.polys, T.size
    allowed, space = prep.allowed, prep.space
    offset, lo_s, hi_s = prep.offset, prep.lo_s, prep.hi_s

    m = Model("miqp")
    if not verbose:
        m.hideOutput()
    x = [m.addVar(f"r{j}", lb=lo_s[(j % 18) // 6], ub=hi_s[(j % 18) // 6]) for j in range(18 * n)]
    e = space.eq_rhs(start - offset, goal - offset)
    E = space.E.tocsr()
    for r in range(E.shape[0]):
        sl = slice(E.indptr[r], E.indptr[r + 1])
        m.addCons(quicksum(float(v) * x[c] for c, v in zip(E.indices[sl], E.data[sl],
                                                           strict=True)) == float(e[r]))
    z: dict[tuple[int, int], Variable] = {}
    for i in range(n):
        for p in allowed[i]:
            z[i, p] = m.addVar(f"z{i}_{p}", vtype="B")
        m.addCons(quicksum(z[i, p] for p in allowed[i]) == 1)
        for p in allowed[i]:
            A, b = polys[p]
            b_s = b - A @ offset - MIQP_TIGHTEN
            big = np.maximum(A, 0) @ hi_s + np.minimum(A, 0) @ lo_s - b_s
            single = len(allowed[i]) == 1
            for h in range(A.shape[0]):
                if big[h] <= 0:
                    continue
                nz = np.flatnonzero(A[h])
                for k in range(6):
                    lhs = quicksum(float(A[h, a]) * x[18 * i + 6 * a + k] for a in nz)
                    if single:
                        m.addCons(lhs <= float(b_s[h]))
                    else:
                        m.addCons(lhs <= float(b_s[h]) + float(big[h]) * (1 - z[i, p]))
    for i, p, q in prep.disjoint_successions():
        m.addCons(z[i, p] + z[i + 1, q] <= 1)
    aux: list[tuple[Variable, np.ndarray]] = []  # (variable, row over x) for the incumbent
    for D, keep, limit in ((space.vel, space.vel_keep, v_max), (space.acc, space.acc_keep, a_max)):
        lim = limit * (1.0 - MIQP_TIGHTEN)
        Dr = D.tocsr()
        Nf, hf = inscribed_ball_polytope(n_facets)
        for pt in np.flatnonzero(keep):
            exprs = []
            for a in range(3):
                sl = slice(Dr.indptr[3 * pt + a], Dr.indptr[3 * pt + a + 1])
                exprs.append(quicksum(float(v) * x[c] for c, v in
                                      zip(Dr.indices[sl], Dr.data[sl], strict=True)))
            if dynamics == "soc":
                u = [m.addVar(f"u{len(aux) + a}", lb=-lim, ub=lim) for a in range(3)]
                for a in range(3):
                    m.addCons(u[a] == exprs[a])
                    aux.append((u[a], Dr[3 * pt + a].toarray().ravel()))
                m.addCons(quicksum(ua * ua for ua in u) <= lim * lim)
            else:
                for f in range(Nf.shape[0]):
                    m.addCons(quicksum(float(Nf[f, a]) * exprs[a] for a in range(3))
                              <= float(hf[f] * lim))
    epi = []
    epi_rows: list[list[np.ndarray]] = []  # per piece: the rows of its nine y variables
    for i in range(n):
        F = jerk_factor(T[i])
        ys = []
        rows_i: list[np.ndarray] = []
        for a in range(3):
            for j in range(3):
                y = m.addVar(f"y{i}_{a}_{j}", lb=None, ub=None)
                row = np.zeros(18 * n)
                row[18 * i + 6 * a: 18 * i + 6 * a + 6] = F[j]
                m.addCons(y == quicksum(float(F[j, k]) * x[18 * i + 6 * a + k] for k in range(6)))
                aux.append((y, row))
                ys.append(y)
                rows_i.append(row)
        t_i = m.addVar(f"t{i}", lb=0.0, ub=None)
        m.addCons(quicksum(y * y for y in ys) <= t_i)
        epi.append(t_i)
        epi_rows.append(rows_i)
    m.setObjective(quicksum(epi), "minimize")
    m.setParam("limits/time", float(time_limit_s))
    if node_limit is not None:
        m.setParam("limits/nodes", int(node_limit))
    m.setParam("limits/gap", float(gap_limit))
    m.setParam("numerics/feastol", 1e-7)
    m.setParam("heuristics/nlpdiving/freq", -1)
    m.setParam("heuristics/mpec/freq", -1)
    m.setParam("parallel/maxnthreads", int(threads))
    accepted = None
    if incumbent is not None:
        wps, sig = incumbent
        sig = np.asarray(sig, dtype=np.int64)
        if all(int(sig[i]) in allowed[i] for i in range(n)):
            xv = waypoints_to_control_points(start, goal, wps, T)
            xv = (xv.reshape(-1, 3, 6) - offset[None, :, None]).ravel()
            sol = m.createSol()
            for j in range(18 * n):
                m.setSolVal(sol, x[j], float(xv[j]))
            for (i, p), var in z.items():
                m.setSolVal(sol, var, 1.0 if sig[i] == p else 0.0)
            for var, row in aux:
                m.setSolVal(sol, var, float(row @ xv))
            for i, t_i in enumerate(epi):
                ti = sum(float(row @ xv) ** 2 for row in epi_rows[i])
                m.setSolVal(sol, t_i, ti * (1 + 1e-9) + 1e-12)
            accepted = bool(m.checkSol(sol, printreason=False, completely=True, original=True))
            if accepted:
                m.addSol(sol, free=True)
            else:
                m.freeSol(sol)
        else:
            accepted = False
    build_s = time.perf_counter() - t0
    m.optimize()
    scip_status = m.getStatus()
    nodes = int(m.getNNodes())
    n_sols = m.getNSols()
    gap = float(m.getGap()) if n_sols else float("inf")
    dual = float(m.getDualbound())
    if n_sols == 0:
        status = {"timelimit": "time_limit_no_solution", "infeasible": "infeasible",
                  "nodelimit": "node_limit_no_solution"}.get(scip_status, scip_status)
        return MiqpResult(status, False, False, gap, float("nan"), float("nan"), None, None,
                          None, time.perf_counter() - t0, nodes, T, build_s, dual, accepted)
    best = m.getBestSol()
    xv = np.array([m.getSolVal(best, v) for v in x])

    def z_value(i: int, p: int) -> float:
        return m.getSolVal(best, z[i, p])

    sigma = np.array([max(allowed[i], key=partial(z_value, i)) for i in range(n)],
                     dtype=np.int64)
    status = {"optimal": "optimal", "gaplimit": "optimal", "timelimit": "time_limit",
              "nodelimit": "node_limit"}.get(scip_status, scip_status)
    return _finish(prep, v_max, a_max, xv, sigma, status, gap, float(m.getSolObjVal(best)), t0,
                   nodes, build_s, dual, accepted)


@dataclass(frozen=True, eq=False)
class PreparedMiqp:
    """What every MIQP backend builds on: unit-row polytopes `polys` with their bounding
    `boxes` and `is_box` flags, the control-point box (lo_s, hi_s) (3,) in coordinates shifted
    by `offset` (3,), the sparse `space` of the fixed `durations_s` (N,), and per piece the
    `allowed` polytopes."""

    start_m: np.ndarray
    goal_m: np.ndarray
    durations_s: np.ndarray
    polys: list[tuple[np.ndarray, np.ndarray]]
    boxes: list[tuple[np.ndarray, np.ndarray]]
    is_box: list[bool]
    offset: np.ndarray
    lo_s: np.ndarray
    hi_s: np.ndarray
    space: SplineSpace
    allowed: list[list[int]]

    def disjoint_successions(self) -> list[tuple[int, int, int]]:
        """(i, p, q) for every allowed piece i in p followed by piece i+1 in q where p and q
        do not intersect: consecutive pieces share a control point, so z_{i,p} + z_{i+1,q}
        ≤ 1 is a valid cut (each pair of polytopes is tested once)."""
        meets: dict[tuple[int, int], bool] = {}
        out = []
        for i in range(self.durations_s.size - 1):
            for p in self.allowed[i]:
                for q in self.allowed[i + 1]:
                    key = (min(p, q), max(p, q))
                    if key not in meets:
                        meets[key] = p == q or _intersects(
                            self.polys[p], self.polys[q], self.boxes[p], self.boxes[q],
                            self.is_box[p] and self.is_box[q])
                    if not meets[key]:
                        out.append((i, p, q))
        return out


def _prepare(start_m: np.ndarray, goal_m: np.ndarray, polytopes: Polytopes,
             durations_s: np.ndarray, window: int | None, reference_sigma: np.ndarray | None,
             bounds_m: tuple[np.ndarray, np.ndarray] | None) -> PreparedMiqp:
    start = np.asarray(start_m, float)
    goal = np.asarray(goal_m, float)
    T = np.asarray(durations_s, float)
    polys = unit_rows(polytopes)
    boxes = [axis_bounds(p) for p in polys]
    is_box = [bool(np.all(np.count_nonzero(p[0], axis=1) == 1)) for p in polys]
    lo = np.min([bx[0] for bx in boxes], axis=0)
    hi = np.max([bx[1] for bx in boxes], axis=0)
    if bounds_m is not None:
        lo, hi = np.maximum(lo, bounds_m[0]), np.minimum(hi, bounds_m[1])
    offset = 0.5 * (lo + hi)
    allowed = _allowed(T.size, len(polys), polys, start, goal, window, reference_sigma)
    return PreparedMiqp(start, goal, T, polys, boxes, is_box, offset, lo - offset, hi - offset,
                        spline_space(T, 4), allowed)


def _finish(prep: PreparedMiqp, v_max: float, a_max: float, xv: np.ndarray, sigma: np.ndarray,
            status: str, gap: float, objective: float, t0: float, nodes: int, build_s: float,
            dual: float, accepted: bool | None) -> MiqpResult:
    """MiqpResult from a solver's shifted control points xv (18N,): the spline rebuilt by MINCO
    through their waypoints, then certified exactly ("not_certified" if it fails)."""
    T = prep.durations_s
    wps = xv.reshape(-1, 3, 6)[:-1, :, 5] + prep.offset
    res = minco_trajectory(prep.start_m, prep.goal_m, wps, T)
    cert = certify_trajectory(PiecewisePolynomial(T, res.coefficients), prep.polys, sigma, v_max,
                              a_max, tol=CERT_TOL)
    optimal = status == "optimal"
    if not cert.feasible:
        status = "not_certified"
    return MiqpResult(status, bool(cert.feasible), optimal, gap, objective, float(res.jerk_cost),
                      wps, res.coefficients, sigma, time.perf_counter() - t0, nodes, T, build_s,
                      dual, accepted, cert)


def miqp_from_sto(
    start_m: np.ndarray, goal_m: np.ndarray, polytopes: Polytopes, sto_durations_s: np.ndarray,
    sto_sigma: np.ndarray, sto_coefficients: np.ndarray, v_max: float, a_max: float, *,
    n_pieces: int | None = None, keep_sto_times: bool = False,
    window: int | str | None = "auto",
    time_limit_s: float = MIQP_WALL_CLOCK_S, node_limit: int | None = MIQP_NODE_LIMIT,
    search_solves: int | None = MIQP_SEARCH_SOLVES, dynamics: str = "soc", threads: int = 1,
    search: bool = True, solver: str = "scip",
) -> tuple[MiqpResult, SocpResult]:
    """The comparison's MIQP row: STO's total time, a seeded, time-limited SCIP run.

    Times: STO's total spread uniformly over `n_pieces` (default: STO's N, as in the seed), or
    STO's own allocation (`keep_sto_times`, then N = STO's). The reference σ is STO's
    trajectory resampled at the new breakpoints. The incumbent: the fixed-assignment SOCP on
    that σ (the seed's exact cones, tightened to the MIQP's margins), or, when it is
    infeasible — as at uniform times, where equal pieces must fit boxes of very different
    sizes — the assignment found by `search_assignment` (at most `search_solves` SOCP solves).
    SCIP then searches σ within ±`window` of it ("auto": 1 with an incumbent — a local
    branching step that it can close —, 2 without; None: every polytope), never returning
    worse than the incumbent, within `node_limit` nodes. Both budgets are counts, so the
    answer does not depend on the machine's speed; `time_limit_s` is the outer wall-clock net
    over the whole call (search + SCIP), reported when it fires. runtime_s and heuristic_s in
    the result include the search. `solver`: "scip" or "gurobi" (see
    `solve_miqp`). Returns (MIQP result, incumbent SOCP).
    """
    t0 = time.perf_counter()
    T_sto = np.asarray(sto_durations_s, float)
    if keep_sto_times:
        T = T_sto.copy()
    else:
        T = uniform_durations(float(T_sto.sum()), n_pieces or T_sto.size)
    traj = PiecewisePolynomial(T_sto, sto_coefficients)
    polys = unit_rows(polytopes)
    sigma = covering_assignment(traj, T, resample_assignment(T_sto, sto_sigma, T), polys)
    margin = 2 * MIQP_TIGHTEN  # the incumbent must pass SCIP's tightened constraints
    seed = solve_fixed_assignment_socp(start_m, goal_m, polys, sigma, T, v_max, a_max,
                                       margin_m=margin, limit_margin=margin)
    search_stop = None
    if not seed.success and search:
        found = search_assignment(start_m, goal_m, polys, T, v_max, a_max, sigma,
                                  meets_matrix(polys, 2 * margin), max_solves=search_solves,
                                  time_budget_s=time_limit_s, margin_m=margin,
                                  limit_margin=margin)
        search_stop = found.stop
        if found.success and found.result is not None:
            sigma, seed = found.sigma, found.result
    incumbent: tuple[np.ndarray, np.ndarray] | None = None
    if seed.success:
        assert seed.waypoints_m is not None  # a successful result carries its waypoints
        incumbent = (seed.waypoints_m, sigma)
    if window == "auto":
        window = 1 if incumbent is not None else 2
    elif isinstance(window, str):
        raise ValueError(f"window: an int, None (every polytope) or 'auto', got {window!r}")
    heuristic_s = time.perf_counter() - t0
    result = solve_miqp(start_m, goal_m, polys, T, v_max, a_max, window=window,
                        reference_sigma=sigma, time_limit_s=max(1.0, time_limit_s - heuristic_s),
                        node_limit=node_limit, threads=threads, incumbent=incumbent,
                        dynamics=dynamics, solver=solver)
    return replace(result, runtime_s=time.perf_counter() - t0, heuristic_s=heuristic_s,
                   window=window, search_stop=search_stop), seed
