"""ArduPilot Copter flavour over real UDP: streams asked for (it sends none unasked), GUIDED →
arm → NAV_TAKEOFF → targets → LAND."""

from __future__ import annotations

import math

from sim_bridge import COPTER_GUIDED, COPTER_LAND, AutopilotOptions, Fleet

from .conftest import Gcs, mavlink

TIME_SCALE = 4.0
POS_VEL = 3520  # 0x0DC0: position + velocity, no acceleration/yaw/yaw-rate
POS_ONLY = 3576  # 0x0DF8


def _target(gcs: Gcs, mask: int, pos=(0.0, 0.0, 0.0), vel=(0.0, 0.0, 0.0)) -> None:
    gcs.m.mav.set_position_target_local_ned_send(0, gcs.target, 1, mavlink.MAV_FRAME_LOCAL_NED,
                                                 mask, *pos, *vel, 0, 0, 0, 0, 0)


def test_guided_flight() -> None:
    with Fleet(1, 0, autopilot="ardupilot", time_scale=TIME_SCALE,
               options=AutopilotOptions(ekf_init_s=0.5)) as fleet:
        gcs = Gcs(fleet.ports[0])
        try:
            hb = gcs.wait("HEARTBEAT")
            assert hb.autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA and hb.custom_mode == 0
            # Nothing but heartbeats until asked: LOCAL_POSITION_NED per message (30 Hz), the
            # POSITION group (GLOBAL_POSITION_INT too) the old way.
            assert gcs.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
                               mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 1e6 / 30) == 0
            with gcs._lock:
                gcs.m.mav.request_data_stream_send(gcs.target, 1,
                                                   mavlink.MAV_DATA_STREAM_POSITION, 10, 1)
            assert gcs.wait("GLOBAL_POSITION_INT") is not None  # EKF has a position
            assert gcs.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 3.0) == (
                mavlink.MAV_RESULT_FAILED)  # not GUIDED / not armed
            assert gcs.set_mode(COPTER_GUIDED) == mavlink.MAV_RESULT_ACCEPTED
            assert gcs.wait("HEARTBEAT", 3, lambda h: h.custom_mode == COPTER_GUIDED)
            assert gcs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0
            _target(gcs, POS_VEL, (0.0, 0.0, -5.0))  # ignored on the ground before takeoff
            assert gcs.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 3.0) == 0
            assert gcs.wait("LOCAL_POSITION_NED", 10, lambda m: m.z < -2.9) is not None
            t = fleet.sim_time_s
            settled = gcs.fresh("LOCAL_POSITION_NED", t + 1.0)
            assert abs(settled.z + 3.0) < 0.1  # took off to 3 m, not to the early 5 m target
            # Position-only target: waypoint-planner speed (≤ 5 m/s); it never times out.
            _target(gcs, POS_ONLY, (20.0, 0.0, -3.0))
            fast = gcs.wait("LOCAL_POSITION_NED", 5, lambda m: m.x > 8.0)
            assert fast is not None and math.hypot(fast.vx, fast.vy) <= 5.3
            t = fleet.sim_time_s
            there = gcs.fresh("LOCAL_POSITION_NED", t + 8.0, 10.0)  # > GUID_TIMEOUT, no resend
            assert abs(there.x - 20.0) < 0.15 and abs(there.z + 3.0) < 0.15
            assert fleet.vehicles[0].state.mode == "GUIDED"
            # Velocity-only target times out after 3 s: the vehicle brakes.
            _target(gcs, 0x0DC7, vel=(0.0, 2.0, 0.0))
            moving = gcs.wait("LOCAL_POSITION_NED", 3, lambda m: m.vy > 1.5)
            assert moving is not None
            t = fleet.sim_time_s
            stopped = gcs.fresh("LOCAL_POSITION_NED", t + 5.0, 5.0)
            assert math.hypot(stopped.vx, stopped.vy) < 0.2 and 3.0 < stopped.y < 10.0
            # LAND (mode 9) → landed → disarmed.
            assert gcs.command(mavlink.MAV_CMD_NAV_LAND) == 0
            assert gcs.wait("HEARTBEAT", 3, lambda h: h.custom_mode == COPTER_LAND)
            assert gcs.wait("HEARTBEAT", 15, lambda h: not h.base_mode & 128) is not None
        finally:
            gcs.close()
