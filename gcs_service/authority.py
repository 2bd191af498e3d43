"""Flight authority: nothing flies, and no plan from elsewhere is stored, uncertified.

`flight_clearance` is the execution gate: before a mission's first command, its stored plan is
re-certified from its trajectories alone (`planning_core.verify.verify_plan`: speed,
acceleration, corridor, the corridor's freedom from obstacles, separation — exactly, at every
instant); a plan that fails is refused with 409 naming what fails, and nothing is armed.

`certify` does the same for a plan a remote planner node sent back, before it is stored
(`missions.MissionService`): its verdict decides between `planned` (with the verdict's own
feasible/conflict_free, not the document's claims) and `failed` (with the reasons).

Both run the check in a thread: it builds the mission's occupancy grid (tens of ms).

The execution backend takes only a `CertifiedPlan` — the parsed mission and the trajectories
the gate certified — so nothing that skipped the gate can be flown.
"""

from __future__ import annotations

import asyncio
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from gcs_service.errors import ServiceError
from planning_core.errors import PlanningError
from planning_core.legs import (
    LEG_MARGIN_M,
    FlightTimeline,
    LegError,
    certify_separation,
    chain,
    plan_flight,
    plan_transfer,
)
from planning_core.mission import Mission, parse_mission
from planning_core.trajectory import PiecewisePolynomial
from planning_core.verify import PlanVerdict, verify_plan

MAX_REASONS = 5  # reasons quoted in one message (the rest are counted)


@dataclass(frozen=True)
class CertifiedPlan:
    """What the execution gate let through: the parsed mission, each vehicle's certified
    trajectory (mission ENU, mission seconds) by vehicle id, and the verdict."""

    mission_id: str
    mission: Mission
    trajectories: Mapping[str, PiecewisePolynomial]
    verdict: PlanVerdict


def parse_stored_mission(mission_doc: dict) -> Mission:
    """A stored mission document as a `Mission` (ServiceError 409 if it no longer parses)."""
    return _mission(mission_doc)


def _leg_error(exc: LegError, what: str) -> ServiceError:
    field = f"vehicles.{exc.vehicle}" if exc.vehicle else "vehicles"
    return ServiceError(409, f"{what}: {exc}", field)


async def plan_timeline(plan: CertifiedPlan, positions_m: Mapping[str, np.ndarray],
                        max_approach_m: float, settle_s: float,
                        margin_m: float = LEG_MARGIN_M) -> FlightTimeline:
    """The certified take-off, approach and mission of the fleet from `positions_m` (vehicle
    id → (3,) mission ENU), off the event loop; ServiceError(409) naming the vehicle."""
    try:
        return await asyncio.to_thread(plan_flight, plan.mission, dict(plan.trajectories),
                                       positions_m,
                                       max_distance_m=max_approach_m, settle_s=settle_s,
                                       margin_m=margin_m)
    except LegError as exc:
        raise _leg_error(exc, "cannot launch") from None


async def plan_return(mission: Mission, positions_m: Mapping[str, np.ndarray],
                      targets_m: Mapping[str, np.ndarray], margin_m: float = LEG_MARGIN_M
                      ) -> dict[str, PiecewisePolynomial]:
    """Certified legs from `positions_m` back to `targets_m` (the take-off points), one per
    vehicle from t = 0 (a vehicle already there holds), their separation certified."""
    def work() -> dict[str, PiecewisePolynomial]:
        transfer = plan_transfer(mission, positions_m, targets_m, "return", margin_m)
        out = {}
        for v in mission.vehicles:
            leg = transfer.legs.get(v.id)
            if leg is None:  # already there: hold its point
                c = np.zeros((1, 3, 6))
                c[0, :, 0] = positions_m[v.id]
                leg = PiecewisePolynomial(np.array([1e-3]), c, 0.0)
            out[v.id] = chain([leg], 0.0)
        certify_separation(mission, out)
        return out
    try:
        return await asyncio.to_thread(work)
    except LegError as exc:
        raise _leg_error(exc, "cannot return") from None


def _mission(mission_doc: dict) -> Mission:
    try:
        return parse_mission(mission_doc, base_dir=None)
    except PlanningError as exc:  # a stored document that no longer parses
        raise ServiceError(409, f"the stored mission does not parse: {exc}", "document") \
            from None


def describe(verdict: PlanVerdict) -> str:
    """The verdict's reasons in one line (at most MAX_REASONS, then a count)."""
    head = "; ".join(verdict.reasons[:MAX_REASONS])
    more = len(verdict.reasons) - MAX_REASONS
    return head + (f"; and {more} more" if more > 0 else "")


async def certify(mission_doc: dict, plan_doc: dict) -> PlanVerdict:
    """Re-certify `plan_doc` against `mission_doc`, off the event loop."""
    mission = _mission(mission_doc)
    return await asyncio.to_thread(verify_plan, mission, plan_doc)


async def flight_clearance(mission_id: str, mission_doc: dict, plan_doc: dict
                           ) -> CertifiedPlan:
    """The execution gate: the certified plan if it may fly, else ServiceError(409) naming
    what fails."""
    mission = _mission(mission_doc)
    verdict = await asyncio.to_thread(verify_plan, mission, plan_doc)
    if not verdict.ok:
        what = "violates its limits or corridor" if not verdict.feasible else "has conflicts"
        raise ServiceError(409, f"mission {mission_id} is not certified to fly: the plan {what}: "
                           f"{describe(verdict)}", "plan")
    return CertifiedPlan(mission_id, mission, dict(verdict.trajectories), verdict)


def plan_with_flight(plan_doc: dict, execution: Mapping | None) -> dict:
    """The plan document as served: the planner's document plus, once the mission has been
    flown (or is flying), a ``flight`` block with every leg the service certified besides the
    mission, per vehicle — the take-off column (``launch_enu_m`` → ``takeoff_enu_m``), the
    approach and the return (trajectories in the plan's own format; each leg's time from its
    own t = 0; the mission starts ``approach_s`` after the approach's t = 0)."""
    if not execution or not execution.get("legs"):
        return plan_doc
    legs: Mapping = execution.get("legs") or {}
    launch: Mapping = execution.get("launch_enu_m") or {}
    takeoff: Mapping = execution.get("takeoff_enu_m") or {}
    vehicles = []
    for v in plan_doc.get("vehicles", []):
        vid = v.get("id")
        leg = legs.get(vid) or {}
        vehicles.append({"id": vid, "launch_enu_m": launch.get(vid),
                         "takeoff_enu_m": takeoff.get(vid),
                         "approach": leg.get("approach"), "return": leg.get("return")})
    flight = {"after": execution.get("after"), "approach_s": execution.get("approach_s"),
              "launch_delay_s": execution.get("launch_delay_s"),
              "planned_min_separation_m": execution.get("planned_min_separation_m"),
              "vehicles": vehicles}
    return {**plan_doc, "flight": flight}
