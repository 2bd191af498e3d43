"""The tracking allowance in the plan: a vehicle is planned as the ball it may sweep in flight.

`planning_mission(mission)` is the mission the planner works on: every vehicle's ``radius_m``
replaced by its ``planned_radius_m`` (radius + ``tracking_allowance_m``), so that occupancy,
corridors, deconfliction and the exact certificates all keep the allowance — obstacle clearance
r + a, pairwise separation r_i + a_i + r_j + a_j + safety_margin_m — without any stage knowing
of it. The flight is still judged by r_i + r_j + safety_margin_m (`required_in_flight_m`): the
allowance is the room the autopilot's tracking error may use. A mission whose allowances are
all 0 is returned as it is (the same plan, bit for bit).
"""

from __future__ import annotations

from dataclasses import replace

from planning_core.mission import Mission
from planning_core.vehicle_spec import VehicleSpec


def planning_vehicle(v: VehicleSpec) -> VehicleSpec:
    """``v`` as the planner sees it: ``radius_m`` = r + a and no allowance left over (``v``
    itself when a = 0)."""
    if v.tracking_allowance_m == 0.0:
        return v
    return replace(v, radius_m=v.planned_radius_m, tracking_allowance_m=0.0)


def planning_mission(mission: Mission) -> Mission:
    """The mission with every vehicle's radius inflated by its tracking allowance."""
    if all(v.tracking_allowance_m == 0.0 for v in mission.vehicles):
        return mission
    return replace(mission, vehicles=tuple(planning_vehicle(v) for v in mission.vehicles))


def required_in_flight_m(a: VehicleSpec, b: VehicleSpec, margin_m: float) -> float:
    """The separation a flight of ``a`` and ``b`` is judged by: r_a + r_b + margin (m)."""
    return a.radius_m + b.radius_m + margin_m


def planned_separation_m(a: VehicleSpec, b: VehicleSpec, margin_m: float) -> float:
    """The separation the plan keeps and certifies: r_a + a_a + r_b + a_b + margin (m)."""
    return a.planned_radius_m + b.planned_radius_m + margin_m
