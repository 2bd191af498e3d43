"""The seed's Tables 5.1-5.3 on one vehicle: STO with each corridor penalty, STO+SOCP/QP, MIQP.

`sto-*` rows report the *unrepaired* STO result, as the seed did, plus whether the pipeline's
refinement/repair then certified it. `sto-l2+socp` is STO's corridor assignment and times
with the fixed-assignment SOCP (the seed's exact control-point cones); `sto-l2+qp` the same
with the QP's inscribed polytopes (its times stretched by the first factor of
QP_TIME_FACTORS at which it is feasible). `miqp` is the MIQP (SCIP, or the mission's
`miqp_solver`) on the seed's setup (§4.1: STO's total time spread uniformly over the pieces);
`miqp-sto-times` keeps STO's own allocation.
Violations of every row come from the same exact certificate as STO's.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace
from typing import Any

import numpy as np

from planning_core.certify import TrajectoryCertificate
from planning_core.mission import Mission
from planning_core.occupancy import VoxelGrid, build_occupancy
from planning_core.pipeline import plan_vehicle
from planning_core.sto import StoParams
from planning_core.trajectory import PiecewisePolynomial
from planning_core.vehicle_plan import VehiclePlan

QP_TIME_FACTORS = (1.0, 1.05, 1.1, 1.2, 1.35, 1.5)
COLUMNS = ("runtime_s", "jerk_cost", "total_time_s", "max_velocity_violation",
           "max_acceleration_violation", "max_jerk_violation", "max_corridor_violation_m")


def _violations(cert: TrajectoryCertificate | None) -> dict[str, Any]:
    if cert is None:
        return {"max_velocity_violation": None, "max_acceleration_violation": None,
                "max_jerk_violation": None, "max_corridor_violation_m": None}
    return {"max_velocity_violation": cert.max_velocity_violation,
            "max_acceleration_violation": cert.max_acceleration_violation,
            "max_jerk_violation": 0.0,  # no jerk limit in the mission: nothing to violate
            "max_corridor_violation_m": cert.max_corridor_violation_m}


def _sto_rows(mission: Mission, grid: VoxelGrid
              ) -> tuple[list[dict[str, Any]], dict[str, VehiclePlan]]:
    """The three STO rows (L2, L1, log penalties, the seed's settings, unrepaired)."""
    vehicle = mission.vehicles[0]
    rows, plans = [], {}
    for penalty in ("l2", "l1", "log"):
        planner = replace(mission.planner, corridor_penalty=penalty, refine="none")
        # the seed's STO settings (limit margin 0.03, weight 1, 4 m pieces), not the pipeline's
        vp = plan_vehicle(mission.map, vehicle, planner, StoParams(penalty=penalty), grid=grid)
        plans[penalty] = vp
        rows.append({
            "method": f"sto-{penalty}",
            "runtime_s": vp.sto.runtime_s,
            "jerk_cost": vp.sto.jerk_cost,
            "total_time_s": float(vp.sto.durations_s.sum()),
            **_violations(vp.sto_certificate),
            "pieces": vp.trajectory.num_pieces,
            "certified_after_repair": bool(vp.certificate.feasible),
            "repairs": list(vp.repairs),
        })
    return rows, plans


def _fixed_time_rows(vp: VehiclePlan, found: dict[str, Any]) -> list[dict[str, Any]]:
    """STO-L2's σ and times with the SOCP, then with the QP (its times stretched by the first
    factor of QP_TIME_FACTORS at which it is feasible: its Bézier bounds are conservative)."""
    from planning_core.fixed_time import FixedTimeProblem
    from planning_core.solve import solve

    assert vp.problem is not None  # plan_vehicle always records its STO problem
    vehicle = vp.vehicle
    fixed = FixedTimeProblem(vp.problem.start_m, vp.problem.goal_m, vp.corridor.halfspace_list(),
                             vp.sto.durations_s, vehicle.v_max, vehicle.a_max, vp.segment_corridor)
    socp = solve(fixed, "socp")
    rows = [{
        "method": "sto-l2+socp", "runtime_s": vp.sto.runtime_s + socp.runtime_s,
        "jerk_cost": socp.jerk_cost if socp.success else None,
        "total_time_s": float(vp.sto.durations_s.sum()),
        **_violations(socp.certificate if socp.success else None), "status": socp.status,
        "certified_after_repair": bool(socp.success),
    }]
    if socp.success and (traj := socp.trajectory(vehicle.t0_s)) is not None:
        found["sto-l2+socp"] = traj
    qp_runtime = 0.0
    for factor in QP_TIME_FACTORS:
        durations = vp.sto.durations_s * factor
        qp = solve(replace(fixed, durations_s=durations), "qp",
                   warm_waypoints=vp.sto.waypoints_m)
        qp_runtime += qp.runtime_s
        if qp.success:
            break
    rows.append({
        "method": "sto-l2+qp", "runtime_s": vp.sto.runtime_s + qp_runtime,
        "jerk_cost": qp.jerk_cost if qp.success else None,
        "total_time_s": float(durations.sum()),
        **_violations(qp.certificate if qp.success else None), "status": qp.status,
        "time_factor": factor, "certified_after_repair": bool(qp.success),
    })
    if qp.success and (traj := qp.trajectory(vehicle.t0_s)) is not None:
        found["sto-l2+qp"] = traj
    return rows


def _miqp_rows(vp: VehiclePlan, solver: str, limit_s: float, found: dict[str, Any],
               say: Callable[[str], None]) -> list[dict[str, Any]]:
    """The MIQP on the seed's setup (STO's total time, uniform) and with STO's own times."""
    from planning_core.miqp import miqp_from_sto

    assert vp.problem is not None  # plan_vehicle always records its STO problem
    vehicle = vp.vehicle
    rows = []
    for name, keep in (("miqp", False), ("miqp-sto-times", True)):
        say(f"compare: {name} ({solver}, {limit_s:g} s wall-clock net) ...")
        res, _ = miqp_from_sto(vp.problem.start_m, vp.problem.goal_m,
                               vp.corridor.halfspace_list(), vp.sto.durations_s,
                               vp.segment_corridor, vp.sto.coefficients, vehicle.v_max,
                               vehicle.a_max, keep_sto_times=keep, time_limit_s=limit_s,
                               solver=solver)
        rows.append({
            "method": name, "runtime_s": res.runtime_s,
            "jerk_cost": res.jerk_cost if res.success else None,
            "total_time_s": float(np.sum(res.durations_s if res.durations_s is not None
                                         else np.nan)),
            **_violations(res.certificate if res.success else None),
            "status": res.status, "gap": res.gap, "optimal": bool(res.optimal),
            "window": res.window,
            "certified_after_repair": bool(res.success),
        })
        if res.success and (traj := res.trajectory(vehicle.t0_s)) is not None:
            found[name] = traj
    return rows


def compare_methods(mission: Mission, progress: Callable[[str], None] | None = None,
                    miqp_time_limit_s: float | None = None, include_miqp: bool = True,
                    trajectories: dict[str, Any] | None = None) -> list[dict[str, Any]]:
    """One row per method on the mission's first vehicle.

    `trajectories`, when given, receives {"method": PiecewisePolynomial} of every row that has
    one, and "plan" the STO-L2 VehiclePlan, for figures.
    """
    from planning_core.miqp import MIQP_WALL_CLOCK_S

    say = progress or (lambda _msg: None)
    vehicle = mission.vehicles[0]
    say("compare: sto-l2, sto-l1, sto-log ...")
    rows, plans = _sto_rows(mission, build_occupancy(mission.map, vehicle.radius_m))
    vp = plans["l2"]
    found = trajectories if trajectories is not None else {}
    found["plan"] = vp
    found["sto-l2"] = PiecewisePolynomial(vp.sto.durations_s, vp.sto.coefficients, vehicle.t0_s)
    say("compare: sto-l2+socp, sto-l2+qp ...")
    rows += _fixed_time_rows(vp, found)
    if include_miqp:
        limit_s = MIQP_WALL_CLOCK_S if miqp_time_limit_s is None else miqp_time_limit_s
        rows += _miqp_rows(vp, mission.planner.miqp_solver, limit_s, found, say)
    return [{k: (None if isinstance(v, float) and not np.isfinite(v) else v)
             for k, v in row.items()} for row in rows]


def _cell(value: object) -> str:
    if value is None:
        return f"{'—':>12}"
    if isinstance(value, float):
        return f"{value:>12.5g}"
    return f"{value!s:>12}"


_LABELS = ("runtime s", "jerk cost", "total T s", "vel viol", "acc viol", "jerk viol",
           "corr viol m")


def format_table(rows: list[dict[str, Any]]) -> str:
    """A readable fixed-width table of the rows."""
    head = f"{'method':<22}" + "".join(f"{c:>12}" for c in _LABELS) + f"{'certified':>11}"
    lines = [head, "-" * len(head)]
    for r in rows:
        lines.append(f"{r['method']:<22}" + "".join(_cell(r.get(c)) for c in COLUMNS)
                     + f"{r['certified_after_repair']!s:>11}"
                     + (f"  {r['status']}" if "status" in r else ""))
    return "\n".join(lines)
