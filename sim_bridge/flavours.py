"""The two autopilot flavours: their modes, mode encodings and flight behaviours.

PX4 (``custom_mode = main << 16 | sub << 24``): boots in HOLD (AUTO/LOITER, 4/3). OFFBOARD (main
6) is granted only after setpoints have streamed for ``offboard_min_stream_s`` with no gap over
``1 / offboard_min_rate_hz``, else MAV_RESULT_TEMPORARILY_REJECTED; in OFFBOARD, no setpoint for
``offboard_loss_s`` → HOLD where it is. NAV_TAKEOFF (armed) → AUTO/TAKEOFF (4/2), climbing at
1.5 m/s to param7 (AMSL; NaN = home + ``takeoff_alt_m``), then HOLD there. NAV_LAND or AUTO/LAND
(4/6) descends at 0.7 m/s and auto-disarms. Manual modes need an RC and are refused.
Telemetry as on PX4's API link: streamed by default, except GPS_GLOBAL_ORIGIN, which is sent once
when the EKF origin is set and then only on REQUEST_MESSAGE(49). Projection: PX4's sphere.

ArduPilot Copter (``custom_mode`` = mode number): boots in STABILIZE (0). GUIDED (4) follows
setpoints; position targets never time out, velocity/acceleration-only ones after
``guided_timeout_s`` (the vehicle brakes). On the ground GUIDED ignores targets until NAV_TAKEOFF
(param7 = altitude above home, GUIDED and armed required), which climbs at 2.5 m/s. Position-only
targets fly at WPNAV speeds (5 m/s). LAND (9) descends at 0.5 m/s. BRAKE holds position.
LOITER/POSHOLD/ALT_HOLD take their climb rate from the pilot's throttle, which without RC sits at
its minimum: in the air they descend at ``PILOT_SPEED_DN`` (2.5 m/s) until the vehicle lands
(and then disarms). Refusals are MAV_RESULT_FAILED. Telemetry as ArduCopter's default stream
rates (all 0): HEARTBEAT only, GPS_GLOBAL_ORIGIN and HOME_POSITION once when the origin is set;
everything else only when asked (SET_MESSAGE_INTERVAL, REQUEST_DATA_STREAM for the POSITION,
EXTENDED_STATUS and EXTRA1 groups, REQUEST_MESSAGE); EXTENDED_SYS_STATE only through
SET_MESSAGE_INTERVAL. Projection: ArduPilot's ``Location`` flat earth (6 378 137 m).
"""

from __future__ import annotations

import math
from typing import ClassVar

import numpy as np

from planning_core.geodesy import geodetic_from_ned_ap, ned_from_geodetic_ap

from .autopilot import EKF_STATUS_REPORT_ID, Autopilot, Setpoint, log, mav

PX4_MAIN = {1: "MANUAL", 2: "ALTCTL", 3: "POSCTL", 4: "AUTO", 5: "ACRO", 6: "OFFBOARD",
            7: "STABILIZED", 8: "RATTITUDE"}
PX4_AUTO = {1: "READY", 2: "TAKEOFF", 3: "LOITER", 4: "MISSION", 5: "RTL", 6: "LAND"}
PX4_NAMES = {(4, 3): "HOLD", (4, 2): "TAKEOFF", (4, 6): "LAND", (4, 5): "RTL",
             (4, 4): "MISSION"}
COPTER_MODES = {0: "STABILIZE", 1: "ACRO", 2: "ALT_HOLD", 3: "AUTO", 4: "GUIDED", 5: "LOITER",
                6: "RTL", 7: "CIRCLE", 9: "LAND", 11: "DRIFT", 13: "SPORT", 14: "FLIP",
                15: "AUTOTUNE", 16: "POSHOLD", 17: "BRAKE", 18: "THROW", 20: "GUIDED_NOGPS",
                21: "SMART_RTL"}


def px4_custom_mode(main: int, sub: int = 0) -> int:
    """PX4 heartbeat ``custom_mode`` for a main/sub mode pair."""
    return (main << 16) | (sub << 24)


PX4_HOLD = px4_custom_mode(4, 3)
PX4_TAKEOFF = px4_custom_mode(4, 2)
PX4_LAND = px4_custom_mode(4, 6)
PX4_OFFBOARD = px4_custom_mode(6)
COPTER_GUIDED, COPTER_LAND, COPTER_STABILIZE = 4, 9, 0


class _Flavour(Autopilot):
    """Shared takeoff/landing mechanics."""

    takeoff_speed_m_s = 1.5
    land_speed_m_s = 0.7
    _takeoff_down_m: float | None = None

    def set_mode(self, custom_mode: int) -> None:
        if custom_mode != self.custom_mode:
            old = self.mode_name()
            self.custom_mode = custom_mode
            log.info("sys %d: mode %s -> %s", self.sysid, old, self.mode_name())

    def start_climb(self, down_m: float) -> None:
        """Climb vertically at ``takeoff_speed_m_s`` to ``down_m`` (local NED)."""
        i, d = self.i, self.dyn
        self._takeoff_down_m = down_m
        pos = d.pos_ned_m[i].copy()
        pos[2] = down_m
        d.set_target(i, pos, np.zeros(3), None, float(d.yaw_rad[i]))
        d.vel_max_up_m_s[i] = self.takeoff_speed_m_s

    def climb_done(self) -> bool:
        if self._takeoff_down_m is None:
            return False
        if abs(self.dyn.pos_ned_m[self.i, 2] - self._takeoff_down_m) < 0.1:
            self._takeoff_down_m = None
            self.dyn.reset_limits(self.i)
            return True
        return False

    def start_descent(self) -> None:
        i, d = self.i, self.dyn
        self._takeoff_down_m = None
        d.reset_limits(i)
        pos = d.pos_ned_m[i].copy()
        pos[2] = math.nan
        d.set_target(i, pos, np.array([0.0, 0.0, self.land_speed_m_s]), None,
                     float(d.yaw_rad[i]))

    def hold(self) -> None:
        self._takeoff_down_m = None
        self.dyn.reset_limits(self.i)
        if self.armed and not self.landed:
            self.dyn.hold_here(self.i)
        else:
            self.dyn.set_target(self.i, self.dyn.pos_ned_m[self.i] * [1, 1, 0], np.zeros(3))


class Px4Autopilot(_Flavour):
    """PX4 multicopter behaviour (see module docstring)."""

    flavour = "px4"
    autopilot_type = mav.MAV_AUTOPILOT_PX4
    deny_result = mav.MAV_RESULT_DENIED
    default_intervals: ClassVar[dict[int, float | None]] = {
        **Autopilot.default_intervals, mav.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN: None,
        mav.MAVLINK_MSG_ID_ESTIMATOR_STATUS: 1.0}
    announce_on_origin: ClassVar[tuple[int, ...]] = (mav.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN,)
    takeoff_speed_m_s = 1.5
    land_speed_m_s = 0.7

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.custom_mode = PX4_HOLD

    def mode_name(self) -> str:
        main, sub = (self.custom_mode >> 16) & 0xFF, (self.custom_mode >> 24) & 0xFF
        if main == 4:
            return PX4_NAMES.get((4, sub), f"AUTO.{PX4_AUTO.get(sub, sub)}")
        return PX4_MAIN.get(main, f"PX4_{main}_{sub}")

    def mode_flags(self) -> int:
        f = mav.MAV_MODE_FLAG_STABILIZE_ENABLED
        if self.custom_mode in (PX4_HOLD, PX4_TAKEOFF, PX4_LAND):
            f |= mav.MAV_MODE_FLAG_AUTO_ENABLED | mav.MAV_MODE_FLAG_GUIDED_ENABLED
        elif self.custom_mode == PX4_OFFBOARD:
            f |= mav.MAV_MODE_FLAG_GUIDED_ENABLED
        return f

    def taking_off(self) -> bool:
        return self.custom_mode == PX4_TAKEOFF

    def landing(self) -> bool:
        return self.custom_mode == PX4_LAND

    def can_arm(self) -> bool:
        if self.custom_mode == PX4_OFFBOARD:
            return self.stream_ok()
        return self.custom_mode != PX4_LAND

    def request_mode(self, base_mode: int, main: int, sub: int) -> int:
        if not base_mode & mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return mav.MAV_RESULT_DENIED
        if main == 6:
            if self.custom_mode == PX4_OFFBOARD:
                return mav.MAV_RESULT_ACCEPTED
            if not self.ekf_ready or not self.stream_ok():
                self.statustext(mav.MAV_SEVERITY_CRITICAL,
                                "Switching to Offboard is currently not available")
                return mav.MAV_RESULT_TEMPORARILY_REJECTED
            self.set_mode(PX4_OFFBOARD)
            assert self.setpoint is not None
            self._takeoff_down_m = None
            self.dyn.reset_limits(self.i)
            self.apply_setpoint(self.setpoint)
            return mav.MAV_RESULT_ACCEPTED
        if main == 4 and sub == 3:
            if not self.ekf_ready:
                return mav.MAV_RESULT_TEMPORARILY_REJECTED
            if self.custom_mode != PX4_HOLD:
                self.set_mode(PX4_HOLD)
                self.hold()
            return mav.MAV_RESULT_ACCEPTED
        if main == 4 and sub == 6:
            return self.land()
        if main == 4 and sub == 2:
            return self.takeoff(math.nan)
        if main in PX4_MAIN:
            self.statustext(mav.MAV_SEVERITY_CRITICAL, f"{self.mode_name_of(main, sub)} "
                            "not available in this simulator")
            return mav.MAV_RESULT_TEMPORARILY_REJECTED
        return mav.MAV_RESULT_DENIED

    @staticmethod
    def mode_name_of(main: int, sub: int) -> str:
        if main == 4:
            return PX4_NAMES.get((4, sub), f"AUTO.{PX4_AUTO.get(sub, sub)}")
        return PX4_MAIN.get(main, str(main))

    def takeoff(self, alt_param: float) -> int:
        if not self.armed:
            self.statustext(mav.MAV_SEVERITY_CRITICAL, "Takeoff denied: disarmed")
            return mav.MAV_RESULT_DENIED
        if not self.ekf_ready:
            return mav.MAV_RESULT_TEMPORARILY_REJECTED
        alt_amsl = alt_param if math.isfinite(alt_param) else (self.home.alt_m
                                                               + self.opt.takeoff_alt_m)
        self.set_mode(PX4_TAKEOFF)
        self.start_climb(self.origin.alt_m - alt_amsl)
        return mav.MAV_RESULT_ACCEPTED

    def land(self) -> int:
        self.set_mode(PX4_LAND)
        self.start_descent()
        return mav.MAV_RESULT_ACCEPTED

    def on_setpoint(self, sp: Setpoint) -> None:
        if self.custom_mode == PX4_OFFBOARD:
            self.apply_setpoint(sp)

    def on_armed(self) -> None:
        if self.custom_mode == PX4_OFFBOARD and self.setpoint is not None:
            self.apply_setpoint(self.setpoint)  # armed in OFFBOARD: fly the stream from here

    def update_mode(self) -> None:
        if self.custom_mode == PX4_TAKEOFF and self.climb_done():
            self.set_mode(PX4_HOLD)  # keeps the takeoff target
        elif self.custom_mode == PX4_OFFBOARD:
            sp = self.setpoint
            if sp is None or self.now_s - sp.time_s > self.opt.offboard_loss_s:
                self.statustext(mav.MAV_SEVERITY_WARNING, "Failsafe: offboard lost, holding")
                self.set_mode(PX4_HOLD)
                self.hold()
        elif not self.armed and self.custom_mode in (PX4_TAKEOFF, PX4_LAND):
            self.set_mode(PX4_HOLD)
            self.hold()

    def sw_version(self) -> int:
        return (1 << 24) | (15 << 16) | (2 << 8) | 255


class ArduPilotAutopilot(_Flavour):
    """ArduPilot Copter behaviour (see module docstring)."""

    flavour = "ardupilot"
    autopilot_type = mav.MAV_AUTOPILOT_ARDUPILOTMEGA
    deny_result = mav.MAV_RESULT_FAILED
    default_intervals: ClassVar[dict[int, float | None]] = {
        **dict.fromkeys(Autopilot.default_intervals), mav.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
        EKF_STATUS_REPORT_ID: None}
    announce_on_origin: ClassVar[tuple[int, ...]] = (mav.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN,
                                                     mav.MAVLINK_MSG_ID_HOME_POSITION)
    data_streams: ClassVar[dict[int, tuple[int, ...]]] = {
        mav.MAV_DATA_STREAM_EXTENDED_STATUS: (mav.MAVLINK_MSG_ID_SYS_STATUS,
                                              mav.MAVLINK_MSG_ID_GPS_RAW_INT),
        mav.MAV_DATA_STREAM_POSITION: (mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
                                       mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED),
        mav.MAV_DATA_STREAM_EXTRA1: (mav.MAVLINK_MSG_ID_ATTITUDE,),
        mav.MAV_DATA_STREAM_EXTRA3: (EKF_STATUS_REPORT_ID,)}
    ned_from_geodetic = staticmethod(ned_from_geodetic_ap)
    geodetic_from_ned = staticmethod(geodetic_from_ned_ap)
    throttle_modes: ClassVar[set[int]] = {2, 5, 16}  # ALT_HOLD, LOITER, POSHOLD
    pilot_speed_dn_m_s = 2.5  # PILOT_SPEED_DN 0 → PILOT_SPEED_UP (250 cm/s)
    takeoff_speed_m_s = 2.5
    land_speed_m_s = 0.5
    supported: ClassVar[set[int]] = {0, 2, 4, 5, 9, 16, 17}
    needs_position: ClassVar[set[int]] = {4, 5, 16, 17}
    armable: ClassVar[set[int]] = {0, 2, 4, 5, 16}
    wp_speed_xy_m_s = 5.0

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.custom_mode = COPTER_STABILIZE
        self._braked = False

    def mode_name(self) -> str:
        return COPTER_MODES.get(self.custom_mode, f"MODE_{self.custom_mode}")

    def mode_flags(self) -> int:
        f = mav.MAV_MODE_FLAG_STABILIZE_ENABLED
        if self.custom_mode == COPTER_GUIDED:
            f |= mav.MAV_MODE_FLAG_GUIDED_ENABLED
        return f

    def taking_off(self) -> bool:
        return self._takeoff_down_m is not None

    def landing(self) -> bool:
        return self.custom_mode == COPTER_LAND

    def can_arm(self) -> bool:
        return self.custom_mode in self.armable

    def handle_set_mode(self, m: mav.MAVLink_message) -> None:
        result = self.request_mode(m.base_mode, m.custom_mode, 0)
        self._emit(self._enc.command_ack_encode(mav.MAVLINK_MSG_ID_SET_MODE, result, 0, 0,
                                                m.get_srcSystem(), m.get_srcComponent()))

    def request_mode(self, base_mode: int, main: int, sub: int) -> int:
        if not base_mode & mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return mav.MAV_RESULT_DENIED
        if main == self.custom_mode:
            return mav.MAV_RESULT_ACCEPTED
        if main not in self.supported or (main in self.needs_position and not self.ekf_ready):
            self.statustext(mav.MAV_SEVERITY_WARNING, f"Mode change to {main} failed")
            return mav.MAV_RESULT_FAILED
        if main == COPTER_LAND:
            return self.land()
        self.set_mode(main)
        self.hold()
        self._braked = False
        if main in self.throttle_modes:
            self.throttle_at_minimum()
        return mav.MAV_RESULT_ACCEPTED

    def throttle_at_minimum(self) -> None:
        """No RC: the throttle stick at its minimum asks for the full descent rate."""
        if not self.armed or self.landed:
            return
        i, d = self.i, self.dyn
        pos = d.pos_ned_m[i].copy()
        pos[2] = math.nan
        d.vel_max_down_m_s[i] = self.pilot_speed_dn_m_s
        d.set_target(i, pos, np.array([0.0, 0.0, self.pilot_speed_dn_m_s]), None,
                     float(d.yaw_rad[i]))

    def takeoff(self, alt_param: float) -> int:
        if (self.custom_mode != COPTER_GUIDED or not self.armed or not self.landed
                or not math.isfinite(alt_param) or alt_param <= 0.0):
            self.statustext(mav.MAV_SEVERITY_WARNING, "Takeoff failed")
            return mav.MAV_RESULT_FAILED
        self.start_climb(self.origin.alt_m - (self.home.alt_m + alt_param))
        return mav.MAV_RESULT_ACCEPTED

    def land(self) -> int:
        self.set_mode(COPTER_LAND)
        self.start_descent()
        return mav.MAV_RESULT_ACCEPTED

    def on_setpoint(self, sp: Setpoint) -> None:
        if self.custom_mode != COPTER_GUIDED or not self.armed:
            return
        if self.landed and self._takeoff_down_m is None:
            return  # ArduPilot stays on the ground in GUIDED until NAV_TAKEOFF
        self._takeoff_down_m = None
        self._braked = False
        pos_only = (np.isfinite(sp.pos_ned_m).all() and not np.isfinite(sp.vel_ned_m_s).any()
                    and not np.isfinite(sp.acc_ned_m_s2).any())
        self.dyn.reset_limits(self.i)
        if pos_only:  # handed to the waypoint planner
            self.dyn.vel_max_xy_m_s[self.i] = self.wp_speed_xy_m_s
            self.dyn.vel_max_up_m_s[self.i] = self.takeoff_speed_m_s
        self.apply_setpoint(sp)

    def update_mode(self) -> None:
        if self.custom_mode != COPTER_GUIDED:
            return
        if self.climb_done():
            return
        sp = self.setpoint
        if (sp is not None and not self._braked and self._takeoff_down_m is None
                and not np.isfinite(sp.pos_ned_m).any()
                and self.now_s - sp.time_s > self.opt.guided_timeout_s
                and self.armed and not self.landed):
            self._braked = True
            self.dyn.hold_here(self.i)

    def sw_version(self) -> int:
        return (4 << 24) | (5 << 16) | (7 << 8) | 255
