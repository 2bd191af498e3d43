"""The mission's vehicle model: `VehicleSpec` (limits, size, tracking allowance) and its
`LinkSpec` (how to reach the autopilot), parsed from a mission's ``vehicles[k]``.

**Tracking allowance** (``tracking_allowance_m``, optional, ≥ 0, default 0): how far the
vehicle may stray from its trajectory in flight — its autopilot's tracking error, its
estimator's error. The planner keeps it inside the plan: each vehicle is planned and certified
as a ball of ``planned_radius_m = radius_m + tracking_allowance_m`` (obstacle and bounds
clearance; two vehicles keep r_i + a_i + r_j + a_j + safety_margin_m apart), while the
required in-flight separation stays r_i + r_j + safety_margin_m. With 0 nothing changes.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from planning_core.fields import (
    MissionError,
    check_object,
    read_int,
    read_number,
    read_str,
    read_vec,
)

Vec3 = tuple[float, float, float]
AUTOPILOTS = ("px4", "ardupilot")


@dataclass(frozen=True)
class LinkSpec:
    """How to reach a vehicle's autopilot: a MAVLink connection URL."""

    url: str
    system_id: int = 1
    autopilot: str = "px4"


@dataclass(frozen=True)
class VehicleSpec:
    """One vehicle: rest-to-rest from `start_m` to `goal_m` within its limits (m/s, m/s²);
    `tracking_allowance_m`: see the module docstring."""

    id: str
    start_m: Vec3
    goal_m: Vec3
    radius_m: float
    v_max: float
    a_max: float
    t0_s: float = 0.0
    link: LinkSpec | None = None
    tracking_allowance_m: float = 0.0

    @property
    def planned_radius_m(self) -> float:
        """The radius the planner keeps clear: ``radius_m + tracking_allowance_m``."""
        return self.radius_m + self.tracking_allowance_m


def parse_link(raw: Any, where: str) -> LinkSpec:
    """``vehicles[k].link``: {"url", "system_id"?, "autopilot"?}."""
    check_object(raw, where, {"url"}, {"system_id", "autopilot"})
    return LinkSpec(
        url=read_str(raw["url"], f"{where}.url"),
        system_id=read_int(raw.get("system_id", 1), f"{where}.system_id", 1),
        autopilot=read_str(raw.get("autopilot", "px4"), f"{where}.autopilot", AUTOPILOTS),
    )


def parse_vehicle(raw: Any, where: str) -> VehicleSpec:
    """``vehicles[k]`` as a `VehicleSpec` (map checks are the mission's)."""
    check_object(raw, where, {"id", "start", "goal", "radius_m", "v_max", "a_max"},
                 {"t0_s", "link", "tracking_allowance_m"})
    vid = read_str(raw["id"], f"{where}.id")
    if not vid:
        raise MissionError(f"{where}.id", "must not be empty")
    link = parse_link(raw["link"], f"{where}.link") if raw.get("link") is not None else None
    return VehicleSpec(
        id=vid,
        start_m=read_vec(raw["start"], f"{where}.start"),  # type: ignore[arg-type]
        goal_m=read_vec(raw["goal"], f"{where}.goal"),  # type: ignore[arg-type]
        radius_m=read_number(raw["radius_m"], f"{where}.radius_m", positive=True),
        v_max=read_number(raw["v_max"], f"{where}.v_max", positive=True),
        a_max=read_number(raw["a_max"], f"{where}.a_max", positive=True),
        t0_s=read_number(raw.get("t0_s", 0.0), f"{where}.t0_s", nonneg=True),
        link=link,
        tracking_allowance_m=read_number(raw.get("tracking_allowance_m", 0.0),
                                         f"{where}.tracking_allowance_m", nonneg=True),
    )
