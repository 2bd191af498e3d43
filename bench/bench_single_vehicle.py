"""Single-vehicle planning speed on the forest (issue 2): each stage, STO alone, the pipeline.

Median of --runs runs after one warm-up (numba JIT caches are loaded, imports excluded).
Progress on stderr; one JSON object on the last stdout line.
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")  # one BLAS/OpenMP thread, before numpy loads

import argparse  # noqa: E402
import json  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from dataclasses import replace  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _machine import machine  # noqa: E402

from planning_core.mission import load_mission, parse_mission  # noqa: E402
from planning_core.occupancy import build_occupancy  # noqa: E402
from planning_core.pipeline import plan_vehicle  # noqa: E402
from planning_core.scenarios import load_scenario  # noqa: E402
from planning_core.sto import StoParams, sto_objective  # noqa: E402


def _median(xs: list[float]) -> float:
    return float(statistics.median(xs))


def objective_eval_us(vp, repeats: int = 2000) -> float:
    """Median cost of one STO objective + gradient evaluation at the final point, µs."""
    p, params = vp.problem, vp.sto_params
    q = np.ascontiguousarray(vp.sto.waypoints_m)
    T = np.ascontiguousarray(vp.sto.durations_s)
    head = np.zeros((3, 3))
    head[0] = p.start_m
    tail = np.zeros((3, 3))
    tail[0] = p.goal_m
    gq, gT, viol = np.zeros_like(q), np.zeros_like(T), np.zeros(3)
    args = (q, T, head, tail, p.polytope_A, p.polytope_b, p.segment_corridor,
            params.samples_per_piece, 1.0, 1.0, 1e4, 1e4, 1e4, 1.9, 1.9, 0, 0.03, gq, gT, viol, 0)
    sto_objective(*args)
    samples = []
    for _ in range(5):
        t = time.perf_counter()
        for _ in range(repeats // 5):
            sto_objective(*args)
        samples.append((time.perf_counter() - t) / (repeats // 5) * 1e6)
    return _median(samples)


def search_stages(names: list[str], runs: int) -> list[dict]:
    """Per map: occupancy, A* and line-of-sight pruning alone, CPU time (process time, which
    other load inflates less than wall time), the minimum of `runs` after a warm-up; and the
    A* expansions."""
    from planning_core.astar import _MOVES, _NEED, _astar, _occ, prune_path

    out = []
    for name in names:
        m = parse_mission(load_scenario(name))
        v = m.vehicles[0]
        start = np.asarray(v.start_m, float)
        goal = np.asarray(v.goal_m, float)
        grid = build_occupancy(m.map, v.radius_m)
        s = grid.index_of(start.reshape(1, 3))[0]
        t = grid.index_of(goal.reshape(1, 3))[0]
        occ = _occ(grid)
        path, expanded = _astar(occ, s, t, _MOVES, _NEED)
        cpu: dict[str, list[float]] = {"occupancy": [], "astar": [], "prune": []}
        for _ in range(runs):
            c = time.process_time()
            build_occupancy(m.map, v.radius_m)
            cpu["occupancy"].append(time.process_time() - c)
            c = time.process_time()
            _astar(occ, s, t, _MOVES, _NEED)
            cpu["astar"].append(time.process_time() - c)
            c = time.process_time()
            prune_path(grid, path, start, goal)
            cpu["prune"].append(time.process_time() - c)
        out.append({"map": name, "grid": list(grid.shape), "expanded": int(expanded),
                    "path_voxels": len(path),
                    **{f"{k}_cpu_ms_min": min(x) * 1e3 for k, x in cpu.items()},
                    "astar_us_per_expansion": min(cpu["astar"]) * 1e6 / max(int(expanded), 1)})
        print(f"{name}: A* {out[-1]['astar_cpu_ms_min']:.2f} ms CPU, {expanded} expansions",
              file=sys.stderr)
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--runs", type=int, default=7)
    ap.add_argument("--mission", help="mission file (default: the built-in forest)")
    ap.add_argument("--search-maps", help="instead: occupancy, A* and pruning alone on these "
                    "comma-separated scenarios (e.g. forest,forest_sparse,bug_trap,window)")
    args = ap.parse_args()
    if args.search_maps:
        print(json.dumps({"benchmark": "search_stages", "runs": args.runs,
                          "maps": search_stages(args.search_maps.split(","), args.runs),
                          "load_average": os.getloadavg(), "machine": machine()}))
        return 0
    mission = (load_mission(args.mission) if args.mission
               else parse_mission(load_scenario("forest")))
    vehicle = mission.vehicles[0]
    plan_vehicle(mission.map, vehicle, mission.planner)  # warm-up: JIT caches
    stages: dict[str, list[float]] = {k: [] for k in
                                      ("occupancy", "astar", "corridor", "sto", "certify")}
    total, feasible, pieces = [], [], []
    for r in range(args.runs):
        t = time.perf_counter()
        vp = plan_vehicle(mission.map, vehicle, mission.planner)
        total.append(time.perf_counter() - t)
        st = vp.stage_times
        for k, v in (("occupancy", st.occupancy_s), ("astar", st.astar_s),
                     ("corridor", st.corridor_s), ("sto", st.sto_s),
                     ("certify", st.certify_s)):
            stages[k].append(v)
        feasible.append(vp.certificate.feasible)
        pieces.append(vp.trajectory.num_pieces)
        print(f"run {r + 1}/{args.runs}: pipeline {total[-1] * 1e3:.1f} ms, "
              f"sto {st.sto_s * 1e3:.1f} ms, feasible {vp.certificate.feasible}",
              file=sys.stderr)
    eval_us = objective_eval_us(vp)
    # STO time against the number of pieces: shorter flights through the same forest, then
    # the full flight with its corridor split finer
    grid = build_occupancy(mission.map, vehicle.radius_m)
    scaling = []
    start = np.array(vehicle.start_m)
    goal = np.array(vehicle.goal_m)
    cases = [(0.25, 4.0), (0.5, 4.0), (1.0, 4.0), (1.0, 2.0), (1.0, 1.0)]
    for fraction, piece_len in cases:
        v = replace(vehicle, goal_m=tuple(start + fraction * (goal - start)))
        params = replace(StoParams(penalty=mission.planner.corridor_penalty),
                         piece_length_m=piece_len)
        try:
            plan_vehicle(mission.map, v, mission.planner, params, grid)
        except Exception as exc:  # a shortened goal may land in a tree
            print(f"scaling: skipped goal fraction {fraction}: {exc}", file=sys.stderr)
            continue
        times, n = [], 0
        for _ in range(max(3, args.runs // 2)):
            vp2 = plan_vehicle(mission.map, v, mission.planner, params, grid)
            times.append(vp2.stage_times.sto_s)
            n = vp2.trajectory.num_pieces
        scaling.append({"pieces": n, "sto_ms": _median(times) * 1e3,
                        "evaluations": vp2.sto.evaluations,
                        "ms_per_evaluation": _median(times) * 1e3 / max(vp2.sto.evaluations, 1),
                        "feasible": bool(vp2.certificate.feasible)})
        print(f"scaling: {n} pieces → STO {scaling[-1]['sto_ms']:.1f} ms", file=sys.stderr)
    result = {
        "benchmark": "single_vehicle_forest",
        "runs": args.runs,
        "pieces": pieces[-1],
        "polytopes": vp.corridor.num_polytopes,
        "feasible_all_runs": all(feasible),
        "median_ms": {k: _median(v) * 1e3 for k, v in stages.items()},
        "pipeline_median_ms": _median(total) * 1e3,
        "sto_median_ms": _median(stages["sto"]) * 1e3,
        "sto_evaluations": vp.sto.evaluations,
        "sto_iterations": vp.sto.iterations,
        "objective_eval_us": eval_us,
        "jerk_cost": vp.metrics.jerk_cost,
        "total_time_s": vp.metrics.total_time_s,
        "sto_scaling": scaling,
        "machine": machine(),
    }
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
