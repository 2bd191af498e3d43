"""The scaled clock every link timer uses, and the telemetry record a link keeps of its vehicle.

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

from planning_core.geodesy import Geodetic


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
