"""At execution: does the plan carry the tracking allowance each vehicle's autopilot needs?

Every flavour states the allowance a plan for it should carry (`Flavour.tracking_allowance_m`,
measured on its SITL). A vehicle whose ``tracking_allowance_m`` is below its link's figure is
**warned about, not refused**: the execution record's ``tracking_allowance`` block names the
vehicle and the figures, and the log says it once per execution. Why not a 409: a link's
flavour names the autopilot family, not whether the other end is the real firmware or our
simulator (`sim_bridge`, which tracks within centimetres and is what every simulator-based test
and the demo fly); refusing would make every existing PX4 or ArduPilot mission unflyable on
the simulator until it carried an allowance it does not need there. The figure flights are
judged by stays r_i + r_j + safety_margin_m either way.
"""

from __future__ import annotations

import logging
from collections.abc import Iterable
from typing import Any, Protocol

from planning_core.vehicle_spec import VehicleSpec

log = logging.getLogger("gcs_service.allowance")


class _Link(Protocol):
    @property
    def flavour(self) -> Any: ...


class _Vehicle(Protocol):  # read-only members: a VehicleRun (its link a VehicleLink) fits
    @property
    def id(self) -> str: ...
    @property
    def spec(self) -> VehicleSpec: ...
    @property
    def link(self) -> _Link: ...


def allowance_record(vehicles: Iterable[_Vehicle]) -> dict[str, dict[str, Any]]:
    """Per vehicle id: the plan's allowance, the one its autopilot expects (m), and a
    ``warning`` (None when the plan carries enough)."""
    out: dict[str, dict[str, Any]] = {}
    for v in vehicles:
        flavour = v.link.flavour
        expected = float(getattr(flavour, "tracking_allowance_m", 0.0))
        planned = float(v.spec.tracking_allowance_m)
        warning = None
        if planned + 1e-9 < expected:
            warning = (f"{v.id}: the plan's tracking_allowance_m {planned:g} m is below the "
                       f"{expected:g} m its {getattr(flavour, 'name', '?')} autopilot is "
                       f"expected to need; its separation from the others in flight may fall "
                       f"below the plan's by up to {2 * (expected - planned):.2f} m per pair "
                       f"(set vehicles[k].tracking_allowance_m to {expected:g})")
        out[v.id] = {"planned_m": planned, "expected_m": expected, "warning": warning}
    return out


def warn_allowances(mission_id: str, vehicles: Iterable[_Vehicle]) -> list[str]:
    """Log (warning) every vehicle of the execution whose plan carries too small an allowance;
    returns the warnings."""
    found = [r["warning"] for r in allowance_record(vehicles).values() if r["warning"]]
    for w in found:
        log.warning("mission %s: %s", mission_id, w)
    return found
