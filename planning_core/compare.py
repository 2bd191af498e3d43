"""The seed's Tables 5.1-5.3 on one vehicle: STO with each corridor penalty (and MIQP later).

Rows report the *unrepaired* STO result, as the seed did, plus whether the pipeline's repair
step then certified it.
"""

from __future__ import annotations

from collections.abc import Callable

from planning_core.mission import Mission
from planning_core.occupancy import build_occupancy
from planning_core.pipeline import plan_vehicle

COLUMNS = ("runtime_s", "jerk_cost", "total_time_s", "max_velocity_violation",
           "max_acceleration_violation", "max_jerk_violation", "max_corridor_violation_m")


def compare_methods(mission: Mission, progress: Callable[[str], None] | None = None) -> list[dict]:
    """One row per method on the mission's first vehicle."""
    vehicle = mission.vehicles[0]
    grid = build_occupancy(mission.map, vehicle.radius_m)
    rows = []
    for penalty in ("l2", "l1", "log"):
        if progress:
            progress(f"compare: sto-{penalty} ...")
        planner = mission.planner.__class__(**{**mission.planner.__dict__,
                                               "corridor_penalty": penalty})
        vp = plan_vehicle(mission.map, vehicle, planner, grid=grid)
        raw = vp.sto_certificate
        rows.append({
            "method": f"sto-{penalty}",
            "runtime_s": vp.sto.runtime_s,
            "jerk_cost": vp.sto.jerk_cost,
            "total_time_s": float(vp.sto.durations_s.sum()),
            "max_velocity_violation": raw.max_velocity_violation,
            "max_acceleration_violation": raw.max_acceleration_violation,
            "max_jerk_violation": 0.0,
            "max_corridor_violation_m": raw.max_corridor_violation_m,
            "pieces": vp.trajectory.num_pieces,
            "certified_after_repair": bool(vp.certificate.feasible),
            "repairs": list(vp.repairs),
            "pipeline_runtime_s": vp.metrics.runtime_s,
        })
    return rows


def format_table(rows: list[dict]) -> str:
    """A readable fixed-width table of the rows."""
    head = f"{'method':<10}" + "".join(f"{c:>28}" for c in COLUMNS) + f"{'certified':>12}"
    lines = [head, "-" * len(head)]
    for r in rows:
        lines.append(f"{r['method']:<10}" + "".join(f"{r[c]:>28.6g}" for c in COLUMNS)
                     + f"{r['certified_after_repair']!s:>12}")
    return "\n".join(lines)
