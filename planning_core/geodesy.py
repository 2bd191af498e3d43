"""Local-NED ↔ geodetic conversions as the autopilots do them, about a reference point.
Angles in degrees, distances in metres.

- PX4 (``ned_from_geodetic`` / ``geodetic_from_ned``): azimuthal equidistant projection on a
  sphere of radius 6 371 000 m (``EARTH_RADIUS_M``; PX4's ``CONSTANTS_RADIUS_OF_EARTH``).
- ArduPilot (``ned_from_geodetic_ap`` / ``geodetic_from_ned_ap``): ``Location``'s flat-earth
  approximation, 0.011131884502145034 m per 1e-7 degree (a radius of 6 378 137 m), longitude
  scaled by the cosine of the mean latitude.

One implementation for both ends of the link: the ground station (gcs_service) and the
simulated autopilots (sim_bridge) must project exactly as the firmware they speak to."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class Geodetic:
    """A WGS-84 point: latitude and longitude in degrees, altitude AMSL in metres. The one
    geodetic point type: a mission's origin, a vehicle's EKF origin and home, a ledger frame."""

    lat_deg: float
    lon_deg: float
    alt_m: float

    @classmethod
    def from_json(cls, d: Mapping[str, Any]) -> Geodetic:
        """From a document's ``{"lat_deg", "lon_deg", "alt_m"}`` object."""
        return cls(float(d["lat_deg"]), float(d["lon_deg"]), float(d["alt_m"]))

    def to_json(self) -> dict[str, float]:
        """The document form."""
        return {"lat_deg": self.lat_deg, "lon_deg": self.lon_deg, "alt_m": self.alt_m}


EARTH_RADIUS_M = 6_371_000.0  # PX4
ARDUPILOT_EARTH_RADIUS_M = 6_378_137.0  # ArduPilot LATLON_TO_M = this · π/180 · 1e-7


def ned_from_geodetic(lat_deg: float, lon_deg: float, ref_lat_deg: float,
                      ref_lon_deg: float, earth_radius_m: float = EARTH_RADIUS_M
                      ) -> tuple[float, float]:
    """(north_m, east_m) of a point relative to the reference point (PX4's projection)."""
    lat, lon = math.radians(lat_deg), math.radians(lon_deg)
    ref_lat, ref_lon = math.radians(ref_lat_deg), math.radians(ref_lon_deg)
    cos_dlon = math.cos(lon - ref_lon)
    arg = math.sin(ref_lat) * math.sin(lat) + math.cos(ref_lat) * math.cos(lat) * cos_dlon
    c = math.acos(max(-1.0, min(1.0, arg)))
    k = c / math.sin(c) if abs(c) > 1e-12 else 1.0
    north = k * (math.cos(ref_lat) * math.sin(lat) - math.sin(ref_lat) * math.cos(lat) * cos_dlon)
    east = k * math.cos(lat) * math.sin(lon - ref_lon)
    return north * earth_radius_m, east * earth_radius_m


def geodetic_from_ned(north_m: float, east_m: float, ref_lat_deg: float,
                      ref_lon_deg: float, earth_radius_m: float = EARTH_RADIUS_M
                      ) -> tuple[float, float]:
    """(lat_deg, lon_deg) of the point ``north_m``/``east_m`` from the reference point (PX4)."""
    ref_lat, ref_lon = math.radians(ref_lat_deg), math.radians(ref_lon_deg)
    x, y = north_m / earth_radius_m, east_m / earth_radius_m
    c = math.hypot(x, y)
    if c < 1e-15:
        return ref_lat_deg, ref_lon_deg
    sin_c, cos_c = math.sin(c), math.cos(c)
    lat = math.asin(cos_c * math.sin(ref_lat) + x * sin_c * math.cos(ref_lat) / c)
    lon = ref_lon + math.atan2(y * sin_c, c * math.cos(ref_lat) * cos_c - x * math.sin(ref_lat)
                               * sin_c)
    return math.degrees(lat), math.degrees(lon)


def _lon_scale(lat_deg: float) -> float:
    return max(math.cos(math.radians(lat_deg)), 0.01)  # ArduPilot Location::longitude_scale


def _wrap_lon_deg(dlon: float) -> float:
    return (dlon + 180.0) % 360.0 - 180.0


def ned_from_geodetic_ap(lat_deg: float, lon_deg: float, ref_lat_deg: float,
                         ref_lon_deg: float,
                         earth_radius_m: float = ARDUPILOT_EARTH_RADIUS_M) -> tuple[float, float]:
    """(north_m, east_m) of a point from the reference point as ArduPilot computes it
    (``Location::get_distance_NE``: equirectangular, cosine of the mean latitude)."""
    m_per_deg = math.radians(earth_radius_m)
    north = (lat_deg - ref_lat_deg) * m_per_deg
    east = _wrap_lon_deg(lon_deg - ref_lon_deg) * m_per_deg * _lon_scale(
        (lat_deg + ref_lat_deg) / 2.0)
    return north, east


def geodetic_from_ned_ap(north_m: float, east_m: float, ref_lat_deg: float,
                         ref_lon_deg: float,
                         earth_radius_m: float = ARDUPILOT_EARTH_RADIUS_M) -> tuple[float, float]:
    """(lat_deg, lon_deg) of ``north_m``/``east_m`` from the reference point as ArduPilot's
    ``Location::offset`` computes it."""
    m_per_deg = math.radians(earth_radius_m)
    dlat = north_m / m_per_deg
    dlon = east_m / m_per_deg / _lon_scale(ref_lat_deg + dlat / 2.0)
    return ref_lat_deg + dlat, _wrap_lon_deg(ref_lon_deg + dlon)
