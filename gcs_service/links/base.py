"""The `VehicleLink` interface, the scaled clock every timer uses, and the telemetry record.

Mode numbers and names, hold/take-off/land semantics and frames are the flavour's
(`gcs_service.links.flavours`).

Clock: `Clock(time_scale)` runs ``time_scale`` times wall time (1.0 for real autopilots; the
simulator's ``--time-scale`` for tests). Every duration in this package — heartbeat period, loss
timeout, command retry, stream rate, start lead — is in clock seconds, i.e. the vehicles'
seconds, so an accelerated simulation and the ground station agree on them.
"""

from __future__ import annotations

import asyncio
import math
import time
from collections import deque
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Protocol, runtime_checkable

from gcs_service.errors import GcsError
from gcs_service.setpoints import Setpoint
from mavlink_edge import heartbeat
from planning_core.geodesy import Geodetic

if TYPE_CHECKING:
    from gcs_service.links.flavours import Flavour

HEARTBEAT_PERIOD_S = heartbeat.HEARTBEAT_PERIOD_S  # both ends' (mavlink_edge.heartbeat)
LOST_AFTER_S = heartbeat.HEARTBEAT_LOST_S
KEEP_SETPOINT_HZ = 10.0  # a held target's re-send rate (PX4 OFFBOARD needs > 2 Hz)


class Clock:
    """Monotonic clock in vehicle seconds: ``now() = time.monotonic() * time_scale``."""

    def __init__(self, time_scale: float = 1.0) -> None:
        if not time_scale > 0:
            raise ValueError("time_scale must be > 0")
        self.time_scale = float(time_scale)

    def now(self) -> float:
        """Current time, clock seconds."""
        return time.monotonic() * self.time_scale

    def to_wall(self, dt_s: float) -> float:
        """A clock duration in wall seconds."""
        return dt_s / self.time_scale

    async def sleep(self, dt_s: float) -> None:
        """Sleep ``dt_s`` clock seconds."""
        await asyncio.sleep(max(0.0, dt_s) / self.time_scale)

    async def sleep_until(self, t_s: float) -> None:
        """Sleep until the absolute clock time ``t_s`` (no drift: deadlines are absolute)."""
        await asyncio.sleep(max(0.0, t_s - self.now()) / self.time_scale)


class LinkError(GcsError):
    """A link problem: cannot open, not connected (502: the vehicle is the upstream)."""

    http_status = 502


class CommandRefusedError(LinkError):
    """A command the vehicle refused (``result`` = MAV_RESULT) or never acknowledged (None)."""

    def __init__(self, vehicle: str, command: str, result: int | None, detail: str = "") -> None:
        what = "no COMMAND_ACK" if result is None else f"MAV_RESULT {result}"
        super().__init__(f"{vehicle}: {command} refused ({what}){': ' + detail if detail else ''}")
        self.vehicle, self.command, self.result = vehicle, command, result


class ParamError(LinkError):
    """A firmware parameter that could not be read or set (``name``; ``reason`` says why:
    no PARAM_VALUE answer, an unknown name, a value the vehicle did not take)."""

    def __init__(self, vehicle: str, name: str, reason: str) -> None:
        super().__init__(f"{vehicle}: parameter {name}: {reason}")
        self.vehicle, self.name, self.reason = vehicle, name, reason


@dataclass
class Telemetry:
    """Latest state heard from one vehicle; NED in its local frame, times on the link's clock."""

    heartbeat_s: float | None = None  # clock time of the last autopilot HEARTBEAT
    heartbeat_wall: float | None = None  # time.monotonic() of the same, for the registry
    custom_mode: int | None = None
    mode: str | None = None
    armed: bool | None = None
    position_ned_m: tuple[float, float, float] | None = None
    velocity_ned_m_s: tuple[float, float, float] | None = None
    position_s: float | None = None  # vehicle time of the position sample (time_boot_ms), s
    origin: Geodetic | None = None  # EKF origin (GPS_GLOBAL_ORIGIN)
    home: Geodetic | None = None
    landed_state: int | None = None  # EXTENDED_SYS_STATE (None until one came)
    global_position: Geodetic | None = None  # GLOBAL_POSITION_INT (AMSL)
    relative_alt_m: float | None = None  # GLOBAL_POSITION_INT, above home
    gps_fix_type: int | None = None  # GPS_RAW_INT
    satellites: int | None = None
    battery_remaining_pct: int | None = None  # SYS_STATUS (-1 = unknown)
    sensors_health: int | None = None  # SYS_STATUS onboard_control_sensors_health bits
    sensors_present: int | None = None  # SYS_STATUS onboard_control_sensors_present bits
    statustext: deque[str] = field(default_factory=lambda: deque(maxlen=20))
    #: the estimator's flags: EKF_STATUS_REPORT (ArduPilot) or ESTIMATOR_STATUS (PX4)
    ekf_flags: int | None = None
    heading_deg: float | None = None  # GLOBAL_POSITION_INT hdg (None when unknown)
    battery_voltage_v: float | None = None  # SYS_STATUS
    #: STATUSTEXT with its MAV_SEVERITY: (unix time s, severity, text), newest last
    statustext_log: deque[tuple[float, int, str]] = field(
        default_factory=lambda: deque(maxlen=50))
    #: share of the autopilot's frames received, from gaps in its MAVLink sequence numbers
    #: (an exponential average over ~50 frames); None before the second frame
    link_quality: float | None = None
    _last_seq: int | None = None
    _offsets: deque[float] = field(default_factory=lambda: deque(maxlen=64))

    def note_seq(self, seq: int) -> None:
        """Count one frame of the autopilot (component 1) by its sequence number."""
        if self._last_seq is not None:
            lost = (seq - self._last_seq - 1) % 256
            if lost > 128:  # a duplicate or reordered frame, not 129+ losses
                lost = 0
            q = 1.0 if self.link_quality is None else self.link_quality
            for _ in range(min(lost, 50)):
                q *= 0.98
            self.link_quality = 0.98 * q + 0.02
        self._last_seq = seq

    def heartbeat_age_s(self, now_s: float) -> float | None:
        """Clock seconds since the last heartbeat, or None if none yet."""
        return None if self.heartbeat_s is None else max(0.0, now_s - self.heartbeat_s)

    def note_position(self, boot_s: float, clock_now_s: float) -> None:
        """Record the vehicle's timestamp of a position sample against our clock."""
        self.position_s = boot_s
        self._offsets.append(clock_now_s - boot_s)

    def vehicle_to_clock(self, boot_s: float) -> float:
        """Our clock time of a vehicle timestamp (min offset seen recently = least latency)."""
        return boot_s + (min(self._offsets) if self._offsets else math.nan)

    def height_above_home_m(self) -> float | None:
        """Height above home (m): GLOBAL_POSITION_INT's, else from the local position and the
        origin/home altitudes; None if unknown."""
        if self.relative_alt_m is not None:
            return self.relative_alt_m
        if self.position_ned_m is None or self.origin is None:
            return None
        return self.origin.alt_m - self.position_ned_m[2] - (self.home or self.origin).alt_m

    def forget_vehicle_state(self) -> None:
        """After a reboot: the EKF origin, home and landed state may have changed."""
        self.origin = self.home = self.global_position = None
        self.landed_state = None
        self._offsets.clear()


@runtime_checkable
class VehicleLink(Protocol):
    """One vehicle endpoint: every method the execution calls. Commands retry until
    acknowledged and raise `CommandRefusedError`; modes, hold and frames follow ``flavour``.

    Setpoints are in the vehicle's local NED (`gcs_service.setpoints.Setpoint`); the link may
    send them as SET_POSITION_TARGET_LOCAL_NED or GLOBAL_INT (`use_global_setpoints`).
    """

    vehicle_id: str
    autopilot: str  # the flavour's name, "px4" or "ardupilot"
    flavour: Flavour
    system_id: int
    telemetry: Telemetry
    clock: Clock

    async def open(self) -> None:
        """Open the endpoint, start the GCS heartbeat and the telemetry requests."""
        ...

    async def connect(self, timeout_s: float) -> None:
        """`open`, then wait (clock seconds) for a heartbeat and every required message
        (LOCAL_POSITION_NED, GPS_GLOBAL_ORIGIN); `LinkError` naming what never came."""
        ...

    async def close(self) -> None:
        """Stop everything and release the endpoint; idempotent."""
        ...

    def connected(self) -> bool:
        """True while a heartbeat was heard within the loss timeout (3 s)."""
        ...

    def missing_streams(self) -> list[str]:
        """Requested messages that have not come or stopped coming, with how they were asked."""
        ...

    def link_report(self) -> dict:
        """Counters for the registry: frames, dropped frames (signatures), stream requests."""
        ...

    async def request_message(self, msg_id: int) -> None:
        """MAV_CMD_REQUEST_MESSAGE (e.g. 49 GPS_GLOBAL_ORIGIN)."""
        ...

    async def get_param(self, name: str) -> float:
        """A firmware parameter's value (PARAM_REQUEST_READ → PARAM_VALUE; integers as their
        value); `ParamError` naming it when the vehicle does not answer."""
        ...

    async def set_param(self, name: str, value: float) -> None:
        """Set a firmware parameter (PARAM_SET in its own type) and confirm it by the
        PARAM_VALUE echo; `ParamError` naming it when unknown, unanswered or not taken."""
        ...

    async def arm(self) -> None:
        """Arm the motors."""
        ...

    async def takeoff(self, alt_amsl_m: float, alt_rel_home_m: float) -> None:
        """NAV_TAKEOFF to the altitude (param 7 as the flavour wants it)."""
        ...

    async def set_mode(self, mode: str) -> None:
        """A flavour mode key ("offboard", "hold", "guided", "brake", "land", "rtl", …)."""
        ...

    async def hold(self, sp: Setpoint | None) -> str | None:
        """Hold position without a pilot at ``sp`` (None: where it is), the flavour's way;
        the mode key it holds in (`Flavour.hold`)."""
        ...

    async def land(self) -> None:
        """Land where it is."""
        ...

    async def return_home(self) -> None:
        """The autopilot's own return to launch (RTL); the service's planned return leg is the
        execution's, this is the firmware's fallback."""
        ...

    async def send_setpoint(self, sp: Setpoint) -> None:
        """Send one position/velocity/acceleration target."""
        ...

    def send_setpoint_nowait(self, sp: Setpoint) -> None:
        """Queue one target without waiting (the streaming loop's path)."""
        ...

    def use_global_setpoints(self, mission_origin: Geodetic | None) -> None:
        """Send setpoints as GLOBAL_INT from ``mission_origin`` (None: LOCAL_NED)."""
        ...

    def keep_setpoint(self, sp: Setpoint) -> None:
        """Keep re-sending ``sp`` (`KEEP_SETPOINT_HZ`, clock) until the next setpoint sent,
        mode change or close: the PX4 flavour's hold in OFFBOARD."""
        ...


async def wait_ready(link: VehicleLink, keeper: object, timeout_s: float, url: str) -> None:
    """Wait (clock seconds) for a heartbeat and the keeper's required messages; raise
    `LinkError` naming each one that never came, e.g. "uav_1: no LOCAL_POSITION_NED within
    30 s (requested at 30 Hz, SET_MESSAGE_INTERVAL accepted)"."""
    from gcs_service.links.streams import StreamKeeper

    assert isinstance(keeper, StreamKeeper)
    deadline = link.clock.now() + timeout_s
    while True:
        if link.connected() and not keeper.missing(required_only=True):
            return
        if link.clock.now() > deadline:
            break
        await link.clock.sleep(0.05)
    if link.telemetry.heartbeat_s is None:
        raise LinkError(f"{link.vehicle_id}: no HEARTBEAT within {timeout_s:.0f} s on {url}")
    if not link.connected():
        raise LinkError(f"{link.vehicle_id}: heartbeat lost on {url}")
    raise LinkError("; ".join(f"{link.vehicle_id}: no {s.name} within {timeout_s:.0f} s "
                              f"({keeper.describe(s)})"
                              for s in keeper.missing_requests(required_only=True)))
