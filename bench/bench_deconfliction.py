"""Fleet deconfliction (issues 4, 12): narrow_passage end to end, and wall_gap, swap and
crossing at scale.

narrow_passage: three plans, the deconfliction and the exact certificate, median of --runs
after a warm-up. Each fleet row: the whole `plan_mission` time (wall, and this process's CPU
time: the machine is shared), the deconfliction's own, the rounds (schedule passes) and
resolutions (delays, routes), the exact certificate, the total added delay (Σ later arrival
at the goal) and the added path length (Σ flown − initially planned length, and Σ flown −
straight start-goal distance, whose lower bound is 0).

Lower bound on the total delay (wall_gap): `planning_core.bounds.bottleneck_delay_bound`, the
plan's `deconfliction.delay_lower_bound` — a bound every plan respects (the gap's proven
throughput: layers of the tunnel through the wall, how many centres D apart each can hold, an
energetic schedule bound; proof in the module docstring), printed beside the lane model (lanes
side by side, one vehicle per D / v each; a bound only for plans that keep to lanes) and the
older single-lane gap model (`single_lane_bound`: one vehicle at a time, an oncoming one
(L + D) / v after; plans beat it, so it bounds nothing here). swap and crossing have no
bottleneck: their bound is 0.
Progress on stderr; JSON on the last stdout line.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _machine import machine

from planning_core.mission import parse_mission
from planning_core.pipeline import plan_mission
from planning_core.scenarios import load_scenario

WALL_Y_M = 15.0
WALL_THICKNESS_M = 1.0


def _crossing_time(traj, y_m: float) -> float:
    t = np.arange(traj.t0_s, traj.end_time_s, 0.01)
    y = traj.evaluate(t)[:, 1]
    idx = np.flatnonzero(np.diff(np.sign(y - y_m)) != 0)
    return float(t[idx[0]]) if idx.size else float("nan")


def single_lane_bound(arrivals: list[tuple[float, int]], h_same: float, h_opp: float) -> float:
    """Minimum of Σ (s_k − a_k) over crossing times s_k ≥ a_k with consecutive crossings
    h_same apart in one direction and h_opp apart when the direction changes; arrivals:
    (a_k, direction 0/1). Exact (FIFO within a direction, Pareto-set dynamic programme)."""
    lanes = [sorted(a for a, d in arrivals if d == side) for side in (0, 1)]
    n0, n1 = len(lanes[0]), len(lanes[1])
    # front[(i, j, last)] = Pareto list of (total delay, last crossing time)
    front: dict[tuple[int, int, int], list[tuple[float, float]]] = {(0, 0, -1): [(0.0, -np.inf)]}
    for total in range(n0 + n1):
        for i in range(max(0, total - n1), min(n0, total) + 1):
            j = total - i
            for last in (-1, 0, 1):
                states = front.pop((i, j, last), None)
                if not states:
                    continue
                for side, idx in ((0, i), (1, j)):
                    if idx >= len(lanes[side]):
                        continue
                    a = lanes[side][idx]
                    gap = h_same if last in (-1, side) else h_opp
                    key = (i + (side == 0), j + (side == 1), side)
                    bucket = front.setdefault(key, [])
                    for cost, t_last in states:
                        s = max(a, t_last + gap)
                        bucket.append((cost + s - a, s))
                    bucket.sort()
                    kept, best_t = [], np.inf
                    for cost, s in bucket:  # keep the Pareto set: lower cost or earlier end
                        if s < best_t:
                            kept.append((cost, s))
                            best_t = s
                    front[key] = kept
    return min(c for states in front.values() for c, _ in states)


def lower_bound_delay(plan, model: str = "single_lane") -> float:
    """The wall_gap single-lane model's Σ delay, seconds (not a bound: see the docstring)."""
    vehicles = plan.initial_vehicles
    d = 2 * max(v.vehicle.radius_m for v in vehicles) + plan.mission.planner.safety_margin_m
    v = min(v.vehicle.v_max for v in vehicles)
    arrivals = [(_crossing_time(p.trajectory, WALL_Y_M), int(p.vehicle.start_m[1] > WALL_Y_M))
                for p in vehicles]
    if model == "headway":
        return single_lane_bound([(a, 0) for a, _ in arrivals], d / v, d / v)
    return single_lane_bound(arrivals, d / v, (WALL_THICKNESS_M + d) / v)


def added_delay(plan) -> float:
    """Σ over vehicles of the later arrival at the goal, seconds."""
    return float(sum(v.trajectory.end_time_s - b.trajectory.end_time_s
                     for v, b in zip(plan.vehicles, plan.initial_vehicles, strict=True)))


def _length(traj) -> float:
    t = np.linspace(traj.t0_s, traj.end_time_s, 4000)
    return float(np.sum(np.linalg.norm(np.diff(traj.evaluate(t), axis=0), axis=1)))


def added_length(plan) -> tuple[float, float]:
    """(Σ flown − initially planned length, Σ flown − straight start-goal distance), m."""
    flown = [_length(v.trajectory) for v in plan.vehicles]
    planned = [_length(v.trajectory) for v in plan.initial_vehicles]
    straight = [float(np.linalg.norm(np.subtract(v.vehicle.goal_m, v.vehicle.start_m)))
                for v in plan.vehicles]
    return float(sum(flown) - sum(planned)), float(sum(flown) - sum(straight))


def fleet_row(name: str, n: int, rule: str | None) -> dict:
    doc = load_scenario(name, vehicles=n)
    if rule is not None:
        doc["planner"]["delay_rule"] = rule
    mission = parse_mission(doc)
    t, cpu = time.perf_counter(), time.process_time()
    plan = plan_mission(mission)
    elapsed, cpu = time.perf_counter() - t, time.process_time() - cpu
    rep = plan.deconfliction
    bound = rep.delay_bound
    extra, over_straight = added_length(plan)
    routes = sum(1 for r in rep.rounds if r.resolution == "route")
    row = {"scenario": name, "vehicles": n, "delay_rule": mission.planner.delay_rule,
           "ordering": mission.planner.ordering, "time_s": elapsed, "cpu_s": cpu,
           "deconfliction_s": rep.runtime_s,
           "rounds": max((r.round for r in rep.rounds), default=0),
           "delays": len(rep.rounds) - routes, "routes": routes,
           "conflict_free": rep.conflict_free, "remaining_conflicts": len(rep.conflicts),
           "min_separation_m": rep.min_separation_m,
           "all_certified": all(v.certificate.feasible for v in plan.vehicles),
           "total_added_delay_s": added_delay(plan),
           "added_length_m": extra, "length_over_straight_m": over_straight,
           "lower_bound_delay_s": 0.0 if bound is None else bound.delay_s,
           "delay_bound": None if bound is None else bound.to_json()}
    if name == "wall_gap":
        row["single_lane_model_delay_s"] = lower_bound_delay(plan)
    print(f"{name} {n} {row['delay_rule']}: {elapsed:.1f} s, cpu {cpu:.1f} s (deconfliction "
          f"{rep.runtime_s:.1f} s), conflict_free {rep.conflict_free}, delay "
          f"{row['total_added_delay_s']:.1f} s (bound {row['lower_bound_delay_s']:.1f} s, lane "
          f"model {0.0 if bound is None else bound.lane_model_delay_s:.1f} s), "
          f"routes {routes}", file=sys.stderr)
    return row


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--wall-gap", type=int, nargs="*", default=[8, 16, 32, 64])
    ap.add_argument("--swap", type=int, nargs="*", default=[4, 8, 16])
    ap.add_argument("--crossing", type=int, nargs="*", default=[8, 16, 32, 64])
    ap.add_argument("--rules", nargs="*", default=["spacetime"],
                    help="delay rules to compare (spacetime, clearing, seed)")
    args = ap.parse_args()
    load_before = os.getloadavg()
    narrow = parse_mission(load_scenario("narrow_passage"))
    plan_mission(narrow)  # warm-up (and the JIT caches)
    times = []
    for r in range(args.runs):
        t = time.perf_counter()
        plan = plan_mission(narrow)
        times.append(time.perf_counter() - t)
        print(f"narrow_passage run {r + 1}: {times[-1]:.2f} s, rounds "
              f"{len(plan.deconfliction.rounds)}, conflict_free "
              f"{plan.deconfliction.conflict_free}", file=sys.stderr)
    narrow_row = {"median_s": statistics.median(times), "rounds": len(plan.deconfliction.rounds),
                  "conflict_free": plan.deconfliction.conflict_free,
                  "min_separation_m": plan.deconfliction.min_separation_m,
                  "round_table": [r.to_json() for r in plan.deconfliction.rounds]}
    rows = []
    for name, sizes in (("wall_gap", args.wall_gap), ("swap", args.swap),
                        ("crossing", args.crossing)):
        for n in sizes:
            for rule in args.rules:
                rows.append(fleet_row(name, n, rule))
    print(json.dumps({"benchmark": "deconfliction", "narrow_passage": narrow_row,
                      "fleets": rows, "machine": machine(),
                      "load_average": {"before": list(load_before),
                                       "after": list(os.getloadavg())}}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
