"""Flying a plan: the pilot sequence, the synchronised setpoint stream and the watchdogs.

`MavlinkExecution` implements `ExecutionBackend`. For `execute(mission)`, in a background task:

1. open (or reuse) one link per vehicle endpoint (`VehicleLink.connect`: it asks the vehicle for
   the telemetry it needs and waits for heartbeat, position and EKF origin, naming what is
   missing);
2. frames: mission ENU → each vehicle's local NED. With a mission ``origin`` the offset comes from
   it and the vehicle's GPS_GLOBAL_ORIGIN; **without one, the mission origin is taken to be the
   first vehicle's EKF origin** (its power-up home), and the others are placed relative to it by
   their own origins, each with its firmware's projection (`Flavour.frame`).
   ``vehicle_offsets_ned_m[id]`` (settings) overrides both;
3. per vehicle, as its flavour (`gcs_service.links.flavours`) wants: the setpoint mode first if
   it must come before arming (ArduPilot GUIDED); arm; NAV_TAKEOFF to the start altitude only
   when landed; then stream a hold setpoint at the plan's start; if the setpoint mode needs a
   stream first (PX4 OFFBOARD: > 1 s of stream; TEMPORARILY_REJECTED is retried while the stream
   goes on), enter it now; wait until the vehicle holds at its start;
4. one common start instant ``t0 = now + start_lead_s`` for every vehicle; the stream is paced on
   absolute deadlines ``t0 + k / rate`` of the scaled monotonic clock (late ticks are skipped,
   never burst; rate ≥ 2 Hz); mission time ``t = now - t0``;
5. at the end (last trajectory end + ``settle_s``): the flavour's pilotless hold at the goal
   (PX4 Hold; ArduPilot GUIDED with a position target — never LOITER) or land.

Watchdogs (any → abort): no heartbeat for ``heartbeat_timeout_s``; a vehicle farther than
``max_tracking_error_m`` from its setpoint during the plan; a refused or unacknowledged command.
Abort = stop streaming and the flavour's pilotless hold at the current position on *every*
vehicle of the mission; status ``aborted`` with the reason as the error (recorded in the event log,
published on the live stream and Zenoh). Tracking error is measured from the vehicles'
LOCAL_POSITION_NED, timestamped by their clocks, against the plan at that mission time.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from gcs_service.errors import ServiceError
from gcs_service.links import Clock, CommandRefusedError, LinkError, VehicleLink, make_link
from gcs_service.links.flavours import ON_GROUND
from gcs_service.setpoints import (
    GeoPoint,
    Setpoint,
    SetpointSampler,
    VehicleFrame,
    check_rate,
    hold_setpoint,
    ned_to_enu,
)
from gcs_service.vehicles import VehicleRegistry, VehicleState

log = logging.getLogger("gcs_service.execution")
TEMPORARILY_REJECTED = 1
LinkFactory = Any  # (vehicle_id, link spec, clock, **kw) -> VehicleLink, like `make_link`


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
    land_at_end: bool = False
    yaw_mode: str = "none"
    global_setpoints: bool = False
    signing_secret: str | None = None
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
                 "vehicle_offsets_ned_m": "vehicle_offsets_ned_m"}
        for src, dst in names.items():
            if hasattr(s, src):
                kw[dst] = getattr(s, src)
        key = getattr(s, "mavlink_signing_key", None)
        if key is not None:
            kw["signing_secret"] = key.get_secret_value() if hasattr(key, "get_secret_value") \
                else str(key)
        return cls(**kw)


class AbortError(Exception):
    """A watchdog or a refused command ends the mission; ``field`` names the vehicle."""

    def __init__(self, message: str, field: str | None = None) -> None:
        super().__init__(message)
        self.message, self.field = message, field


@dataclass
class VehicleRun:
    """One vehicle of a running mission."""

    id: str
    link: VehicleLink
    start_enu_m: np.ndarray
    frame: VehicleFrame | None = None
    sampler: SetpointSampler | None = None
    hold_sp: Setpoint | None = None  # streamed before t0
    streaming: bool = False
    last_sp: Setpoint | None = None
    last_pos_s: float | None = None
    errors_m: list[float] = field(default_factory=list)
    track: list[tuple[float, float, float, float]] = field(default_factory=list)  # t, x, y, z

    def rms_m(self) -> float | None:
        """RMS of the position error against the plan (m), None before any sample."""
        return math.sqrt(float(np.mean(np.square(self.errors_m)))) if self.errors_m else None


@dataclass
class MissionRun:
    """A mission being flown."""

    mission_id: str
    vehicles: list[VehicleRun]
    t0_s: float | None = None
    t_end_s: float = 0.0
    task: asyncio.Task | None = None
    abort: AbortError | None = None
    done: bool = False
    started_wall: float = field(default_factory=time.time)

    def summary(self) -> dict:
        """The execution block stored in the mission metrics."""
        return {"rms_tracking_error_m": {v.id: v.rms_m() for v in self.vehicles},
                "max_tracking_error_m": {v.id: max(v.errors_m, default=None)
                                         for v in self.vehicles},
                "samples": {v.id: len(v.errors_m) for v in self.vehicles},
                "aborted": None if self.abort is None else self.abort.message}


class MavlinkExecution:
    """`ExecutionBackend` over MAVLink links (see the module docstring).

    ``store``/``hub``/``bus`` are the service's (status records, live stream, Zenoh); all three
    are optional so the backend also runs stand-alone (tests, demo).
    """

    def __init__(self, config: ExecutionConfig, registry: VehicleRegistry | None = None, *,
                 store: Any = None, hub: Any = None, bus: Any = None,
                 link_factory: LinkFactory = make_link) -> None:
        check_rate(config.rate_hz)
        self.link_factory = link_factory
        self.config = config
        self.clock = Clock(config.time_scale)
        self.registry = registry if registry is not None else VehicleRegistry()
        self.store, self.hub, self.bus = store, hub, bus
        self.links: dict[tuple[str, int], VehicleLink] = {}
        self.current: dict[str, VehicleLink] = {}  # vehicle id → its link (the registry's)
        self._closing: set[asyncio.Future] = set()
        self.frames: dict[str, VehicleFrame] = {}
        self.runs: dict[str, MissionRun] = {}
        self._telemetry_task: asyncio.Task | None = None
        self._pending: set[asyncio.Task] = set()

    # ------------------------------------------------------------------ ExecutionBackend
    async def execute(self, mission_id: str, mission_doc: dict, plan_doc: dict) -> None:
        """Validate, mark the mission ``executing`` and start flying it in the background."""
        old = self.runs.get(mission_id)
        if old is not None and not old.done:
            raise ServiceError(409, f"mission {mission_id} is already executing", "status")
        plan_by_id = {v["id"]: v for v in plan_doc.get("vehicles", [])}
        busy = {id(v.link) for r in self.runs.values() if not r.done for v in r.vehicles}
        vehicles: list[VehicleRun] = []
        for i, mv in enumerate(mission_doc.get("vehicles", [])):
            vid = mv["id"]
            if not isinstance(mv.get("link"), dict):
                raise ServiceError(409, f"vehicle {vid} has no link; add "
                                   "{\"url\", \"system_id\", \"autopilot\"} to fly it",
                                   f"vehicles[{i}].link")
            if vid not in plan_by_id:
                raise ServiceError(409, f"the plan has no trajectory for {vid}", f"vehicles[{i}]")
            try:
                link = self._link(vid, mv["link"])
            except ValueError as exc:
                raise ServiceError(422, str(exc), f"vehicles[{i}].link.url") from exc
            if id(link) in busy:
                raise ServiceError(409, f"vehicle {vid} is flying another mission",
                                   f"vehicles[{i}]")
            sampler = SetpointSampler.from_plan_vehicle(plan_by_id[vid], VehicleFrame(),
                                                        self.config.yaw_mode)  # type: ignore
            vehicles.append(VehicleRun(vid, link, sampler.start_enu_m, sampler=sampler))
        if not vehicles:
            raise ServiceError(409, "the mission has no vehicles to fly", "vehicles")
        run = MissionRun(mission_id, vehicles)
        run.t_end_s = max(v.sampler.end_time_s for v in vehicles if v.sampler)
        self.runs[mission_id] = run
        self._ensure_telemetry()
        await self._status(mission_id, "executing")
        run.task = asyncio.create_task(self._fly(run, mission_doc), name=f"fly-{mission_id}")

    async def abort(self, mission_id: str) -> None:
        """Stop streaming and make every vehicle of the mission hold where it is."""
        run = self.runs.get(mission_id)
        if run is None or run.done or run.task is None:
            raise ServiceError(409, f"mission {mission_id} is not executing", "status")
        if run.abort is None:
            run.abort = AbortError("aborted by request")
            run.task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await asyncio.shield(run.task)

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
            with contextlib.suppress(Exception):
                await link.close()
        self.links.clear()

    async def wait(self, mission_id: str) -> MissionRun:
        """Wait until the mission's flight task ends (completed or aborted)."""
        run = self.runs[mission_id]
        if run.task is not None:
            with contextlib.suppress(asyncio.CancelledError):
                await asyncio.shield(run.task)
        return run

    # ------------------------------------------------------------------ links and status
    def _link(self, vehicle_id: str, spec: dict) -> VehicleLink:
        key = (str(spec["url"]), int(spec.get("system_id", 1)))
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
        self.registry.update(VehicleState(vid, state, t.heartbeat_wall, t.mode, t.armed, enu,
                                          signing=report.get("signing"),
                                          missing_streams=tuple(report["streams"]["missing"])))
        self._publish(f"vehicles/{vid}/telemetry", {
            "id": vid, "link_state": state, "heartbeat_age_s": t.heartbeat_age_s(now),
            "mode": t.mode, "armed": t.armed, "position_enu_m": list(enu) if enu else None,
            "position_ned_m": list(t.position_ned_m) if t.position_ned_m else None,
            "velocity_ned_m_s": list(t.velocity_ned_m_s) if t.velocity_ned_m_s else None,
            "landed_state": link.flavour.landed_state(t), "link": report})

    # ------------------------------------------------------------------ the flight
    async def _fly(self, run: MissionRun, mission_doc: dict) -> None:
        streamer = watchdog = None
        try:
            await asyncio.gather(*(self._connect(v) for v in run.vehicles))
            self._frames(run, mission_doc)
            watchdog = asyncio.create_task(self._watchdog(run))
            streamer = asyncio.create_task(self._stream(run))
            await asyncio.gather(*(self._prepare(v) for v in run.vehicles))
            run.t0_s = self.clock.now() + self.config.start_lead_s
            log.info("mission %s: common start in %.1f s", run.mission_id,
                     self.config.start_lead_s)
            await streamer
            watchdog.cancel()
            await asyncio.gather(*(self._end_hold(v) for v in run.vehicles))
            run.done = True
            await self._status(run.mission_id, "completed", execution=run.summary())
        except (asyncio.CancelledError, AbortError, LinkError, TimeoutError) as exc:
            if isinstance(exc, AbortError):
                run.abort = exc
            elif isinstance(exc, CommandRefusedError):
                run.abort = AbortError(f"refused command: {exc}", f"vehicles.{exc.vehicle}")
            elif isinstance(exc, LinkError | TimeoutError):
                run.abort = AbortError(f"link failure: {exc or 'timeout'}")
            run.abort = run.abort or AbortError("aborted")
            await self._abort_all(run, streamer, watchdog)
        except Exception as exc:
            log.exception("mission %s: execution failed", run.mission_id)
            run.abort = AbortError(f"internal error: {exc}")
            await self._abort_all(run, streamer, watchdog)

    async def _abort_all(self, run: MissionRun, *tasks: asyncio.Task | None) -> None:
        for t in tasks:
            if t is not None:
                t.cancel()
        assert run.abort is not None
        log.warning("mission %s aborted: %s", run.mission_id, run.abort.message)
        await asyncio.gather(*(self._abort_hold(v) for v in run.vehicles))
        run.done = True
        await self._status(run.mission_id, "aborted",
                           error={"field": run.abort.field, "message": run.abort.message},
                           execution=run.summary())

    async def _abort_hold(self, v: VehicleRun) -> None:
        """Hold where it is, the flavour's pilotless way (`VehicleLink.hold`)."""
        v.streaming = False
        tel = v.link.telemetry
        sp = None
        if tel.position_ned_m is not None and v.frame is not None:
            sp = hold_setpoint(v.frame, v.frame.to_enu(tel.position_ned_m))
        if v.link.flavour.landed_state(tel) == ON_GROUND:
            return  # nothing to hold on the ground
        try:
            await asyncio.wait_for(v.link.hold(sp), self.clock.to_wall(4.0))
        except Exception as exc:  # a lost vehicle cannot answer; its own failsafe takes over
            log.warning("%s: hold not confirmed: %s", v.id, exc)

    async def _end_hold(self, v: VehicleRun) -> None:
        """After the plan: hold at the goal (pilotless) or land (``land_at_end``)."""
        v.streaming = False
        try:
            if self.config.land_at_end:
                await v.link.land()
            else:
                goal = v.last_sp.enu_m if v.last_sp is not None else None
                sp = hold_setpoint(v.frame, goal) if goal is not None and v.frame else None
                await v.link.hold(sp)
        except CommandRefusedError as exc:
            log.warning("%s: end-of-mission mode refused: %s", v.id, exc)

    async def _connect(self, v: VehicleRun) -> None:
        try:
            await v.link.connect(self.config.connect_timeout_s)
        except LinkError as exc:
            raise AbortError(str(exc), f"vehicles.{v.id}") from exc

    def _frames(self, run: MissionRun, mission_doc: dict) -> None:
        origin_doc = mission_doc.get("origin")
        first = run.vehicles[0].link.telemetry.origin
        assert first is not None
        origin = GeoPoint.from_json(origin_doc) if origin_doc else first
        for v in run.vehicles:
            off = self.config.vehicle_offsets_ned_m.get(v.id)
            if off is not None:
                v.frame = VehicleFrame(tuple(map(float, off)), origin)  # type: ignore[arg-type]
            else:
                assert v.link.telemetry.origin is not None
                v.frame = v.link.flavour.frame(origin, v.link.telemetry.origin)
            assert v.sampler is not None
            v.sampler = SetpointSampler(v.sampler.trajectory, v.frame,
                                        self.config.yaw_mode)  # type: ignore[arg-type]
            self.frames[v.id] = v.frame
            v.link.use_global_setpoints(origin if self.config.global_setpoints and origin_doc
                                        else None)

    async def _until(self, what: str, v: VehicleRun, pred: Any) -> None:
        deadline = self.clock.now() + self.config.step_timeout_s
        while not pred():
            if self.clock.now() > deadline:
                raise AbortError(f"{v.id}: {what} not reached within "
                                 f"{self.config.step_timeout_s:.0f} s", f"vehicles.{v.id}")
            await self.clock.sleep(0.05)

    async def _prepare(self, v: VehicleRun) -> None:
        """Arm, take off to the start altitude, go to the start and hold there."""
        link, tel, frame = v.link, v.link.telemetry, v.frame
        assert frame is not None and tel.origin is not None
        start_ned = frame.to_ned(v.start_enu_m)
        alt_amsl = tel.origin.alt_m - float(start_ned[2])
        alt_rel = alt_amsl - (tel.home or tel.origin).alt_m
        v.hold_sp = hold_setpoint(frame, v.start_enu_m)
        fl = link.flavour
        await self._until("a known landed state", v, lambda: fl.landed_state(tel) is not None)
        on_ground = fl.can_take_off(tel)
        if fl.setpoint_mode_before_arming:
            await link.set_mode(fl.setpoint_mode)
            await self._until(fl.setpoint_mode.upper(), v,
                              lambda: fl.is_mode(tel.custom_mode, fl.setpoint_mode))
        if not tel.armed:
            await link.arm()
            await self._until("armed", v, lambda: bool(tel.armed))
        if on_ground:
            await link.takeoff(alt_amsl, alt_rel)
            await self._until("take-off altitude", v, lambda: tel.position_ned_m is not None
                              and tel.velocity_ned_m_s is not None
                              and tel.position_ned_m[2] < start_ned[2] + 0.3
                              and abs(tel.velocity_ned_m_s[2]) < 0.3)
        v.streaming = True
        if fl.needs_prestream:
            await self.clock.sleep(self.config.prestream_s)  # PX4: > 1 s of stream first
            for attempt in range(4):
                try:
                    await link.set_mode(fl.setpoint_mode)
                    break
                except CommandRefusedError as exc:
                    if exc.result not in (TEMPORARILY_REJECTED, None) or attempt == 3:
                        raise
                    log.info("%s: %s not yet granted (%s); streaming on", v.id,
                             fl.setpoint_mode, exc)
                    await self.clock.sleep(1.0)
            await self._until(fl.setpoint_mode.upper(), v,
                              lambda: fl.is_mode(tel.custom_mode, fl.setpoint_mode))

        def at_start() -> bool:
            p, vel = tel.position_ned_m, tel.velocity_ned_m_s
            return (p is not None and vel is not None
                    and float(np.linalg.norm(np.subtract(p, start_ned))) < self.config
                    .start_tolerance_m and float(np.linalg.norm(vel)) < 0.3)
        await self._until("start position", v, at_start)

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

    async def _stream(self, run: MissionRun) -> None:
        """All vehicles, one loop, absolute deadlines; ends after the plan plus ``settle_s``."""
        period = 1.0 / self.config.rate_hz
        pub_every = max(1, round(self.config.rate_hz / self.config.setpoint_publish_hz))
        base = self.clock.now()
        k = 0
        while True:
            await self.clock.sleep_until(base + k * period)
            now = self.clock.now()
            late = int((now - base) / period) - k
            if late > 0:
                k += late  # skip missed deadlines rather than burst
            t0 = run.t0_s
            if t0 is not None and now > t0 + run.t_end_s + self.config.settle_s:
                return
            for v in run.vehicles:
                if not v.streaming or v.sampler is None:
                    continue
                sp = v.hold_sp if t0 is None or now < t0 else v.sampler.at(now - t0)
                if sp is None:
                    continue
                v.last_sp = sp
                v.link.send_setpoint_nowait(sp)
                if k % pub_every == 0:
                    self._publish(f"vehicles/{v.id}/setpoint", {"id": v.id, **sp.view()})
                if t0 is not None:
                    self._track(run, v, t0)
            k += 1

    def _track(self, run: MissionRun, v: VehicleRun, t0: float) -> None:
        tel = v.link.telemetry
        if tel.position_s is None or tel.position_s == v.last_pos_s or tel.position_ned_m is None:
            return
        v.last_pos_s = tel.position_s
        t_m = tel.vehicle_to_clock(tel.position_s) - t0
        if not 0.0 <= t_m <= run.t_end_s or v.frame is None or v.sampler is None:
            return
        pos = v.frame.to_enu(tel.position_ned_m)
        ref = v.sampler.trajectory.evaluate(t_m, 0)[0]
        err = float(np.linalg.norm(pos - ref))
        v.errors_m.append(err)
        v.track.append((t_m, float(pos[0]), float(pos[1]), float(pos[2])))
        if err > self.config.max_tracking_error_m:
            self._fail(run, AbortError(f"{v.id}: {err:.2f} m from its setpoint (limit "
                                       f"{self.config.max_tracking_error_m} m)",
                                       f"vehicles.{v.id}"))
