"""Fleet deconfliction speed (issue 4): narrow_passage end to end, and wall_gap at scale.

narrow_passage: three plans, the deconfliction rounds and the exact certificate, median of
--runs after a warm-up. wall_gap N: time, rounds, success and the total added delay against
the single-bottleneck lower bound: with headway h = D / v through the gap and arrivals a_k
(each vehicle's independent crossing of the wall plane), s_k = max(a_k, s_{k-1} + h) in order
of arrival and the bound is Σ (s_k − a_k). Progress on stderr; JSON on the last stdout line.
"""

from __future__ import annotations

import argparse
import json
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


def _crossing_time(traj, y_m: float) -> float:
    t = np.arange(traj.t0_s, traj.end_time_s, 0.01)
    y = traj.evaluate(t)[:, 1]
    idx = np.flatnonzero(np.diff(np.sign(y - y_m)) != 0)
    return float(t[idx[0]]) if idx.size else float("nan")


def lower_bound_delay(plan) -> float:
    """Σ (s_k − a_k) of the single-gap headway schedule, seconds."""
    arrivals = sorted(_crossing_time(v.trajectory, WALL_Y_M) for v in plan.initial_vehicles)
    vehicles = plan.initial_vehicles
    d = 2 * max(v.vehicle.radius_m for v in vehicles) + plan.mission.planner.safety_margin_m
    h = d / min(v.vehicle.v_max for v in vehicles)
    total, prev = 0.0, -np.inf
    for a in arrivals:
        s = max(a, prev + h)
        total += s - a
        prev = s
    return total


def added_delay(plan) -> float:
    """Σ over vehicles of the later arrival at the goal, seconds."""
    return float(sum(v.trajectory.end_time_s - b.trajectory.end_time_s
                     for v, b in zip(plan.vehicles, plan.initial_vehicles, strict=True)))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--sizes", type=int, nargs="*", default=[8, 16, 32])
    args = ap.parse_args()
    narrow = parse_mission(load_scenario("narrow_passage"))
    plan_mission(narrow)  # warm-up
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
                  "round_table": list(plan.deconfliction.rounds)}
    wall = []
    for n in args.sizes:
        for rule, ordering in (("clearing", "earliest_arrival"), ("clearing", "path_length"),
                               ("seed", "path_length"), ("seed", "earliest_arrival")):
            doc = load_scenario("wall_gap", vehicles=n)
            doc["planner"]["delay_rule"] = rule
            doc["planner"]["ordering"] = ordering
            mission = parse_mission(doc)
            t = time.perf_counter()
            plan = plan_mission(mission)
            elapsed = time.perf_counter() - t
            rep = plan.deconfliction
            row = {"vehicles": n, "delay_rule": rule, "ordering": ordering, "time_s": elapsed,
                   "deconfliction_s": rep.runtime_s,
                   "rounds": max((r["round"] for r in rep.rounds), default=0),
                   "delays": len(rep.rounds), "conflict_free": rep.conflict_free,
                   "remaining_conflicts": len(rep.conflicts),
                   "min_separation_m": rep.min_separation_m,
                   "total_added_delay_s": added_delay(plan),
                   "lower_bound_delay_s": lower_bound_delay(plan)}
            wall.append(row)
            print(f"wall_gap {n} {rule}/{ordering}: {elapsed:.1f} s, "
                  f"conflict_free {rep.conflict_free}, "
                  f"delay {row['total_added_delay_s']:.1f} s (bound "
                  f"{row['lower_bound_delay_s']:.1f} s)", file=sys.stderr)
    print(json.dumps({"benchmark": "deconfliction", "narrow_passage": narrow_row,
                      "wall_gap": wall, "machine": machine()}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
