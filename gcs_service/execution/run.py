"""A mission being flown: `MissionRun` (its vehicles, timeline, per-vehicle commands, abort)
and what it says about itself (`MissionRun.summary`, the execution block of the record)."""

from __future__ import annotations

import asyncio
import logging
import math
import time
from collections.abc import Callable, Collection
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from gcs_service.airspace import Reservation
from gcs_service.allowance import allowance_record
from gcs_service.errors import ServiceError
from gcs_service.lease import FencedError
from gcs_service.links.flavours import ON_GROUND
from gcs_service.pilot import AbortError, VehicleRun
from planning_core.geodesy import Geodetic
from planning_core.mission import Mission
from planning_core.trajectory import PiecewisePolynomial

log = logging.getLogger("gcs_service.execution")
RESUMABLE = ("completed", "aborted", "interrupted")


@dataclass
class MissionRun:
    """A mission being flown (or holding, landing, returning).

    t0_s: clock time of the current timeline's t = 0; t_end_s: its end (timeline s);
    mission_offset_s: where the mission plan starts on it; phase names what the fleet does.
    """

    mission_id: str
    mission: Mission
    vehicles: list[VehicleRun]
    after: str = "hold"
    phase: str = "connecting"
    t0_s: float | None = None
    t_end_s: float = 0.0
    mission_offset_s: float = 0.0
    timeline_phase: str = "mission"  # "mission" (approach then mission) or "return"
    #: every vehicle is at its timeline's start and t0_s is booked for good: until then the
    #: stream sends each vehicle its hold setpoint, whatever the clock says
    timeline_ready: bool = False
    trajectories: dict[str, PiecewisePolynomial] = field(default_factory=dict)
    #: vehicle id → {"approach": trajectory JSON or None, "return": ...}: the legs flown besides
    #: the mission (timeline seconds from each leg's own t = 0), for the dashboard and the record
    legs: dict[str, dict[str, dict | None]] = field(default_factory=dict)
    launch_delay_s: float = 0.0
    paused_s: float = 0.0  # the stream's stalls, by which the timeline was paused (clock s)
    min_separation_m: float | None = None
    task: asyncio.Task | None = None
    abort: AbortError | None = None
    done: bool = False
    started_wall: float = field(default_factory=time.time)
    #: vehicle id → what it does on its own, out of the fleet's timeline, since a per-vehicle
    #: command: "holding", "returning", "landing", "landed" (`MavlinkExecution.command`)
    solo: dict[str, str] = field(default_factory=dict)
    solo_tasks: dict[str, asyncio.Task] = field(default_factory=dict)
    #: vehicle id → its claims since its per-vehicle command (clock seconds, mission ENU)
    solo_claims: dict[str, list[Reservation]] = field(default_factory=dict)
    #: (status, error) the mission had before it was resumed: where it goes back to when the
    #: commands end with a vehicle still in the air
    rest_status: tuple[str, dict | None] | None = None
    #: the fleet's part is over (it holds or has landed); the run waits for its vehicles
    #: commanded one by one
    fleet_done: bool = False

    def fleet(self) -> list[VehicleRun]:
        """The vehicles still flying the fleet's timeline (not commanded one by one)."""
        return [v for v in self.vehicles if v.id not in self.solo]

    def vehicle_states(self) -> dict[str, str]:
        """Vehicle id → what it does: its own state after a per-vehicle command, else the
        fleet's phase."""
        return {v.id: self.solo.get(v.id, self.phase) for v in self.vehicles}

    @property
    def origin(self) -> Geodetic | None:
        """The mission's geodetic origin (None: the first vehicle's EKF origin is used)."""
        return self.mission.origin

    def fail(self, err: AbortError) -> None:
        """Abort the run with `err` (its task cancelled); the first reason stays."""
        if self.abort is not None:  # already aborting: let the holds finish
            return
        self.abort = err
        if self.task is not None:
            self.task.cancel()

    def fenced(self, exc: FencedError) -> None:
        """The run after its instance lost the lease (gcs_service.lease): nothing more is sent
        or written; the instance that took the mission over flies it."""
        self.done, self.phase = True, "fenced"
        log.warning("mission %s: handed off: %s", self.mission_id, exc)

    def summary(self) -> dict:
        """The execution block stored in the mission metrics."""
        def per(fn: Callable[[VehicleRun], Any]) -> dict:
            return {v.id: fn(v) for v in self.vehicles}
        out = {"rms_tracking_error_m": per(lambda v: v.rms_m("mission")),
               "max_tracking_error_m": per(lambda v: max(v.errors_m["mission"], default=None)),
               "samples": per(lambda v: len(v.errors_m["mission"])),
               "approach_rms_tracking_error_m": per(lambda v: v.rms_m("approach")),
               "return_rms_tracking_error_m": per(lambda v: v.rms_m("return")),
               "launch_enu_m": per(lambda v: None if v.launch_enu_m is None
                                   else [float(x) for x in v.launch_enu_m]),
               "takeoff_enu_m": per(lambda v: None if v.takeoff_enu_m is None
                                    else [float(x) for x in v.takeoff_enu_m]),
               "launch_delay_s": self.launch_delay_s, "approach_s": self.mission_offset_s,
               "stream_paused_s": self.paused_s,
               "planned_min_separation_m": self.min_separation_m if self.min_separation_m
               is not None and math.isfinite(self.min_separation_m) else None,  # one vehicle: inf
               "after": self.after,
               "phase": self.phase, "legs": self.legs, "vehicles": self.vehicle_states(),
               "aborted": None if self.abort is None else self.abort.message,
               "tracking_allowance": allowance_record(self.vehicles)}
        return out


def on_ground(v: VehicleRun) -> bool:
    """On the ground and disarmed (landed), by its flavour's landed state."""
    tel = v.link.telemetry
    return v.link.flavour.landed_state(tel) == ON_GROUND and tel.armed is False


def only(mission: Mission, ids: Collection[str]) -> Mission:
    """The mission reduced to the vehicles `ids` (a leg for some of them)."""
    return replace(mission, vehicles=tuple(v for v in mission.vehicles if v.id in ids))


def head_json(traj: PiecewisePolynomial, t_end_s: float) -> dict | None:
    """The pieces of `traj` that end by `t_end_s` (its approach), as JSON; None if none."""
    k = int(np.searchsorted(traj.breakpoints_s[1:], t_end_s + 1e-9, side="right"))
    if k == 0:
        return None
    return PiecewisePolynomial(traj.durations_s[:k], traj.coefficients[:k], traj.t0_s).to_json()


def positions(run: MissionRun) -> dict[str, np.ndarray]:
    """Vehicle id → where it is now (mission ENU, (3,)); ServiceError 409 naming the first
    vehicle without a position."""
    out = {}
    for v in run.vehicles:
        p = v.position_enu_m()
        if p is None:
            raise ServiceError(409, f"{v.id}: no position", f"vehicles.{v.id}")
        out[v.id] = p
    return out
