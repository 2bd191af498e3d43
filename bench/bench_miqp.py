"""Benchmark of the fixed-assignment SOCP/QP and the MIQP (SCIP) on the forest scenario.

Run: .venv/bin/python bench/bench_miqp.py  — progress on stderr, one JSON object as the last
stdout line. About 2 minutes on one core.
- socp: STO's corridor, σ and times, the seed's exact cones (Clarabel); median of 7 cold runs
  (caches cleared), with the certificate. qp: the same with inscribed polytopes (OSQP), warm
  from STO's waypoints, at the first time factor at which it is feasible.
- miqp_forest_*: 10 s limit for the whole call. `seed_setup`: STO's total time spread
  uniformly over STO's N pieces (seed §4.1), incumbent from the assignment search, SCIP
  within ±1 of it (`_window2`: ±2, `_full`: every polytope); `seed_setup_scip_only`: no
  search, SCIP alone within ±2 of the resampled STO assignment (what the first version did);
  `sto_times`: STO's own allocation, incumbent the SOCP on STO's σ.
- proof_N*: time to proven optimality on sub-corridors of the forest (the first N/2 boxes,
  goal at the centre of the last one, 1.3 × STO's time for them, N uniform pieces), windowed.
"""

from __future__ import annotations

import json
import statistics
import sys
import time

import numpy as np

from planning_core.assignment import meets_matrix, search_assignment
from planning_core.compare import QP_TIME_FACTORS
from planning_core.fixed_time import FixedTimeProblem
from planning_core.miqp import (
    miqp_from_sto,
    solve_miqp,
    uniform_durations,
)
from planning_core.miqp_model import MIQP_TIGHTEN, MiqpResult
from planning_core.mission import parse_mission
from planning_core.pipeline import plan_vehicle
from planning_core.qp import solve_fixed_assignment_qp
from planning_core.scenarios import load_scenario
from planning_core.socp import _time_blocks, solve_fixed_assignment_socp
from planning_core.spline_space import _spline_space_cached


def log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def finite(x: float) -> float | None:
    """JSON-safe number: None for nan/inf."""
    return float(x) if np.isfinite(x) else None


def summary(r: MiqpResult) -> dict:
    return {"status": r.status, "success": r.success, "optimal": r.optimal,
            "gap": finite(r.gap), "jerk_cost": finite(r.jerk_cost),
            "runtime_s": r.runtime_s, "build_s": r.build_s, "nodes": r.nodes,
            "incumbent_accepted": r.incumbent_accepted, "n_pieces": int(r.durations_s.size)}


def main() -> None:
    mission = parse_mission(load_scenario("forest"))
    plan = plan_vehicle(mission.map, mission.vehicles[0], mission.planner)
    v = plan.vehicle
    polys = plan.corridor.halfspace_list()
    sto = plan.sto
    out: dict = {"scenario": "forest", "polytopes": len(polys),
                 "sto_pieces": int(sto.durations_s.size), "sto_jerk_cost": sto.jerk_cost,
                 "sto_total_time_s": float(sto.durations_s.sum())}
    times = []
    socp = None
    for _ in range(7):
        _spline_space_cached.cache_clear()
        _time_blocks.cache_clear()
        t = time.perf_counter()
        socp = solve_fixed_assignment_socp(v.start_m, v.goal_m, polys, plan.segment_corridor,
                                           sto.durations_s, v.v_max, v.a_max)
        times.append(time.perf_counter() - t)
    assert socp is not None
    out["socp"] = {"median_ms": 1e3 * statistics.median(times), "min_ms": 1e3 * min(times),
                   "status": socp.status, "success": socp.success,
                   "jerk_cost": finite(socp.jerk_cost), "iterations": socp.iterations,
                   "jerk_vs_sto": finite(socp.jerk_cost / sto.jerk_cost),
                   "certificate": socp.certificate.metrics() if socp.certificate else None}
    log(f"socp: {out['socp']}")
    # the QP's Bézier bounds are conservative: stretch STO's times by the first factor that
    # makes it feasible (as `compare` does), then time that QP
    factor = QP_TIME_FACTORS[-1]
    for f in QP_TIME_FACTORS:
        trial = solve_fixed_assignment_qp(v.start_m, v.goal_m, polys, plan.segment_corridor,
                                          sto.durations_s * f, v.v_max, v.a_max, sto.waypoints_m)
        log(f"qp at {f:.2f} x STO times: {trial.status}")
        if trial.success:
            factor = f
            break
    durations = sto.durations_s * factor
    times = []
    res = None
    for _ in range(7):
        _spline_space_cached.cache_clear()
        t = time.perf_counter()
        res = solve_fixed_assignment_qp(v.start_m, v.goal_m, polys, plan.segment_corridor,
                                        durations, v.v_max, v.a_max, sto.waypoints_m)
        times.append(time.perf_counter() - t)
    assert res is not None
    out["qp"] = {"median_ms": 1e3 * statistics.median(times), "min_ms": 1e3 * min(times),
                 "time_factor": factor,
                 "status": res.status, "success": res.success, "jerk_cost": res.jerk_cost,
                 "iterations": res.iterations,
                 "certificate": res.certificate.metrics() if res.certificate else None}
    log(f"qp: {out['qp']}")
    for name, kw in (
            ("miqp_forest_seed_setup", {}),
            ("miqp_forest_seed_setup_window2", {"window": 2}),
            ("miqp_forest_seed_setup_full", {"window": None}),
            ("miqp_forest_seed_setup_scip_only", {"search": False, "window": 2}),
            ("miqp_forest_sto_times", {"keep_sto_times": True})):
        r, seed = miqp_from_sto(v.start_m, v.goal_m, polys, sto.durations_s,
                                plan.segment_corridor, sto.coefficients, v.v_max, v.a_max,
                                time_limit_s=10.0, **kw)
        out[name] = summary(r) | {"heuristic_s": r.heuristic_s,
                                  "incumbent_status": seed.status,
                                  "incumbent_jerk_cost": finite(seed.jerk_cost)}
        log(f"{name}: {out[name]}")
    c = plan.corridor
    sig = plan.segment_corridor
    for n, limit in ((8, 30.0), (16, 40.0), (24, 60.0)):
        k = n // 2
        goal = 0.5 * (c.lo_m[k - 1] + c.hi_m[k - 1])
        T = uniform_durations(1.3 * float(sto.durations_s[sig < k].sum()), n)
        r = solve_miqp(v.start_m, goal, polys[:k], T, v.v_max, v.a_max, window=2,
                       time_limit_s=limit)
        out[f"proof_N{n}"] = summary(r) | {"polytopes": k, "time_limit_s": limit}
        log(f"proof_N{n}: {out[f'proof_N{n}']}")
        # the same, seeded: the assignment search's incumbent, SCIP within ±2 of it
        t = time.perf_counter()
        ref = (np.arange(n) * k) // n
        problem = FixedTimeProblem(np.asarray(v.start_m), np.asarray(goal), polys[:k], T,
                                   v.v_max, v.a_max, ref, margin_m=2 * MIQP_TIGHTEN,
                                   limit_margin=2 * MIQP_TIGHTEN)
        found = search_assignment(problem, meets_matrix(polys[:k], 4 * MIQP_TIGHTEN))
        inc = (found.result.waypoints_m, found.sigma) if found.result is not None else None
        r = solve_miqp(v.start_m, goal, polys[:k], T, v.v_max, v.a_max, window=2,
                       reference_sigma=found.sigma if inc else None, time_limit_s=limit,
                       incumbent=inc)
        out[f"proof_N{n}_seeded"] = summary(r) | {"search_s": found.runtime_s,
                                                  "total_s": time.perf_counter() - t}
        log(f"proof_N{n}_seeded: {out[f'proof_N{n}_seeded']}")
    print(json.dumps(out))


if __name__ == "__main__":
    main()
