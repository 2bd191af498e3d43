"""Autopilot flavours on the ground-station side: what PX4 and ArduPilot Copter mean by a mode,
a hold, a take-off, a landing, the landed state, the telemetry to ask for, and their frames.

Every `VehicleLink` carries one flavour (``link.flavour``, from `flavour_for`); the execution asks
it instead of comparing autopilot names. Mode numbers and names live here and nowhere else on the
ground-station side.

Holding without a pilot (the abort and end-of-mission hold, `Flavour.hold`):

- **PX4**: in OFFBOARD, stay there on a position target at the hold point, which the link
  itself keeps re-sending (`VehicleLink.keep_setpoint`, 10 Hz) until the next command or stream.
  PX4's own Hold (AUTO.LOITER) is only the fallback outside OFFBOARD: on PX4 SITL (SIH, main
  2026-03, issue 17) entering it from OFFBOARD once climbed 0.7 m before settling back, and it
  wanders 0.3-0.6 m horizontally over 10 s, where the OFFBOARD position controller holds within
  a few centimetres. Should the ground station go silent, PX4's offboard-loss failsafe
  (``COM_OF_LOSS_T``, then ``COM_OBL_RC_ACT``) still takes over.
- **ArduPilot Copter**: stay in (or enter) GUIDED and send a position target at the hold point;
  position targets never time out in GUIDED. If GUIDED is refused, BRAKE. **Never LOITER**:
  LOITER takes its climb rate from the throttle stick, which without RC sits at its minimum, so
  the vehicle descends (~2.5 m/s) to the ground.
"""

from __future__ import annotations

import asyncio
import logging
import math
import struct
from dataclasses import dataclass
from typing import ClassVar, Protocol

from gcs_service.links.errors import CommandRefusedError
from gcs_service.links.telemetry import Telemetry
from gcs_service.setpoints import Setpoint, VehicleFrame
from planning_core.geodesy import (
    ARDUPILOT_EARTH_RADIUS_M,
    EARTH_RADIUS_M,
    Geodetic,
    geodetic_from_ned,
    geodetic_from_ned_ap,
    ned_from_geodetic,
    ned_from_geodetic_ap,
)

log = logging.getLogger("gcs_service.links.flavours")


class ModeLink(Protocol):
    """What a flavour drives on a link to hold, land or return (every `VehicleLink` is one)."""

    @property
    def vehicle_id(self) -> str: ...
    @property
    def telemetry(self) -> Telemetry: ...
    async def set_mode(self, mode: str) -> None: ...
    async def send_setpoint(self, sp: Setpoint) -> None: ...
    def keep_setpoint(self, sp: Setpoint) -> None: ...

# MAV_LANDED_STATE
LANDED_UNDEFINED, ON_GROUND, IN_AIR, TAKEOFF, LANDING = 0, 1, 2, 3, 4
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
MAV_SYS_STATUS_PREARM_CHECK = 0x10000000  # SYS_STATUS sensor bit: the firmware's pre-arm checks
#: estimator flags needed before arming — the same low bits in PX4's ESTIMATOR_STATUS_FLAGS and
#: ArduPilot's EKF_STATUS_FLAGS: attitude, horizontal and vertical velocity, absolute horizontal
#: and vertical position
EKF_NEEDED_TO_ARM: dict[int, str] = {1: "attitude", 2: "horizontal velocity",
                                     4: "vertical velocity", 16: "absolute position",
                                     32: "absolute altitude"}
#: and flags that forbid it: PX4 GPS glitch / ArduPilot EKF uninitialised (1024), PX4
#: accelerometer error (2048), ArduPilot GPS glitch (32768). Not constant-position mode (128):
#: PX4 SITL reports flags 0x3ff, that bit included, on the ground while it is ready to arm.
EKF_FORBIDS_ARMING: dict[int, str] = {1024: "GPS glitch / not initialised",
                                      2048: "accelerometer error", 32768: "GPS glitch"}
# MAV_DATA_STREAM groups of REQUEST_DATA_STREAM (the fallback of old firmware)
DATA_STREAM_EXTENDED_STATUS, DATA_STREAM_POSITION, DATA_STREAM_EXTRA3 = 2, 6, 12
# MAV_PARAM_TYPE: the integer types (struct format) and REAL32
PARAM_INT_FORMATS = {1: "<B", 2: "<b", 3: "<H", 4: "<h", 5: "<I", 6: "<i"}
PARAM_REAL32 = 9


@dataclass(frozen=True)
class StreamRequest:
    """One message the ground station needs from the vehicle.

    ``rate_hz`` > 0: asked with MAV_CMD_SET_MESSAGE_INTERVAL (vehicle seconds), with
    REQUEST_DATA_STREAM(``data_stream``) as the fallback when that is refused or unanswered;
    ``rate_hz`` == 0: asked with MAV_CMD_REQUEST_MESSAGE (once, and again until it comes).
    ``required``: connecting fails, naming the message, when it never arrives.
    """

    name: str
    msg_id: int
    rate_hz: float
    required: bool = False
    data_stream: int | None = None

    def how(self) -> str:
        """How it was asked for, for messages: "requested at 30 Hz" / "requested once"."""
        return f"requested at {self.rate_hz:g} Hz" if self.rate_hz > 0 else \
            "requested with REQUEST_MESSAGE"


#: What execution and the dashboard read: local position (tracking, hold), global position,
#: landed state, health, GPS, home, and the EKF origin (frames).
STREAMS: tuple[StreamRequest, ...] = (
    StreamRequest("LOCAL_POSITION_NED", 32, 30.0, True, DATA_STREAM_POSITION),
    StreamRequest("GLOBAL_POSITION_INT", 33, 10.0, False, DATA_STREAM_POSITION),
    StreamRequest("EXTENDED_SYS_STATE", 245, 2.0),
    StreamRequest("SYS_STATUS", 1, 2.0, False, DATA_STREAM_EXTENDED_STATUS),
    StreamRequest("GPS_RAW_INT", 24, 2.0, False, DATA_STREAM_EXTENDED_STATUS),
    StreamRequest("HOME_POSITION", 242, 0.5),
    StreamRequest("GPS_GLOBAL_ORIGIN", 49, 0.0, True),
)


class Flavour:
    """What one autopilot family means by its modes and commands (see the module docstring)."""

    name: ClassVar[str] = ""
    mav_autopilot: ClassVar[int] = 0  # MAV_AUTOPILOT of its heartbeat
    earth_radius_m: ClassVar[float] = EARTH_RADIUS_M
    #: the mode that follows setpoints ("offboard" / "guided")
    setpoint_mode: ClassVar[str] = ""
    #: enter `setpoint_mode` before arming (ArduPilot) rather than after a setpoint stream (PX4)
    setpoint_mode_before_arming: ClassVar[bool] = False
    #: setpoints must stream before `setpoint_mode` is granted (PX4: > 1 s at > 2 Hz)
    needs_prestream: ClassVar[bool] = False
    #: the mode to arm and take off from on the ground (PX4 goes back to OFFBOARD when it
    #: disarms after a landing, and refuses to arm there without a setpoint stream)
    ground_mode: ClassVar[str | None] = None
    #: mode key → DO_SET_MODE (base_mode, custom main, custom sub)
    modes: ClassVar[dict[str, tuple[int, int]]] = {}
    streams: ClassVar[tuple[StreamRequest, ...]] = STREAMS
    #: integer parameters travel as their bytes in PARAM_VALUE's float (PX4) or cast (ArduPilot)
    param_bytewise: ClassVar[bool] = False
    #: the tracking allowance (m) a plan for this autopilot should carry
    #: (``vehicles[k].tracking_allowance_m``): how far its true position strays from the plan
    #: in flight, as measured on its SITL (README, BENCHMARKS.md); `gcs_service.allowance`
    #: warns when a plan carries less
    tracking_allowance_m: ClassVar[float] = 0.0

    def param_to_wire(self, value: float, param_type: int) -> float:
        """The ``param_value`` float of PARAM_SET for ``value`` of MAV_PARAM_TYPE ``param_type``
        (ValueError for an integer type given a fraction or a value out of its range)."""
        fmt = PARAM_INT_FORMATS.get(param_type)
        if fmt is None:
            return float(value)
        if not float(value).is_integer():
            raise ValueError(f"{value!r} for an integer parameter")
        try:
            raw = struct.pack(fmt, int(value))
        except struct.error:
            raise ValueError(f"{value!r} out of range for MAV_PARAM_TYPE {param_type}") from None
        if not self.param_bytewise:
            return float(int(value))
        return float(struct.unpack("<f", raw.ljust(4, b"\0"))[0])

    def param_from_wire(self, wire: float, param_type: int) -> float:
        """The value of a PARAM_VALUE's ``param_value`` of MAV_PARAM_TYPE ``param_type``."""
        fmt = PARAM_INT_FORMATS.get(param_type)
        if fmt is None or not self.param_bytewise:
            return float(wire)
        raw = struct.pack("<f", wire)[:struct.calcsize(fmt)]
        return float(struct.unpack(fmt, raw)[0])

    def mode_name(self, custom_mode: int) -> str:
        """Human name of a heartbeat ``custom_mode``."""
        raise NotImplementedError

    def mode_params(self, mode: str) -> tuple[float, float, float]:
        """DO_SET_MODE params 1–3 for a mode key (e.g. "guided", "land")."""
        if mode not in self.modes:
            raise ValueError(f"mode {mode!r} not available on {self.name} "
                             f"(one of {', '.join(sorted(self.modes))})")
        main, sub = self.modes[mode]
        return float(MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(main), float(sub)

    def custom_mode(self, mode: str) -> int:
        """The heartbeat ``custom_mode`` of a mode key."""
        raise NotImplementedError

    def is_mode(self, custom_mode: int | None, mode: str) -> bool:
        """True if the heartbeat's ``custom_mode`` is the mode key ``mode``."""
        return custom_mode is not None and mode in self.modes and \
            custom_mode == self.custom_mode(mode)

    def takeoff_param7(self, alt_amsl_m: float, alt_rel_home_m: float) -> float:
        """NAV_TAKEOFF param 7 for the target altitude."""
        raise NotImplementedError

    # ------------------------------------------------------------------ landed state
    def landed_state(self, tel: Telemetry) -> int | None:
        """MAV_LANDED_STATE: EXTENDED_SYS_STATE when the vehicle sends it, else inferred
        (disarmed → on the ground; armed → from the height above home); None if unknown."""
        if tel.landed_state not in (None, LANDED_UNDEFINED):
            return tel.landed_state
        if tel.armed is False:
            return ON_GROUND  # a multicopter does not fly disarmed
        height = tel.height_above_home_m()
        if tel.armed and height is not None:
            if height > 1.0:
                return IN_AIR
            vz = tel.velocity_ned_m_s[2] if tel.velocity_ned_m_s else math.inf
            if height < 0.3 and abs(vz) < 0.2:
                return ON_GROUND
        return None

    def not_ready_to_arm(self, tel: Telemetry) -> str:
        """What the firmware's own signals say is still missing before arming ("" when none):
        a 3-D GPS fix (GPS_RAW_INT), the estimator's flags (PX4 ESTIMATOR_STATUS, ArduPilot
        EKF_STATUS_REPORT) and the pre-arm checks bit of SYS_STATUS — each only when the
        vehicle reports it (a vehicle that sends none of them is not held back)."""
        if tel.gps_fix_type is not None and tel.gps_fix_type < 3:
            return f"GPS fix type {tel.gps_fix_type} (a 3-D fix is needed)"
        flags = tel.ekf_flags
        if flags is not None:
            lacking = [n for bit, n in EKF_NEEDED_TO_ARM.items() if not flags & bit]
            bad = [n for bit, n in EKF_FORBIDS_ARMING.items() if flags & bit]
            if lacking or bad:
                return (f"estimator not ready (flags 0x{flags:x}: "
                        + ", ".join([*(f"no {n}" for n in lacking), *bad]) + ")")
        present, health = tel.sensors_present, tel.sensors_health
        if present is not None and health is not None and present & MAV_SYS_STATUS_PREARM_CHECK \
                and not health & MAV_SYS_STATUS_PREARM_CHECK:
            last = tel.statustext[-1] if tel.statustext else ""
            return "pre-arm checks failing" + (f" (last STATUSTEXT: {last!r})" if last else "")
        return ""

    def can_take_off(self, tel: Telemetry) -> bool:
        """NAV_TAKEOFF only from the ground (both refuse or misbehave otherwise)."""
        return self.landed_state(tel) == ON_GROUND

    # ------------------------------------------------------------------ frames
    def ned_from_geodetic(self, point: Geodetic, ref: Geodetic) -> tuple[float, float]:
        """(north_m, east_m) of ``point`` from ``ref`` with this firmware's projection."""
        return ned_from_geodetic(point.lat_deg, point.lon_deg, ref.lat_deg, ref.lon_deg,
                                 self.earth_radius_m)

    def geodetic_from_ned(self, north_m: float, east_m: float,
                          ref: Geodetic) -> tuple[float, float]:
        """(lat_deg, lon_deg) of a local offset from ``ref`` with this firmware's projection."""
        return geodetic_from_ned(north_m, east_m, ref.lat_deg, ref.lon_deg, self.earth_radius_m)

    def frame(self, mission_origin: Geodetic, vehicle_origin: Geodetic) -> VehicleFrame:
        """Mission ENU → this vehicle's local NED, the offset computed as the firmware would."""
        n, e = self.ned_from_geodetic(mission_origin, vehicle_origin)
        return VehicleFrame((n, e, vehicle_origin.alt_m - mission_origin.alt_m), mission_origin)

    def global_int(self, sp: Setpoint, mission_origin: Geodetic) -> tuple[int, int, float]:
        """A setpoint's mission-ENU position → (lat 1e-7 deg, lon 1e-7 deg, alt AMSL m), with
        the projection the vehicle will invert."""
        e, n, u = sp.enu_m
        lat, lon = self.geodetic_from_ned(n, e, mission_origin)
        return round(lat * 1e7), round(lon * 1e7), mission_origin.alt_m + u

    # ------------------------------------------------------------------ pilot actions
    async def hold(self, link: ModeLink, sp: Setpoint | None) -> str:
        """Hold position without a pilot at ``sp`` (None: where it is); returns the mode key
        the vehicle holds in (what its heartbeat will show)."""
        raise NotImplementedError

    async def land(self, link: ModeLink) -> None:
        """Land where it is (LAND)."""
        await link.set_mode("land")

    async def return_home(self, link: ModeLink) -> None:
        """The autopilot's own return to launch (RTL)."""
        await link.set_mode("rtl")


def _px4_custom_mode(main: int, sub: int) -> int:
    return (main << 16) | (sub << 24)


class Px4Flavour(Flavour):
    """PX4 multicopter: ``custom_mode = main << 16 | sub << 24``; OFFBOARD follows setpoints."""

    name = "px4"
    mav_autopilot = 12
    #: and the estimator's health, PX4's way
    streams: ClassVar[tuple[StreamRequest, ...]] = (
        *STREAMS, StreamRequest("ESTIMATOR_STATUS", 230, 1.0))
    earth_radius_m = EARTH_RADIUS_M
    #: PX4 SIH (issue 17): RMS 0.16-0.24 m against the estimate, the estimate itself 0.2-0.4 m/s
    #: and 1-2° off the truth; two vehicles 0.926 m apart in the plan came within 0.594 m
    tracking_allowance_m = 0.2
    setpoint_mode = "offboard"
    needs_prestream = True
    param_bytewise = True
    ground_mode = "hold"
    modes: ClassVar[dict[str, tuple[int, int]]] = {
        "offboard": (6, 0), "hold": (4, 3), "land": (4, 6), "rtl": (4, 5), "takeoff": (4, 2),
        "mission": (4, 4), "posctl": (3, 0)}
    MAIN: ClassVar[dict[int, str]] = {1: "MANUAL", 2: "ALTCTL", 3: "POSCTL", 4: "AUTO",
                                      5: "ACRO", 6: "OFFBOARD", 7: "STABILIZED", 8: "RATTITUDE"}
    AUTO: ClassVar[dict[int, str]] = {1: "READY", 2: "TAKEOFF", 3: "HOLD", 4: "MISSION",
                                      5: "RTL", 6: "LAND"}

    def mode_name(self, custom_mode: int) -> str:
        main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
        if main == 4:
            return self.AUTO.get(sub, f"AUTO.{sub}")
        return self.MAIN.get(main, f"PX4_{main}_{sub}")

    def custom_mode(self, mode: str) -> int:
        return _px4_custom_mode(*self.modes[mode])

    def takeoff_param7(self, alt_amsl_m: float, alt_rel_home_m: float) -> float:
        """PX4 takes the take-off altitude AMSL."""
        return alt_amsl_m

    async def hold(self, link: ModeLink, sp: Setpoint | None) -> str:
        """In OFFBOARD: a target at ``sp`` that the link keeps re-sending (OFFBOARD holds on
        it); otherwise, or without a target, PX4's Hold (AUTO.LOITER)."""
        if sp is not None and self.is_mode(link.telemetry.custom_mode, "offboard"):
            await link.send_setpoint(sp)
            link.keep_setpoint(sp)
            return "offboard"
        await link.set_mode("hold")
        return "hold"


class ArduPilotFlavour(Flavour):
    """ArduPilot Copter: ``custom_mode`` is the mode number; GUIDED follows setpoints."""

    name = "ardupilot"
    mav_autopilot = 3
    #: and the estimator's health, ArduPilot's way (ardupilotmega 193, stream group EXTRA3)
    streams: ClassVar[tuple[StreamRequest, ...]] = (
        *STREAMS, StreamRequest("EKF_STATUS_REPORT", 193, 1.0, False, DATA_STREAM_EXTRA3))
    earth_radius_m = ARDUPILOT_EARTH_RADIUS_M
    #: ArduCopter SITL (issue 17): RMS 0.06-0.08 m, in-flight separation never below the plan's
    tracking_allowance_m = 0.1
    setpoint_mode = "guided"
    setpoint_mode_before_arming = True
    NUMBERS: ClassVar[dict[int, str]] = {
        0: "STABILIZE", 1: "ACRO", 2: "ALT_HOLD", 3: "AUTO", 4: "GUIDED", 5: "LOITER", 6: "RTL",
        7: "CIRCLE", 9: "LAND", 11: "DRIFT", 13: "SPORT", 14: "FLIP", 15: "AUTOTUNE",
        16: "POSHOLD", 17: "BRAKE", 18: "THROW", 20: "GUIDED_NOGPS", 21: "SMART_RTL"}
    modes: ClassVar[dict[str, tuple[int, int]]] = {
        "stabilize": (0, 0), "alt_hold": (2, 0), "auto": (3, 0), "guided": (4, 0),
        "loiter": (5, 0), "rtl": (6, 0), "land": (9, 0), "poshold": (16, 0), "brake": (17, 0),
        "smart_rtl": (21, 0)}

    def mode_name(self, custom_mode: int) -> str:
        return self.NUMBERS.get(custom_mode, f"MODE_{custom_mode}")

    def custom_mode(self, mode: str) -> int:
        return self.modes[mode][0]

    def takeoff_param7(self, alt_amsl_m: float, alt_rel_home_m: float) -> float:
        """ArduPilot takes the take-off altitude above home (GUIDED and armed, landed)."""
        return alt_rel_home_m

    def ned_from_geodetic(self, point: Geodetic, ref: Geodetic) -> tuple[float, float]:
        return ned_from_geodetic_ap(point.lat_deg, point.lon_deg, ref.lat_deg, ref.lon_deg,
                                    self.earth_radius_m)

    def geodetic_from_ned(self, north_m: float, east_m: float,
                          ref: Geodetic) -> tuple[float, float]:
        return geodetic_from_ned_ap(north_m, east_m, ref.lat_deg, ref.lon_deg,
                                    self.earth_radius_m)

    async def hold(self, link: ModeLink, sp: Setpoint | None) -> str:
        """GUIDED with a position target at ``sp``; BRAKE if GUIDED is refused or there is no
        target to give. Never LOITER (it descends without a pilot's throttle)."""
        tel = link.telemetry
        if sp is None:
            await link.set_mode("brake")
            return "brake"
        if not self.is_mode(tel.custom_mode, "guided"):
            try:
                await link.set_mode("guided")
            except CommandRefusedError as exc:
                log.warning("%s: GUIDED refused for the hold (%s); BRAKE", link.vehicle_id, exc)
                await link.set_mode("brake")
                return "brake"
        for _ in range(3):  # UDP may drop one; the last one received is the target
            await link.send_setpoint(sp)
            await asyncio.sleep(0.02)
        return "guided"


FLAVOURS: dict[str, type[Flavour]] = {"px4": Px4Flavour, "ardupilot": ArduPilotFlavour}


def flavour_for(autopilot: str | Flavour) -> Flavour:
    """The flavour object of a mission link's ``autopilot`` ("px4" or "ardupilot")."""
    if isinstance(autopilot, Flavour):
        return autopilot
    try:
        return FLAVOURS[autopilot]()
    except KeyError:
        raise ValueError(f"autopilot must be px4 or ardupilot, not {autopilot!r}") from None
