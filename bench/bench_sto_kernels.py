"""STO's objective, kernel by kernel (issue 14): where one evaluation's time goes.

For each map, plans once (warm), then times at STO's final iterate, with the pipeline's
weights and limits: the MINCO solve, the jerk cost, the sampled penalties (`sto_penalty`,
with the control-point skip and, for comparison, with it disabled by an infinite slack: every
face and limit of every piece sampled) and the adjoint propagation. numba's JIT is used
(PLANNING_CORE_NO_AOT=1 is set here) because the penalties with the skip disabled need their
compiled form re-specialised; both variants compute bit-identical results. Minimum over
--repeats blocks of --calls calls, microseconds per call.
Progress on stderr; one JSON object on the last stdout line.
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")  # one BLAS/OpenMP thread, before numpy loads
os.environ["PLANNING_CORE_NO_AOT"] = "1"

import argparse  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _machine import machine  # noqa: E402

from planning_core import minco, sto_penalty  # noqa: E402
from planning_core.mission import parse_mission  # noqa: E402
from planning_core.pipeline import plan_mission  # noqa: E402
from planning_core.scenarios import load_scenario  # noqa: E402
from planning_core.sto import CRUISE_LIMIT_MARGIN, StoParams  # noqa: E402

MAPS = ("forest", "forest_sparse", "forest_dense", "forest_dense2", "window", "bug_trap")


def _time_us(f: Callable[[], object], calls: int, repeats: int) -> float:
    f()
    best = float("inf")
    for _ in range(repeats):
        t = time.perf_counter()
        for _ in range(calls):
            f()
        best = min(best, (time.perf_counter() - t) / calls * 1e6)
    return best


def _no_skip_penalties() -> Callable[..., float]:
    """`sto_penalty.penalties` compiled with an infinite slack (no bound is inside its limit)."""
    import numba

    glb = dict(sto_penalty.penalties.py_func.__globals__, _SLACK=np.inf)
    src = sto_penalty.penalties.py_func
    clone = type(src)(src.__code__, glb, "penalties_no_skip", src.__defaults__,
                      src.__closure__)
    compiled: Callable[..., float] = numba.njit(clone)
    return compiled


def bench_map(name: str, calls: int, repeats: int, full: Callable[..., float]) -> dict:
    plan = plan_mission(parse_mission(load_scenario(name)))
    vp = plan.vehicles[0]
    pr, res = vp.problem, vp.sto
    q = np.ascontiguousarray(res.waypoints_m)
    T = np.ascontiguousarray(res.durations_s)
    head = np.zeros((3, 3))
    head[0] = pr.start_m
    tail = np.zeros((3, 3))
    tail[0] = pr.goal_m
    A = np.ascontiguousarray(pr.polytope_A, float)
    b = np.ascontiguousarray(pr.polytope_b, float)
    sigma = np.ascontiguousarray(pr.segment_corridor, np.int64)
    c, lu = minco.solve_coefficients(head, tail, q, T)
    p = StoParams()
    v_lim = pr.v_max * (1.0 - CRUISE_LIMIT_MARGIN)
    a_lim = pr.a_max * (1.0 - CRUISE_LIMIT_MARGIN)
    gc, gT, gq, viol = np.zeros_like(c), np.zeros_like(T), np.zeros_like(q), np.zeros(3)

    def pen(fn: Callable[..., float]) -> Callable[[], float]:
        return lambda: fn(c, T, A, b, sigma, p.samples_per_piece, p.weight_corridor,
                          p.weight_velocity, p.weight_acceleration, v_lim, a_lim, 0,
                          p.corridor_margin_m, gc, gT, viol, 0)

    out = {
        "map": name, "pieces": int(T.shape[0]), "evaluations": res.evaluations,
        "solve_us": _time_us(lambda: minco.solve_coefficients(head, tail, q, T), calls, repeats),
        "jerk_us": _time_us(lambda: minco.jerk_cost_grad(c, T, gc, gT, 1.0), calls, repeats),
        "penalties_us": _time_us(pen(sto_penalty.penalties), calls, repeats),
        "penalties_no_skip_us": _time_us(pen(full), calls, repeats),
        "propagate_us": _time_us(lambda: minco.propagate_grad(lu, c, T, gc, gT, gq), calls,
                                 repeats),
    }
    print(f"{name}: " + ", ".join(f"{k} {v:.1f}" for k, v in out.items()
                                  if k.endswith("_us")), file=sys.stderr)
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--maps", default=",".join(MAPS), help="comma-separated scenario names")
    ap.add_argument("--calls", type=int, default=2000)
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    full = _no_skip_penalties()
    load0 = os.getloadavg()
    maps = [bench_map(m, args.calls, args.repeats, full) for m in args.maps.split(",")]
    print(json.dumps({"benchmark": "sto_kernels", "machine": machine(),
                      "load_average_before_after": [load0, os.getloadavg()], "maps": maps}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
