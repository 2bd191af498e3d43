"""Ours against GCOPTER (issue 14), interleaved on the same missions, one BLAS/OpenMP thread.

Needs the GCOPTER harness of `../shared/anchors/gcopter/` built (`build.sh`): its binary is
taken from $GCOPTER_BENCH, else /work/gcopter-bench/mission_bench, else
/tmp/gcopter-bench/mission_bench; without one the script prints why and exits 0 (skipped).

Per map and run, in this order: our warm pipeline (`plan_mission` in this process, warmed up
once), GCOPTER warm (`mission_bench -w 1 -r 3`, its median), our whole `python -m planning_core
plan` process (wall time, and its own `runtime_s`: the cold plan), GCOPTER's whole process
(`-w 0 -r 1`: wall time and its cold pipeline); both processes' CPU time too. Medians over
--runs; ratios are ours / GCOPTER. The machine's load average is recorded before and after.
Quality: flight time, jerk cost and an independent dense check of both plans (every 1 ms:
speed ≤ v_max, ‖a‖ ≤ a_max, clearance ≥ radius_m from every obstacle solid and from the map
bounds, computed from the mission's primitives, not from any grid or corridor). GCOPTER's soft
penalties let it exceed the limits slightly, so the quality ratios compare at equal
certification: against GCOPTER run with the largest --limit-scale of CERT_SCALES whose plan
passes the same check (its uncertified plan at scale 1 is reported too).
Progress on stderr; one JSON object on the last stdout line.
"""

from __future__ import annotations

import argparse
import json
import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"  # both planners on one thread (before numpy loads)

import resource  # noqa: E402
import statistics  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _machine import machine  # noqa: E402

from planning_core import _jit  # noqa: E402
from planning_core.mission import (  # noqa: E402
    BoxObstacle,
    CylinderObstacle,
    Mission,
    SphereObstacle,
    parse_mission,
)
from planning_core.scenarios import load_scenario  # noqa: E402

MAPS = ("forest", "forest_sparse", "forest_dense", "forest_dense2", "window", "bug_trap")
DEFAULT_BINARIES = ("/work/gcopter-bench/mission_bench", "/tmp/gcopter-bench/mission_bench")
DENSE_DT_S = 1e-3
CERT_SCALES = (1.0, 0.995, 0.99, 0.985, 0.98, 0.97, 0.95)  # GCOPTER limit scales, for quality
TOL = 1e-6


def find_binary(explicit: str | None) -> str | None:
    """The harness binary: --gcopter, $GCOPTER_BENCH, or a default path; None if absent."""
    for cand in (explicit, os.environ.get("GCOPTER_BENCH"), *DEFAULT_BINARIES):
        if cand and os.access(cand, os.X_OK):
            return cand
    return None


def _median(xs: list[float]) -> float:
    return float(statistics.median(xs))


def _sample(durations: np.ndarray, coeffs: np.ndarray, dt: float):
    """Positions, velocities, accelerations (K, 3) every dt seconds (plus each piece's end)."""
    ps, vs, as_ = [], [], []
    for T, c in zip(durations, coeffs, strict=True):
        t = np.append(np.arange(0.0, T, dt), T)
        powers = t[:, None] ** np.arange(6)
        d1 = np.zeros_like(powers)
        d2 = np.zeros_like(powers)
        for m in range(1, 6):
            d1[:, m] = m * t ** (m - 1)
        for m in range(2, 6):
            d2[:, m] = m * (m - 1) * t ** (m - 2)
        ps.append(powers @ c.T)
        vs.append(d1 @ c.T)
        as_.append(d2 @ c.T)
    return np.concatenate(ps), np.concatenate(vs), np.concatenate(as_)


def _clearance(mission: Mission, p: np.ndarray) -> np.ndarray:
    """Distance (K,) from each point to the nearest obstacle solid or map bound face."""
    lo = np.asarray(mission.map.bounds.min_m, float)
    hi = np.asarray(mission.map.bounds.max_m, float)
    best = np.min(np.minimum(p - lo, hi - p), axis=1)
    for ob in mission.map.obstacles:
        if isinstance(ob, BoxObstacle):
            gap = np.maximum(np.maximum(np.asarray(ob.min_m) - p, p - np.asarray(ob.max_m)), 0)
            d = np.linalg.norm(gap, axis=1)
        elif isinstance(ob, CylinderObstacle):
            radial = np.maximum(np.hypot(p[:, 0] - ob.center_xy_m[0],
                                         p[:, 1] - ob.center_xy_m[1]) - ob.radius_m, 0)
            vert = np.maximum(np.maximum(ob.z_min_m - p[:, 2], p[:, 2] - ob.z_max_m), 0)
            d = np.hypot(radial, vert)
        elif isinstance(ob, SphereObstacle):
            d = np.maximum(np.linalg.norm(p - np.asarray(ob.center_m), axis=1) - ob.radius_m, 0)
        else:
            continue
        best = np.minimum(best, d)
    return best


def dense_check(mission: Mission, plan_doc: dict) -> dict:
    """The independent dense check of vehicle 0's trajectory in a plan document."""
    v = mission.vehicles[0]
    tr = plan_doc["vehicles"][0]["trajectory"]
    T = np.asarray(tr["durations_s"], float)
    C = np.asarray(tr["coefficients"], float)
    p, vel, acc = _sample(T, C, DENSE_DT_S)
    speed = float(np.max(np.linalg.norm(vel, axis=1)))
    accel = float(np.max(np.linalg.norm(acc, axis=1)))
    clear = float(np.min(_clearance(mission, p)))
    ok = (speed <= v.v_max * (1 + TOL) and accel <= v.a_max * (1 + TOL)
          and clear >= v.radius_m - TOL)
    jerk = 0.0
    for Ti, c in zip(T, C, strict=True):
        c3, c4, c5 = c[:, 3], c[:, 4], c[:, 5]
        jerk += float(np.sum(36 * c3 * c3 * Ti + 144 * c3 * c4 * Ti ** 2 + 192 * c4 * c4 * Ti ** 3
                             + 240 * c3 * c5 * Ti ** 3 + 720 * c4 * c5 * Ti ** 4
                             + 720 * c5 * c5 * Ti ** 5))
    return {"pass": bool(ok), "max_speed": speed, "max_acceleration": accel,
            "min_clearance_m": clear, "radius_m": v.radius_m, "flight_time_s": float(T.sum()),
            "jerk_cost": jerk, "pieces": len(T)}


_LAST_CPU_S = [0.0]


def _run(cmd: list[str]) -> tuple[float, str]:
    """Run a process; returns (wall time s, last stdout line); its CPU time (user + system,
    which other load on the machine inflates far less than the wall time) in _LAST_CPU_S."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t = time.perf_counter()
    out = subprocess.run(cmd, capture_output=True, text=True, check=False)
    wall = time.perf_counter() - t
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    _LAST_CPU_S[0] = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    if out.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed ({out.returncode}): {out.stderr[-500:]}")
    return wall, out.stdout.strip().splitlines()[-1]


def bench_map(name: str, binary: str, runs: int, tmp: Path, limit_scale: float) -> dict:
    from planning_core.pipeline import plan_mission

    doc = load_scenario(name)
    mission_path = tmp / f"{name}.json"
    mission_path.write_text(json.dumps(doc), encoding="utf-8")
    mission = parse_mission(doc)
    plan_mission(mission)  # warm-up in this process
    ours_plan_path = tmp / f"{name}.ours.json"
    gc_plan_path = tmp / f"{name}.gcopter.json"
    gc_args = [binary, str(mission_path), "--limit-scale", str(limit_scale)]
    cols: dict[str, list[float]] = {k: [] for k in (
        "ours_warm_ms", "gc_warm_ms", "ours_cold_runtime_ms", "gc_cold_ms",
        "ours_process_s", "gc_process_s", "ours_process_cpu_s", "gc_process_cpu_s",
        "ours_warm_cpu_ms", "ours_sto_ms", "gc_opt_ms")}
    for r in range(runs):
        t = time.perf_counter()
        c = time.process_time()
        plan = plan_mission(mission)
        cols["ours_warm_ms"].append((time.perf_counter() - t) * 1e3)
        cols["ours_warm_cpu_ms"].append((time.process_time() - c) * 1e3)
        cols["ours_sto_ms"].append(plan.vehicles[0].stage_times.sto_s * 1e3)
        _, line = _run([*gc_args, "-w", "1", "-r", "3"])
        gw = json.loads(line)
        cols["gc_warm_ms"].append(gw["pipeline_ms"])
        cols["gc_opt_ms"].append(gw["stages_ms"]["optimisation"])
        wall, line = _run([sys.executable, "-m", "planning_core", "plan", str(mission_path),
                           "-o", str(ours_plan_path)])
        cols["ours_process_s"].append(wall)
        cols["ours_process_cpu_s"].append(_LAST_CPU_S[0])
        cols["ours_cold_runtime_ms"].append(json.loads(line)["runtime_s"] * 1e3)
        wall, line = _run([*gc_args, "-w", "0", "-r", "1", "-o", str(gc_plan_path)])
        cols["gc_process_s"].append(wall)
        cols["gc_process_cpu_s"].append(_LAST_CPU_S[0])
        cols["gc_cold_ms"].append(json.loads(line)["pipeline_ms"])
        print(f"{name} run {r + 1}/{runs}: warm ours {cols['ours_warm_ms'][-1]:.1f} ms, "
              f"GCOPTER {cols['gc_warm_ms'][-1]:.1f} ms; process ours "
              f"{cols['ours_process_s'][-1]:.2f} s, GCOPTER {cols['gc_process_s'][-1]:.3f} s",
              file=sys.stderr)
    med = {k: _median(v) for k, v in cols.items()}
    ours_q = dense_check(mission, json.loads(ours_plan_path.read_text(encoding="utf-8")))
    gc_q = dense_check(mission, json.loads(gc_plan_path.read_text(encoding="utf-8")))
    ours_q["certified"] = bool(plan.feasible)
    # at equal certification: GCOPTER with the largest limit scale whose plan passes the check
    gc_cert = None
    for scale in CERT_SCALES:
        _run([binary, str(mission_path), "--limit-scale", str(scale), "-w", "0", "-r", "1",
              "-o", str(gc_plan_path)])
        q = dense_check(mission, json.loads(gc_plan_path.read_text(encoding="utf-8")))
        if q["pass"]:
            gc_cert = {**q, "limit_scale": scale}
            break
    ref = gc_cert or gc_q
    return {
        "map": name,
        "medians": med,
        "warm_ratio": med["ours_warm_ms"] / med["gc_warm_ms"],
        "cold_ratio": med["ours_cold_runtime_ms"] / med["gc_cold_ms"],
        "process_ratio": med["ours_process_s"] / med["gc_process_s"],
        "process_cpu_ratio": med["ours_process_cpu_s"] / med["gc_process_cpu_s"],
        "sto_vs_optimisation": med["ours_sto_ms"] / med["gc_opt_ms"],
        "ours": ours_q,
        "gcopter": gc_q,
        "gcopter_certified": gc_cert,
        # against GCOPTER's certified plan when one of CERT_SCALES gave one
        "flight_time_ratio": ours_q["flight_time_s"] / ref["flight_time_s"],
        "jerk_ratio": ours_q["jerk_cost"] / ref["jerk_cost"],
        "boxes": plan.vehicles[0].corridor.num_polytopes,
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--runs", type=int, default=9)
    ap.add_argument("--maps", default=",".join(MAPS), help="comma-separated scenario names")
    ap.add_argument("--gcopter", help="path of the harness binary (mission_bench)")
    ap.add_argument("--limit-scale", type=float, default=1.0,
                    help="GCOPTER's limits as this fraction of the mission's (its --limit-scale)")
    args = ap.parse_args()
    binary = find_binary(args.gcopter)
    if binary is None:
        msg = ("skipped: no GCOPTER harness binary (build ../shared/anchors/gcopter/build.sh, "
               "then set GCOPTER_BENCH or use /work/gcopter-bench/mission_bench)")
        print(msg, file=sys.stderr)
        print(json.dumps({"benchmark": "gcopter_comparison", "skipped": msg}))
        return 0
    build_info = Path(binary).with_name("BUILD_INFO")
    results = []
    load_before = os.getloadavg()
    with tempfile.TemporaryDirectory() as tmp:
        for name in args.maps.split(","):
            results.append(bench_map(name.strip(), binary, args.runs, Path(tmp),
                                     args.limit_scale))
    print(json.dumps({
        "benchmark": "gcopter_comparison",
        "runs": args.runs,
        "gcopter_binary": binary,
        "gcopter_build": build_info.read_text().strip() if build_info.exists() else "unknown",
        "gcopter_limit_scale": args.limit_scale,
        "our_kernels": _jit.AOT_STATE,
        "maps": results,
        "load_average_before_after": [load_before, os.getloadavg()],
        "machine": machine(),
    }))
    return 0


if __name__ == "__main__":
    sys.exit(main())
