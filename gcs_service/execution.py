"""Flying a certified mission: from where the fleet is, through the mission, to hold or home.

`MavlinkExecution` implements `ExecutionBackend`. Everything a vehicle is told to do is a
trajectory the service certified (`gcs_service.authority`, `planning_core.legs`) and reserved
in the airspace ledger (`gcs_service.airspace`) before the first command:

1. ``execute`` (answers only once the flight is certified and reserved, else 409 naming why,
   with nothing armed): open one link per vehicle and wait for heartbeat, position and EKF
   origin; frames (mission ENU → each vehicle's local NED: the mission ``origin`` and the
   vehicle's GPS_GLOBAL_ORIGIN with its firmware's projection; without an origin, the first
   vehicle's EKF origin; ``vehicle_offsets_ned_m`` overrides); the vehicles' positions; the
   *timeline* — take-off columns, the approach planned and deconflicted from where the vehicles
   are to the mission's starts, the mission — certified exactly; its claims checked against
   every active reservation: refused (naming the other mission and vehicle) or, with
   ``launch: "earliest"``, delayed to the earliest separated start; reserved.
2. In the background: at the launch time each vehicle climbs its certified column to its
   take-off point in the flavour's setpoint mode (`gcs_service.pilot`); at the reserved
   instant ``t0`` one loop streams every vehicle's timeline on absolute deadlines
   ``t0 + k / rate``; when the loop is late, the missed ticks are skipped (never burst) and
   the whole fleet's timeline pauses by as much beyond ``stall_grace_s`` (``stream_paused_s``;
   the vehicles coast a shorter stall on the velocity feed-forward), so no setpoint ever
   jumps ahead of a vehicle and makes it sprint to catch up.
3. After the mission, ``after``: "hold" (pilotless hold at the goal, the spot stays reserved),
   "land" (down its goal's column, which is checked first) or "return" (a planned, certified,
   reserved leg back to the take-off points, then land). `land` and `return_home` can also be
   called later, on a completed, aborted or interrupted mission.

Watchdogs (any → abort): no heartbeat for ``heartbeat_timeout_s``; a vehicle farther than
``max_tracking_error_m`` from its setpoint; a refused or unacknowledged command. Abort = stop
streaming and the flavour's pilotless hold where each vehicle is; its hold spot is reserved.
`recover` (at start) takes back every mission a dead service left ``executing``: links
reopened, every vehicle held where it is (spot reserved), the mission ``interrupted``.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import time
from collections.abc import Callable, Collection, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from gcs_service import pilot
from gcs_service.airspace import (
    Airspace,
    Reservation,
    column_claims,
    first_conflict,
    hover,
    moved_since_planned,
    segment_claims,
)
from gcs_service.allowance import allowance_record, warn_allowances
from gcs_service.authority import CertifiedPlan, parse_stored_mission, plan_return, plan_timeline
from gcs_service.errors import ServiceError
from gcs_service.lease import FencedError
from gcs_service.links import Clock, CommandRefusedError, LinkError, VehicleLink, make_link
from gcs_service.links.flavours import ON_GROUND
from gcs_service.pilot import AbortError, PilotConfig, VehicleRun
from gcs_service.setpoints import (
    SetpointSampler,
    VehicleFrame,
    check_rate,
    hold_setpoint,
    ned_to_enu,
)
from gcs_service.vehicles import VehicleRegistry, VehicleState, telemetry_fields
from planning_core.geodesy import Geodetic
from planning_core.legs import chain, column_clearance_m
from planning_core.mission import LinkSpec, Mission
from planning_core.trajectory import PiecewisePolynomial

log = logging.getLogger("gcs_service.execution")
LinkFactory = Any  # (vehicle_id, link spec, clock, **kw) -> VehicleLink, like `make_link`
AFTER = ("hold", "land", "return")
LAUNCH = ("now", "earliest")
RESUMABLE = ("completed", "aborted", "interrupted")
DOING = {"hold": "holding", "land": "landing", "return": "returning"}  # a vehicle's state
BRAKE_SLACK_S = 2.0  # a vehicle told to hold claims its braking segment this much longer (s)
HOLD_CONFIRM_S = 4.0  # a hold not confirmed within this (clock s): the vehicle's own failsafe


@dataclass
class ExecutionConfig:
    """Execution knobs; durations in vehicle seconds (the scaled clock), distances in metres."""

    gcs_system_id: int = 255
    rate_hz: float = 20.0
    time_scale: float = 1.0
    heartbeat_timeout_s: float = 3.0
    max_tracking_error_m: float = 3.0
    start_tolerance_m: float = 0.3
    start_lead_s: float = 1.0
    prestream_s: float = 1.5
    settle_s: float = 1.0
    connect_timeout_s: float = 30.0
    step_timeout_s: float = 40.0
    land_timeout_s: float = 120.0
    land_at_end: bool = False
    tracking_params: bool = True  # set gcs_service.tuning's gains before take-off (pilot)
    stall_grace_s: float = 0.3  # a stream stall up to this long does not pause the timeline
    max_approach_m: float = 100.0
    leg_margin_m: float = 0.1  # approach and return keep radius + this from obstacles
    climb_budget_s: float = 45.0  # reserved for arming and take-off before the approach
    earliest_step_s: float = 1.0
    earliest_horizon_s: float = 600.0
    yaw_mode: str = "none"
    global_setpoints: bool = False
    signing_secret: str | None = None
    instance: str = ""
    vehicle_offsets_ned_m: dict[str, tuple[float, float, float]] = field(default_factory=dict)
    telemetry_rate_hz: float = 5.0
    setpoint_publish_hz: float = 5.0

    @classmethod
    def from_settings(cls, s: Any) -> ExecutionConfig:
        """From `gcs_service.settings.Settings` (fields missing there keep their defaults)."""
        kw: dict[str, Any] = {}
        names = {"mavlink_system_id": "gcs_system_id", "setpoint_rate_hz": "rate_hz",
                 "time_scale": "time_scale", "heartbeat_timeout_s": "heartbeat_timeout_s",
                 "max_tracking_error_m": "max_tracking_error_m", "land_at_end": "land_at_end",
                 "yaw_mode": "yaw_mode", "global_setpoints": "global_setpoints",
                 "vehicle_offsets_ned_m": "vehicle_offsets_ned_m", "instance": "instance",
                 "max_approach_m": "max_approach_m", "leg_margin_m": "leg_margin_m",
                 "tracking_params": "tracking_params"}
        for src, dst in names.items():
            if hasattr(s, src):
                kw[dst] = getattr(s, src)
        key = getattr(s, "mavlink_signing_key", None)
        if key is not None:
            kw["signing_secret"] = key.get_secret_value() if hasattr(key, "get_secret_value") \
                else str(key)
        return cls(**kw)

    def pilot(self) -> PilotConfig:
        return PilotConfig(self.start_tolerance_m, self.prestream_s, self.connect_timeout_s,
                           self.step_timeout_s, self.land_timeout_s, self.tracking_params)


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
               "tracking_allowance": allowance_record(self.vehicles)}  # fw: gcs_service.allowance
        return out


def _ledger_claims(run: MissionRun, trajs: dict[str, PiecewisePolynomial], t_start_s: float,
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


def _split_ledger(run: MissionRun, active: list[Reservation],
                  trajs: Collection[str]) -> tuple[list[Reservation], list[Reservation]]:
    """(what the fleet's new claims are checked against, the mission's claims they do not
    replace): every other mission's claims, and those of the mission's vehicles commanded on
    their own (kept, and checked against too: renamed so `first_conflict` compares them)."""
    others = [r for r in active if r.mission_id != run.mission_id]
    keep = [r for r in active if r.mission_id == run.mission_id and r.vehicle_id in run.solo
            and r.vehicle_id not in trajs]
    return others + [replace(r, mission_id=f"{r.mission_id} (commanded on its own)")
                     for r in keep], keep


class MavlinkExecution:
    """`ExecutionBackend` over MAVLink links (see the module docstring).

    ``store``/``hub``/``bus`` are the service's (status records, live stream, Zenoh); all three
    are optional so the backend also runs stand-alone (tests, demo). Without a store there is
    no ledger (``airspace`` None): every launch is then granted on its own certificate.
    """

    def __init__(self, config: ExecutionConfig, registry: VehicleRegistry | None = None, *,
                 store: Any = None, hub: Any = None, bus: Any = None,
                 link_factory: LinkFactory = make_link) -> None:
        check_rate(config.rate_hz)
        self.link_factory = link_factory
        self.config = config
        self.pilot_cfg = config.pilot()
        self.clock = Clock(config.time_scale)
        self.registry = registry if registry is not None else VehicleRegistry()
        self.store, self.hub, self.bus = store, hub, bus
        self.airspace = Airspace(store, config.time_scale, config.instance) \
            if store is not None else None
        self._lock = asyncio.Lock()  # one launch at a time: its check and its reservation
        self.links: dict[tuple[str, int], VehicleLink] = {}
        self.current: dict[str, VehicleLink] = {}  # vehicle id → its link (the registry's)
        self._closing: set[asyncio.Future] = set()
        self.runs: dict[str, MissionRun] = {}
        self.frames: dict[str, VehicleFrame] = {}  # vehicle id → the frame it was last flown in
        self._telemetry_task: asyncio.Task | None = None
        self._pending: set[asyncio.Task] = set()

    # ------------------------------------------------------------------ ExecutionBackend
    async def execute(self, plan: CertifiedPlan, *, launch: str = "now",
                      after: str | None = None) -> None:
        """Certify and reserve the whole flight of a plan the gate certified
        (`authority.flight_clearance`), mark it ``executing`` and fly it in the background;
        ServiceError (409 naming the vehicle or the other mission) otherwise."""
        if not isinstance(plan, CertifiedPlan) or not plan.verdict.ok:
            raise ServiceError(409, "only a plan certified by the execution gate can fly", "plan")
        mission_id, mission = plan.mission_id, plan.mission
        after = after or ("land" if self.config.land_at_end else "hold")
        if launch not in LAUNCH or after not in AFTER:
            raise ServiceError(422, f"launch must be one of {LAUNCH} and after one of {AFTER}",
                               "launch" if launch not in LAUNCH else "after")
        old = self.runs.get(mission_id)
        if old is not None and not old.done:
            raise ServiceError(409, f"mission {mission_id} is already executing", "status")
        run = self._new_run(mission_id, mission, set(plan.trajectories), after)
        warn_allowances(mission_id, run.vehicles)  # fw: gcs_service.allowance
        self.runs[mission_id] = run
        self._ensure_telemetry()
        try:
            await self._connect_all(run)
            positions = self._positions(run)
            timeline = await plan_timeline(plan, positions, self.config.max_approach_m,
                                           self.config.settle_s, self.config.leg_margin_m)
            for v in run.vehicles:
                v.launch_enu_m = np.asarray(positions[v.id], float)
                v.airborne = v.link.flavour.landed_state(v.link.telemetry) not in (ON_GROUND,
                                                                                   None)
                v.takeoff_enu_m = timeline.takeoff_m[v.id]
            run.mission_offset_s, run.min_separation_m = (timeline.mission_offset_s,
                                                          timeline.min_separation_m)
            t0_clock = await self._reserve(run, timeline.trajectories, launch,
                                           self.config.climb_budget_s)
        except BaseException:
            run.done = True
            raise
        self._install(run, timeline.trajectories, t0_clock, "mission")
        for v in run.vehicles:
            run.legs.setdefault(v.id, {})["approach"] = _head_json(
                timeline.trajectories[v.id], timeline.mission_offset_s)
        await self._status(mission_id, "executing", execution=run.summary())
        run.task = asyncio.create_task(self._fly(run), name=f"fly-{mission_id}")

    async def abort(self, mission_id: str, *, vehicles: Sequence[str] | None = None) -> None:
        """Stop streaming and make every vehicle of the mission hold where it is; with
        `vehicles`, only those (`command`)."""
        if vehicles is not None:
            await self.command(mission_id, "hold", vehicles)
            return
        run = self.runs.get(mission_id)
        if run is None or run.done or run.task is None:
            raise ServiceError(409, f"mission {mission_id} is not executing", "status")
        if run.abort is None:
            run.abort = AbortError("aborted by request")
            run.task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await asyncio.shield(run.task)

    async def land(self, mission_id: str, *, vehicles: Sequence[str] | None = None) -> None:
        """Land every vehicle of a completed, aborted or interrupted mission where it is
        (each column below it checked first); ``landing`` → ``landed``. With `vehicles`, only
        those, also while the mission flies (`command`)."""
        if vehicles is not None:
            await self.command(mission_id, "land", vehicles)
            return
        run = await self._resume(mission_id)
        try:
            self._some_in_the_air(run)
            for v in run.fleet():
                here = v.position_enu_m()
                if here is None:
                    raise ServiceError(409, f"{v.id}: position unknown", f"vehicles.{v.id}")
                self._check_column(run, v, here)
        except BaseException:
            run.done = True
            raise
        await self._status(mission_id, "landing")
        run.task = asyncio.create_task(self._land_all(run), name=f"land-{mission_id}")

    async def return_home(self, mission_id: str, *, launch: str = "now",
                          vehicles: Sequence[str] | None = None) -> None:
        """Fly every vehicle back to its take-off point on a planned, certified, reserved leg,
        then land it; ``returning`` → ``landed``. With `vehicles`, only those, also while the
        mission flies (`command`)."""
        if vehicles is not None:
            await self.command(mission_id, "return", vehicles, launch=launch)
            return
        run = await self._resume(mission_id)
        try:
            self._some_in_the_air(run)
            fleet = run.fleet()
            missing = [v.id for v in fleet if v.takeoff_enu_m is None]
            if missing:
                raise ServiceError(409, f"{missing[0]}: its launch point is not known",
                                   f"vehicles.{missing[0]}")
            trajs = await self._plan_return(run, fleet)
            t0_clock = await self._reserve(run, trajs, launch, self._mode_lead_s())
        except BaseException:
            run.done = True
            raise
        self._install(run, trajs, t0_clock, "return")
        await self._status(mission_id, "returning")
        run.task = asyncio.create_task(self._fly_return(run), name=f"return-{mission_id}")

    # ------------------------------------------------------------------ one vehicle at a time
    async def command(self, mission_id: str, what: str, vehicles: Sequence[str], *,
                      launch: str = "now") -> None:
        """Hold, land or return only `vehicles` of the mission; the others go on with what
        they do (the fleet's timeline, or their hold).

        Each commanded vehicle leaves the fleet's timeline for a leg of its own, planned from
        where it comes to rest braking (`pilot.stopping_point`) and certified, exactly, against
        every other claim — the rest of its fleet (their timelines, and the columns they will
        land down), the vehicles commanded before, and every other mission's reservations —
        then reserved for it alone: "hold" holds that spot; "land" lands down the column
        below it (checked against the obstacles first); "return" flies a planned leg back to
        its take-off point (``launch: earliest``: delayed until it is separated) and lands.
        Refused, with nothing sent: 422 for a vehicle the mission does not have; 409 for one
        that has landed, one already doing that, a leg that is not certified (naming why), and
        while the fleet is not streaming its timeline (connecting, take-off, landing).
        A mission that was not flying (completed, aborted, interrupted) becomes ``returning``
        or ``landing`` meanwhile; a flying one stays as it is. Either ends ``landed`` once every
        vehicle is on the ground, else as it was (``completed`` after a flight)."""
        if what not in ("hold", "land", "return"):
            raise ServiceError(422, f"unknown command {what!r}", "command")
        if launch not in LAUNCH:
            raise ServiceError(422, f"launch must be one of {LAUNCH}", "launch")
        ids = self._known_vehicles(mission_id, vehicles)
        run = self.runs.get(mission_id)
        resumed = run is None or run.done
        if resumed:
            run = await self._resume(mission_id)
            for v in run.fleet():  # held where they are (pilotless), by the hold they are in
                here = v.position_enu_m()
                run.solo[v.id] = "holding"
                run.solo_claims[v.id] = [] if here is None else [self._hover_claim(run, v, here)]
        assert run is not None
        try:
            apply = await self._plan_command(run, what, ids, launch)
        except BaseException:
            if resumed:
                run.done = True
            raise
        for vid in ids:  # a hold stops a vehicle's own return or landing
            task = run.solo_tasks.get(vid)
            if task is not None and not task.done():
                task.cancel()
                await asyncio.gather(task, return_exceptions=True)
        apply()
        for v in run.vehicles:  # /v1/vehicles says it at once, not at the next report
            if v.id in ids:
                self._report(v.link, self.clock.now())
        if what == "hold":  # answered once each vehicle was told to hold, as the fleet's abort
            await asyncio.gather(*(asyncio.shield(run.solo_tasks[vid]) for vid in ids),
                                 return_exceptions=True)
        if resumed:
            rec = self.store.get(mission_id) if self.store is not None else None
            status = {"return": "returning", "land": "landing"}.get(what) or (
                rec.status if rec is not None else "completed")
            run.phase = "holding"
            run.task = asyncio.create_task(self._guarded(run, _idle, status),
                                           name=f"commands-{mission_id}")
            await self._status(mission_id, status, execution=run.summary())
        else:
            rec = self.store.get(mission_id) if self.store is not None else None
            if rec is not None:
                await self._status(mission_id, rec.status, error=rec.error,
                                   execution=run.summary())

    def _known_vehicles(self, mission_id: str, vehicles: Sequence[str]) -> list[str]:
        run = self.runs.get(mission_id)
        if run is not None:
            mission = run.mission
        else:
            rec = self.store.get(mission_id) if self.store is not None else None
            if rec is None:
                raise ServiceError(409, f"mission {mission_id} has never flown", "status")
            mission = parse_stored_mission(rec.document)
        known = [v.id for v in mission.vehicles]
        if not vehicles:
            raise ServiceError(422, "vehicles is empty: name at least one vehicle, or leave it "
                               "out for the whole fleet", "vehicles")
        out: list[str] = []
        for k, vid in enumerate(vehicles):
            if vid not in known:
                raise ServiceError(422, f"mission {mission_id} has no vehicle {vid!r} (its "
                                   f"vehicles: {', '.join(known)})", f"vehicles[{k}]")
            if vid not in out:
                out.append(vid)
        return out

    async def _plan_command(self, run: MissionRun, what: str, ids: list[str],
                            launch: str) -> Callable[[], None]:
        """Check and plan the command for `ids` (ServiceError, nothing sent, if refused);
        returns what carries it out (reserves, then starts each vehicle's task)."""
        def streaming() -> bool:  # or holding, done: the fleet's vehicles may leave it
            return not run.done and (run.fleet_done or (run.timeline_ready and run.phase in (
                "approach", "mission", "return")))
        vs = [v for v in run.vehicles if v.id in ids]
        before = {v.id: run.solo.get(v.id) for v in vs}
        for v in vs:
            state = run.solo.get(v.id)
            if state == "landed" or (state is None and _on_ground(v)):
                raise ServiceError(409, f"{v.id} has landed: nothing to {what}",
                                   f"vehicles.{v.id}")
            if state is None and not streaming():
                raise ServiceError(409, f"mission {run.mission_id} is in {run.phase}: a vehicle "
                                   "can be commanded on its own while the fleet flies its "
                                   "timeline (approach, mission, return) or once it holds; "
                                   "abort holds the whole fleet now", f"vehicles.{v.id}")
            if state == DOING[what] or (state is None and what == "hold" and run.fleet_done
                                        and run.phase == "holding"):
                state = DOING[what]
                raise ServiceError(409, f"{v.id} is already {state}", f"vehicles.{v.id}")
            if state in ("returning", "landing") and what != "hold":
                raise ServiceError(409, f"{v.id} is {state}: hold it first", f"vehicles.{v.id}")
            if v.position_enu_m() is None or v.frame is None:
                raise ServiceError(409, f"{v.id}: position unknown", f"vehicles.{v.id}")
            if what == "return" and v.takeoff_enu_m is None:
                raise ServiceError(409, f"{v.id}: its launch point is not known",
                                   f"vehicles.{v.id}")
        now = self.clock.now()
        stops: dict[str, np.ndarray] = {}
        brake: dict[str, list[Reservation]] = {}
        for v in vs:
            here = v.position_enu_m()
            assert here is not None
            moving = run.solo.get(v.id) in (None, "returning")
            vel = v.link.telemetry.velocity_ned_m_s if moving else None
            stop = pilot.stopping_point(here, vel, self.pilot_cfg.hold_brake_m_s2)
            if run.solo.get(v.id) == "holding" and run.solo_claims.get(v.id):
                stop = run.solo_claims[v.id][-1].trajectory.end_m  # where it holds
            stops[v.id] = stop
            speed = 0.0 if vel is None else math.hypot(vel[0], vel[1])
            brake[v.id] = segment_claims(run.mission_id, v.id, v.spec.radius_m,
                                         run.mission.planner.safety_margin_m, run.origin, here,
                                         stop, now, now + speed / self.pilot_cfg.hold_brake_m_s2
                                         + BRAKE_SLACK_S)
        if what == "land":
            for v in vs:
                self._check_column(run, v, stops[v.id])
        trajs: dict[str, PiecewisePolynomial] = {}
        if what == "return":
            targets = {v.id: v.takeoff_enu_m for v in vs}
            trajs = await plan_return(_only(run.mission, stops), stops,
                                      targets, self.config.leg_margin_m)  # type: ignore[arg-type]
        brake_s = max((c.t_end_s - now for cs in brake.values() for c in cs
                       if c.t_end_s is not None), default=0.0)
        lead = self.config.start_lead_s + self._mode_lead_s() + brake_s
        leg_t0 = [now + lead]  # the return legs' start (clock s), set when decided

        def claims(delay_s: float) -> dict[str, list[Reservation]]:
            out = {}
            for v in vs:
                cs = list(brake[v.id])
                if what == "return":
                    tr = trajs[v.id]
                    leg = PiecewisePolynomial(tr.durations_s, tr.coefficients,
                                              leg_t0[0] + delay_s)
                    cs.append(self._claim(run, v, chain([leg], now)))
                    cs += self._column(run, v, leg.end_m, leg.end_time_s)
                else:
                    cs.append(self._hover_claim(run, v, stops[v.id], now))
                    if what == "land":
                        cs += self._column(run, v, stops[v.id], now)
                out[v.id] = cs
            return out

        async def decide() -> tuple[dict[str, list[Reservation]], float]:
            for v in vs:  # the flight went on while the leg was planned: check again
                if run.done or run.solo.get(v.id) != before[v.id] or (
                        before[v.id] is None and not streaming()):
                    raise ServiceError(409, f"{v.id}: the mission went on to {run.phase} while "
                                       f"its {what} was planned; command it again",
                                       f"vehicles.{v.id}")
            leg_t0[0] = max(leg_t0[0], self.clock.now() + lead)  # planning took its time
            others = self._claims_besides(run, set(ids))
            if self.airspace is not None:
                to_clock = self.clock.now() - self.airspace.now_s()
                others += [r.shifted(to_clock) for r in self.airspace.active()
                           if r.mission_id != run.mission_id]

            def why(delay_s: float) -> str | None:
                cs = [c for group in claims(delay_s).values() for c in group]
                return first_conflict(cs, others, same_mission=True) or \
                    first_conflict(cs, cs, same_mission=True)

            reason = await asyncio.to_thread(why, 0.0)
            delay = 0.0
            if reason is not None:
                if what != "return" or launch != "earliest":
                    hint = "; retry later or return it with \"launch\": \"earliest\"" \
                        if what == "return" else ""
                    raise ServiceError(409, f"cannot {what} {', '.join(ids)}: {reason}{hint}",
                                       f"vehicles.{ids[0]}")
                found = await asyncio.to_thread(
                    _earliest, lambda d: [c for g in claims(d).values() for c in g], others,
                    self.config.earliest_step_s, self.config.earliest_horizon_s)
                if found is None or await asyncio.to_thread(why, found) is not None:
                    raise ServiceError(409, f"cannot return {', '.join(ids)} within "
                                       f"{self.config.earliest_horizon_s:g} s: {reason}",
                                       f"vehicles.{ids[0]}")
                delay = found
            chosen = claims(delay)
            if self.airspace is not None:
                to_ledger = self.airspace.now_s() - self.clock.now()
                for vid, cs in chosen.items():
                    self.airspace.replace_vehicle(run.mission_id, vid,
                                                  [c.shifted(to_ledger) for c in cs])
            return chosen, delay

        if self.airspace is not None:
            async with self._lock, self.airspace.decision():
                chosen, delay = await decide()
        else:
            async with self._lock:
                chosen, delay = await decide()

        def apply() -> None:
            for v in vs:
                run.solo_claims[v.id] = chosen[v.id]
                if what == "hold":
                    run.solo[v.id] = "holding"
                    task = self._hold_at(v, stops[v.id])
                elif what == "land":
                    run.solo[v.id] = "landing"
                    task = self._solo_land(run, v, stops[v.id])
                else:
                    run.solo[v.id] = "returning"
                    tr = trajs[v.id]
                    run.legs.setdefault(v.id, {})["return"] = tr.to_json()
                    task = self._solo_return(run, v, tr, leg_t0[0] + delay)
                run.solo_tasks[v.id] = asyncio.create_task(self._solo(run, v, task),
                                                           name=f"{what}-{v.id}")
        return apply

    def _claim(self, run: MissionRun, v: VehicleRun, traj: PiecewisePolynomial,
               t_end_s: float | None = None, part: str = "flight") -> Reservation:
        return Reservation(run.mission_id, v.id, v.spec.radius_m,
                           run.mission.planner.safety_margin_m, run.origin, traj, t_end_s,
                           self.config.instance, part)

    def _hover_claim(self, run: MissionRun, v: VehicleRun, point_m: np.ndarray,
                     t_s: float | None = None) -> Reservation:
        """The vehicle holding `point_m` from `t_s` (clock s, default now), open."""
        return self._claim(run, v, hover(point_m, self.clock.now() if t_s is None else t_s))

    def _column(self, run: MissionRun, v: VehicleRun, top_m: np.ndarray,
                t_s: float) -> list[Reservation]:
        """The column below `top_m` to the ground, claimed from `t_s` (clock s), open."""
        ground = float(run.mission.map.bounds.min_m[2])
        cols = column_claims(run.mission_id, v.id, v.spec.radius_m,
                             run.mission.planner.safety_margin_m, run.origin,
                             (top_m[0], top_m[1], ground), top_m, t_s, math.inf,
                             self.config.instance)
        return [replace(c, t_end_s=None) for c in cols]

    def _claims_besides(self, run: MissionRun, ids: set[str]) -> list[Reservation]:
        """The mission's claims of every vehicle not in `ids` (clock s): the fleet's
        timelines (and the column each lands down after it, if it lands), the claims of the
        vehicles commanded on their own."""
        out: list[Reservation] = []
        now = self.clock.now()
        lands = run.timeline_phase == "return" or run.after == "land"
        for v in run.vehicles:
            if v.id in ids or _on_ground(v):
                continue
            if v.id in run.solo:
                out += run.solo_claims.get(v.id, [])
                continue
            tr = run.trajectories.get(v.id)
            if tr is None or run.t0_s is None:
                here = v.position_enu_m()
                if here is not None:
                    out.append(self._hover_claim(run, v, here))
                continue
            placed = PiecewisePolynomial(tr.durations_s, tr.coefficients, run.t0_s)
            out.append(self._claim(run, v, chain([placed], now) if run.t0_s >= now else placed))
            if lands:
                out += self._column(run, v, placed.end_m, placed.end_time_s)
        return out

    def _check_column(self, run: MissionRun, v: VehicleRun, here: np.ndarray) -> None:
        ground = float(run.mission.map.bounds.min_m[2])
        clear = column_clearance_m(run.mission.map, here[:2], ground, float(here[2]))
        if clear < v.spec.radius_m:
            raise ServiceError(409, f"{v.id}: an obstacle is {clear:.2f} m from the column "
                               "below it; it cannot land here — use return",
                               f"vehicles.{v.id}")

    def _some_in_the_air(self, run: MissionRun) -> None:
        if not run.fleet():
            raise ServiceError(409, f"every vehicle of mission {run.mission_id} has landed",
                               "status")

    async def _solo(self, run: MissionRun, v: VehicleRun, body: Any) -> None:
        """A vehicle's own command; its failure aborts the mission (every vehicle holds)."""
        try:
            await body
        except asyncio.CancelledError:
            raise
        except FencedError as exc:
            _fenced(run, exc)
        except AbortError as exc:
            self._fail(run, exc)
        except CommandRefusedError as exc:
            self._fail(run, AbortError(f"refused command: {exc}", f"vehicles.{v.id}"))
        except (LinkError, TimeoutError) as exc:
            self._fail(run, AbortError(f"{v.id}: link failure: {exc or 'timeout'}",
                                       f"vehicles.{v.id}"))
        except Exception as exc:
            log.exception("mission %s: %s's command failed", run.mission_id, v.id)
            self._fail(run, AbortError(f"internal error: {exc}", f"vehicles.{v.id}"))

    async def _hold_at(self, v: VehicleRun, point_m: np.ndarray) -> None:
        """Stop streaming to the vehicle and hold it, pilotless, at `point_m` (its stopping
        point, certified and reserved)."""
        v.streaming = False
        assert v.frame is not None
        try:
            await asyncio.wait_for(v.link.hold(hold_setpoint(v.frame, point_m)),
                                   v.link.clock.to_wall(HOLD_CONFIRM_S))
        except (CommandRefusedError, LinkError, TimeoutError) as exc:
            log.warning("%s: hold not confirmed: %s", v.id, exc)

    async def _solo_land(self, run: MissionRun, v: VehicleRun, point_m: np.ndarray) -> None:
        await self._hold_at(v, point_m)
        tel = v.link.telemetry
        await pilot.until(v, "rest at its landing spot", lambda: tel.velocity_ned_m_s is not None
                          and math.hypot(*tel.velocity_ned_m_s[:2]) < 0.3,
                          self.pilot_cfg.step_timeout_s)
        await self._land_one(run, v)

    async def _land_one(self, run: MissionRun, v: VehicleRun) -> None:
        run.solo[v.id] = "landing"
        await pilot.land(v, self.pilot_cfg)
        if self.airspace is not None:
            self.airspace.end(run.mission_id, v.id)
        run.solo_claims[v.id] = []
        run.solo[v.id] = "landed"  # /v1/vehicles says so; the mission's record at its end

    async def _solo_return(self, run: MissionRun, v: VehicleRun, traj: PiecewisePolynomial,
                           t0: float) -> None:
        """Stream the vehicle's own return leg from `t0` (clock s; its start before), then
        land it down its take-off column."""
        assert v.frame is not None
        v.sampler = SetpointSampler(traj, v.frame, self.config.yaw_mode)  # type: ignore[arg-type]
        v.hold_sp = v.sampler.at(0.0)
        v.last_pos_s = None
        streamer = asyncio.create_task(self._stream_one(run, v, t0, traj.end_time_s))
        try:
            await pilot.enter_setpoint_mode(v, self.pilot_cfg)
            if self.clock.now() > t0:
                raise AbortError(f"{v.id}: the setpoint mode took longer than its return's "
                                 "lead", f"vehicles.{v.id}")
            await streamer
        finally:
            streamer.cancel()
        await pilot.hold_at_end(v)
        await self._land_one(run, v)

    async def _stream_one(self, run: MissionRun, v: VehicleRun, t0: float,
                          t_end_s: float) -> None:
        """One vehicle's leg on absolute deadlines (missed ticks skipped); the leg's start
        until `t0`, then the leg, until its end plus ``settle_s``."""
        period = 1.0 / self.config.rate_hz
        pub_every = max(1, round(self.config.rate_hz / self.config.setpoint_publish_hz))
        base, k = self.clock.now(), 0
        v.streaming = True
        assert v.sampler is not None
        while True:
            await self.clock.sleep_until(base + k * period)
            now = self.clock.now()
            k = max(k, int((now - base) / period))
            if now > t0 + t_end_s + self.config.settle_s:
                return
            sp = v.sampler.at(now - t0) if now >= t0 else v.hold_sp
            if sp is not None:
                v.last_sp = sp
                v.link.send_setpoint_nowait(sp)
                if k % pub_every == 0:
                    self._publish(f"vehicles/{v.id}/setpoint", {"id": v.id, **sp.view()})
            if now >= t0:
                self._track(run, v, t0, t_end_s, "return")
            k += 1

    async def recover(self, reason: str = "the service restarted during the flight",
                      only: Collection[str] | None = None) -> list[str]:
        """At start: take back every mission found executing (a dead service's), hold every
        vehicle where it is, mark the mission ``interrupted``. Returns their ids.
        ``only``: just these missions (a takeover, `gcs_service.takeover`); else those owned by
        no other instance (several instances on one database)."""
        if self.store is None:
            return []
        taken = []
        for rec in self.store.list(limit=1000):
            if rec.status not in ("executing", "returning", "landing"):
                continue
            if (rec.id not in only) if only is not None else \
                    getattr(rec, "owner", None) not in (None, self.config.instance):
                continue  # another live instance flies it (gcs_service.takeover)
            taken.append(rec.id)
            try:
                run = await self._resume(rec.id, allow=(rec.status,))
                await asyncio.gather(*(self._hold_and_reserve(run, v) for v in run.vehicles))
                run.phase, run.done = "holding", True
                why = f"{reason} ({rec.status}); every " \
                    "vehicle was told to hold where it is"
            except (ServiceError, AbortError, LinkError) as exc:
                why = f"{reason} and could not reach the " \
                    f"fleet: {getattr(exc, 'message', exc)}"
            log.warning("mission %s interrupted: %s", rec.id, why)
            await self._status(rec.id, "interrupted", error={"field": "status", "message": why})
        return taken

    async def close(self) -> None:
        """Abort running missions, stop the telemetry feed, close every link."""
        for run in list(self.runs.values()):
            if not run.done and run.task is not None:
                run.abort = run.abort or AbortError("service shutting down")
                run.task.cancel()
                with contextlib.suppress(asyncio.CancelledError, Exception):
                    await run.task
        if self._telemetry_task is not None:
            self._telemetry_task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._telemetry_task
        for link in self.links.values():
            await pilot.close_quietly(link)
        self.links.clear()

    async def wait(self, mission_id: str) -> MissionRun:
        """Wait until the mission's current task ends."""
        run = self.runs[mission_id]
        if run.task is not None:
            with contextlib.suppress(asyncio.CancelledError):
                await asyncio.shield(run.task)
        return run

    def _mode_lead_s(self) -> float:
        """Time to (re-)enter the setpoint mode before a timeline: PX4's pre-stream and a
        mode change or two (clock s)."""
        return self.config.prestream_s + 4.0

    # ------------------------------------------------------------------ building a run
    def _new_run(self, mission_id: str, mission: Mission, planned: set[str] | None,
                 after: str) -> MissionRun:
        """The run of `mission`'s vehicles (each with its link); `planned`: the vehicle ids
        the plan has trajectories for (None: no plan, e.g. after a restart)."""
        busy = {id(v.link) for r in self.runs.values() if not r.done and r.mission_id !=
                mission_id for v in r.vehicles}
        vehicles = []
        for i, spec in enumerate(mission.vehicles):
            if spec.link is None:
                raise ServiceError(409, f"vehicle {spec.id} has no link; add "
                                   "{\"url\", \"system_id\", \"autopilot\"} to fly it",
                                   f"vehicles[{i}].link")
            if planned is not None and spec.id not in planned:
                raise ServiceError(409, f"the plan has no trajectory for {spec.id}",
                                   f"vehicles[{i}]")
            try:
                link = self._link(spec.id, spec.link)
            except ValueError as exc:
                raise ServiceError(422, str(exc), f"vehicles[{i}].link.url") from exc
            if id(link) in busy:
                raise ServiceError(409, f"vehicle {spec.id} is flying another mission",
                                   f"vehicles[{i}]")
            vehicles.append(VehicleRun(spec.id, link, spec))
        if not vehicles:
            raise ServiceError(409, "the mission has no vehicles to fly", "vehicles")
        return MissionRun(mission_id, mission, vehicles, after)

    async def _resume(self, mission_id: str, allow: tuple[str, ...] = RESUMABLE) -> MissionRun:
        """The run of a mission that is not flying now, with its links connected: the one in
        memory, or one rebuilt from the store (after a restart)."""
        rec = self.store.get(mission_id) if self.store is not None else None
        run = self.runs.get(mission_id)
        status = rec.status if rec is not None else ("completed" if run and run.done else None)
        if run is not None and not run.done:
            raise ServiceError(409, f"mission {mission_id} is {run.phase}: abort it first",
                               "status")
        if status not in allow:
            raise ServiceError(409, f"mission {mission_id} is {status}, not one of {allow}",
                               "status")
        if run is None:
            assert rec is not None
            mission = parse_stored_mission(rec.document)
            run = self._new_run(mission_id, mission, None, "hold")
            ex = (rec.summary or {}).get("execution") or {}
            for v in run.vehicles:
                for key, attr in (("launch_enu_m", "launch_enu_m"),
                                  ("takeoff_enu_m", "takeoff_enu_m")):
                    p = (ex.get(key) or {}).get(v.id)
                    if p is not None:
                        setattr(v, attr, np.asarray(p, float))
            self.runs[mission_id] = run
        run.done, run.abort, run.task = False, None, None
        run.solo_tasks, run.solo_claims, run.fleet_done = {}, {}, False
        run.rest_status = (rec.status, rec.error) if rec is not None else None
        self._ensure_telemetry()
        try:
            await self._connect_all(run)
        except BaseException:
            run.done = True
            raise
        # the vehicles on the ground stay there; the fleet is the rest
        run.solo = {v.id: "landed" for v in run.vehicles if _on_ground(v)}
        return run

    async def _connect_all(self, run: MissionRun) -> None:
        run.phase = "connecting"
        try:
            await asyncio.gather(*(pilot.connect(v, self.pilot_cfg) for v in run.vehicles))
        except AbortError as exc:
            raise ServiceError(409, f"cannot reach the fleet: {exc.message}", exc.field) \
                from None
        self._frames(run)

    def _frames(self, run: MissionRun) -> None:
        """Each vehicle's frame: the mission's origin (else the first vehicle's EKF origin)
        against its own EKF origin, by its firmware's projection."""
        first = run.vehicles[0].link.telemetry.origin
        assert first is not None
        origin = run.origin or first
        for v in run.vehicles:
            off = self.config.vehicle_offsets_ned_m.get(v.id)
            if off is not None:
                v.frame = VehicleFrame((float(off[0]), float(off[1]), float(off[2])), origin)
            else:
                assert v.link.telemetry.origin is not None
                v.frame = v.link.flavour.frame(origin, v.link.telemetry.origin)
            self.frames[v.id] = v.frame  # the registry shows positions in the newest frame
            v.link.use_global_setpoints(origin if self.config.global_setpoints
                                        and run.origin is not None else None)

    async def _plan_return(self, run: MissionRun, fleet: Sequence[VehicleRun]
                           ) -> dict[str, PiecewisePolynomial]:
        """Certified legs for `fleet` from where they are to their take-off points."""
        ids = {v.id for v in fleet}
        positions = {k: p for k, p in self._positions(run).items() if k in ids}
        targets = {v.id: v.takeoff_enu_m for v in fleet}
        return await plan_return(_only(run.mission, positions), positions,
                                 targets,  # type: ignore[arg-type]
                                 self.config.leg_margin_m)

    def _positions(self, run: MissionRun) -> dict[str, np.ndarray]:
        out = {}
        for v in run.vehicles:
            p = v.position_enu_m()
            if p is None:
                raise ServiceError(409, f"{v.id}: no position", f"vehicles.{v.id}")
            out[v.id] = p
        return out

    async def _reserve(self, run: MissionRun, trajs: dict[str, PiecewisePolynomial],
                       launch: str, climb_s: float) -> float:
        """Check the run's claims (its timelines from now + lead + climb_s) against the
        ledger, delay them (``earliest``) or refuse; reserve. Returns the clock time of the
        timelines' t = 0."""
        lead = self.config.start_lead_s + climb_s
        if self.airspace is None:
            return self.clock.now() + lead
        async with self._lock, self.airspace.decision():  # the ledger, all instances
            stale = moved_since_planned(self._positions(run), trajs)  # after a wait for it
            if stale is not None:
                raise ServiceError(409, stale, "launch")
            now_l = self.airspace.now_s()
            to_clock = self.clock.now() - now_l
            others, keep = _split_ledger(run, self.airspace.active(now_l), trajs)

            def claims(delay_s: float) -> list[Reservation]:
                return _ledger_claims(run, trajs, now_l + lead + delay_s, now_l, delay_s)

            why = first_conflict(claims(0.0), others)
            delay = 0.0
            if why is not None:
                if launch != "earliest":
                    raise ServiceError(409, f"the airspace is reserved: {why}; retry later or "
                                       "launch with \"launch\": \"earliest\"", "launch")
                found = await asyncio.to_thread(_earliest, claims, others,
                                                self.config.earliest_step_s,
                                                self.config.earliest_horizon_s)
                if found is None:
                    raise ServiceError(409, f"the airspace stays reserved for the next "
                                       f"{self.config.earliest_horizon_s:g} s: {why}", "launch")
                delay = found
            self.airspace.reserve(run.mission_id, claims(delay) + keep)
            run.launch_delay_s = delay
            return now_l + lead + delay + to_clock

    def _install(self, run: MissionRun, trajs: dict[str, PiecewisePolynomial], t0_clock: float,
                 phase: str) -> None:
        if phase == "return":
            for vid, tr in trajs.items():
                run.legs.setdefault(vid, {})["return"] = tr.to_json()
        for v in run.vehicles:
            if v.id not in trajs:
                continue
            assert v.frame is not None
            v.sampler = SetpointSampler(trajs[v.id], v.frame, self.config.yaw_mode)  # type: ignore[arg-type]
            v.last_pos_s = None
        run.t0_s = t0_clock
        run.timeline_ready = False
        run.t_end_s = max(t.end_time_s for t in trajs.values())
        run.timeline_phase = phase
        run.trajectories = dict(trajs)

    # ------------------------------------------------------------------ flights
    async def _fly(self, run: MissionRun) -> None:
        async def body() -> None:
            assert run.t0_s is not None
            climb_at = run.t0_s - self.config.start_lead_s - self.config.climb_budget_s
            if self.clock.now() < climb_at:
                run.phase = "waiting to launch"
                await self.clock.sleep_until(climb_at)
            run.phase = "take-off"
            await self._streaming(run, pilot.climb_to_takeoff_point,
                                  f"take-off took longer than its reserved "
                                  f"{self.config.climb_budget_s:g} s; holding at the take-off "
                                  "points")
            await self._after(run, run.after)
        await self._guarded(run, body, "completed")

    async def _fly_return(self, run: MissionRun) -> None:
        async def body() -> None:
            run.phase = "return"
            await self._streaming(run, pilot.enter_setpoint_mode,
                                  "the setpoint mode took longer than the return's lead")
            await self._after(run, "land")
        await self._guarded(run, body, "landed")

    async def _land_all(self, run: MissionRun) -> None:
        async def body() -> None:
            await self._after(run, "land")
        await self._guarded(run, body, "landed")

    async def _streaming(self, run: MissionRun,
                         step: Callable[[VehicleRun, PilotConfig], Any], late: str) -> None:
        """Start the stream (the hold setpoint until t0), run `step` on every vehicle, check
        it ended before t0 (else AbortError `late`), then stream the timeline to its end."""
        streamer = asyncio.create_task(self._stream_timeline(run))
        steps = asyncio.ensure_future(asyncio.gather(*(step(v, self.pilot_cfg)
                                                       for v in run.fleet())))
        try:
            assert run.t0_s is not None
            budget = max(0.0, self.clock.to_wall(run.t0_s - self.clock.now()))
            done, _ = await asyncio.wait({steps}, timeout=budget)
            if not done:  # past the booked start: claim only where each vehicle waits
                self._claim_waiting_points(run)
            await steps
            await self._rebook(run, late)
            run.timeline_ready = True
            await streamer
        finally:
            steps.cancel()
            streamer.cancel()

    def _claim_landing_columns(self, run: MissionRun, vehicles: list[VehicleRun]) -> None:
        """Before landing: each vehicle also claims the column below it (open, until it has
        landed and its claims end)."""
        if self.airspace is None:
            return
        ground = float(run.mission.map.bounds.min_m[2])
        now = self.airspace.now_s()
        for v in vehicles:
            here = v.position_enu_m()
            if here is None:
                continue
            cols = column_claims(run.mission_id, v.id, v.spec.radius_m,
                                 run.mission.planner.safety_margin_m, run.origin,
                                 (here[0], here[1], ground), here, now, math.inf)
            self.airspace.add(run.mission_id, v.id, [replace(c, t_end_s=None) for c in cols])

    def _claim_waiting_points(self, run: MissionRun) -> None:
        """The fleet is not ready at its booked start: from now on each vehicle's claim is the
        point it waits at (its timeline's start), open, until `_rebook` books the timeline
        again — not the timeline it is not flying."""
        if self.airspace is None:
            return
        for v in run.fleet():
            tr = run.trajectories.get(v.id)
            if tr is not None:
                self.airspace.hold(run.mission_id, v.id, tr.start_m, v.spec.radius_m,
                                   run.mission.planner.safety_margin_m, run.origin)

    async def _rebook(self, run: MissionRun, late: str) -> None:
        """Every vehicle is ready: start the timeline `start_lead_s` from now if the ledger
        allows it (re-reserved), else keep the booked start if it is still ahead, else the
        earliest separated start (the vehicles hold meanwhile, which their claims cover)."""
        assert run.t0_s is not None
        for v in run.fleet():
            v.airborne = True  # at their take-off points now: their claims start at once
        lead = self.config.start_lead_s
        if self.airspace is None:
            run.t0_s = self.clock.now() + lead
            return
        async with self._lock, self.airspace.decision():  # the ledger, all instances
            now_l = self.airspace.now_s()
            to_clock = self.clock.now() - now_l
            others, keep = _split_ledger(run, self.airspace.active(now_l), run.trajectories)

            def claims(delay_s: float) -> list[Reservation]:
                return _ledger_claims(run, run.trajectories, now_l + lead + delay_s, now_l,
                                      delay_s)

            if first_conflict(claims(0.0), others) is None:
                delay: float | None = 0.0
            elif run.t0_s > self.clock.now() + lead:
                return  # the booked start still holds
            else:
                delay = await asyncio.to_thread(_earliest, claims, others,
                                                self.config.earliest_step_s,
                                                self.config.earliest_horizon_s)
            if delay is None:
                raise AbortError(f"{late}, and the airspace is reserved since")
            self.airspace.reserve(run.mission_id, claims(delay) + keep)
            run.t0_s = now_l + lead + delay + to_clock

    async def _after(self, run: MissionRun, what: str) -> None:
        fleet = run.fleet()  # not those commanded one by one meanwhile
        if not fleet:
            return
        if what == "return":
            # the stream has ended: hold each vehicle explicitly (pilotless) while the way
            # back is planned, rather than leave it to the autopilot's setpoint-loss failsafe
            run.phase = "holding"
            await asyncio.gather(*(pilot.hold_at_end(v) for v in fleet))
            fleet = run.fleet()
            trajs = await self._plan_return(run, fleet)
            t0 = await self._reserve(run, trajs, "earliest", self._mode_lead_s())
            self._install(run, trajs, t0, "return")
            run.phase = "return"
            await self._streaming(run, pilot.enter_setpoint_mode,
                                  "the setpoint mode took longer than the return's lead")
            what = "land"
        if what == "land":
            run.phase = "landing"
            fleet = run.fleet()
            self._claim_landing_columns(run, fleet)
            failed = await pilot.land_all(fleet, self.pilot_cfg)
            for v in fleet:
                if v.id not in failed and self.airspace is not None:
                    self.airspace.end(run.mission_id, v.id)
            if failed:
                raise AbortError(f"landing not confirmed by {', '.join(failed)}",
                                 f"vehicles.{failed[0]}")
            run.phase = "landed"
        else:
            await asyncio.gather(*(pilot.hold_at_end(v) for v in run.fleet()))
            run.phase = "holding"

    async def _guarded(self, run: MissionRun, body: Callable[[], Any], final: str) -> None:
        """Run a flight body under the watchdog, then wait for the vehicles commanded one by
        one; any failure → every vehicle holds. The mission ends ``landed`` once every vehicle
        is on the ground, else `final` (or the status it was resumed from)."""
        watchdog = asyncio.create_task(self._watchdog(run))
        try:
            await body()
            run.fleet_done = True
            while True:  # the per-vehicle commands (more may come while these fly)
                pending = [t for t in run.solo_tasks.values() if not t.done()]
                if not pending:
                    break
                await asyncio.wait(pending)
            run.done = True
            states = run.vehicle_states()
            error = None
            if all(st == "landed" for st in states.values()):
                final_status = run.phase = "landed"
            elif run.rest_status is not None:
                final_status, error = run.rest_status
                down = [k for k, st in states.items() if st == "landed"]
                if error and down:  # say what changed since, not the same alarm again
                    error = {**error, "message": f"{error.get('message')} — since then "
                             f"{', '.join(down)} landed; the others hold"}
            else:
                final_status = final if final != "landed" else "completed"
            await self._status(run.mission_id, final_status, error=error,
                               execution=run.summary())
        except FencedError as exc:  # another instance took the mission over: hands off
            _fenced(run, exc)
        except (asyncio.CancelledError, AbortError, LinkError, TimeoutError) as exc:
            if isinstance(exc, AbortError):
                run.abort = exc
            elif isinstance(exc, CommandRefusedError):
                run.abort = AbortError(f"refused command: {exc}", f"vehicles.{exc.vehicle}")
            elif isinstance(exc, LinkError | TimeoutError):
                run.abort = AbortError(f"link failure: {exc or 'timeout'}")
            run.abort = run.abort or AbortError("aborted")
            await self._abort_all(run)
        except Exception as exc:
            log.exception("mission %s: execution failed", run.mission_id)
            run.abort = AbortError(f"internal error: {exc}")
            await self._abort_all(run)
        finally:
            watchdog.cancel()

    async def _abort_all(self, run: MissionRun) -> None:
        assert run.abort is not None
        log.warning("mission %s aborted: %s", run.mission_id, run.abort.message)
        for task in run.solo_tasks.values():  # the vehicles commanded one by one hold too
            task.cancel()
        await asyncio.gather(*run.solo_tasks.values(), return_exceptions=True)
        for vid, st in list(run.solo.items()):
            if st != "landed":
                del run.solo[vid]
        try:
            await asyncio.gather(*(self._hold_and_reserve(run, v) for v in run.vehicles))
        except FencedError as exc:  # taken over meanwhile: the new owner holds them
            return _fenced(run, exc)
        run.done = True
        run.phase = "holding"
        if not run.fleet():  # every vehicle had landed
            run.phase = "landed"
        await self._status(run.mission_id, "aborted",
                           error={"field": run.abort.field, "message": run.abort.message},
                           execution=run.summary())

    async def _hold_and_reserve(self, run: MissionRun, v: VehicleRun) -> None:
        """Hold where it is; from now on its claim is that spot (or none, on the ground)."""
        here = await pilot.hold_here(v)
        if self.airspace is None:
            return
        if here is None:
            self.airspace.end(run.mission_id, v.id)
        else:
            self.airspace.hold(run.mission_id, v.id, here, v.spec.radius_m,
                               run.mission.planner.safety_margin_m, run.origin)

    # ------------------------------------------------------------------ links and status
    def _link(self, vehicle_id: str, spec: LinkSpec) -> VehicleLink:
        key = (spec.url, spec.system_id)
        if key not in self.links:
            self.links[key] = self.link_factory(vehicle_id, spec, self.clock,
                                                gcs_system_id=self.config.gcs_system_id,
                                                signing_secret=self.config.signing_secret)
        link = self.links[key]
        link.vehicle_id = vehicle_id
        old = self.current.get(vehicle_id)
        busy = {id(v.link) for r in self.runs.values() if not r.done for v in r.vehicles}
        if old is not None and old is not link and id(old) not in busy:
            # the vehicle id now names another endpoint: retire the old link
            for k, lk in list(self.links.items()):
                if lk is old:
                    del self.links[k]
            self._closing.add(asyncio.ensure_future(old.close()))
        if old is not link:  # forget what the previous endpoint reported under this id
            self.registry.update(VehicleState(vehicle_id))
        self.current[vehicle_id] = link
        return link

    async def _status(self, mission_id: str, status: str, error: dict | None = None,
                      execution: dict | None = None) -> None:
        if self.store is None:
            return
        summary = None
        if execution is not None:
            rec = self.store.get(mission_id)
            summary = {**((rec.summary or {}) if rec else {}), "execution": execution}
        try:
            rec = self.store.set_status(mission_id, status, error=error, summary=summary)
        except KeyError:
            return
        view = rec.view()
        if self.hub is not None:
            self.hub.publish({"type": "mission", "data": view})
        if self.bus is not None:
            await self.bus.publish_status(mission_id, view)

    def _publish(self, key: str, obj: dict) -> None:
        if self.bus is None or len(self._pending) > 200:
            return
        task = asyncio.ensure_future(self.bus.publish(key, obj))
        self._pending.add(task)
        task.add_done_callback(self._pending.discard)

    def _ensure_telemetry(self) -> None:
        if self._telemetry_task is None or self._telemetry_task.done():
            self._telemetry_task = asyncio.create_task(self._telemetry_loop(), name="telemetry")

    async def _telemetry_loop(self) -> None:
        period = 1.0 / self.config.telemetry_rate_hz
        t_next = self.clock.now()
        while True:
            now = self.clock.now()
            for link in list(self.current.values()):
                self._report(link, now)
            t_next = max(t_next + period, self.clock.now())
            await self.clock.sleep_until(t_next)

    def _assignment(self, vehicle_id: str) -> tuple[str | None, str | None]:
        """(mission, what the vehicle does in it) of the newest run that has it (a flying one
        first)."""
        runs = [r for r in self.runs.values() if any(v.id == vehicle_id for v in r.vehicles)]
        if not runs:
            return None, None
        run = max(runs, key=lambda r: (not r.done, r.started_wall))
        return run.mission_id, run.vehicle_states()[vehicle_id]

    def _report(self, link: VehicleLink, now: float) -> None:
        t, vid = link.telemetry, link.vehicle_id
        if t.heartbeat_s is None and t.position_ned_m is None:
            return
        frame = self.frames.get(vid)
        enu = None
        if t.position_ned_m is not None:
            p = frame.to_enu(t.position_ned_m) if frame else ned_to_enu(t.position_ned_m)
            enu = (float(p[0]), float(p[1]), float(p[2]))
        state = "connected" if link.connected() else ("lost" if t.heartbeat_s else "unknown")
        report = link.link_report()
        mission_id, task = self._assignment(vid)
        self.registry.update(VehicleState(vid, state, t.heartbeat_wall, t.mode, t.armed, enu,
                                          signing=report.get("signing"),
                                          missing_streams=tuple(report["streams"]["missing"]),
                                          **telemetry_fields(t, link.autopilot),
                                          mission_id=mission_id, task=task))
        self._publish(f"vehicles/{vid}/telemetry", {
            "id": vid, "link_state": state, "heartbeat_age_s": t.heartbeat_age_s(now),
            "mode": t.mode, "armed": t.armed, "position_enu_m": list(enu) if enu else None,
            "position_ned_m": list(t.position_ned_m) if t.position_ned_m else None,
            "velocity_ned_m_s": list(t.velocity_ned_m_s) if t.velocity_ned_m_s else None,
            "landed_state": link.flavour.landed_state(t), "link": report})

    # ------------------------------------------------------------------ streaming
    async def _watchdog(self, run: MissionRun) -> None:
        while True:
            now = self.clock.now()
            for v in run.vehicles:
                age = v.link.telemetry.heartbeat_age_s(now)
                if age is None or age > self.config.heartbeat_timeout_s:
                    self._fail(run, AbortError(f"{v.id}: heartbeat lost ({age or 0:.1f} s without"
                                               " one)", f"vehicles.{v.id}"))
                    return
            await self.clock.sleep(0.1)

    def _fail(self, run: MissionRun, err: AbortError) -> None:
        if run.abort is not None:  # already aborting: let the holds finish
            return
        run.abort = err
        if run.task is not None:
            run.task.cancel()

    async def _stream_timeline(self, run: MissionRun) -> None:
        """Stream every vehicle's timeline from ``run.t0_s`` until its end plus ``settle_s``
        (the hold setpoint before), one loop, absolute deadlines."""
        assert run.t0_s is not None
        for v in run.fleet():  # before t0 each streaming vehicle holds its timeline's start
            if v.sampler is not None:
                v.hold_sp = v.sampler.at(0.0)
        period = 1.0 / self.config.rate_hz
        pub_every = max(1, round(self.config.rate_hz / self.config.setpoint_publish_hz))
        base = self.clock.now()
        k = 0
        while True:
            await self.clock.sleep_until(base + k * period)
            now, t0 = self.clock.now(), run.t0_s  # t0 may move until the fleet is ready
            started = run.timeline_ready and now >= t0
            late = int((now - base) / period) - k
            if late > 0:
                k += late  # skip missed deadlines rather than burst
                pause = late * period - self.config.stall_grace_s  # issue 17: the vehicles
                if started and pause > 0:  # coast a short stall on the velocity feed-forward;
                    run.t0_s = t0 = t0 + pause  # a longer one pauses the timeline
                    run.paused_s += pause
            if (started and now > t0 + run.t_end_s + self.config.settle_s) or not run.fleet():
                return
            if run.timeline_phase == "mission" and started:
                run.phase = "mission" if now - t0 >= run.mission_offset_s else "approach"
            for v in run.fleet():
                if not v.streaming or v.sampler is None:
                    continue
                sp = v.sampler.at(now - t0) if started else v.hold_sp
                if sp is None:
                    continue
                v.last_sp = sp
                v.link.send_setpoint_nowait(sp)
                if k % pub_every == 0:
                    self._publish(f"vehicles/{v.id}/setpoint", {"id": v.id, **sp.view()})
                if started:
                    self._track(run, v, t0)
            k += 1

    def _track(self, run: MissionRun, v: VehicleRun, t0: float,
               t_end_s: float | None = None, leg: str | None = None) -> None:
        """Record the vehicle's error against its timeline (the fleet's, or `t_end_s` long
        for its own `leg`); too far → abort."""
        tel = v.link.telemetry
        if tel.position_s is None or tel.position_s == v.last_pos_s or tel.position_ned_m is None:
            return
        v.last_pos_s = tel.position_s
        t_m = tel.vehicle_to_clock(tel.position_s) - t0
        end = run.t_end_s if t_end_s is None else t_end_s
        if not 0.0 <= t_m <= end or v.frame is None or v.sampler is None:
            return
        pos = v.frame.to_enu(tel.position_ned_m)
        ref = v.sampler.trajectory.evaluate(t_m, 0)[0]
        err = float(np.linalg.norm(pos - ref))
        if leg is not None:
            phase = leg
        elif run.timeline_phase == "return":
            phase = "return"
        else:
            phase = "mission" if t_m >= run.mission_offset_s else "approach"
        v.errors_m[phase].append(err)
        v.track.append((t_m, float(pos[0]), float(pos[1]), float(pos[2])))
        if err > self.config.max_tracking_error_m:
            self._fail(run, AbortError(f"{v.id}: {err:.2f} m from its setpoint (limit "
                                       f"{self.config.max_tracking_error_m} m)",
                                       f"vehicles.{v.id}"))


def _fenced(run: MissionRun, exc: FencedError) -> None:
    """The run after its instance lost the lease (gcs_service.lease): nothing more is sent or
    written; the instance that took the mission over flies it."""
    run.done, run.phase = True, "fenced"
    log.warning("mission %s: handed off: %s", run.mission_id, exc)


async def _idle() -> None:
    """The fleet's part of a run whose vehicles are all commanded one by one: nothing."""


def _on_ground(v: VehicleRun) -> bool:
    """On the ground and disarmed (landed), by its flavour's landed state."""
    tel = v.link.telemetry
    return v.link.flavour.landed_state(tel) == ON_GROUND and tel.armed is False


def _only(mission: Mission, ids: Collection[str]) -> Mission:
    """The mission reduced to the vehicles `ids` (a leg for some of them)."""
    return replace(mission, vehicles=tuple(v for v in mission.vehicles if v.id in ids))


def _head_json(traj: PiecewisePolynomial, t_end_s: float) -> dict | None:
    """The pieces of `traj` that end by `t_end_s` (its approach), as JSON; None if none."""
    k = int(np.searchsorted(traj.breakpoints_s[1:], t_end_s + 1e-9, side="right"))
    if k == 0:
        return None
    return PiecewisePolynomial(traj.durations_s[:k], traj.coefficients[:k], traj.t0_s).to_json()


def _earliest(claims: Callable[[float], list[Reservation]], others: list[Reservation],
              step_s: float, horizon_s: float) -> float | None:
    k = 0
    while k * step_s <= horizon_s:
        if first_conflict(claims(k * step_s), others) is None:
            return k * step_s
        k += 1
    return None


__all__ = ["AbortError", "ExecutionConfig", "MavlinkExecution", "MissionRun", "hold_setpoint"]
