"""PX4 flavour over real UDP with a pymavlink ground station (udpout)."""

from __future__ import annotations

import time

import pytest

from sim_bridge import PX4_HOLD, PX4_LAND, PX4_OFFBOARD, AutopilotOptions, Fleet

from .conftest import Gcs, mavlink

TIME_SCALE = 2.5


@pytest.fixture
def px4():
    with Fleet(1, 0, autopilot="px4", time_scale=TIME_SCALE,
               options=AutopilotOptions(ekf_init_s=0.5)) as fleet:
        gcs = Gcs(fleet.ports[0])
        try:
            yield fleet, gcs
        finally:
            gcs.close()


def _mode_is(custom_mode: int):
    return lambda hb: hb.custom_mode == custom_mode


def test_heartbeat_and_telemetry(px4) -> None:
    fleet, gcs = px4
    hb = gcs.wait("HEARTBEAT")
    assert hb is not None and hb.get_srcComponent() == 1
    assert hb.type == mavlink.MAV_TYPE_QUADROTOR and hb.autopilot == mavlink.MAV_AUTOPILOT_PX4
    assert hb.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert not hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    assert hb.custom_mode == (4 << 16 | 3 << 24) == PX4_HOLD
    for mtype in ("SYS_STATUS", "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT", "ATTITUDE",
                  "HOME_POSITION", "EXTENDED_SYS_STATE", "GPS_RAW_INT"):
        assert gcs.wait(mtype, 4.0) is not None, mtype
    # Rates in simulated time: heartbeat 1 Hz, local position 30 Hz.
    t0, sim0 = time.monotonic(), fleet.sim_time_s
    counts = {"HEARTBEAT": 0, "LOCAL_POSITION_NED": 0}
    while time.monotonic() - t0 < 2.0:
        m = gcs.m.recv_match(type=list(counts), blocking=True, timeout=0.2)
        if m is not None:
            counts[m.get_type()] += 1
    sim_s = fleet.sim_time_s - sim0
    assert abs(counts["HEARTBEAT"] - sim_s) <= 1.5, (counts, sim_s)
    assert 20 * sim_s < counts["LOCAL_POSITION_NED"] < 36 * sim_s, (counts, sim_s)


def test_commands_acks_and_requests(px4) -> None:
    _, gcs = px4
    assert gcs.wait("LOCAL_POSITION_NED") is not None
    assert gcs.command(31999) == mavlink.MAV_RESULT_UNSUPPORTED
    assert gcs.command(mavlink.MAV_CMD_NAV_TAKEOFF) == mavlink.MAV_RESULT_DENIED  # disarmed
    assert gcs.command(mavlink.MAV_CMD_REQUEST_MESSAGE,
                       mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION) == mavlink.MAV_RESULT_ACCEPTED
    ver = gcs.wait("AUTOPILOT_VERSION")
    assert ver is not None and ver.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    assert gcs.command(mavlink.MAV_CMD_REQUEST_MESSAGE,
                       mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN) == mavlink.MAV_RESULT_ACCEPTED
    assert gcs.wait("GPS_GLOBAL_ORIGIN") is not None
    # SET_MESSAGE_INTERVAL: stop ATTITUDE, then ask for it at 5 Hz.
    assert gcs.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_ATTITUDE,
                       -1) == mavlink.MAV_RESULT_ACCEPTED
    time.sleep(0.3)
    while gcs.m.recv_match(blocking=False) is not None:
        pass
    assert gcs.wait("ATTITUDE", 0.8) is None
    assert gcs.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_ATTITUDE,
                       200_000) == mavlink.MAV_RESULT_ACCEPTED
    assert gcs.wait("ATTITUDE", 2.0) is not None


def test_arm_takeoff_offboard_follow_failsafe_land(px4) -> None:
    fleet, gcs = px4
    v = fleet.vehicles[0]
    assert gcs.wait("LOCAL_POSITION_NED") is not None
    assert gcs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mavlink.MAV_RESULT_ACCEPTED
    assert gcs.wait("HEARTBEAT", 3, lambda h: h.base_mode & 128) is not None
    assert gcs.command(mavlink.MAV_CMD_NAV_TAKEOFF, *[float("nan")] * 7) == 0
    assert gcs.wait("EXTENDED_SYS_STATE", 3, lambda m: m.landed_state in (2, 3)) is not None
    assert gcs.wait("LOCAL_POSITION_NED", 10, lambda m: m.z < -2.35) is not None
    assert gcs.wait("HEARTBEAT", 4, _mode_is(PX4_HOLD)) is not None  # takeoff done → hold
    assert gcs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0) == mavlink.MAV_RESULT_DENIED

    # Hold here while the stream warms up, then OFFBOARD, then fly north at 1 m/s for 3 s.
    n0, e0, _ = v.state.position_ned_m
    plan = {"t0": None}

    def target():
        t = fleet.sim_time_s
        if plan["t0"] is None:
            return (n0, e0, -3.0), (0.0, 0.0, 0.0), None
        s = min(max(t - plan["t0"], 0.0), 3.0)
        return (n0 + s, e0, -3.0), (1.0 if s < 3.0 else 0.0, 0.0, 0.0), None

    with gcs.streaming(target, rate_hz=25):
        time.sleep(1.5 / TIME_SCALE)
        assert gcs.set_mode(6) == mavlink.MAV_RESULT_ACCEPTED
        assert gcs.wait("HEARTBEAT", 3, _mode_is(PX4_OFFBOARD)) is not None
        plan["t0"] = t0 = fleet.sim_time_s
        # time_boot_ms is simulated time since power-up (the fleet's start).
        mid = gcs.fresh("LOCAL_POSITION_NED", t0 + 2.0)
        assert mid is not None and 0.7 < mid.vx < 1.4, mid  # following at ~1 m/s
        assert abs(mid.x - (n0 + mid.time_boot_ms / 1e3 - t0)) < 0.3, mid
        reached = gcs.fresh("LOCAL_POSITION_NED", t0 + 5.0, 10.0)
        assert abs(reached.x - (n0 + 3.0)) < 0.1 and abs(reached.z + 3.0) < 0.1
        assert v.state.mode == "OFFBOARD"
    # Setpoints stopped: HOLD within ~1 s simulated, holding where it was.
    t_stop = fleet.sim_time_s
    assert gcs.wait("HEARTBEAT", 3, _mode_is(PX4_HOLD)) is not None
    assert 0.9 <= fleet.sim_time_s - t_stop < 3.0
    pos = v.state.position_ned_m
    assert abs(pos[0] - (n0 + 3.0)) < 0.2 and abs(pos[2] + 3.0) < 0.2
    # Land: descends, lands, auto-disarms.
    assert gcs.command(mavlink.MAV_CMD_NAV_LAND) == mavlink.MAV_RESULT_ACCEPTED
    assert gcs.wait("HEARTBEAT", 3, _mode_is(PX4_LAND)) is not None
    assert gcs.wait("EXTENDED_SYS_STATE", 3, lambda m: m.landed_state == 4) is not None
    assert gcs.wait("HEARTBEAT", 12, lambda h: not h.base_mode & 128) is not None
    assert v.state.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND


def test_offboard_refused_without_prior_stream(px4) -> None:
    fleet, gcs = px4
    assert gcs.wait("LOCAL_POSITION_NED") is not None
    assert gcs.set_mode(6) in (mavlink.MAV_RESULT_TEMPORARILY_REJECTED, mavlink.MAV_RESULT_DENIED)
    gcs.send_setpoint((0.0, 0.0, -2.0))  # one setpoint is not a stream
    assert gcs.set_mode(6) in (mavlink.MAV_RESULT_TEMPORARILY_REJECTED, mavlink.MAV_RESULT_DENIED)
    # A 1 Hz (simulated) stream is below PX4's 2 Hz.
    for _ in range(3):
        gcs.send_setpoint((0.0, 0.0, -2.0))
        time.sleep(1.0 / TIME_SCALE)
    assert gcs.set_mode(6) in (mavlink.MAV_RESULT_TEMPORARILY_REJECTED, mavlink.MAV_RESULT_DENIED)
    assert fleet.vehicles[0].state.custom_mode == PX4_HOLD
    # A proper stream for > 1 s: accepted (disarmed OFFBOARD is allowed, as on PX4).
    with gcs.streaming(lambda: ((0.0, 0.0, -2.0), None, None), rate_hz=20):
        time.sleep(1.3 / TIME_SCALE)
        assert gcs.set_mode(6) == mavlink.MAV_RESULT_ACCEPTED
