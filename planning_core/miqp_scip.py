"""The MIQP of `planning_core.miqp` on SCIP (pyscipopt), the default backend.

SCIP rejects a quadratic objective, so the jerk cost is written through epigraphs t_i ≥
‖F_i r_i‖² (F_i the Cholesky-factored jerk of piece i) and Σ t_i minimised; the speed and
acceleration cones ‖v_{i,k}‖² ≤ v_max² through auxiliary variables u = v_{i,k}. The incumbent
is given as a complete start solution (every auxiliary variable set), checked by SCIP before
it is added.
"""

from __future__ import annotations

import time
from functools import partial

import numpy as np
from pyscipopt import Model, Variable, quicksum

from planning_core.miqp_model import (
    MIQP_TIGHTEN,
    MiqpOptions,
    MiqpResult,
    PreparedMiqp,
    finish_miqp,
    no_solution,
)
from planning_core.spline_space import (
    inscribed_ball_polytope,
    jerk_factor,
    waypoints_to_control_points,
)

__all__ = ["solve_prepared_scip"]

#: (variable, row over x) pairs: how an auxiliary variable follows from the control points x
_Aux = list[tuple[Variable, np.ndarray]]
#: the assignment binaries z[(piece, polytope)]
_Binaries = dict[tuple[int, int], Variable]


def _add_positions(m: Model, prep: PreparedMiqp) -> tuple[list[Variable], _Binaries]:
    """Control-point variables x (18N), the boundary/continuity equalities, the assignment
    binaries z[i, p] with their big-M position rows, and the disjoint-succession cuts."""
    n = prep.durations_s.size
    lo_s, hi_s, offset = prep.lo_s, prep.hi_s, prep.offset
    x = [m.addVar(f"r{j}", lb=lo_s[(j % 18) // 6], ub=hi_s[(j % 18) // 6]) for j in range(18 * n)]
    e = prep.space.eq_rhs(prep.start_m - offset, prep.goal_m - offset)
    E = prep.space.E.tocsr()
    for r in range(E.shape[0]):
        sl = slice(E.indptr[r], E.indptr[r + 1])
        m.addCons(quicksum(float(v) * x[c] for c, v in zip(E.indices[sl], E.data[sl],
                                                           strict=True)) == float(e[r]))
    z: _Binaries = {}
    for i in range(n):
        allowed = prep.allowed[i]
        for p in allowed:
            z[i, p] = m.addVar(f"z{i}_{p}", vtype="B")
        m.addCons(quicksum(z[i, p] for p in allowed) == 1)
        for p in allowed:
            A, b = prep.polys[p]
            b_s = b - A @ offset - MIQP_TIGHTEN
            big = np.maximum(A, 0) @ hi_s + np.minimum(A, 0) @ lo_s - b_s
            for h in np.flatnonzero(big > 0):
                nz = np.flatnonzero(A[h])
                for k in range(6):
                    lhs = quicksum(float(A[h, a]) * x[18 * i + 6 * a + k] for a in nz)
                    if len(allowed) == 1:
                        m.addCons(lhs <= float(b_s[h]))
                    else:
                        m.addCons(lhs <= float(b_s[h]) + float(big[h]) * (1 - z[i, p]))
    for i, p, q in prep.disjoint_successions():
        m.addCons(z[i, p] + z[i + 1, q] <= 1)
    return x, z


def _add_dynamics(m: Model, prep: PreparedMiqp, x: list[Variable], v_max: float, a_max: float,
                  opts: MiqpOptions, aux: _Aux) -> None:
    """Speed and acceleration limits on every kept control point: the seed's cones ("soc",
    through auxiliary variables recorded in `aux`) or the inscribed polytopes ("polytope")."""
    space = prep.space
    Nf, hf = inscribed_ball_polytope(opts.n_facets)
    for D, keep, limit in ((space.vel, space.vel_keep, v_max), (space.acc, space.acc_keep, a_max)):
        lim = limit * (1.0 - MIQP_TIGHTEN)
        Dr = D.tocsr()
        for pt in np.flatnonzero(keep):
            exprs = []
            for a in range(3):
                sl = slice(Dr.indptr[3 * pt + a], Dr.indptr[3 * pt + a + 1])
                exprs.append(quicksum(float(v) * x[c] for c, v in
                                      zip(Dr.indices[sl], Dr.data[sl], strict=True)))
            if opts.dynamics == "soc":
                u = [m.addVar(f"u{len(aux) + a}", lb=-lim, ub=lim) for a in range(3)]
                for a in range(3):
                    m.addCons(u[a] == exprs[a])
                    aux.append((u[a], Dr[3 * pt + a].toarray().ravel()))
                m.addCons(quicksum(ua * ua for ua in u) <= lim * lim)
            else:
                for f in range(Nf.shape[0]):
                    m.addCons(quicksum(float(Nf[f, a]) * exprs[a] for a in range(3))
                              <= float(hf[f] * lim))


def _add_objective(m: Model, prep: PreparedMiqp, x: list[Variable],
                   aux: _Aux) -> tuple[list[Variable], list[list[np.ndarray]]]:
    """The jerk cost through one epigraph t_i ≥ ‖F_i r_i‖² per piece; returns (t, the rows
    of each piece's nine y variables)."""
    T = prep.durations_s
    n = T.size
    epi: list[Variable] = []
    epi_rows: list[list[np.ndarray]] = []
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
    return epi, epi_rows


def _set_parameters(m: Model, opts: MiqpOptions) -> None:
    m.setParam("limits/time", float(opts.time_limit_s))
    if opts.node_limit is not None:
        m.setParam("limits/nodes", int(opts.node_limit))
    m.setParam("limits/gap", float(opts.gap_limit))
    m.setParam("numerics/feastol", 1e-7)
    m.setParam("heuristics/nlpdiving/freq", -1)
    m.setParam("heuristics/mpec/freq", -1)
    m.setParam("parallel/maxnthreads", int(opts.threads))


def _give_incumbent(m: Model, prep: PreparedMiqp, x: list[Variable], z: _Binaries, aux: _Aux,
                    epi: list[Variable], epi_rows: list[list[np.ndarray]],
                    incumbent: tuple[np.ndarray, np.ndarray]) -> bool:
    """Add the start solution (waypoints (N-1, 3), σ (N,)) if SCIP accepts it; returns that."""
    T = prep.durations_s
    n = T.size
    wps, sig = incumbent
    sig = np.asarray(sig, dtype=np.int64)
    if not all(int(sig[i]) in prep.allowed[i] for i in range(n)):
        return False
    xv = waypoints_to_control_points(prep.start_m, prep.goal_m, wps, T)
    xv = (xv.reshape(-1, 3, 6) - prep.offset[None, :, None]).ravel()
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
    return accepted


def solve_prepared_scip(prep: PreparedMiqp, v_max: float, a_max: float, opts: MiqpOptions,
                        t0: float) -> MiqpResult:
    """Build and solve a `PreparedMiqp` on SCIP; `t0` the caller's perf_counter at its start."""
    m = Model("miqp")
    if not opts.verbose:
        m.hideOutput()
    x, z = _add_positions(m, prep)
    aux: _Aux = []
    _add_dynamics(m, prep, x, v_max, a_max, opts, aux)
    epi, epi_rows = _add_objective(m, prep, x, aux)
    _set_parameters(m, opts)
    accepted = None
    if opts.incumbent is not None:
        accepted = _give_incumbent(m, prep, x, z, aux, epi, epi_rows, opts.incumbent)
    build_s = time.perf_counter() - t0
    m.optimize()
    scip_status = m.getStatus()
    nodes = int(m.getNNodes())
    gap = float(m.getGap()) if m.getNSols() else float("inf")
    dual = float(m.getDualbound())
    if m.getNSols() == 0:
        status = {"timelimit": "time_limit_no_solution", "infeasible": "infeasible",
                  "nodelimit": "node_limit_no_solution"}.get(scip_status, scip_status)
        return no_solution(prep, status, t0, "miqp-scip", nodes=nodes, build_s=build_s,
                           gap=gap, dual_bound=dual, accepted=accepted)
    best = m.getBestSol()
    xv = np.array([m.getSolVal(best, v) for v in x])

    def z_value(i: int, p: int) -> float:
        return m.getSolVal(best, z[i, p])

    sigma = np.array([max(prep.allowed[i], key=partial(z_value, i))
                      for i in range(prep.durations_s.size)], dtype=np.int64)
    status = {"optimal": "optimal", "gaplimit": "optimal", "timelimit": "time_limit",
              "nodelimit": "node_limit"}.get(scip_status, scip_status)
    return finish_miqp(prep, v_max, a_max, xv, sigma, status, gap, float(m.getSolObjVal(best)),
                       t0, nodes, build_s, dual, accepted, "miqp-scip")
