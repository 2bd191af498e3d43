"""Command line (CONTRACTS.md §3): scenario, plan, compare, report.

Progress goes to stderr; `plan`, `compare` and `report` print one JSON object as the last line
of stdout. Errors print one line naming the field or vehicle at fault and exit with status 2.
"""

from __future__ import annotations

import os

# One BLAS/OpenMP thread (before numpy loads): the matrices here are small, and OpenBLAS's
# default spinning threads only compete with the planner (and its worker processes) for cores.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse
import json
import sys
import time
from dataclasses import replace
from pathlib import Path

from planning_core.errors import PlanningError
from planning_core.mission import load_mission


def _err(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def _write_json(path: str | None, doc: dict) -> None:
    text = json.dumps(doc, indent=1, allow_nan=False)
    if path is None or path == "-":
        print(text)
    else:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        Path(path).write_text(text + "\n", encoding="utf-8")


def cmd_scenario(args: argparse.Namespace) -> int:
    from planning_core.scenarios import load_scenario

    kwargs = {"vehicles": args.vehicles} if args.vehicles is not None else {}
    try:
        doc = load_scenario(args.name, **kwargs)
    except (KeyError, TypeError, ValueError) as exc:
        _err(f"error: scenario: {exc.args[0] if exc.args else exc}")
        return 2
    _write_json(args.output, doc)
    if args.output:
        _err(f"wrote {args.name} ({len(doc['vehicles'])} vehicles) to {args.output}")
    return 0


def cmd_plan(args: argparse.Namespace) -> int:
    from planning_core.document import plan_document, plan_summary
    from planning_core.pipeline import plan_mission

    mission = load_mission(args.mission)
    planner = mission.planner
    if args.penalty:
        planner = replace(planner, corridor_penalty=args.penalty)
    if args.method:
        planner = replace(planner, method=args.method)
    mission = replace(mission, planner=planner)
    _err(f"planning {mission.name}: {len(mission.vehicles)} vehicle(s), "
         f"method {planner.method}, penalty {planner.corridor_penalty}")
    plan = plan_mission(mission, workers=args.workers)
    for warning in plan.warnings:
        _err(f"warning: {warning}")
    for vp in plan.vehicles:
        m = vp.metrics
        _err(f"  {vp.vehicle.id}: {vp.trajectory.num_pieces} pieces in "
             f"{vp.corridor.num_polytopes} boxes, T = {m.total_time_s:.2f} s, "
             f"v_max {m.max_speed:.3f}, a_max {m.max_acceleration:.3f}, "
             f"feasible {vp.certificate.feasible}, {m.runtime_s * 1e3:.0f} ms")
    if len(plan.vehicles) > 1:
        _err(format_rounds(plan))
    _write_json(args.output, plan_document(plan))
    if args.output:
        _err(f"wrote plan to {args.output}")
    print(json.dumps(plan_summary(plan)))
    return 0


def format_rounds(plan) -> str:
    """The seed's Table 5.5: one line per resolved conflict, then the exact verdict."""
    rep = plan.deconfliction
    lines = [f"deconfliction: {len(rep.rounds)} delay(s), "
             f"initial min separation {rep.initial_min_separation_m:.3f} m"]
    if rep.rounds:
        lines.append(f"  {'round':>5}  {'pair':<22} {'winner':<10} {'loser':<10} "
                     f"{'window [s]':<17} {'delay s':>8} {'loser end s':>12}")
    for r in rep.rounds:
        w0, w1 = r["window_s"]
        lines.append(f"  {r['round']:>5}  {' vs '.join(r['pair']):<22} {r['winner']:<10} "
                     f"{r['loser']:<10} [{w0:6.2f}, {w1:6.2f}]  {r['delay_s']:8.2f} "
                     f"{r['loser_final_time_s']:12.2f}")
    verdict = "conflict-free" if rep.conflict_free else f"{len(rep.conflicts)} conflict(s) LEFT"
    lines.append(f"  exact separation certificate: min {rep.min_separation_m:.3f} m, {verdict}")
    for c in rep.conflicts:
        lines.append(f"    {c.vehicle_a} vs {c.vehicle_b}: {c.min_distance_m:.3f} m < "
                     f"{c.required_m:.3f} m at t = {c.time_s:.2f} s")
    return "\n".join(lines)


def cmd_compare(args: argparse.Namespace) -> int:
    from planning_core.compare import compare_methods, format_table

    mission = load_mission(args.mission)
    found: dict = {}
    rows = compare_methods(mission, progress=_err, miqp_time_limit_s=args.miqp_time_limit,
                           include_miqp=not args.no_miqp, trajectories=found)
    _err(format_table(rows))
    if args.output:
        from planning_core.document import plan_document
        from planning_core.pipeline import Plan

        vp = found.pop("plan")
        doc = plan_document(Plan(replace(mission, vehicles=mission.vehicles[:1]), (vp,)))
        doc["comparison"] = [{"method": k, "trajectory": t.to_json()} for k, t in found.items()]
        _write_json(args.output, doc)
        _err(f"wrote the STO plan with {len(found)} comparison trajectories to {args.output}")
    print(json.dumps({"rows": rows}, allow_nan=False))
    return 0


def cmd_report(args: argparse.Namespace) -> int:
    from planning_core.figures import write_report

    mission = load_mission(args.mission)
    try:
        plan_doc = json.loads(Path(args.plan).read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as exc:
        _err(f"error: plan file {args.plan}: {exc}")
        return 2
    t0 = time.perf_counter()
    files = write_report(mission, plan_doc, Path(args.out), progress=_err)
    _err(f"wrote {len(files)} figures to {args.out} in {time.perf_counter() - t0:.1f} s")
    print(json.dumps({"files": [str(f) for f in files]}))
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m planning_core",
                                     description="Corridor-based UAV trajectory planning.")
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("scenario", help="write a built-in mission")
    p.add_argument("name")
    p.add_argument("-o", "--output", help="mission file to write (default stdout)")
    p.add_argument("--vehicles", type=int, help="vehicle count (wall_gap, swap, crossing)")
    p.set_defaults(func=cmd_scenario)
    p = sub.add_parser("plan", help="plan every vehicle of a mission")
    p.add_argument("mission")
    p.add_argument("-o", "--output", help="plan file to write")
    p.add_argument("--method", choices=["sto", "miqp"])
    p.add_argument("--penalty", choices=["l2", "l1", "log"])
    p.add_argument("--workers", type=int, default=os.cpu_count() or 1,
                   help="processes planning vehicles in parallel (default: the cores)")
    p.set_defaults(func=cmd_plan)
    p = sub.add_parser("compare", help="the seed's Tables 5.1-5.3 on one vehicle")
    p.add_argument("mission")
    p.add_argument("-o", "--output", help="also write a plan file with every method's "
                   "trajectory under 'comparison' (for `report`: Figures 5.2-5.4)")
    p.add_argument("--miqp-time-limit", type=float, default=None,
                   help="outer wall-clock net of each MIQP row (assignment search + solver), "
                   "seconds; the rows end on deterministic budgets first (default 120)")
    p.add_argument("--no-miqp", action="store_true", help="skip the MIQP rows")
    p.set_defaults(func=cmd_compare)
    p = sub.add_parser("report", help="figures like the seed's Figures 5.1-5.12")
    p.add_argument("mission")
    p.add_argument("plan")
    p.add_argument("--out", required=True, help="folder for the PNG files")
    p.set_defaults(func=cmd_report)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args))
    except PlanningError as exc:
        _err(f"error: {exc}")
        return 2
    except Exception as exc:  # a defect: one line, never a traceback
        _err(f"error: internal error ({type(exc).__name__}: {exc})")
        return 3


if __name__ == "__main__":
    sys.exit(main())
