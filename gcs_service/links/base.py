"""The `VehicleLink` interface, the scaled clock every timer uses, telemetry and mode tables.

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
from typing import Protocol, runtime_checkable

from gcs_service.setpoints import GeoPoint, Setpoint

HEARTBEAT_PERIOD_S = 1.0
LOST_AFTER_S = 3.0

PX4_MAIN = {1: "MANUAL", 2: "ALTCTL", 3: "POSCTL", 4: "AUTO", 5: "ACRO", 6: "OFFBOARD",
            7: "STABILIZED", 8: "RATTITUDE"}
PX4_AUTO = {1: "READY", 2: "TAKEOFF", 3: "HOLD", 4: "MISSION", 5: "RTL", 6: "LAND"}
COPTER_MODES = {0: "STABILIZE", 1: "ACRO", 2: "ALT_HOLD", 3: "AUTO", 4: "GUIDED", 5: "LOITER",
                6: "RTL", 9: "LAND", 16: "POSHOLD", 17: "BRAKE"}
PX4_OFFBOARD_MAIN = 6
PX4_AUTO_MAIN, PX4_HOLD_SUB, PX4_LAND_SUB = 4, 3, 6
COPTER_GUIDED, COPTER_LOITER, COPTER_LAND = 4, 5, 9


def mode_name(autopilot: str, custom_mode: int) -> str:
    """Human name of a heartbeat ``custom_mode`` for the flavour ("px4" or "ardupilot")."""
    if autopilot == "px4":
        main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
        if main == PX4_AUTO_MAIN:
            return PX4_AUTO.get(sub, f"AUTO.{sub}")
        return PX4_MAIN.get(main, f"PX4_{main}_{sub}")
    return COPTER_MODES.get(custom_mode, f"MODE_{custom_mode}")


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


class LinkError(Exception):
    """A link problem: cannot open, not connected."""


class CommandRefusedError(LinkError):
    """A command the vehicle refused (``result`` = MAV_RESULT) or never acknowledged (None)."""

    def __init__(self, vehicle: str, command: str, result: int | None, detail: str = "") -> None:
        what = "no COMMAND_ACK" if result is None else f"MAV_RESULT {result}"
        super().__init__(f"{vehicle}: {command} refused ({what}){': ' + detail if detail else ''}")
        self.vehicle, self.command, self.result = vehicle, command, result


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
    origin: GeoPoint | None = None  # EKF origin (GPS_GLOBAL_ORIGIN)
    home: GeoPoint | None = None
    landed_state: int | None = None
    statustext: deque[str] = field(default_factory=lambda: deque(maxlen=20))
    _offsets: deque[float] = field(default_factory=lambda: deque(maxlen=64))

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


@runtime_checkable
class VehicleLink(Protocol):
    """One vehicle endpoint. Commands retry until acknowledged and raise `CommandRefusedError`.

    Setpoints are in the vehicle's local NED (`gcs_service.setpoints.Setpoint`); the link may
    send them as SET_POSITION_TARGET_LOCAL_NED or (``global_setpoints``) GLOBAL_INT.
    """

    vehicle_id: str
    autopilot: str  # "px4" or "ardupilot"
    system_id: int
    telemetry: Telemetry
    clock: Clock

    async def open(self) -> None:
        """Open the endpoint and start the GCS heartbeat."""
        ...

    async def close(self) -> None:
        """Stop everything and release the endpoint; idempotent."""
        ...

    def connected(self) -> bool:
        """True while a heartbeat was heard within the loss timeout (3 s)."""
        ...

    async def arm(self) -> None:
        """Arm the motors."""
        ...

    async def takeoff(self, alt_amsl_m: float, alt_rel_home_m: float) -> None:
        """NAV_TAKEOFF to the altitude (PX4 takes AMSL, ArduPilot above home)."""
        ...

    async def set_mode(self, mode: str) -> None:
        """One of "offboard" (PX4), "guided" (ArduPilot), "hold", "land"."""
        ...

    async def send_setpoint(self, sp: Setpoint) -> None:
        """Send one position/velocity/acceleration target (does not wait for the network)."""
        ...
