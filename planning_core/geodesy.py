"""Local-NED ↔ geodetic conversion as PX4 does it (azimuthal equidistant projection, spherical
Earth of radius 6 371 000 m, about a reference point). Angles in degrees, distances in metres.

One implementation for both ends of the link: the ground station (gcs_service.setpoints) and
the simulated autopilots (sim_bridge) must project exactly alike."""

from __future__ import annotations

import math

EARTH_RADIUS_M = 6_371_000.0


def ned_from_geodetic(lat_deg: float, lon_deg: float, ref_lat_deg: float,
                      ref_lon_deg: float) -> tuple[float, float]:
    """(north_m, east_m) of a point relative to the reference point."""
    lat, lon = math.radians(lat_deg), math.radians(lon_deg)
    ref_lat, ref_lon = math.radians(ref_lat_deg), math.radians(ref_lon_deg)
    cos_dlon = math.cos(lon - ref_lon)
    arg = math.sin(ref_lat) * math.sin(lat) + math.cos(ref_lat) * math.cos(lat) * cos_dlon
    c = math.acos(max(-1.0, min(1.0, arg)))
    k = c / math.sin(c) if abs(c) > 1e-12 else 1.0
    north = k * (math.cos(ref_lat) * math.sin(lat) - math.sin(ref_lat) * math.cos(lat) * cos_dlon)
    east = k * math.cos(lat) * math.sin(lon - ref_lon)
    return north * EARTH_RADIUS_M, east * EARTH_RADIUS_M


def geodetic_from_ned(north_m: float, east_m: float, ref_lat_deg: float,
                      ref_lon_deg: float) -> tuple[float, float]:
    """(lat_deg, lon_deg) of the point ``north_m``/``east_m`` from the reference point."""
    ref_lat, ref_lon = math.radians(ref_lat_deg), math.radians(ref_lon_deg)
    x, y = north_m / EARTH_RADIUS_M, east_m / EARTH_RADIUS_M
    c = math.hypot(x, y)
    if c < 1e-15:
        return ref_lat_deg, ref_lon_deg
    sin_c, cos_c = math.sin(c), math.cos(c)
    lat = math.asin(cos_c * math.sin(ref_lat) + x * sin_c * math.cos(ref_lat) / c)
    lon = ref_lon + math.atan2(y * sin_c, c * math.cos(ref_lat) * cos_c - x * math.sin(ref_lat)
                               * sin_c)
    return math.degrees(lat), math.degrees(lon)
