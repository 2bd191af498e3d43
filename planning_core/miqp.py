"""The seed's MIQP (§4.3) with SCIP: corridor assignment as binaries, fixed times, hard limits.

Variables: the Bernstein control points of every piece (the same sparse spline space as the QP,
`planning_core.spline_space`, C⁴ joints = the MINCO image of the waypoints), bounded by the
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
from collections.abc import Callable
from dataclasses import replace

import numpy as np

from planning_core.assignment import (
    SearchOptions,
    covering_assignment,
    meets_matrix,
    resample_assignment,
    search_assignment,
)
from planning_core.fixed_time import FixedTimeProblem
from planning_core.miqp_gurobi import solve_prepared_gurobi
from planning_core.miqp_model import (
    MIQP_TIGHTEN,
    MiqpOptions,
    MiqpResult,
    PreparedMiqp,
    no_solution,
    prepare_miqp,
)
from planning_core.miqp_scip import solve_prepared_scip
from planning_core.polytope import Polytopes, unit_rows
from planning_core.socp import SocpResult, solve_fixed_assignment_socp
from planning_core.trajectory import PiecewisePolynomial

__all__ = [
    "MIQP_BACKENDS",
    "MiqpResult",
    "miqp_from_sto",
    "pieces_for_miqp",
    "solve_miqp",
    "uniform_durations",
]

# Deterministic budgets (the answer is a function of the input, not of the machine's load):
MIQP_SEARCH_SOLVES = 400  # SOCP solves the incumbent's assignment search may make
MIQP_NODE_LIMIT = 2000  # SCIP branch-and-bound nodes
# The outer wall-clock net: only when it, not a budget, ends a solve does the result depend
# on the machine — and its status says so ("time_limit", the search's stop "wall_clock").
MIQP_WALL_CLOCK_S = 120.0

#: the MIQP's backends by name: (prepared model, v_max, a_max, options, t0) → result
MIQP_BACKENDS: dict[str, Callable[[PreparedMiqp, float, float, MiqpOptions, float],
                                  MiqpResult]] = {
    "scip": solve_prepared_scip,
    "gurobi": solve_prepared_gurobi,
}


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
    if solver not in MIQP_BACKENDS:
        raise ValueError(f"solver: {' or '.join(map(repr, MIQP_BACKENDS))}, got {solver!r}")
    if dynamics not in ("soc", "polytope"):
        raise ValueError(f"dynamics: 'soc' or 'polytope', got {dynamics!r}")
    prep = prepare_miqp(start_m, goal_m, polytopes, durations_s, window, reference_sigma,
                        bounds_m)
    if any(not a for a in prep.allowed):
        return no_solution(prep, "infeasible", t0, f"miqp-{solver}",
                           build_s=time.perf_counter() - t0)
    opts = MiqpOptions(time_limit_s, node_limit, threads, incumbent, dynamics, n_facets,
                       gap_limit, verbose)
    return MIQP_BACKENDS[solver](prep, v_max, a_max, opts, t0)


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
        problem = FixedTimeProblem(np.asarray(start_m, float), np.asarray(goal_m, float), polys,
                                   T, v_max, a_max, sigma, margin_m=margin,
                                   limit_margin=margin)
        found = search_assignment(problem, meets_matrix(polys, 2 * margin), SearchOptions(
            max_solves=search_solves, time_budget_s=time_limit_s))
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
