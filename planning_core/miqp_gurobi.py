"""The MIQP of `planning_core.miqp` on Gurobi (gurobipy), the solver the seed used.

Same variables, big-M position rows, cuts and limits as the SCIP model, but written the way
Gurobi takes them: the jerk cost as a convex quadratic objective xᵀHx (no epigraph), the speed
and acceleration limits as convex quadratic constraints xᵀ(D_kᵀD_k)x ≤ limit² on the control
points (no auxiliary variables), the incumbent as a MIP start.

Licences: the pip wheel runs with a size-limited licence — 2000 variables and constraints,
and only 200 variables once anything is quadratic, which every model here is beyond the
smallest instances. A model over the limit comes back with status "licence_limit" (no
exception); with a full licence installed the same code solves the forest. gurobipy is not a
dependency: `solve_miqp(..., solver="gurobi")` raises ImportError with a clear message when it
is missing.
"""

from __future__ import annotations

import time

import numpy as np
import scipy.sparse as sp

from planning_core.miqp_model import (
    MIQP_TIGHTEN,
    MiqpOptions,
    MiqpResult,
    PreparedMiqp,
    finish_miqp,
    no_solution,
)
from planning_core.spline_space import inscribed_ball_polytope, waypoints_to_control_points

__all__ = ["LICENCE_LIMIT_ERROR", "solve_prepared_gurobi"]

#: Gurobi's error code for a model too large for the licence
LICENCE_LIMIT_ERROR = 10010


def solve_prepared_gurobi(prep: PreparedMiqp, v_max: float, a_max: float, opts: MiqpOptions,
                          t0: float) -> MiqpResult:
    """Build and solve a `PreparedMiqp` on Gurobi; `t0` the caller's perf_counter at its
    start. Returns a `MiqpResult` (see `planning_core.miqp.solve_miqp`)."""
    try:
        import gurobipy as gp
        from gurobipy import GRB
    except ImportError as exc:  # pragma: no cover - depends on the machine
        raise ImportError("solver='gurobi' needs gurobipy (pip install gurobipy) and, for "
                          "models over 200 variables, a full Gurobi licence") from exc
    T = prep.durations_s
    n = T.size
    polys, allowed, space = prep.polys, prep.allowed, prep.space
    offset, lo_s, hi_s = prep.offset, prep.lo_s, prep.hi_s

    try:
        env = gp.Env(empty=True)
        env.setParam("OutputFlag", 1 if opts.verbose else 0)
        env.start()
        m = gp.Model("miqp", env=env)
        lb = np.tile(np.repeat(lo_s, 6), n)
        ub = np.tile(np.repeat(hi_s, 6), n)
        x = m.addMVar(18 * n, lb=lb, ub=ub, name="r")
        xs = x.tolist()  # the same variables, one by one, for the scalar rows
        m.addConstr(sp.csr_matrix(space.E) @ x == space.eq_rhs(prep.start_m - offset,
                                                              prep.goal_m - offset))
        z = {(i, p): m.addVar(vtype=GRB.BINARY, name=f"z{i}_{p}")
             for i in range(n) for p in allowed[i]}
        for i in range(n):
            m.addConstr(gp.quicksum(z[i, p] for p in allowed[i]) == 1)
            single = len(allowed[i]) == 1
            for p in allowed[i]:
                A, b = polys[p]
                b_s = b - A @ offset - MIQP_TIGHTEN
                big = np.maximum(A, 0) @ hi_s + np.minimum(A, 0) @ lo_s - b_s
                for h in np.flatnonzero(big > 0):
                    for k in range(6):
                        lhs = gp.quicksum(float(A[h, a]) * xs[18 * i + 6 * int(a) + k]
                                          for a in np.flatnonzero(A[h]))
                        rhs = float(b_s[h]) + (0.0 if single else float(big[h])) * (1 - z[i, p])
                        m.addConstr(lhs <= rhs)
        for i, p, q in prep.disjoint_successions():
            m.addConstr(z[i, p] + z[i + 1, q] <= 1)
        Nf, hf = inscribed_ball_polytope(opts.n_facets)
        for D, keep, limit in ((space.vel, space.vel_keep, v_max),
                               (space.acc, space.acc_keep, a_max)):
            lim = limit * (1.0 - MIQP_TIGHTEN)
            Dr = sp.csr_matrix(D)
            for pt in np.flatnonzero(keep):
                Dk = Dr[3 * pt: 3 * pt + 3]
                if opts.dynamics == "soc":
                    m.addConstr(x @ sp.csr_matrix(Dk.T @ Dk) @ x <= lim * lim)
                else:
                    m.addConstr(sp.csr_matrix(Nf @ Dk.toarray()) @ x <= hf * lim)
        m.setObjective(x @ sp.csr_matrix(space.H) @ x, GRB.MINIMIZE)
        m.Params.TimeLimit = float(opts.time_limit_s)
        if opts.node_limit is not None:
            m.Params.NodeLimit = float(opts.node_limit)
        m.Params.MIPGap = float(opts.gap_limit)
        m.Params.FeasibilityTol = 1e-7
        m.Params.Threads = int(opts.threads)
        if opts.incumbent is not None:
            wps, sig = opts.incumbent
            sig = np.asarray(sig, dtype=np.int64)
            xv = waypoints_to_control_points(prep.start_m, prep.goal_m, wps, T)
            x.Start = (xv.reshape(-1, 3, 6) - offset[None, :, None]).ravel()
            for (i, p), var in z.items():
                var.Start = 1.0 if sig[i] == p else 0.0
        build_s = time.perf_counter() - t0
        m.optimize()
    except gp.GurobiError as exc:
        if getattr(exc, "errno", None) == LICENCE_LIMIT_ERROR:
            return no_solution(prep, "licence_limit", t0, "miqp-gurobi",
                               build_s=time.perf_counter() - t0)
        raise
    nodes = int(m.NodeCount)
    if m.SolCount == 0:
        status = {GRB.TIME_LIMIT: "time_limit_no_solution", GRB.INFEASIBLE: "infeasible",
                  GRB.INF_OR_UNBD: "infeasible", GRB.NODE_LIMIT: "node_limit_no_solution"
                  }.get(m.Status, f"gurobi_status_{m.Status}")
        return no_solution(prep, status, t0, "miqp-gurobi", nodes=nodes, build_s=build_s,
                           dual_bound=float(m.ObjBound))
    xv = np.asarray(x.X, float)
    z_value = {key: float(var.X) for key, var in z.items()}
    sigma = np.array([allowed[i][int(np.argmax([z_value[i, p] for p in allowed[i]]))]
                      for i in range(n)], dtype=np.int64)
    status = {GRB.OPTIMAL: "optimal", GRB.TIME_LIMIT: "time_limit",
              GRB.NODE_LIMIT: "node_limit"}.get(
        m.Status, f"gurobi_status_{m.Status}")
    # Gurobi reports no flag for an accepted MIP start: incumbent_accepted stays None
    return finish_miqp(prep, v_max, a_max, xv, sigma, status, float(m.MIPGap), float(m.ObjVal),
                       t0, nodes, build_s, float(m.ObjBound), None, "miqp-gurobi")
