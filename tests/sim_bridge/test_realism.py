"""The simulator behaves as the real firmware does where a ground station can get it wrong
(checked against ArduCopter 4.8-dev and PX4 main SITL, see ../shared/sitl/*/README.md):

- ArduPilot sends nothing but HEARTBEAT unasked (GPS_GLOBAL_ORIGIN and HOME_POSITION once, when
  the origin is set); streams come on SET_MESSAGE_INTERVAL or REQUEST_DATA_STREAM;
  EXTENDED_SYS_STATE only on SET_MESSAGE_INTERVAL.
- ArduPilot's LOITER without RC descends (throttle at its minimum) and lands; GUIDED with a
  position target and BRAKE hold their altitude.
- PX4 streams by default but sends GPS_GLOBAL_ORIGIN once, then only on REQUEST_MESSAGE 49.
- Each flavour's GLOBAL_POSITION_INT uses its firmware's projection.
- Parameters: PARAM_SET is answered by the PARAM_VALUE echo in the parameter's own type (PX4
  puts an integer's bytes in the float, ArduPilot casts it); an unknown name gets no answer; a
  PARAM_SET of the wrong type is ignored by PX4 and cast by ArduPilot.

Deterministic: frames go straight into the autopilot, simulated time runs unpaced.
"""

from __future__ import annotations

import math
from collections import Counter

import pytest

from planning_core.geodesy import ned_from_geodetic, ned_from_geodetic_ap
from sim_bridge import COPTER_GUIDED, AutopilotOptions, Fleet

from .conftest import InProcLink, mavlink

OPTS = AutopilotOptions(ekf_init_s=1.0)
LOITER, BRAKE = 5, 17


def _listening(fleet: Fleet, i: int = 0) -> InProcLink:
    link = InProcLink(fleet, i)
    link.ap._has_peer = lambda: True  # a ground station is there (it only listens)
    return link


def _types(link: InProcLink) -> Counter:
    return Counter(m.get_type() for m in link.out)


def _interval(link: InProcLink, msg_id: int, hz: float) -> None:
    assert link.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 1e6 / hz) == 0


def _airborne_guided(link: InProcLink, alt_m: float = 5.0) -> None:
    link.run(1.5)
    assert link.command(mavlink.MAV_CMD_DO_SET_MODE, 1, COPTER_GUIDED) == 0
    assert link.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0
    assert link.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, alt_m) == 0
    link.run(alt_m / 2.5 + 3.0)
    assert abs(link.ap.snapshot().position_ned_m[2] + alt_m) < 0.1


def test_ardupilot_streams_nothing_unless_asked() -> None:
    fleet = Fleet(1, 0, autopilot="ardupilot", options=OPTS)
    try:
        link = _listening(fleet)
        link.run(10.0)
        seen = _types(link)
        assert set(seen) == {"HEARTBEAT", "GPS_GLOBAL_ORIGIN", "HOME_POSITION"}, seen
        assert seen["GPS_GLOBAL_ORIGIN"] == seen["HOME_POSITION"] == 1  # once, at origin set
        assert 9 <= seen["HEARTBEAT"] <= 11
        # Per message: exactly what was asked for, at the rate asked.
        _interval(link, mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 10.0)
        link.out.clear()
        link.run(2.0)
        seen = _types(link)
        assert 19 <= seen["LOCAL_POSITION_NED"] <= 21
        assert "GLOBAL_POSITION_INT" not in seen and "EXTENDED_SYS_STATE" not in seen
        # The old way, every group: positions, status, attitude — but no EXTENDED_SYS_STATE.
        link.send(link.enc.request_data_stream_encode(1, 1, 0, 4, 1))
        link.out.clear()
        link.run(2.0)
        seen = _types(link)
        for name in ("GLOBAL_POSITION_INT", "SYS_STATUS", "GPS_RAW_INT", "ATTITUDE"):
            assert 7 <= seen[name] <= 9, (name, seen)
        assert "EXTENDED_SYS_STATE" not in seen
        _interval(link, mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, 2.0)
        link.out.clear()
        link.run(2.0)
        assert _types(link)["EXTENDED_SYS_STATE"] >= 3
        # Stopping a group stops it.
        link.send(link.enc.request_data_stream_encode(1, 1, mavlink.MAV_DATA_STREAM_POSITION,
                                                      0, 0))
        link.out.clear()
        link.run(1.0)
        assert "GLOBAL_POSITION_INT" not in _types(link)
    finally:
        fleet.stop()


def test_ardupilot_loiter_without_rc_descends_and_lands() -> None:
    fleet = Fleet(1, 0, autopilot="ardupilot", options=OPTS)
    try:
        link = InProcLink(fleet)
        _airborne_guided(link, 5.0)
        assert link.command(mavlink.MAV_CMD_DO_SET_MODE, 1, LOITER) == 0
        link.run(1.0)
        s = link.ap.snapshot()
        assert 2.2 < s.velocity_ned_m_s[2] < 2.8  # down at PILOT_SPEED_DN
        link.run(3.0)
        s = link.ap.snapshot()
        assert s.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND and s.mode == "LOITER"
        link.run(3.0)
        assert not link.ap.snapshot().armed  # landed, then disarmed
    finally:
        fleet.stop()


@pytest.mark.parametrize("how", ["guided_target", "brake"])
def test_ardupilot_pilotless_holds_keep_altitude(how: str) -> None:
    fleet = Fleet(1, 0, autopilot="ardupilot", options=OPTS)
    try:
        link = InProcLink(fleet)
        _airborne_guided(link, 4.0)
        if how == "brake":
            assert link.command(mavlink.MAV_CMD_DO_SET_MODE, 1, BRAKE) == 0
        else:
            link.setpoint((1.0, 0.0, -4.0), (0.0, 0.0, 0.0))  # once: it never times out
        link.run(2.0)
        z0 = link.ap.snapshot().position_ned_m
        link.run(10.0)
        z1 = link.ap.snapshot().position_ned_m
        assert abs(z1[2] - z0[2]) < 0.05 and math.dist(z0, z1) < 0.1
        assert abs(z1[2] + 4.0) < 0.1
    finally:
        fleet.stop()


def test_px4_streams_by_default_but_sends_the_origin_once() -> None:
    fleet = Fleet(1, 0, autopilot="px4", options=OPTS)
    try:
        link = _listening(fleet)
        link.run(15.0)
        seen = _types(link)
        for name in ("HEARTBEAT", "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT",
                     "EXTENDED_SYS_STATE", "SYS_STATUS", "GPS_RAW_INT", "HOME_POSITION"):
            assert seen[name] > 0, (name, seen)
        assert seen["GPS_GLOBAL_ORIGIN"] == 1  # when the EKF origin was set, never again
        link.out.clear()
        assert link.command(mavlink.MAV_CMD_REQUEST_MESSAGE,
                            mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN) == 0
        assert _types(link)["GPS_GLOBAL_ORIGIN"] == 1  # answered on request
    finally:
        fleet.stop()


@pytest.mark.parametrize(("flavour", "project"), [("px4", ned_from_geodetic),
                                                  ("ardupilot", ned_from_geodetic_ap)])
def test_global_position_uses_the_firmwares_projection(flavour: str, project) -> None:
    fleet = Fleet(1, 0, autopilot=flavour, options=OPTS)
    try:
        link = InProcLink(fleet)
        link.run(1.5)
        with fleet.lock:
            fleet.dyn.pos_ned_m[0] = [300.0, 400.0, 0.0]
        link.out.clear()
        assert link.command(mavlink.MAV_CMD_REQUEST_MESSAGE,
                            mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT) == 0
        g = next(m for m in link.out if m.get_type() == "GLOBAL_POSITION_INT")
        o = fleet.vehicles[0].origin
        n, e = project(g.lat * 1e-7, g.lon * 1e-7, o.lat_deg, o.lon_deg)
        assert abs(n - 300.0) < 0.02 and abs(e - 400.0) < 0.02
        other = ned_from_geodetic_ap if project is ned_from_geodetic else ned_from_geodetic
        n2, e2 = other(g.lat * 1e-7, g.lon * 1e-7, o.lat_deg, o.lon_deg)
        assert math.hypot(n2 - 300.0, e2 - 400.0) > 0.3  # the two differ by 0.11 %
    finally:
        fleet.stop()


def _param_values(link: InProcLink) -> list:
    return [m for m in link.out if m.get_type() == "PARAM_VALUE"]


@pytest.mark.parametrize("flavour", ["px4", "ardupilot"])
def test_parameters_are_echoed_like_the_firmware(flavour: str) -> None:
    import struct

    fleet = Fleet(1, 0, autopilot=flavour, options=OPTS)
    try:
        link = _listening(fleet)
        link.run(1.0)
        name, ptype, new = (("MPC_XY_P", 9, 1.8) if flavour == "px4"
                            else ("WPNAV_SPEED", 9, 500.0))
        link.out.clear()
        link.send(link.enc.param_request_read_encode(1, 1, name.encode(), -1))
        (pv,) = _param_values(link)
        assert pv.param_id == name and pv.param_type == ptype
        count = pv.param_count
        link.out.clear()
        link.send(link.enc.param_set_encode(1, 1, name.encode(), new, ptype))
        (pv,) = _param_values(link)
        assert pv.param_value == pytest.approx(new) and pv.param_count == count
        link.out.clear()
        link.send(link.enc.param_set_encode(1, 1, b"NO_SUCH_PARAM", 1.0, 9))
        link.send(link.enc.param_request_read_encode(1, 1, b"NO_SUCH_PARAM", -1))
        assert _param_values(link) == []  # nothing answers an unknown name
        # an integer parameter: PX4 bytewise (and a REAL32 PARAM_SET of it ignored), ArduPilot
        # casting whatever type comes
        iname = "COM_RC_IN_MODE" if flavour == "px4" else "ARMING_CHECK"
        link.out.clear()
        link.send(link.enc.param_set_encode(1, 1, iname.encode(), 4.0, 9))
        if flavour == "px4":
            assert _param_values(link) == []
            wire = struct.unpack("<f", struct.pack("<i", 4))[0]
            link.send(link.enc.param_set_encode(1, 1, iname.encode(), wire, 6))
            (pv,) = _param_values(link)
            assert struct.unpack("<i", struct.pack("<f", pv.param_value))[0] == 4
        else:
            (pv,) = _param_values(link)
            assert pv.param_value == 4.0 and pv.param_type == 6
        link.out.clear()
        link.send(link.enc.param_request_list_encode(1, 1))
        assert len(_param_values(link)) == count
    finally:
        fleet.stop()
