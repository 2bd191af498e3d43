"""What every MIQP backend shares: the prepared model data, the options and the result type.

`prepare_miqp` turns (start, goal, polytopes, durations) into a `PreparedMiqp` — unit-row
polytopes, their bounding boxes, the control-point box, the spline space of the fixed times
and the polytopes each piece may use; `MiqpOptions` carries the solve's budgets and choices;
a backend (`planning_core.miqp_scip`, `planning_core.miqp_gurobi`) builds its solver's model
from them and hands the solution's control points to `finish_miqp`, which rebuilds the spline
exactly (MINCO through the waypoints) and certifies it into a `MiqpResult`. The formulation
itself is described in `planning_core.miqp`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from scipy.optimize import linprog

from planning_core.certify import certify_trajectory
from planning_core.fixed_time import CERT_TOL, FixedTimeResult
from planning_core.minco import minco_trajectory
from planning_core.polytope import Polytopes, axis_bounds, unit_rows
from planning_core.spline_space import SplineSpace, spline_space
from planning_core.trajectory import PiecewisePolynomial

__all__ = ["MIQP_TIGHTEN", "MiqpOptions", "MiqpResult", "PreparedMiqp", "finish_miqp",
           "prepare_miqp"]

#: every MIQP inequality is tightened by this much (m; relative for the limits)
MIQP_TIGHTEN = 2e-5


@dataclass(frozen=True, eq=False)
class MiqpResult(FixedTimeResult):
    """`FixedTimeResult` of the MIQP (`iterations` = branch-and-bound nodes), plus:

    optimal: the solver proved optimality (within `gap_limit`); gap: its relative primal-dual
    gap (inf without a solution); objective: the solver's objective (SCIP: Σ t_i); nodes: B&B
    nodes; build_s: the model build alone; dual_bound; incumbent_accepted: whether the solver
    took the given start solution (None: not reported). From `miqp_from_sto`: heuristic_s, the
    incumbent search alone (included in runtime_s); window, the ±window of polytopes around
    the reference σ the search was restricted to (None: every polytope), so "optimal" and the
    gap are relative to that restriction; search_stop, how the incumbent's assignment search
    ended (`AssignmentSearch.stop`; None when not run).

    Statuses besides the common ones: "optimal", "node_limit" (the node budget ended it: an
    incumbent, with its gap), "node_limit_no_solution", "time_limit" /
    "time_limit_no_solution" (the outer wall-clock net: machine-dependent), "licence_limit".
    """

    optimal: bool = False
    gap: float = float("inf")
    objective: float = float("nan")
    nodes: int = 0
    build_s: float = 0.0
    dual_bound: float = float("nan")
    incumbent_accepted: bool | None = None
    heuristic_s: float = 0.0
    window: int | None = None
    search_stop: str | None = None


@dataclass(frozen=True)
class MiqpOptions:
    """A backend's budgets and choices (see `planning_core.miqp.solve_miqp` for each)."""

    time_limit_s: float
    node_limit: int | None
    threads: int = 1
    incumbent: tuple[np.ndarray, np.ndarray] | None = None
    dynamics: str = "soc"
    n_facets: int = 32
    gap_limit: float = 1e-4
    verbose: bool = False


def no_solution(prep: PreparedMiqp, status: str, t0: float, method: str, *, nodes: int = 0,
                build_s: float = 0.0, gap: float = float("inf"),
                dual_bound: float = float("nan"),
                accepted: bool | None = None) -> MiqpResult:
    """The `MiqpResult` of a solve that found no plan."""
    return MiqpResult(status, False, None, None, float("nan"), time.perf_counter() - t0, nodes,
                      None, prep.durations_s, None, method, nodes=nodes, build_s=build_s,
                      gap=gap, dual_bound=dual_bound, incumbent_accepted=accepted)


def _intersects(p: tuple[np.ndarray, np.ndarray], q: tuple[np.ndarray, np.ndarray],
                box_p: tuple[np.ndarray, np.ndarray], box_q: tuple[np.ndarray, np.ndarray],
                is_box: bool) -> bool:
    if np.any(np.maximum(box_p[0], box_q[0]) > np.minimum(box_p[1], box_q[1]) + 1e-9):
        return False
    if is_box:
        return True
    res = linprog(np.zeros(3), A_ub=np.vstack((p[0], q[0])), b_ub=np.concatenate((p[1], q[1])),
                  bounds=[(None, None)] * 3, method="highs")
    return bool(res.status == 0)


def _allowed(n: int, n_poly: int, polys: list[tuple[np.ndarray, np.ndarray]],
             start: np.ndarray, goal: np.ndarray,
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


def prepare_miqp(start_m: np.ndarray, goal_m: np.ndarray, polytopes: Polytopes,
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


def finish_miqp(prep: PreparedMiqp, v_max: float, a_max: float, xv: np.ndarray,
                sigma: np.ndarray, status: str, gap: float, objective: float, t0: float,
                nodes: int, build_s: float, dual: float, accepted: bool | None,
                method: str) -> MiqpResult:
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
    return MiqpResult(status, bool(cert.feasible), wps, res.coefficients, float(res.jerk_cost),
                      time.perf_counter() - t0, nodes, cert, T, sigma, method, optimal=optimal,
                      gap=gap, objective=objective, nodes=nodes, build_s=build_s,
                      dual_bound=dual, incumbent_accepted=accepted)
