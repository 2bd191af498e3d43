"""The plan document `corridor-gcs/plan/v1` (CONTRACTS.md §2) and the command-line summary."""

from __future__ import annotations

import math
from typing import Any

from planning_core.deconflict import Conflict
from planning_core.pipeline import Plan
from planning_core.vehicle_plan import VehiclePlan
from planning_core.vehicle_spec import VehicleSpec

PLAN_SCHEMA = "corridor-gcs/plan/v1"


def _finite_or_none(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def vehicle_document(vp: VehiclePlan) -> dict[str, Any]:
    """One entry of the plan's `vehicles` list."""
    cert = vp.certificate
    return {
        "id": vp.vehicle.id,
        "trajectory": vp.trajectory.to_json(),
        "path": vp.pruned_path_m.tolist(),
        "astar_path": vp.astar_path_m.tolist(),
        "corridor": [p.to_json() for p in vp.corridor.polytopes],
        "segment_corridor": [int(s) for s in vp.segment_corridor],
        "metrics": vp.metrics.to_json(),
        "certificate": {"method": cert.method, "feasible": bool(cert.feasible)},
        "repairs": list(vp.repairs),
        "stage_times_s": {
            "occupancy": vp.stage_times.occupancy_s,
            "astar": vp.stage_times.astar_s,
            "corridor": vp.stage_times.corridor_s,
            "sto": vp.stage_times.sto_s,
            "certify_and_repair": vp.stage_times.certify_s,
        },
    }


def allowance_document(spec: VehicleSpec) -> dict[str, Any]:
    """The vehicle's tracking allowance as planned (`planning_core.allowance`): empty when it
    is 0, so that a plan without allowances reads as before. The plan's separations and
    conflicts are the planned ones (r_i + a_i + r_j + a_j + margin); the flight is judged by
    r_i + r_j + margin."""
    if not spec.tracking_allowance_m:
        return {}
    return {"radius_m": spec.radius_m, "tracking_allowance_m": spec.tracking_allowance_m,
            "planned_radius_m": spec.planned_radius_m}


def _conflicts(conflicts: tuple[Conflict, ...]) -> list[dict[str, Any]]:
    return [{"pair": [c.vehicle_a, c.vehicle_b], "min_distance_m": c.min_distance_m,
             "required_m": c.required_m, "time_s": c.time_s} for c in conflicts]


def plan_document(plan: Plan) -> dict[str, Any]:
    """The whole plan document; JSON-serialisable (no NaN or infinity)."""
    rep = plan.deconfliction
    vehicles = [vehicle_document(v) for v in plan.vehicles]
    specs = {v.id: v for v in plan.mission.vehicles}
    for doc in vehicles:
        doc.update(allowance_document(specs[doc["id"]]))
    for doc, before in zip(vehicles, plan.initial_vehicles, strict=False):
        if before.trajectory is not None:
            doc["initial_trajectory"] = before.trajectory.to_json()
    return {
        "schema": PLAN_SCHEMA,
        "mission": plan.mission.name,
        "method": plan.mission.planner.method,
        "vehicles": vehicles,
        "deconfliction": {
            "rounds": [r.to_json() for r in rep.rounds],
            "min_separation_m": _finite_or_none(rep.min_separation_m),
            "conflict_free": bool(rep.conflict_free),
            "conflicts": _conflicts(rep.conflicts),
            "initial_min_separation_m": _finite_or_none(rep.initial_min_separation_m),
            "initial_conflicts": _conflicts(rep.initial_conflicts),
            "runtime_s": rep.runtime_s,
            "total_added_delay_s": rep.total_added_delay_s,
            "delay_lower_bound": None if rep.delay_bound is None else rep.delay_bound.to_json(),
        },
        "certificate": {
            "method": "exact",
            "feasible": bool(plan.feasible and rep.conflict_free),
            "trajectories_feasible": bool(plan.feasible),
            "separation_certified": bool(rep.conflict_free),
        },
        "runtime_s": plan.runtime_s,
        "warnings": list(plan.warnings),
    }


def plan_summary(plan: Plan) -> dict[str, Any]:
    """The last stdout line of `plan`: vehicles, runtime, feasibility and per-vehicle metrics."""
    return {
        "vehicles": len(plan.vehicles),
        "runtime_s": plan.runtime_s,
        "feasible": bool(plan.feasible),
        "conflict_free": bool(plan.deconfliction.conflict_free),
        "metrics": {v.vehicle.id: v.metrics.to_json() for v in plan.vehicles},
    }


def document_summary(plan_doc: dict[str, Any]) -> dict[str, Any]:
    """`plan_summary` rebuilt from a plan document (e.g. one a remote planner sent back)."""
    return {
        "vehicles": len(plan_doc["vehicles"]),
        "runtime_s": plan_doc["runtime_s"],
        "feasible": bool(plan_doc["certificate"]["trajectories_feasible"]),
        "conflict_free": bool(plan_doc["deconfliction"]["conflict_free"]),
        "metrics": {v["id"]: v["metrics"] for v in plan_doc["vehicles"]},
    }
