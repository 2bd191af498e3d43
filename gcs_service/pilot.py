"""One vehicle's pilot actions, as its flavour wants them: connect, climb to its take-off point
and enter the setpoint mode, hold without a pilot, land.

Each takes a `VehicleRun` (the vehicle's link, frame and stream state) and the execution's
`PilotConfig`; durations are clock seconds (the links' scaled clock), distances metres. The
execution (`gcs_service.execution`) strings them together; the setpoints themselves are
streamed by its one loop, which reads ``run.hold_sp`` before the timeline starts.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from gcs_service.errors import GcsError
from gcs_service.links import CommandRefusedError, LinkError, ParamError, VehicleLink
from gcs_service.links.flavours import ON_GROUND
from gcs_service.setpoints import Setpoint, SetpointSampler, VehicleFrame, hold_setpoint
from gcs_service.tuning import apply_tracking_params
from planning_core.mission import VehicleSpec

log = logging.getLogger("gcs_service.pilot")
TEMPORARILY_REJECTED = 1
PHASES = ("approach", "mission", "return")


class AbortError(GcsError):
    """A watchdog or a refused command ends the flight; ``field`` names the vehicle."""

    http_status = 409

    def __init__(self, message: str, field: str | None = None) -> None:
        super().__init__(message)
        self.message, self.field = message, field


@dataclass(frozen=True)
class PilotConfig:
    """The pilot's tolerances and limits (clock seconds, metres); ``tracking_params``: set
    `gcs_service.tuning`'s position-controller gains before each take-off (PX4)."""

    at_point_tolerance_m: float = 0.3
    prestream_s: float = 1.5
    connect_timeout_s: float = 30.0
    step_timeout_s: float = 40.0
    land_timeout_s: float = 120.0
    tracking_params: bool = True
    hold_brake_m_s2: float = 2.0  # a hold in motion: where braking at this rate stops it
    #: the firmware's readiness signals must hold this long before arming (PX4's "heading
    #: estimate not stable" comes and goes for a few seconds after boot)
    ready_to_arm_s: float = 1.0


@dataclass
class VehicleRun:
    """One vehicle of a flight: its link and frame, the timeline it streams, what it tracked.

    spec: the mission's vehicle; takeoff_enu_m (3,): the top of its take-off column (where
    its timeline starts); launch_enu_m (3,): where it stood before take-off; errors_m: phase
    ("approach", "mission", "return") → position errors against the timeline (m).
    """

    id: str
    link: VehicleLink
    spec: VehicleSpec
    frame: VehicleFrame | None = None
    sampler: SetpointSampler | None = None
    takeoff_enu_m: np.ndarray | None = None
    launch_enu_m: np.ndarray | None = None
    airborne: bool = True  # at execute: False when it stood on the ground (waits there)
    hold_sp: Setpoint | None = None  # streamed before the timeline starts
    streaming: bool = False
    last_sp: Setpoint | None = None
    last_pos_s: float | None = None
    errors_m: dict[str, list[float]] = field(default_factory=lambda: {p: [] for p in PHASES})
    track: list[tuple[float, float, float, float]] = field(default_factory=list)  # t, x, y, z

    def rms_m(self, phase: str = "mission") -> float | None:
        """RMS of the position error in a phase (m), None before any sample."""
        e = self.errors_m[phase]
        return math.sqrt(float(np.mean(np.square(e)))) if e else None

    def position_enu_m(self) -> np.ndarray | None:
        """Where the vehicle is now, mission ENU (None before a position and a frame)."""
        p = self.link.telemetry.position_ned_m
        return None if p is None or self.frame is None else self.frame.to_enu(p)


async def until(v: VehicleRun, what: str, pred: Callable[[], bool], timeout_s: float) -> None:
    """Wait (clock seconds) until `pred()`, else AbortError naming the vehicle and the step."""
    clock = v.link.clock
    deadline = clock.now() + timeout_s
    while not pred():
        if clock.now() > deadline:
            raise AbortError(f"{v.id}: {what} not reached within {timeout_s:.0f} s",
                             f"vehicles.{v.id}")
        await clock.sleep(0.05)


async def connect(v: VehicleRun, cfg: PilotConfig) -> None:
    """Open the link and wait for heartbeat, position and origin (AbortError naming what)."""
    try:
        await v.link.connect(cfg.connect_timeout_s)
    except LinkError as exc:
        raise AbortError(str(exc), f"vehicles.{v.id}") from exc


async def wait_ready_to_arm(v: VehicleRun, cfg: PilotConfig) -> None:
    """Wait until the firmware's own readiness signals (`Flavour.not_ready_to_arm`: 3-D fix,
    estimator flags, SYS_STATUS pre-arm checks) have held for ``cfg.ready_to_arm_s``;
    AbortError naming the vehicle and what is missing after ``cfg.step_timeout_s``."""
    tel, fl, clock = v.link.telemetry, v.link.flavour, v.link.clock
    deadline = clock.now() + cfg.step_timeout_s
    ready_since: float | None = None
    while True:
        why = fl.not_ready_to_arm(tel)
        now = clock.now()
        if why:
            ready_since = None
        elif ready_since is None:
            ready_since = now
        if ready_since is not None and now - ready_since >= cfg.ready_to_arm_s:
            return
        if now > deadline:
            raise AbortError(f"{v.id}: not ready to arm within {cfg.step_timeout_s:.0f} s: "
                             f"{why or 'its readiness did not hold'}", f"vehicles.{v.id}")
        await clock.sleep(0.05)


def _near(v: VehicleRun, target_ned: np.ndarray, tol_m: float) -> bool:
    tel = v.link.telemetry
    p, vel = tel.position_ned_m, tel.velocity_ned_m_s
    return (p is not None and vel is not None
            and float(np.linalg.norm(np.subtract(p, target_ned))) < tol_m
            and float(np.linalg.norm(vel)) < 0.3)


async def enter_setpoint_mode(v: VehicleRun, cfg: PilotConfig) -> None:
    """Stream (``v.streaming``) and enter the flavour's setpoint mode (PX4 OFFBOARD after
    > 1 s of stream, TEMPORARILY_REJECTED retried; ArduPilot GUIDED)."""
    link, tel, fl = v.link, v.link.telemetry, v.link.flavour
    v.streaming = True
    if fl.is_mode(tel.custom_mode, fl.setpoint_mode):
        return
    if fl.needs_prestream:
        await link.clock.sleep(cfg.prestream_s)
    for attempt in range(4):
        try:
            await link.set_mode(fl.setpoint_mode)
            break
        except CommandRefusedError as exc:
            if exc.result not in (TEMPORARILY_REJECTED, None) or attempt == 3:
                raise
            log.info("%s: %s not yet granted (%s); streaming on", v.id, fl.setpoint_mode, exc)
            await link.clock.sleep(1.0)
    await until(v, fl.setpoint_mode.upper(), lambda: fl.is_mode(tel.custom_mode,
                                                                 fl.setpoint_mode),
                cfg.step_timeout_s)


async def set_tracking_params(v: VehicleRun, cfg: PilotConfig) -> list[str]:
    """Set the flavour's tracking gains (`gcs_service.tuning`, PX4 only) unless
    ``cfg.tracking_params`` is off; AbortError naming the vehicle and the parameter when the
    vehicle does not take one. Returns the names set."""
    if not cfg.tracking_params:
        return []
    try:
        return await apply_tracking_params(v.link)
    except ParamError as exc:
        raise AbortError(f"{exc} (tracking gains, gcs_service.tuning; GCS_TRACKING_PARAMS="
                         "false flies with the vehicle's own)", f"vehicles.{v.id}") from exc


async def climb_to_takeoff_point(v: VehicleRun, cfg: PilotConfig) -> None:
    """Set the tracking gains (`set_tracking_params`), wait for the firmware's readiness
    (`wait_ready_to_arm`), arm, take off (only from the ground)
    up the certified column to the take-off point, enter the setpoint mode and wait there,
    still."""
    link, tel, frame, fl = v.link, v.link.telemetry, v.frame, v.link.flavour
    assert frame is not None and tel.origin is not None and v.takeoff_enu_m is not None
    await set_tracking_params(v, cfg)
    top_ned = frame.to_ned(v.takeoff_enu_m)
    alt_amsl = tel.origin.alt_m - float(top_ned[2])
    alt_rel = alt_amsl - (tel.home or tel.origin).alt_m
    v.hold_sp = hold_setpoint(frame, v.takeoff_enu_m)
    await until(v, "a known landed state", lambda: fl.landed_state(tel) is not None,
                cfg.step_timeout_s)
    on_ground = fl.can_take_off(tel)
    if on_ground and not tel.armed and fl.ground_mode is not None \
            and not fl.is_mode(tel.custom_mode, fl.ground_mode):
        await link.set_mode(fl.ground_mode)  # e.g. PX4 left in OFFBOARD by its last landing
        await until(v, fl.ground_mode.upper(),
                    lambda: fl.is_mode(tel.custom_mode, fl.ground_mode or ""), cfg.step_timeout_s)
    if fl.setpoint_mode_before_arming:
        await link.set_mode(fl.setpoint_mode)
        await until(v, fl.setpoint_mode.upper(),
                    lambda: fl.is_mode(tel.custom_mode, fl.setpoint_mode), cfg.step_timeout_s)
    if not tel.armed:
        await wait_ready_to_arm(v, cfg)
        await link.arm()
        await until(v, "armed", lambda: bool(tel.armed), cfg.step_timeout_s)
    if on_ground:
        await link.takeoff(alt_amsl, alt_rel)
        await until(v, "take-off altitude", lambda: tel.position_ned_m is not None
                    and tel.velocity_ned_m_s is not None
                    and tel.position_ned_m[2] < top_ned[2] + 0.3
                    and abs(tel.velocity_ned_m_s[2]) < 0.3, cfg.step_timeout_s)
    await enter_setpoint_mode(v, cfg)
    await until(v, "take-off point", lambda: _near(v, top_ned, cfg.at_point_tolerance_m),
                cfg.step_timeout_s)


def stopping_point(here_enu_m: np.ndarray, vel_ned_m_s: tuple[float, float, float] | None,
                   brake_m_s2: float) -> np.ndarray:
    """Where a vehicle at ``here_enu_m`` (3,) moving at ``vel_ned_m_s`` comes to rest braking
    horizontally at ``brake_m_s2``: ``here + v |v| / (2 a)`` (altitude kept), mission ENU."""
    if vel_ned_m_s is None:
        return np.asarray(here_enu_m, float)
    v_en = np.array([vel_ned_m_s[1], vel_ned_m_s[0]], float)
    ahead = v_en * float(np.linalg.norm(v_en)) / (2.0 * brake_m_s2)
    return np.asarray(here_enu_m, float) + np.array([ahead[0], ahead[1], 0.0])


async def hold_here(v: VehicleRun, clock_wall_s: float = 4.0,
                    brake_m_s2: float = PilotConfig.hold_brake_m_s2) -> np.ndarray | None:
    """Stop streaming and hold, pilotless (`VehicleLink.hold`), where the vehicle comes to rest
    braking at ``brake_m_s2`` from where it is (`stopping_point`: a target behind a moving
    vehicle would make it overshoot and fly back); returns that point (mission ENU) or None (on
    the ground, or no position)."""
    v.streaming = False
    tel = v.link.telemetry
    here = v.position_enu_m()
    if v.link.flavour.landed_state(tel) == ON_GROUND:
        return None  # nothing to hold on the ground
    if here is not None:
        here = stopping_point(here, tel.velocity_ned_m_s, brake_m_s2)
    sp = hold_setpoint(v.frame, here) if here is not None and v.frame is not None else None
    try:
        await asyncio.wait_for(v.link.hold(sp), v.link.clock.to_wall(clock_wall_s))
    except Exception as exc:  # a lost vehicle cannot answer; its own failsafe takes over
        log.warning("%s: hold not confirmed: %s", v.id, exc)
    return here


async def hold_at_end(v: VehicleRun, confirm_s: float = 5.0) -> None:
    """After a timeline: hold at its last setpoint (pilotless). Wait up to `confirm_s` (clock
    s) until the heartbeat shows the mode the flavour holds in (PX4: OFFBOARD on a kept target,
    or Hold; ArduPilot: GUIDED or BRAKE), so a later `enter_setpoint_mode` does not mistake a
    stale mode for the setpoint mode."""
    v.streaming = False
    goal = v.last_sp.enu_m if v.last_sp is not None else None
    sp = hold_setpoint(v.frame, goal) if goal is not None and v.frame else None
    try:
        mode = await v.link.hold(sp)
    except CommandRefusedError as exc:
        log.warning("%s: end-of-flight hold refused: %s", v.id, exc)
        return
    tel, fl = v.link.telemetry, v.link.flavour
    if mode in fl.modes:
        try:
            await until(v, str(mode).upper(), lambda: fl.is_mode(tel.custom_mode, str(mode)),
                        confirm_s)
        except AbortError as exc:
            log.warning("%s: hold not seen in the heartbeat: %s", v.id, exc.message)


async def land(v: VehicleRun, cfg: PilotConfig) -> None:
    """LAND where it is, and wait until it is on the ground and disarmed."""
    v.streaming = False
    tel, fl = v.link.telemetry, v.link.flavour
    if fl.landed_state(tel) == ON_GROUND and not tel.armed:
        return
    await v.link.land()
    await until(v, "landed and disarmed", lambda: fl.landed_state(tel) == ON_GROUND
                and tel.armed is False, cfg.land_timeout_s)


async def land_all(vehicles: list[VehicleRun], cfg: PilotConfig) -> list[str]:
    """Land every vehicle at once; the ids of those that did not confirm."""
    results = await asyncio.gather(*(land(v, cfg) for v in vehicles), return_exceptions=True)
    failed = []
    for v, res in zip(vehicles, results, strict=True):
        if isinstance(res, BaseException):
            log.warning("%s: landing not confirmed: %s", v.id, res)
            failed.append(v.id)
    return failed


async def close_quietly(link: VehicleLink) -> None:
    with contextlib.suppress(Exception):
        await link.close()
