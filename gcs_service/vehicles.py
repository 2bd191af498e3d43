"""Extension points for vehicle execution: the link registry and the `ExecutionBackend` protocol.

The MAVLink side (gcs_service/links/, execution.py, setpoints.py) plugs in here: it registers
vehicles in `VehicleRegistry` (shown by `GET /v1/vehicles`, and its changes are pushed on the
live stream) and provides an `ExecutionBackend` that the execute/abort routes call. Until one is
installed (`ServiceState.execution`), those routes answer 409.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

if TYPE_CHECKING:
    from gcs_service.authority import CertifiedPlan
    from gcs_service.links.base import Telemetry

#: GPS_RAW_INT fix_type (GPS_FIX_TYPE) → what an operator reads
GPS_FIX_NAMES = {0: "no GPS", 1: "no fix", 2: "2D", 3: "3D", 4: "DGPS", 5: "RTK float",
                 6: "RTK fixed", 7: "static", 8: "PPP"}
#: estimator flags that must all be set: attitude, horizontal velocity, absolute horizontal
#: and vertical position (ESTIMATOR_STATUS_FLAGS / EKF_STATUS_FLAGS share these bits)
EKF_NEEDED_FLAGS = 1 | 2 | 16 | 32
#: and none of: constant-position mode (128), uninitialised (ArduPilot) or GPS glitch (PX4)
#: (1024), accelerometer error (PX4, 2048), GPS glitching (ArduPilot, 32768)
EKF_BAD_FLAGS = 128 | 1024 | 2048 | 32768
STATUSTEXT_KEPT = 10


@dataclass(frozen=True)
class VehicleState:
    """What the service knows of one vehicle; positions in metres, local ENU."""

    id: str
    link_state: str = "unknown"  # "connected", "lost", "unknown"
    last_heartbeat_monotonic: float | None = None
    mode: str | None = None
    armed: bool | None = None
    position_enu_m: tuple[float, float, float] | None = None
    #: with a MAVLink signing key: incoming frames dropped for no or a wrong signature
    #: ``{"unsigned_dropped": n, "bad_signature_dropped": m}``; None when the link is unsigned
    signing: dict[str, int] | None = None
    #: requested telemetry that has not come (or stopped), e.g. ("EXTENDED_SYS_STATE",)
    missing_streams: tuple[str, ...] = ()
    # what an operator watches (None until the vehicle sent it); see `telemetry_fields`
    autopilot: str | None = None
    battery_pct: int | None = None  # SYS_STATUS battery_remaining
    battery_voltage_v: float | None = None
    gps_fix: str | None = None  # GPS_RAW_INT fix type, e.g. "3D"
    satellites: int | None = None
    ekf_ok: bool | None = None  # the estimator's flags: attitude, velocity, position valid
    ekf_flags: int | None = None
    ground_speed_mps: float | None = None  # horizontal, from LOCAL_POSITION_NED
    heading_deg: float | None = None  # GLOBAL_POSITION_INT, 0 = north, clockwise
    alt_above_home_m: float | None = None
    lat_deg: float | None = None
    lon_deg: float | None = None
    link_quality_pct: float | None = None  # frames received / sent, from sequence gaps
    #: the latest STATUSTEXT, oldest first: {"time_s" (unix), "severity" (MAV_SEVERITY), "text"}
    statustext: tuple[dict[str, Any], ...] = ()
    #: the mission that flies it (its latest) and what the vehicle does in it: the fleet's
    #: phase, or its own state after a per-vehicle command ("holding", "returning", ...)
    mission_id: str | None = None
    task: str | None = None

    def view(self, now_monotonic: float | None = None) -> dict:
        """The wire form, with the heartbeat age in seconds."""
        now = time.monotonic() if now_monotonic is None else now_monotonic
        d = asdict(self)
        last = d.pop("last_heartbeat_monotonic")
        d["heartbeat_age_s"] = None if last is None else max(0.0, now - last)
        d["position_enu_m"] = list(self.position_enu_m) if self.position_enu_m else None
        d["signing"] = dict(self.signing) if self.signing is not None else None
        d["missing_streams"] = list(self.missing_streams)
        d["statustext"] = [dict(x) for x in self.statustext]
        return d


def _finite(x: float | None, digits: int) -> float | None:
    return None if x is None or not math.isfinite(x) else round(float(x), digits)


def telemetry_fields(t: Telemetry, autopilot: str | None = None) -> dict[str, Any]:
    """The operator's columns of `VehicleState` from a link's `Telemetry` (keyword arguments)."""
    flags = t.ekf_flags
    ekf_ok = None if flags is None else (
        flags & EKF_NEEDED_FLAGS == EKF_NEEDED_FLAGS and not flags & EKF_BAD_FLAGS)
    v = t.velocity_ned_m_s
    g = t.global_position
    pct = t.battery_remaining_pct
    return {
        "autopilot": autopilot,
        "battery_pct": None if pct is None or pct < 0 else int(pct),
        "battery_voltage_v": _finite(t.battery_voltage_v, 2),
        "gps_fix": None if t.gps_fix_type is None else GPS_FIX_NAMES.get(
            t.gps_fix_type, f"type {t.gps_fix_type}"),
        "satellites": None if t.satellites is None or t.satellites == 255 else t.satellites,
        "ekf_ok": ekf_ok, "ekf_flags": flags,
        "ground_speed_mps": None if v is None else _finite(math.hypot(v[0], v[1]), 3),
        "heading_deg": _finite(t.heading_deg, 1),
        "alt_above_home_m": _finite(t.height_above_home_m(), 3),
        "lat_deg": None if g is None else _finite(g.lat_deg, 8),
        "lon_deg": None if g is None else _finite(g.lon_deg, 8),
        "link_quality_pct": None if t.link_quality is None else _finite(
            100.0 * t.link_quality, 1),
        "statustext": tuple({"time_s": round(ts, 3), "severity": sev, "text": text}
                            for ts, sev, text in list(t.statustext_log)[-STATUSTEXT_KEPT:]),
    }


@dataclass
class VehicleRegistry:
    """Vehicles by id; `listeners` are called with each updated state (e.g. the live stream)."""

    vehicles: dict[str, VehicleState] = field(default_factory=dict)
    listeners: list[Callable[[VehicleState], None]] = field(default_factory=list)

    def update(self, state: VehicleState) -> None:
        """Insert or replace a vehicle's state and notify the listeners."""
        self.vehicles[state.id] = state
        for fn in list(self.listeners):
            fn(state)

    def views(self) -> list[dict]:
        """Every vehicle's wire form, sorted by id."""
        now = time.monotonic()
        return [self.vehicles[k].view(now) for k in sorted(self.vehicles)]


@runtime_checkable
class ExecutionBackend(Protocol):
    """Streams a planned mission to its vehicles. Implementations raise ServiceError to refuse.

    `execute` returns once the whole flight is certified and reserved (status `executing`);
    `abort` returns once every vehicle was told to hold position; `land` and `return_home`
    once the leg is certified (and, for the return, reserved).
    """

    async def execute(self, plan: CertifiedPlan, *, launch: str = "now",
                      after: str | None = None) -> None:
        """Certify take-off, approach and mission of a plan the gate certified, from where the
        vehicles are; fly them."""
        ...

    async def abort(self, mission_id: str, *, vehicles: Sequence[str] | None = None) -> None:
        """Make every vehicle of the mission (or only `vehicles`) hold position now."""
        ...

    async def land(self, mission_id: str, *, vehicles: Sequence[str] | None = None) -> None:
        """Land every vehicle of a mission that is not flying (or only `vehicles`, also while
        it flies), where it is."""
        ...

    async def return_home(self, mission_id: str, *, launch: str = "now",
                          vehicles: Sequence[str] | None = None) -> None:
        """Fly every vehicle (or only `vehicles`) back to its take-off point on a certified
        leg, then land it."""
        ...

    async def recover(self) -> list[str]:
        """At start: hold every vehicle of a mission left executing; mark it interrupted."""
        ...
