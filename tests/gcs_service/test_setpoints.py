"""Setpoint sampling: ENU→NED at the edge, per-vehicle offsets, masks, yaw, absolute deadlines."""

from __future__ import annotations

import math

import numpy as np
import pytest

from gcs_service.setpoints import (
    MASK_IGNORE_YAW_AND_RATE,
    MASK_WITH_YAW,
    SetpointSampler,
    VehicleFrame,
    check_rate,
    enu_to_ned,
    hold_setpoint,
    ned_to_enu,
    tick_times,
)
from planning_core.geodesy import Geodetic, geodetic_from_ned, ned_from_geodetic
from planning_core.trajectory import PiecewisePolynomial

ORIGIN = Geodetic(48.1351, 11.582, 520.0)


def line_trajectory(t0: float = 0.0) -> PiecewisePolynomial:
    """x(t) = 2 + t along east, y = 4 + 0.5 t along north, z = 1.5 + 0.1 t², one 4 s piece."""
    c = np.zeros((1, 3, 6))
    c[0, 0, :2] = [2.0, 1.0]
    c[0, 1, :2] = [4.0, 0.5]
    c[0, 2, [0, 2]] = [1.5, 0.1]
    return PiecewisePolynomial(np.array([4.0]), c, t0)


def test_enu_ned_swap_and_inverse() -> None:
    assert enu_to_ned([1.0, 2.0, 3.0]).tolist() == [2.0, 1.0, -3.0]
    pts = np.random.default_rng(0).normal(size=(10, 3))
    assert np.allclose(ned_to_enu(enu_to_ned(pts)), pts)


def test_geodetic_round_trip() -> None:
    lat, lon = geodetic_from_ned(30.0, -12.0, ORIGIN.lat_deg, ORIGIN.lon_deg)
    n, e = ned_from_geodetic(lat, lon, ORIGIN.lat_deg, ORIGIN.lon_deg)
    assert n == pytest.approx(30.0, abs=1e-6) and e == pytest.approx(-12.0, abs=1e-6)


def test_frame_from_origins_places_mission_origin_in_vehicle_ned() -> None:
    # the vehicle powered up 10 m east and 3 m north of the mission origin, 2 m higher
    lat, lon = geodetic_from_ned(3.0, 10.0, ORIGIN.lat_deg, ORIGIN.lon_deg)
    frame = VehicleFrame.from_origins(ORIGIN, Geodetic(lat, lon, ORIGIN.alt_m + 2.0))
    assert frame.offset_ned_m == pytest.approx((-3.0, -10.0, 2.0), abs=1e-3)
    # its own home (10, 3, -2 in ENU) is its NED origin
    assert frame.to_ned([10.0, 3.0, 2.0]) == pytest.approx([0.0, 0.0, 0.0], abs=1e-3)
    assert frame.to_enu(frame.to_ned([5.0, 6.0, 7.0])) == pytest.approx([5.0, 6.0, 7.0])


def test_global_int_target() -> None:
    frame = VehicleFrame(mission_origin=ORIGIN)
    lat_i, lon_i, alt = frame.to_global([10.0, 20.0, 3.0])
    n, e = ned_from_geodetic(lat_i * 1e-7, lon_i * 1e-7, ORIGIN.lat_deg, ORIGIN.lon_deg)
    assert (e, n) == pytest.approx((10.0, 20.0), abs=0.02)
    assert alt == pytest.approx(523.0)
    with pytest.raises(ValueError, match="origin"):
        VehicleFrame().to_global([0, 0, 0])


def test_sampler_matches_trajectory_in_ned_with_feed_forward() -> None:
    traj = line_trajectory(t0=1.0)
    frame = VehicleFrame((1.0, -2.0, 0.5))
    s = SetpointSampler(traj, frame)
    sp = s.at(3.0)  # local time 2 s
    assert sp.enu_m == pytest.approx((4.0, 5.0, 1.9))
    assert sp.pos_ned_m == pytest.approx((5.0 + 1.0, 4.0 - 2.0, -1.9 + 0.5))
    assert sp.vel_ned_m_s == pytest.approx((0.5, 1.0, -0.4))
    assert sp.acc_ned_m_s2 == pytest.approx((0.0, 0.0, -0.2))
    assert sp.type_mask == MASK_IGNORE_YAW_AND_RATE and math.isnan(sp.yaw_rad)
    before, after = s.at(0.0), s.at(100.0)  # waits at the start, hovers at the goal
    assert before.enu_m == pytest.approx((2.0, 4.0, 1.5)) and before.vel_ned_m_s == (0, 0, 0)
    assert after.enu_m == pytest.approx(tuple(traj.end_m)) and after.acc_ned_m_s2 == (0, 0, 0)


def test_yaw_along_travel_and_held() -> None:
    s = SetpointSampler(line_trajectory(), VehicleFrame(), yaw_mode="travel")
    sp = s.at(1.0)
    assert sp.type_mask == MASK_WITH_YAW
    assert sp.yaw_rad == pytest.approx(math.atan2(1.0, 0.5))  # NED: atan2(east, north)
    assert s.at(50.0).yaw_rad == pytest.approx(sp.yaw_rad)  # hovering: heading held
    h = SetpointSampler(line_trajectory(), VehicleFrame(), yaw_mode="hold", hold_yaw_rad=0.7)
    assert h.at(1.0).yaw_rad == 0.7
    with pytest.raises(ValueError):
        SetpointSampler(line_trajectory(), VehicleFrame(), yaw_mode="spin")  # type: ignore


def test_hold_setpoint_and_view() -> None:
    sp = hold_setpoint(VehicleFrame((1.0, 1.0, 0.0)), [2.0, 3.0, 4.0])
    assert sp.pos_ned_m == (4.0, 3.0, -4.0) and sp.vel_ned_m_s == (0.0, 0.0, 0.0)
    assert sp.view()["yaw_rad"] is None and sp.view()["position_enu_m"] == [2.0, 3.0, 4.0]


def test_tick_times_are_absolute_deadlines() -> None:
    ticks = list(tick_times(100.0, 100.0 + 3600.0, 20.0))
    assert len(ticks) == 3600 * 20 + 1
    assert ticks[-1] == pytest.approx(3700.0, abs=1e-9)  # an hour at 20 Hz: no drift
    assert np.allclose(np.diff(ticks), 0.05)


@pytest.mark.parametrize("rate", [1.0, 51.0, 0.0])
def test_rate_limits(rate: float) -> None:
    with pytest.raises(ValueError, match="rate"):
        check_rate(rate)
    assert check_rate(50.0) == 50.0 and check_rate(2.0) == 2.0
