"""Telemetry encoders of the emulated autopilot (a mixin of ``autopilot.Autopilot``).

Units on the wire follow MAVLink: lat/lon in 1e-7 degrees, altitudes in mm, velocities in cm/s
for GLOBAL_POSITION_INT, SI for LOCAL_POSITION_NED / ATTITUDE. Position messages (local, global,
home, origin) are withheld until the simulated EKF has initialised.

Health: SYS_STATUS carries a battery that drains while armed (a 4S pack, 16.8 V full), GPS_RAW_INT
a 3-D fix with 14 satellites, and the estimator's state goes out as each firmware sends it:
ESTIMATOR_STATUS (PX4, common dialect) or EKF_STATUS_REPORT (ArduPilot, message 193 of the
ardupilotmega dialect), with the attitude/velocity/position flags set once the EKF is ready.
"""

from __future__ import annotations

import math
import os
from typing import TYPE_CHECKING, Any

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import ardupilotmega as apm
from pymavlink.dialects.v20 import common as mav

if TYPE_CHECKING:
    from collections.abc import Callable

    from planning_core.geodesy import Geodetic

    from .dynamics import FleetDynamics

_SENSORS = (mav.MAV_SYS_STATUS_SENSOR_3D_GYRO | mav.MAV_SYS_STATUS_SENSOR_3D_ACCEL
            | mav.MAV_SYS_STATUS_SENSOR_3D_MAG | mav.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
            | mav.MAV_SYS_STATUS_SENSOR_GPS | mav.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
            | mav.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
            | mav.MAV_SYS_STATUS_SENSOR_YAW_POSITION
            | mav.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
            | mav.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
            | mav.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS | mav.MAV_SYS_STATUS_AHRS
            | mav.MAV_SYS_STATUS_SENSOR_BATTERY | mav.MAV_SYS_STATUS_PREARM_CHECK)

#: estimator flags once the EKF is ready: attitude, horizontal/vertical velocity, relative and
#: absolute horizontal position, absolute vertical position (the same low bits in PX4's
#: ESTIMATOR_STATUS_FLAGS and ArduPilot's EKF_STATUS_FLAGS)
EKF_READY_FLAGS = 1 | 2 | 4 | 8 | 16 | 32
EKF_UNINITIALIZED = 1024  # ArduPilot's EKF_UNINITIALIZED (before the EKF is ready)
BATTERY_DRAIN_ARMED_PCT_S = 0.05  # 20 s of flight per percent: a long mission still shows it
BATTERY_DRAIN_IDLE_PCT_S = 0.002


class TelemetryMixin:
    """Builds one MAVLink message per stream from the autopilot's state."""

    _enc: mav.MAVLink
    dyn: FleetDynamics
    i: int
    sysid: int
    now_s: float
    boot_s: float
    custom_mode: int
    autopilot_type: int
    origin: Geodetic
    home: Geodetic
    armed: Any
    ekf_ready: Any
    ned_from_geodetic: Callable[[float, float, float, float], tuple[float, float]]

    def mode_flags(self) -> int:
        raise NotImplementedError

    def landed_state(self) -> int:
        raise NotImplementedError

    def position_geodetic(self) -> Geodetic:
        raise NotImplementedError

    def sw_version(self) -> int:
        return 0

    def _ms(self) -> int:
        return int((self.now_s - self.boot_s) * 1000) & 0xFFFFFFFF

    def _heartbeat(self) -> mav.MAVLink_message:
        base = mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | self.mode_flags()
        if self.armed:
            base |= mav.MAV_MODE_FLAG_SAFETY_ARMED
        status = mav.MAV_STATE_ACTIVE if self.armed else mav.MAV_STATE_STANDBY
        return self._enc.heartbeat_encode(mav.MAV_TYPE_QUADROTOR, self.autopilot_type, base,
                                          self.custom_mode, status, 3)

    def battery_pct(self) -> float:
        """Remaining charge (%): drained by time armed and time idle since boot."""
        last = getattr(self, "_battery_at_s", None)
        used = getattr(self, "_battery_used_pct", 0.0)
        if last is not None and self.now_s > last:
            rate = BATTERY_DRAIN_ARMED_PCT_S if self.armed else BATTERY_DRAIN_IDLE_PCT_S
            used += (self.now_s - last) * rate
        self._battery_at_s, self._battery_used_pct = self.now_s, used
        return max(0.0, 100.0 - used)

    def _sys_status(self) -> mav.MAVLink_message:
        health = _SENSORS if self.ekf_ready else _SENSORS & ~mav.MAV_SYS_STATUS_PREARM_CHECK
        pct = self.battery_pct()
        volt_mv = int(14000 + 2800 * pct / 100.0)  # 4S: 3.5-4.2 V per cell
        current_ca = 1500 if self.armed else 50  # 15 A flying, 0.5 A idle (cA)
        return self._enc.sys_status_encode(_SENSORS, _SENSORS, health, 150, volt_mv, current_ca,
                                           round(pct), 0, 0, 0, 0, 0, 0)

    def _estimator_status(self) -> mav.MAVLink_message:
        """PX4's ESTIMATOR_STATUS: flags, innovation test ratios, accuracy."""
        flags = EKF_READY_FLAGS if self.ekf_ready else 0
        return self._enc.estimator_status_encode(int(self._ms() * 1000), flags, 0.1, 0.1, 0.1,
                                                 0.1, 0.0, 0.0, 0.8, 1.2)

    def _ekf_status_report(self) -> mav.MAVLink_message:
        """ArduPilot's EKF_STATUS_REPORT (ardupilotmega 193): flags and variances."""
        flags = EKF_READY_FLAGS if self.ekf_ready else EKF_UNINITIALIZED
        return apm.MAVLink_ekf_status_report_message(flags, 0.05, 0.05, 0.05, 0.05, 0.0, 0.0)

    def _gps_raw(self) -> mav.MAVLink_message:
        g = self.position_geodetic()
        v = self.dyn.vel_ned_m_s[self.i]
        return self._enc.gps_raw_int_encode(int(self._ms() * 1000), 3, int(g.lat_deg * 1e7),
                                            int(g.lon_deg * 1e7), int(g.alt_m * 1000), 80, 120,
                                            int(math.hypot(v[0], v[1]) * 100), 65535, 14)

    def _attitude(self) -> mav.MAVLink_message:
        d, i = self.dyn, self.i
        return self._enc.attitude_encode(self._ms(), d.roll_rad[i], d.pitch_rad[i], d.yaw_rad[i],
                                         d.roll_rate_rad_s[i], d.pitch_rate_rad_s[i],
                                         d.yaw_rate_rad_s[i])

    def _attitude_q(self) -> mav.MAVLink_message:
        d, i = self.dyn, self.i
        q = self.dyn.quaternion(i)
        return self._enc.attitude_quaternion_encode(self._ms(), *q, d.roll_rate_rad_s[i],
                                                    d.pitch_rate_rad_s[i], d.yaw_rate_rad_s[i],
                                                    [0.0, 0.0, 0.0, 0.0])

    def _local_position(self) -> mav.MAVLink_message | None:
        if not self.ekf_ready:
            return None
        p, v = self.dyn.pos_ned_m[self.i], self.dyn.vel_ned_m_s[self.i]
        return self._enc.local_position_ned_encode(self._ms(), p[0], p[1], p[2], v[0], v[1], v[2])

    def _global_position(self) -> mav.MAVLink_message | None:
        if not self.ekf_ready:
            return None
        g, v = self.position_geodetic(), self.dyn.vel_ned_m_s[self.i]
        hdg = int(math.degrees(self.dyn.yaw_rad[self.i]) % 360.0 * 100) % 36000
        return self._enc.global_position_int_encode(
            self._ms(), round(g.lat_deg * 1e7), round(g.lon_deg * 1e7),
            round(g.alt_m * 1000), round((g.alt_m - self.home.alt_m) * 1000),
            int(v[0] * 100), int(v[1] * 100), int(v[2] * 100), hdg)

    def _home_position(self) -> mav.MAVLink_message | None:
        if not self.ekf_ready:
            return None
        h, o = self.home, self.origin
        n, e = self.ned_from_geodetic(h.lat_deg, h.lon_deg, o.lat_deg, o.lon_deg)
        return self._enc.home_position_encode(
            round(h.lat_deg * 1e7), round(h.lon_deg * 1e7), round(h.alt_m * 1000),
            n, e, o.alt_m - h.alt_m, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0,
            int(self.now_s * 1e6))

    def _gps_origin(self) -> mav.MAVLink_message | None:
        if not self.ekf_ready:
            return None
        o = self.origin
        return self._enc.gps_global_origin_encode(round(o.lat_deg * 1e7),
                                                  round(o.lon_deg * 1e7),
                                                  round(o.alt_m * 1000), int(self.now_s * 1e6))

    def _ext_sys_state(self) -> mav.MAVLink_message:
        return self._enc.extended_sys_state_encode(mav.MAV_VTOL_STATE_UNDEFINED,
                                                   self.landed_state())

    def _position_target(self) -> mav.MAVLink_message:
        d, i = self.dyn, self.i
        p, v, a = d.target_pos_ned_m[i], d.target_vel_ned_m_s[i], d.target_acc_ned_m_s2[i]
        yaw, rate = float(d.target_yaw_rad[i]), float(d.target_yaw_rate_rad_s[i])
        mask = 0
        for bit, val in enumerate([*p, *v, *a]):
            mask |= 0 if math.isfinite(val) else 1 << bit
        mask |= (0 if math.isfinite(yaw) else 1024) | (0 if math.isfinite(rate) else 2048)

        def z(x: float) -> float:
            return float(x) if math.isfinite(x) else 0.0

        return self._enc.position_target_local_ned_encode(
            self._ms(), mav.MAV_FRAME_LOCAL_NED, mask, *(z(x) for x in p), *(z(x) for x in v),
            *(z(x) for x in a), z(yaw), z(rate))

    def _autopilot_version(self) -> mav.MAVLink_message:
        caps = (mav.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | mav.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | mav.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
                | mav.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT)
        return self._enc.autopilot_version_encode(caps, self.sw_version(), 0, 0, 0,
                                                  [0] * 8, [0] * 8, [0] * 8, 0, 0,
                                                  0x5153_0000 + self.sysid)
