"""Deterministic tests that drive autopilots in-process (real MAVLink frames, no sockets,
unpaced simulated time): frames and offsets, timing rules, tracking through the MAVLink path."""

from __future__ import annotations

import csv
import json
import math

import numpy as np
import pytest

from planning_core.geodesy import geodetic_from_ned, ned_from_geodetic
from sim_bridge import PX4_HOLD, PX4_OFFBOARD, Fleet, Geodetic

from .conftest import InProcLink, mavlink
from .test_dynamics import MJ_D_M, MJ_T_S, min_jerk

REF = Geodetic(47.397742, 8.545594, 488.0)


@pytest.fixture
def fleet3():
    fleet = Fleet(3, 0, autopilot=["px4", "px4", "ardupilot"], home_spacing_m=10.0, ref=REF)
    yield fleet
    fleet.stop()


def _fly_px4_offboard(link: InProcLink, pos) -> None:
    """Arm, take off, stream ``pos`` at 20 Hz for 1.5 s, OFFBOARD, fly there for 6 s."""
    link.run(1.2)
    assert link.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0
    assert link.command(mavlink.MAV_CMD_NAV_TAKEOFF, *[math.nan] * 7) == 0
    link.run(4.0)
    for _ in range(30):
        link.setpoint(pos, (0, 0, 0))
        link.run(0.05)
    assert link.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 6) == 0
    for _ in range(120):
        link.setpoint(pos, (0, 0, 0))
        link.run(0.05)


def _msg(link: InProcLink, msg_id: int):
    link.out.clear()
    assert link.command(mavlink.MAV_CMD_REQUEST_MESSAGE, msg_id) == 0
    return next(m for m in link.out if m.get_msgId() == msg_id)


def test_each_vehicle_has_its_own_home_and_local_origin(fleet3: Fleet) -> None:
    links = [InProcLink(fleet3, i) for i in range(3)]
    links[0].run(1.5)
    for i, link in enumerate(links):
        lat, lon = geodetic_from_ned(0.0, 10.0 * i, REF.lat_deg, REF.lon_deg)
        origin = _msg(link, mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN)
        home = _msg(link, mavlink.MAVLINK_MSG_ID_HOME_POSITION)
        for m in (origin, home):
            assert (m.latitude, m.longitude, m.altitude) == (round(lat * 1e7), round(lon * 1e7),
                                                             488000)
        assert (home.x, home.y, home.z) == (0.0, 0.0, 0.0)
        local = _msg(link, mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED)
        assert (local.x, local.y, local.z) == (0.0, 0.0, 0.0)  # each at its own origin
        glob = _msg(link, mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT)
        n, e = ned_from_geodetic(glob.lat * 1e-7, glob.lon * 1e-7, REF.lat_deg, REF.lon_deg)
        assert abs(n) < 0.02 and abs(e - 10.0 * i) < 0.02
    # Fly vehicle 1 to local (5, 0, -3): the global position is 5 m north of *its* origin.
    _fly_px4_offboard(links[1], (5.0, 0.0, -3.0))
    glob = _msg(links[1], mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT)
    o = fleet3.vehicles[1].origin
    n, e = ned_from_geodetic(glob.lat * 1e-7, glob.lon * 1e-7, o.lat_deg, o.lon_deg)
    local = _msg(links[1], mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED)
    assert local.x > 4.5
    assert abs(n - local.x) < 0.02 and abs(e - local.y) < 0.02
    assert abs(glob.relative_alt + local.z * 1000) < 20
    assert abs(glob.alt - (488000 - local.z * 1000)) < 20


def test_global_int_setpoint_and_home_moves_on_rearm(fleet3: Fleet) -> None:
    link = InProcLink(fleet3, 0)
    _fly_px4_offboard(link, (0.0, 0.0, -3.0))
    o = fleet3.vehicles[0].origin
    lat, lon = geodetic_from_ned(8.0, -4.0, o.lat_deg, o.lon_deg)
    for _ in range(160):
        link.send(link.enc.set_position_target_global_int_encode(
            0, 1, 1, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 0x0DF8, round(lat * 1e7),
            round(lon * 1e7), 4.0, 0, 0, 0, 0, 0, 0, 0, 0))
        link.run(0.05)
    n, e, d = fleet3.vehicles[0].state.position_ned_m
    assert abs(n - 8.0) < 0.1 and abs(e + 4.0) < 0.1 and abs(d + 4.0) < 0.1
    # Land there, re-arm: home moves to the new spot, the local origin does not.
    assert link.command(mavlink.MAV_CMD_NAV_LAND) == 0
    link.run(10.0)
    st = fleet3.vehicles[0].state
    assert not st.armed and st.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND
    assert link.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 4, 3) == 0
    assert link.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0
    home = _msg(link, mavlink.MAVLINK_MSG_ID_HOME_POSITION)
    origin = _msg(link, mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN)
    assert abs(home.x - 8.0) < 0.1 and abs(home.y + 4.0) < 0.1
    assert (origin.latitude, origin.longitude) == (round(o.lat_deg * 1e7), round(o.lon_deg * 1e7))


def test_custom_homes() -> None:
    homes = [Geodetic(-35.363261, 149.165230, 584.0), Geodetic(47.0, 8.0, 400.0)]
    fleet = Fleet(2, 0, autopilot="ardupilot", homes=homes)
    try:
        link = InProcLink(fleet, 1)
        link.run(1.5)
        m = _msg(link, mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN)
        assert (m.latitude, m.longitude, m.altitude) == (470000000, 80000000, 400000)
        assert fleet.vehicles[0].state.position.alt_m == 584.0
    finally:
        fleet.stop()


def test_px4_timing_rules(fleet3: Fleet) -> None:
    link = InProcLink(fleet3, 0)
    assert link.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) != 0  # EKF not ready yet
    link.run(1.2)
    # Stream for 0.9 s: still too short; 1.0 s: OK.
    for _ in range(19):
        link.setpoint((0, 0, -1))
        link.run(0.05)
    assert link.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 6) == (
        mavlink.MAV_RESULT_TEMPORARILY_REJECTED)
    link.run(0.05)
    link.setpoint((0, 0, -1))
    assert link.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 6) == 0
    assert fleet3.vehicles[0].state.custom_mode == PX4_OFFBOARD == 6 << 16
    t_last = fleet3.sim_time_s
    link.run(0.9)
    assert fleet3.vehicles[0].state.custom_mode == PX4_OFFBOARD
    link.run(0.2)
    assert fleet3.vehicles[0].state.custom_mode == PX4_HOLD
    assert fleet3.sim_time_s - t_last < 1.15
    # Armed on the ground and never took off: auto-disarm after 10 s.
    assert link.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0
    link.run(9.5)
    assert fleet3.vehicles[0].state.armed
    link.run(0.6)
    assert not fleet3.vehicles[0].state.armed


def test_ardupilot_needs_position_for_guided(fleet3: Fleet) -> None:
    link = InProcLink(fleet3, 2)
    assert link.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 4) == mavlink.MAV_RESULT_FAILED
    link.run(1.2)
    assert link.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 4) == 0
    assert link.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 6) == mavlink.MAV_RESULT_FAILED  # RTL
    link.send(link.enc.set_mode_encode(3, 1, 5))  # SET_MODE message → LOITER
    assert fleet3.vehicles[2].state.mode == "LOITER"


def test_min_jerk_tracking_through_mavlink_at_20hz() -> None:
    """p+v+a setpoints at 20 Hz (simulated) as SET_POSITION_TARGET_LOCAL_NED in OFFBOARD."""
    fleet = Fleet(1, 0, autopilot="px4")
    try:
        link = InProcLink(fleet)
        start = np.array([0.0, 0.0, -3.0])
        _fly_px4_offboard(link, tuple(start))
        u = np.array([0.8, 0.6, 0.0])
        errs, t0 = [], fleet.sim_time_s
        while (t := fleet.sim_time_s - t0) < MJ_T_S + 2.0:
            p, v, a = min_jerk(t, MJ_T_S, MJ_D_M)
            link.setpoint(tuple(start + u * p), tuple(u * v), tuple(u * a))
            for _ in range(10):  # observe at the 200 Hz physics rate
                link.run(0.005)
                ref = start + u * min_jerk(fleet.sim_time_s - t0, MJ_T_S, MJ_D_M)[0]
                errs.append(np.linalg.norm(np.array(fleet.vehicles[0].state.position_ned_m) - ref))
        rms = float(np.sqrt(np.mean(np.square(errs))))
        assert rms < 0.1, rms
        assert fleet.vehicles[0].state.mode == "OFFBOARD"
    finally:
        fleet.stop()


def test_flight_logs(tmp_path) -> None:
    fleet = Fleet(2, 0, autopilot="px4", log_dir=tmp_path)
    link = InProcLink(fleet, 0)
    _fly_px4_offboard(link, (2.0, 1.0, -3.0))
    fleet.stop()
    meta = json.loads((tmp_path / "fleet.json").read_text())
    assert [v["sysid"] for v in meta["vehicles"]] == [1, 2]
    assert "NED" in meta["frame"]
    with (tmp_path / "vehicle_1.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert abs(len(rows) - 50 * fleet.sim_time_s) <= 2  # 50 Hz
    last = rows[-1]
    assert last["mode"] == "OFFBOARD" and last["armed"] == "1"
    assert abs(float(last["north_m"]) - 2.0) < 0.1 and abs(float(last["down_m"]) + 3.0) < 0.1
    assert float(last["sp_north_m"]) == 2.0 and last["sp_an_m_s2"] == "nan"
    assert float(rows[-1]["time_s"]) == pytest.approx(fleet.sim_time_s, abs=0.03)


def test_type_mask_yaw_and_body_frames() -> None:
    fleet = Fleet(1, 0, autopilot="px4")
    try:
        link = InProcLink(fleet)
        _fly_px4_offboard(link, (0.0, 0.0, -3.0))

        def send(mask: int, frame: int = mavlink.MAV_FRAME_LOCAL_NED, pos=(0, 0, -3),
                 vel=(0, 0, 0), yaw: float = 0.0, n: int = 60) -> None:
            for _ in range(n):
                link.send(link.enc.set_position_target_local_ned_encode(
                    0, 1, 1, frame, mask, *pos, *vel, 0, 0, 0, yaw, 0.0))
                link.run(0.05)

        send(0x0800 | 0b111000000, yaw=1.0)  # 0x0800: yaw commanded
        assert abs(fleet.vehicles[0].state.attitude_rad[2] - 1.0) < 0.02
        send(0x0C00 | 0b111000000, yaw=-2.0)  # 0x0C00: yaw ignored, heading held
        assert abs(fleet.vehicles[0].state.attitude_rad[2] - 1.0) < 0.02
        # BODY_NED velocity: "forward" at heading 1 rad.
        send(0x0DC7, mavlink.MAV_FRAME_BODY_NED, vel=(1.0, 0.0, 0.0), n=40)
        vn, ve, _ = fleet.vehicles[0].state.velocity_ned_m_s
        assert abs(vn - math.cos(1.0)) < 0.1 and abs(ve - math.sin(1.0)) < 0.1
        # Unsupported frame: ignored and counted.
        ignored = link.ap.stats["ignored_setpoints"]
        send(0x0DF8, frame=mavlink.MAV_FRAME_MISSION, n=1)
        assert link.ap.stats["ignored_setpoints"] == ignored + 1
    finally:
        fleet.stop()
