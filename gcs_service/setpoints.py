"""Trajectory → timed MAVLink setpoints; the only place where ENU becomes NED.

Frames:
- **mission frame**: local ENU (x east, y north, z up), metres, about the mission origin (the
  geodetic `origin` of the mission document when it has one).
- **vehicle frame**: the vehicle's own LOCAL_NED (x north, y east, z down), metres, about its EKF
  origin (GPS_GLOBAL_ORIGIN; on the autopilots we fly, its power-up home).

A `VehicleFrame` holds the translation between the two: ``ned = enu_to_ned(enu) + offset_ned_m``,
where ``offset_ned_m`` is the mission origin expressed in the vehicle's local NED. It is computed
from the mission's geodetic origin and the vehicle's GPS_GLOBAL_ORIGIN (`VehicleFrame.from_origins`)
or given explicitly (`VehicleFrame(offset)`). Without a mission origin the execution layer takes
the first vehicle's EKF origin as the mission origin (documented there).

Sampling: `SetpointSampler.at(t_mission_s)` evaluates position, velocity and acceleration
(feed-forward) of the plan's piecewise polynomial; `tick_times` lays out the fixed-rate grid of
absolute deadlines (default 20 Hz, at most 50 Hz) so a long flight never drifts.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from planning_core.geodesy import Geodetic, geodetic_from_ned, ned_from_geodetic
from planning_core.trajectory import PiecewisePolynomial

DEFAULT_RATE_HZ = 20.0
MAX_RATE_HZ = 50.0
MIN_RATE_HZ = 2.0  # PX4 leaves OFFBOARD below this

#: type_mask bits of SET_POSITION_TARGET_*: ignore yaw (1024) and yaw rate (2048).
MASK_IGNORE_YAW_AND_RATE = 0x0C00
#: position, velocity, acceleration and yaw commanded; yaw rate ignored.
MASK_WITH_YAW = 0x0800

YawMode = Literal["none", "travel", "hold"]
MIN_SPEED_FOR_HEADING_M_S = 0.2


def enu_to_ned(v: Any) -> np.ndarray:
    """(east, north, up) → (north, east, down); works on (3,) and (M, 3) arrays."""
    a = np.asarray(v, dtype=float)
    return np.stack([a[..., 1], a[..., 0], -a[..., 2]], axis=-1)


def ned_to_enu(v: Any) -> np.ndarray:
    """(north, east, down) → (east, north, up); the inverse of `enu_to_ned`."""
    a = np.asarray(v, dtype=float)
    return np.stack([a[..., 1], a[..., 0], -a[..., 2]], axis=-1)


@dataclass(frozen=True)
class VehicleFrame:
    """Mission ENU → one vehicle's local NED: ``ned = enu_to_ned(enu) + offset_ned_m``.

    ``offset_ned_m`` (metres, vehicle NED) is where the mission origin lies in the vehicle's
    frame. ``mission_origin`` (optional) enables SET_POSITION_TARGET_GLOBAL_INT.
    """

    offset_ned_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    mission_origin: Geodetic | None = None

    @classmethod
    def from_origins(cls, mission_origin: Geodetic, vehicle_origin: Geodetic) -> VehicleFrame:
        """The offset from the mission's geodetic origin and the vehicle's EKF origin."""
        n, e = ned_from_geodetic(mission_origin.lat_deg, mission_origin.lon_deg,
                                 vehicle_origin.lat_deg, vehicle_origin.lon_deg)
        d = -(mission_origin.alt_m - vehicle_origin.alt_m)
        return cls((n, e, d), mission_origin)

    def to_ned(self, enu_m: Any) -> np.ndarray:
        """Mission ENU position(s) → vehicle local NED position(s), metres."""
        return enu_to_ned(enu_m) + np.asarray(self.offset_ned_m)

    def to_enu(self, ned_m: Any) -> np.ndarray:
        """Vehicle local NED position(s) → mission ENU position(s), metres."""
        return ned_to_enu(np.asarray(ned_m, dtype=float) - np.asarray(self.offset_ned_m))

    def to_global(self, enu_m: Any) -> tuple[int, int, float]:
        """Mission ENU position → (lat_int 1e-7 deg, lon_int 1e-7 deg, alt AMSL m)."""
        if self.mission_origin is None:
            raise ValueError("SET_POSITION_TARGET_GLOBAL_INT needs a mission origin")
        p = np.asarray(enu_m, dtype=float)
        o = self.mission_origin
        lat, lon = geodetic_from_ned(float(p[1]), float(p[0]), o.lat_deg, o.lon_deg)
        return round(lat * 1e7), round(lon * 1e7), o.alt_m + float(p[2])


@dataclass(frozen=True)
class Setpoint:
    """One target for the vehicle, in its local NED (m, m/s, m/s²), at mission time ``t_s``.

    ``yaw_rad`` is NaN when yaw is not commanded (``type_mask`` 0x0C00), else the heading
    (0 = north, clockwise positive) with ``type_mask`` 0x0800. ``enu_m`` keeps the mission-frame
    position for telemetry and the global-frame variant.
    """

    t_s: float
    pos_ned_m: tuple[float, float, float]
    vel_ned_m_s: tuple[float, float, float]
    acc_ned_m_s2: tuple[float, float, float]
    yaw_rad: float
    type_mask: int
    enu_m: tuple[float, float, float]

    def view(self) -> dict:
        """The wire form published on `gcs/vehicles/{id}/setpoint`."""
        return {"t_s": self.t_s, "position_ned_m": list(self.pos_ned_m),
                "velocity_ned_m_s": list(self.vel_ned_m_s),
                "acceleration_ned_m_s2": list(self.acc_ned_m_s2),
                "yaw_rad": None if math.isnan(self.yaw_rad) else self.yaw_rad,
                "type_mask": self.type_mask, "position_enu_m": list(self.enu_m)}


def hold_setpoint(frame: VehicleFrame, enu_m: Any, t_s: float = 0.0,
                  yaw_rad: float = math.nan) -> Setpoint:
    """A zero-velocity, zero-acceleration target at a mission-frame position."""
    ned = frame.to_ned(enu_m)
    mask = MASK_IGNORE_YAW_AND_RATE if math.isnan(yaw_rad) else MASK_WITH_YAW
    e = np.asarray(enu_m, dtype=float)
    return Setpoint(t_s, _t3(ned), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), yaw_rad, mask, _t3(e))


def _t3(a: np.ndarray) -> tuple[float, float, float]:
    return (float(a[0]), float(a[1]), float(a[2]))


class SetpointSampler:
    """Samples one vehicle's planned trajectory into setpoints in its local NED.

    Args:
        trajectory: the plan's `PiecewisePolynomial` (mission ENU, mission time).
        frame: mission ENU → vehicle NED.
        yaw_mode: "none" (0x0C00), "travel" (yaw along the horizontal velocity, held when
            slower than 0.2 m/s) or "hold" (yaw fixed at ``hold_yaw_rad``), both 0x0800.
        hold_yaw_rad: heading for "hold" and the initial heading for "travel", radians.
    """

    def __init__(self, trajectory: PiecewisePolynomial, frame: VehicleFrame,
                 yaw_mode: YawMode = "none", hold_yaw_rad: float = 0.0) -> None:
        if yaw_mode not in ("none", "travel", "hold"):
            raise ValueError(f"yaw_mode must be none, travel or hold, not {yaw_mode!r}")
        self.trajectory, self.frame, self.yaw_mode = trajectory, frame, yaw_mode
        self._yaw = float(hold_yaw_rad)

    @classmethod
    def from_plan_vehicle(cls, plan_vehicle: Mapping[str, Any], frame: VehicleFrame,
                          yaw_mode: YawMode = "none") -> SetpointSampler:
        """From one entry of the plan document's `vehicles` list."""
        return cls(PiecewisePolynomial.from_json(plan_vehicle["trajectory"]), frame, yaw_mode)

    @property
    def start_enu_m(self) -> np.ndarray:
        """Where the plan starts (mission ENU, m)."""
        return np.asarray(self.trajectory.start_m, dtype=float)

    @property
    def end_time_s(self) -> float:
        """Mission time at which the trajectory ends (hover at the goal afterwards), s."""
        return float(self.trajectory.end_time_s)

    def at(self, t_s: float) -> Setpoint:
        """The setpoint at mission time ``t_s`` (s): position + velocity + acceleration."""
        tr = self.trajectory
        p = tr.evaluate(t_s, 0)[0]
        v = tr.evaluate(t_s, 1)[0]
        a = tr.evaluate(t_s, 2)[0]
        ned_p, ned_v, ned_a = self.frame.to_ned(p), enu_to_ned(v), enu_to_ned(a)
        if self.yaw_mode == "none":
            yaw, mask = math.nan, MASK_IGNORE_YAW_AND_RATE
        else:
            if self.yaw_mode == "travel" and math.hypot(ned_v[0], ned_v[1]) > \
                    MIN_SPEED_FOR_HEADING_M_S:
                self._yaw = math.atan2(ned_v[1], ned_v[0])
            yaw, mask = self._yaw, MASK_WITH_YAW
        return Setpoint(float(t_s), _t3(ned_p), _t3(ned_v), _t3(ned_a), yaw, mask, _t3(p))


def check_rate(rate_hz: float) -> float:
    """Validate a stream rate: between 2 Hz (PX4's floor) and 50 Hz."""
    if not MIN_RATE_HZ <= rate_hz <= MAX_RATE_HZ:
        raise ValueError(f"setpoint rate must be in [{MIN_RATE_HZ}, {MAX_RATE_HZ}] Hz, "
                         f"got {rate_hz}")
    return float(rate_hz)


def tick_times(t_start_s: float, t_end_s: float, rate_hz: float = DEFAULT_RATE_HZ
               ) -> Iterator[float]:
    """Absolute deadlines ``t_start + k / rate`` up to and including ``t_end`` (seconds).

    Computed from the index, never accumulated, so rounding does not drift either.
    """
    period = 1.0 / check_rate(rate_hz)
    k = 0
    while (t := t_start_s + k * period) <= t_end_s + 1e-9:
        yield t
        k += 1
