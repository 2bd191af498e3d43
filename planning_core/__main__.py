"""Command line: scenario, plan, compare, report (also installed as `corridor-gcs ...`).

Progress goes to stderr; `plan`, `compare` and `report` print one JSON object as the last line
of stdout. Errors print one line naming the field, file or vehicle at fault and exit with
status 2 (bad input) or 3 (a defect), never a traceback.
"""

from __future__ import annotations

import os
from typing import TYPE_CHECKING, Any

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

if TYPE_CHECKING:  # the pipeline is imported only by the commands that plan
    from planning_core.mission import Mission
    from planning_core.pipeline import Plan


def _err(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def _write_json(path: str | None, doc: dict[str, Any]) -> None:
    text = json.dumps(doc, indent=1, allow_nan=False)
    if path is None or path == "-":
        print(text)
    else:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        Path(path).write_text(text + "\n", encoding="utf-8")


def _counted() -> list[str]:
    """The built-in scenarios whose generator takes a vehicle count."""
    import inspect

    from planning_core.scenarios import GENERATORS

    return sorted(k for k, fn in GENERATORS.items()
                  if "vehicles" in inspect.signature(fn).parameters)


def cmd_scenario(args: argparse.Namespace) -> int:
    from planning_core.scenarios import load_scenario, scenario_names

    kwargs = {"vehicles": args.vehicles} if args.vehicles is not None else {}
    counted = _counted()
    if kwargs and args.name in scenario_names() and args.name not in counted:
        _err(f"error: --vehicles: only {', '.join(counted)} take a vehicle count; {args.name} "
             "has a fixed fleet (edit its mission file to change it)")
        return 2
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

    mission = _mission(args.mission)
    planner = mission.planner
    if args.penalty:
        planner = replace(planner, corridor_penalty=args.penalty)
    if args.method:
        planner = replace(planner, method=args.method)
    mission = replace(mission, planner=planner)
    _err(f"planning {mission.name}: {len(mission.vehicles)} vehicle(s), "
         f"method {planner.method}, penalty {planner.corridor_penalty}")
    _warm_note()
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


def format_rounds(plan: Plan) -> str:
    """The seed's Table 5.5: one line per resolved conflict, then the exact verdict."""
    rep = plan.deconfliction
    lines = [f"deconfliction: {len(rep.rounds)} delay(s), "
             f"initial min separation {rep.initial_min_separation_m:.3f} m"]
    if rep.rounds:
        lines.append(f"  {'round':>5}  {'pair':<22} {'winner':<10} {'loser':<10} "
                     f"{'window [s]':<17} {'delay s':>8} {'loser end s':>12}")
    for r in rep.rounds:
        w0, w1 = r.window_s
        lines.append(f"  {r.round:>5}  {' vs '.join(r.pair):<22} {r.winner:<10} "
                     f"{r.loser:<10} [{w0:6.2f}, {w1:6.2f}]  {r.delay_s:8.2f} "
                     f"{r.loser_final_time_s:12.2f}")
    verdict = "conflict-free" if rep.conflict_free else f"{len(rep.conflicts)} conflict(s) LEFT"
    lines.append(f"  exact separation certificate: min {rep.min_separation_m:.3f} m, {verdict}")
    for c in rep.conflicts:
        lines.append(f"    {c.vehicle_a} vs {c.vehicle_b}: {c.min_distance_m:.3f} m < "
                     f"{c.required_m:.3f} m at t = {c.time_s:.2f} s")
    return "\n".join(lines)


def cmd_compare(args: argparse.Namespace) -> int:
    from planning_core.compare import compare_methods, format_table

    mission = _mission(args.mission)
    _warm_note()
    found: dict[str, Any] = {}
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

    mission = _mission(args.mission)
    try:
        plan_doc = json.loads(Path(args.plan).read_text(encoding="utf-8"))
    except FileNotFoundError:
        _err(f"error: plan: no such file {args.plan} (write one with `plan MISSION -o FILE`)")
        return 2
    except IsADirectoryError:
        _err(f"error: plan: {args.plan} is a folder, not a plan file")
        return 2
    except OSError as exc:
        _err(f"error: plan: cannot read {args.plan} ({exc.strerror or exc})")
        return 2
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        _err(f"error: plan: {args.plan} is not JSON ({exc})")
        return 2
    problem = plan_mismatch(mission, plan_doc)
    if problem:
        _err(f"error: plan: {args.plan} {problem}")
        return 2
    t0 = time.perf_counter()
    files = write_report(mission, plan_doc, Path(args.out), progress=_err)
    _err(f"wrote {len(files)} figures to {args.out} in {time.perf_counter() - t0:.1f} s")
    print(json.dumps({"files": [str(f) for f in files]}))
    return 0


def _mission(path: str) -> Mission:
    """The mission at `path`; a missing or unreadable file is a one-line error (status 2)."""
    from planning_core.mission import MissionError

    p = Path(path)
    if not p.exists():
        raise MissionError("", f"cannot read mission file {path}: no such file")
    if p.is_dir():
        raise MissionError("", f"cannot read mission file {path}: it is a folder")
    return load_mission(path)


def _warm_note() -> None:
    """The first plan on a machine compiles the numba kernels (tens of seconds): say so."""
    import importlib.util

    cache = os.environ.get("NUMBA_CACHE_DIR")
    spec = importlib.util.find_spec("planning_core.astar")
    where = Path(cache) if cache else (Path(spec.origin).parent / "__pycache__"
                                       if spec and spec.origin else None)
    if where is None or not any(where.glob("astar*.nbi")):
        _err("compiling the numba kernels (first run on this machine, ~30-60 s; cached after)")


def plan_mismatch(mission: Mission, plan_doc: dict[str, Any]) -> str | None:
    """Why `plan_doc` does not belong to `mission` (None when it does): its mission name,
    vehicle ids and each trajectory's start must match the mission's."""
    if not isinstance(plan_doc, dict) or not isinstance(plan_doc.get("vehicles"), list):
        return "is not a plan document (no 'vehicles' list)"
    name = plan_doc.get("mission")
    ids = [v.get("id") for v in plan_doc["vehicles"] if isinstance(v, dict)]
    ours = [v.id for v in mission.vehicles]
    if name is not None and name != mission.name:
        return f"is a plan of mission {name!r}, not of {mission.name!r}"
    if not set(ids) <= set(ours):
        extra = sorted(set(ids) - set(ours), key=str)
        return f"has vehicle(s) {', '.join(map(str, extra))} that mission {mission.name!r} lacks"
    starts = {v.id: v.start_m for v in mission.vehicles}
    for v in plan_doc["vehicles"]:
        tr = v.get("trajectory") or {}
        try:
            first = [float(ax[0]) for ax in tr["coefficients"][0]]
        except (KeyError, IndexError, TypeError, ValueError):
            continue
        s = starts[v["id"]]
        if max(abs(a - float(b)) for a, b in zip(first, s, strict=False)) > 1e-3:
            return (f"starts {v['id']} at {[round(x, 3) for x in first]}, but the mission's "
                    f"start is {list(s)}: a plan of another version of {mission.name!r}?")
    return None


def build_parser() -> argparse.ArgumentParser:
    """The parser of `python -m planning_core` / `corridor-gcs` (planning commands)."""
    from planning_core.scenarios import scenario_names

    parser = argparse.ArgumentParser(
        prog="python -m planning_core",
        description="Corridor-based UAV trajectory planning: built-in missions, plans, the "
        "seed's comparison tables and figures.",
        epilog="Progress goes to stderr; plan, compare and report end stdout with one JSON "
        "line. Exit status: 0 ok, 2 bad input (one line naming the field), 3 internal error.")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    p = sub.add_parser("scenario", help="write a built-in mission",
                       description="Write a built-in mission document (JSON).")
    p.add_argument("name", metavar="NAME",
                   help=f"the scenario: {', '.join(scenario_names())}")
    p.add_argument("-o", "--output", metavar="FILE",
                   help="mission file to write (default: stdout)")
    p.add_argument("--vehicles", type=int, metavar="N",
                   help="vehicle count (the scenarios that take one: "
                   f"{', '.join(_counted())})")
    p.set_defaults(func=cmd_scenario)
    p = sub.add_parser("plan", help="plan every vehicle of a mission",
                       description="Plan, deconflict and certify every vehicle of a mission.")
    p.add_argument("mission", metavar="MISSION", help="mission file (JSON)")
    p.add_argument("-o", "--output", "--out", dest="output", metavar="FILE",
                   help="plan file to write (default: none, only the summary)")
    p.add_argument("--method", choices=["sto", "miqp"],
                   help="override planner.method: sto (the seed's soft-constrained "
                   "optimisation) or miqp (STO, then the seed's MIQP on SCIP)")
    p.add_argument("--penalty", choices=["l2", "l1", "log"],
                   help="override planner.corridor_penalty: STO's corridor penalty")
    p.add_argument("--workers", type=int, default=os.cpu_count() or 1, metavar="N",
                   help="processes planning vehicles in parallel (default: the cores)")
    p.set_defaults(func=cmd_plan)
    p = sub.add_parser("compare", help="the seed's Tables 5.1-5.3 on one vehicle",
                       description="STO with three penalties, STO+SOCP, STO+QP and the MIQP "
                       "on the mission's first vehicle; each MIQP row takes ~10 s.")
    p.add_argument("mission", metavar="MISSION", help="mission file (JSON)")
    p.add_argument("-o", "--output", "--out", dest="output", metavar="FILE",
                   help="also write a plan file with every method's "
                   "trajectory under 'comparison' (for `report`: Figures 5.2-5.4)")
    p.add_argument("--miqp-time-limit", type=float, default=None,
                   help="outer wall-clock net of each MIQP row (assignment search + solver), "
                   "seconds; the rows end on deterministic budgets first (default 120)")
    p.add_argument("--no-miqp", action="store_true", help="skip the MIQP rows")
    p.set_defaults(func=cmd_compare)
    p = sub.add_parser("report", help="figures like the seed's Figures 5.1-5.12",
                       description="Draw the figures of a plan (PNG) into a folder.")
    p.add_argument("mission", metavar="MISSION", help="mission file (JSON)")
    p.add_argument("plan", metavar="PLAN", help="its plan file (from plan -o or compare -o)")
    p.add_argument("-o", "--out", "--output", dest="out", required=True, metavar="FOLDER",
                   help="folder for the PNG files")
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
