"""Setpoints of the emulated autopilot (a mixin of ``autopilot.Autopilot``).

SET_POSITION_TARGET_LOCAL_NED (local, offset and body frames) and _GLOBAL_INT (AMSL, relative
and terrain altitude frames) decoded with their type_mask into one local-NED ``Setpoint``
(NaN = not commanded); frames the firmware does not take and coordinates out of range are
ignored and counted. The stream's continuity (``stream_ok``) gates PX4's OFFBOARD.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mav

if TYPE_CHECKING:
    from planning_core.geodesy import Geodetic

    from .dynamics import FleetDynamics
    from .options import AutopilotOptions

_LOCAL_FRAMES = (mav.MAV_FRAME_LOCAL_NED, mav.MAV_FRAME_LOCAL_OFFSET_NED, mav.MAV_FRAME_BODY_NED,
                 mav.MAV_FRAME_BODY_OFFSET_NED)
_AMSL_FRAMES = (mav.MAV_FRAME_GLOBAL, mav.MAV_FRAME_GLOBAL_INT)
_REL_FRAMES = (mav.MAV_FRAME_GLOBAL_RELATIVE_ALT, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
               mav.MAV_FRAME_GLOBAL_TERRAIN_ALT, mav.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT)


@dataclass(frozen=True)
class Setpoint:
    """A decoded position target in the vehicle's local NED (NaN = not commanded)."""

    pos_ned_m: np.ndarray
    vel_ned_m_s: np.ndarray
    acc_ned_m_s2: np.ndarray
    yaw_rad: float
    yaw_rate_rad_s: float
    time_s: float


class SetpointMixin:
    """Decodes and accepts setpoints; the flavour decides what to do with them
    (``on_setpoint``, ``apply_setpoint``)."""

    dyn: FleetDynamics
    i: int
    now_s: float
    opt: AutopilotOptions
    origin: Geodetic
    home: Geodetic
    stats: dict[str, int]
    setpoint: Setpoint | None
    setpoints_received: int
    stream_start_s: float
    ned_from_geodetic: Callable[[float, float, float, float], tuple[float, float]]

    def on_setpoint(self, sp: Setpoint) -> None:
        """Called for every accepted setpoint (apply it if the mode follows setpoints)."""

    def _setpoint_local(self, m: mav.MAVLink_message) -> None:
        if m.coordinate_frame not in _LOCAL_FRAMES:
            self.stats["ignored_setpoints"] += 1
            return
        pos, vel, acc, yaw, yaw_rate = _masked(m)
        frame = m.coordinate_frame
        if frame in (mav.MAV_FRAME_BODY_NED, mav.MAV_FRAME_BODY_OFFSET_NED):
            c, s = math.cos(self.dyn.yaw_rad[self.i]), math.sin(self.dyn.yaw_rad[self.i])
            rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
            pos, vel, acc = rot @ pos, rot @ vel, rot @ acc
        if frame != mav.MAV_FRAME_LOCAL_NED:
            pos = pos + self.dyn.pos_ned_m[self.i]
        self.stats["local_setpoints"] += 1
        self._accept_setpoint(pos, vel, acc, yaw, yaw_rate)

    def _setpoint_global(self, m: mav.MAVLink_message) -> None:
        pos, vel, acc, yaw, yaw_rate = _masked(m)
        if m.coordinate_frame in _AMSL_FRAMES:
            down = self.origin.alt_m - m.alt
        elif m.coordinate_frame in _REL_FRAMES:
            down = self.origin.alt_m - (self.home.alt_m + m.alt)
        else:
            self.stats["ignored_setpoints"] += 1
            return
        lat_deg, lon_deg = m.lat_int * 1e-7, m.lon_int * 1e-7
        if np.isfinite(pos[:2]).all():
            if abs(lat_deg) > 90.0 or abs(lon_deg) > 180.0:
                self.stats["ignored_setpoints"] += 1
                return
            pos[0], pos[1] = self.ned_from_geodetic(lat_deg, lon_deg, self.origin.lat_deg,
                                               self.origin.lon_deg)
        else:
            pos[:2] = np.nan
        if np.isfinite(pos[2]):
            pos[2] = down
        self.stats["global_setpoints"] += 1
        self._accept_setpoint(pos, vel, acc, yaw, yaw_rate)

    def _accept_setpoint(self, pos: np.ndarray, vel: np.ndarray, acc: np.ndarray, yaw: float,
                         yaw_rate: float) -> None:
        now = self.now_s
        last = self.setpoint.time_s if self.setpoint else -math.inf
        if now - last > 1.0 / self.opt.offboard_min_rate_hz:
            self.stream_start_s = now
        self.setpoint = Setpoint(pos, vel, acc, yaw, yaw_rate, now)
        self.setpoints_received += 1
        self.on_setpoint(self.setpoint)

    def apply_setpoint(self, sp: Setpoint) -> None:
        """Hand ``sp`` to the position controller."""
        self.dyn.set_target(self.i, sp.pos_ned_m, sp.vel_ned_m_s, sp.acc_ned_m_s2, sp.yaw_rad,
                            sp.yaw_rate_rad_s)

    def stream_ok(self) -> bool:
        """True if setpoints have streamed without a gap for ``offboard_min_stream_s``."""
        if self.setpoint is None:
            return False
        gap_ok = self.now_s - self.setpoint.time_s <= 1.0 / self.opt.offboard_min_rate_hz
        return gap_ok and self.now_s - self.stream_start_s >= self.opt.offboard_min_stream_s - 1e-9


def _masked(m: mav.MAVLink_message) -> tuple[np.ndarray, np.ndarray, np.ndarray, float, float]:
    """Position, velocity, acceleration (NaN where masked or non-finite), yaw, yaw rate."""
    tm = m.type_mask
    raw_pos = [m.x, m.y, m.z] if hasattr(m, "x") else [0.0, 0.0, m.alt]
    vals = [*raw_pos, m.vx, m.vy, m.vz, m.afx, m.afy, m.afz]
    out = np.array([math.nan if (tm >> b) & 1 or not math.isfinite(v) or abs(v) > 1e6 else v
                    for b, v in enumerate(vals)], dtype=float)
    yaw = m.yaw if not tm & 1024 and math.isfinite(m.yaw) and abs(m.yaw) < 100 else math.nan
    rate = (m.yaw_rate if not tm & 2048 and math.isfinite(m.yaw_rate) and abs(m.yaw_rate) < 100
            else math.nan)
    return out[0:3].copy(), out[3:6].copy(), out[6:9].copy(), yaw, rate
