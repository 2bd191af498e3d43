"""The claims a run puts in the airspace ledger, as pure functions of the run, its
trajectories and the time: its timelines placed on the ledger's clock, the take-off and
landing columns, hover spots, and the earliest separated start. No ledger access here
(`gcs_service.execution.ledger` reads and writes it); times in the caller's seconds."""

from __future__ import annotations

import math
from collections.abc import Callable, Collection
from dataclasses import replace

import numpy as np

from gcs_service.airspace import Reservation, column_claims, first_conflict, hover
from gcs_service.errors import ServiceError
from gcs_service.execution.run import MissionRun, on_ground
from gcs_service.pilot import VehicleRun
from planning_core.legs import chain, column_clearance_m
from planning_core.trajectory import PiecewisePolynomial


def ledger_claims(run: MissionRun, trajs: dict[str, PiecewisePolynomial], t_start_s: float,
                  now_s: float, delay_s: float) -> list[Reservation]:
    """The run's claims: each timeline starting at ledger time `t_start_s`, each vehicle
    holding its first point from now (in the air) or from its delayed launch (on the ground:
    it waits there, claiming nothing), and its last point after (open); a vehicle on the ground
    also claims its whole take-off column from its launch until `t_start_s`."""
    out = []
    margin = run.mission.planner.safety_margin_m
    for v in run.vehicles:
        if v.id not in trajs:  # commanded on its own: its claims are its own (`command`)
            continue
        tr = trajs[v.id]
        placed = PiecewisePolynomial(tr.durations_s, tr.coefficients, t_start_s)
        launch_s = min(now_s + (0.0 if v.airborne else delay_s), t_start_s)
        out.append(Reservation(run.mission_id, v.id, v.spec.radius_m, margin, run.origin,
                               chain([placed], launch_s), None))
        if not v.airborne and v.launch_enu_m is not None:
            out += column_claims(run.mission_id, v.id, v.spec.radius_m, margin, run.origin,
                                 v.launch_enu_m, tr.start_m, launch_s, t_start_s)
    return out


def split_ledger(run: MissionRun, active: list[Reservation],
                 trajs: Collection[str]) -> tuple[list[Reservation], list[Reservation]]:
    """(what the fleet's new claims are checked against, the mission's claims they do not
    replace): every other mission's claims, and those of the mission's vehicles commanded on
    their own (kept, and checked against too: renamed so `first_conflict` compares them)."""
    others = [r for r in active if r.mission_id != run.mission_id]
    keep = [r for r in active if r.mission_id == run.mission_id and r.vehicle_id in run.solo
            and r.vehicle_id not in trajs]
    return others + [replace(r, mission_id=f"{r.mission_id} (commanded on its own)")
                     for r in keep], keep


def earliest(claims: Callable[[float], list[Reservation]], others: list[Reservation],
             step_s: float, horizon_s: float) -> float | None:
    """The smallest delay k · `step_s` ≤ `horizon_s` whose `claims(delay)` conflict with none
    of `others`; None if there is none."""
    k = 0
    while k * step_s <= horizon_s:
        if first_conflict(claims(k * step_s), others) is None:
            return k * step_s
        k += 1
    return None


def claim(run: MissionRun, v: VehicleRun, traj: PiecewisePolynomial, instance: str,
          t_end_s: float | None = None, part: str = "flight") -> Reservation:
    """`v` flying `traj` (open after its end unless `t_end_s`), owned by `instance`."""
    return Reservation(run.mission_id, v.id, v.spec.radius_m,
                       run.mission.planner.safety_margin_m, run.origin, traj, t_end_s,
                       instance, part)


def hover_claim(run: MissionRun, v: VehicleRun, point_m: np.ndarray, t_s: float,
                instance: str) -> Reservation:
    """The vehicle holding `point_m` (3,) from `t_s`, open."""
    return claim(run, v, hover(point_m, t_s), instance)


def column(run: MissionRun, v: VehicleRun, top_m: np.ndarray, t_s: float,
           instance: str = "") -> list[Reservation]:
    """The column below `top_m` (3,) to the map's floor, claimed from `t_s`, open."""
    ground = float(run.mission.map.bounds.min_m[2])
    cols = column_claims(run.mission_id, v.id, v.spec.radius_m,
                         run.mission.planner.safety_margin_m, run.origin,
                         (top_m[0], top_m[1], ground), top_m, t_s, math.inf, instance)
    return [replace(c, t_end_s=None) for c in cols]


def claims_besides(run: MissionRun, ids: set[str], now_s: float,
                   instance: str) -> list[Reservation]:
    """The mission's claims of every vehicle in the air not in `ids` (clock s): the fleet's
    timelines (and the column each lands down after it, if it lands), the claims of the
    vehicles commanded on their own, the spot of one without a timeline."""
    out: list[Reservation] = []
    lands = run.timeline_phase == "return" or run.after == "land"
    for v in run.vehicles:
        if v.id in ids or on_ground(v):
            continue
        if v.id in run.solo:
            out += run.solo_claims.get(v.id, [])
            continue
        tr = run.trajectories.get(v.id)
        if tr is None or run.t0_s is None:
            here = v.position_enu_m()
            if here is not None:
                out.append(hover_claim(run, v, here, now_s, instance))
            continue
        placed = PiecewisePolynomial(tr.durations_s, tr.coefficients, run.t0_s)
        out.append(claim(run, v, chain([placed], now_s) if run.t0_s >= now_s else placed,
                         instance))
        if lands:
            out += column(run, v, placed.end_m, placed.end_time_s, instance)
    return out


def check_column(run: MissionRun, v: VehicleRun, here: np.ndarray) -> None:
    """ServiceError 409 naming `v` when an obstacle is nearer than its radius to the column
    below `here` (3,): it cannot land there."""
    ground = float(run.mission.map.bounds.min_m[2])
    clear = column_clearance_m(run.mission.map, here[:2], ground, float(here[2]))
    if clear < v.spec.radius_m:
        raise ServiceError(409, f"{v.id}: an obstacle is {clear:.2f} m from the column "
                           "below it; it cannot land here — use return",
                           f"vehicles.{v.id}")
