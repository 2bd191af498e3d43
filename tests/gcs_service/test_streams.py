"""The links ask for their telemetry over real UDP: against the simulated ArduPilot (which sends
nothing unasked) and PX4 (GPS_GLOBAL_ORIGIN only once), the fallback for firmware without
SET_MESSAGE_INTERVAL, a connect timeout that names the missing message, and new requests after a
reboot (heartbeat gap, time_boot_ms going backwards)."""

from __future__ import annotations

import asyncio

import pytest

from gcs_service.links import Clock, LinkError
from gcs_service.links.mavlink import MavlinkLink
from sim_bridge import AutopilotOptions, Fleet

from .test_links import until

SCALE = 2.0
OPTS = AutopilotOptions(ekf_init_s=0.5)


def _link(fleet: Fleet, autopilot: str, i: int = 0) -> MavlinkLink:
    return MavlinkLink(f"uav_{i}", f"udpout:127.0.0.1:{fleet.ports[i]}", i + 1, autopilot,
                       Clock(SCALE))


def _reboot(fleet: Fleet, i: int = 0) -> None:
    """The vehicle restarts: its clock from 0, its default stream rates, a new origin fix."""
    with fleet.lock:
        ap = fleet.vehicles[i].autopilot
        ap.boot_s = ap.now_s
        ap.intervals = dict(ap.default_intervals)
        ap._announced = False


@pytest.mark.parametrize("autopilot", ["ardupilot", "px4"])
def test_connect_asks_for_everything_it_reads(autopilot: str) -> None:
    async def run(fleet: Fleet) -> None:
        link = _link(fleet, autopilot)
        try:
            await link.connect(20.0)
            tel = link.telemetry
            assert tel.position_ned_m is not None and tel.origin is not None
            assert await until(lambda: not link.missing_streams(), 10), link.missing_streams()
            assert tel.landed_state == 1 and tel.global_position is not None  # on the ground
            assert tel.gps_fix_type == 3 and tel.home is not None
            assert link.link_report()["streams"]["missing"] == []
            methods = link.keeper.method
            assert methods["LOCAL_POSITION_NED"] == "SET_MESSAGE_INTERVAL accepted"
            assert methods["GPS_GLOBAL_ORIGIN"] == "REQUEST_MESSAGE accepted"
        finally:
            await link.close()

    with Fleet(1, 0, autopilot=autopilot, time_scale=SCALE, options=OPTS) as fleet:
        asyncio.run(asyncio.wait_for(run(fleet), 60))


def test_old_firmware_gets_request_data_stream() -> None:
    async def run(fleet: Fleet) -> None:
        link = _link(fleet, "ardupilot")
        try:
            await link.connect(20.0)
            assert link.telemetry.position_ned_m is not None
            assert link.keeper.method["LOCAL_POSITION_NED"] == (
                "SET_MESSAGE_INTERVAL unsupported, REQUEST_DATA_STREAM 6 sent")
            assert await until(lambda: link.telemetry.gps_fix_type == 3, 5)  # group 2 too
        finally:
            await link.close()

    with Fleet(1, 0, autopilot="ardupilot", time_scale=SCALE, options=OPTS) as fleet:
        with fleet.lock:
            del fleet.vehicles[0].autopilot._commands[511]  # no SET_MESSAGE_INTERVAL
        asyncio.run(asyncio.wait_for(run(fleet), 60))


def test_connect_timeout_names_the_missing_message() -> None:
    async def run(fleet: Fleet) -> None:
        link = _link(fleet, "ardupilot")
        try:
            with pytest.raises(LinkError) as err:
                await link.connect(4.0)
            msg = str(err.value)
            assert msg.startswith("uav_0: no LOCAL_POSITION_NED within 4 s (requested at 30 Hz,"
                                  " SET_MESSAGE_INTERVAL accepted)"), msg
            assert "GPS_GLOBAL_ORIGIN" not in msg  # that one came
        finally:
            await link.close()
        silent = MavlinkLink("uav_9", "udpout:127.0.0.1:9", 10, "px4", Clock(SCALE))
        try:
            with pytest.raises(LinkError, match=r"uav_9: no HEARTBEAT within 1 s on udpout"):
                await silent.connect(1.0)
        finally:
            await silent.close()

    with Fleet(1, 0, autopilot="ardupilot", time_scale=SCALE, options=OPTS) as fleet:
        with fleet.lock:
            fleet.vehicles[0].autopilot._emitters[32] = lambda: None  # never LOCAL_POSITION_NED
        asyncio.run(asyncio.wait_for(run(fleet), 60))


def test_streams_asked_again_after_a_reboot() -> None:
    async def run(fleet: Fleet) -> None:
        link = _link(fleet, "ardupilot")
        try:
            await link.connect(20.0)
            rounds = link.keeper.rounds
            ap = fleet.vehicles[0].autopilot
            with fleet.lock:
                send, ap._send = ap._send, (lambda _b: None)  # powered off ...
            assert await until(lambda: not link.connected(), 10)
            _reboot(fleet)
            with fleet.lock:
                ap._send = send  # ... and on again: heartbeats only, as after any boot
            assert await until(lambda: link.keeper.rounds > rounds, 10)
            t = link.telemetry.position_s
            assert await until(lambda: link.telemetry.position_s != t and not
                               link.missing_streams(), 10), link.missing_streams()
        finally:
            await link.close()

    with Fleet(1, 0, autopilot="ardupilot", time_scale=SCALE, options=OPTS) as fleet:
        asyncio.run(asyncio.wait_for(run(fleet), 60))


def test_time_boot_going_backwards_is_a_reboot() -> None:
    async def run(fleet: Fleet) -> None:
        link = _link(fleet, "px4")
        try:
            await link.connect(20.0)
            await link.clock.sleep(2.0)  # a vehicle clock well past the reboot threshold
            _reboot(fleet)
            assert await until(lambda: link.keeper.reboots == 1, 10)
            assert await until(lambda: link.telemetry.origin is not None
                               and link.keeper.rounds >= 2, 10)
        finally:
            await link.close()

    with Fleet(1, 0, autopilot="px4", time_scale=SCALE, options=OPTS) as fleet:
        asyncio.run(asyncio.wait_for(run(fleet), 60))


def test_mavsdk_link_asks_px4_for_the_origin_it_sent_before_we_listened() -> None:
    pytest.importorskip("mavsdk.asyncio")
    from gcs_service.links.mavsdk import MavsdkLink

    async def run(fleet: Fleet) -> None:
        while fleet.sim_time_s < 2.0:  # the EKF origin was set (and announced) at 0.5 s
            await asyncio.sleep(0.05)
        link = MavsdkLink("uav_0", f"udpout://127.0.0.1:{fleet.ports[0]}", 1, "px4",
                          Clock(SCALE))
        try:
            await link.connect(20.0)
            assert link.telemetry.origin is not None
            assert link.keeper.method["GPS_GLOBAL_ORIGIN"] == "REQUEST_MESSAGE accepted"
            assert link.link_report()["signing"] is None
        finally:
            await link.close()

    with Fleet(1, 0, autopilot="px4", time_scale=SCALE, options=OPTS) as fleet:
        asyncio.run(asyncio.wait_for(run(fleet), 60))
