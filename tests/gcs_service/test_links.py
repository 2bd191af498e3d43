"""Vehicle links against the in-process simulator over real loopback UDP: heartbeat, telemetry,
commands with ACK, PX4 refusing OFFBOARD without a prior stream, hostile bytes, signing."""

from __future__ import annotations

import asyncio
import os
import socket
import time

import pytest

from gcs_service.links import Clock, CommandRefusedError, LinkError, make_link
from gcs_service.links.mavlink import MavlinkLink, parse_udp_url
from gcs_service.setpoints import VehicleFrame, hold_setpoint
from mavlink_edge.signing import signing_key
from sim_bridge import PX4_OFFBOARD, AutopilotOptions, Fleet

SCALE = 2.0
OPTS = AutopilotOptions(ekf_init_s=0.5)


async def until(pred, timeout_s: float = 10.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if pred():
            return True
        await asyncio.sleep(0.02)
    return pred()


def test_url_parsing_and_factory() -> None:
    assert parse_udp_url("udpout:127.0.0.1:14540") == ("out", "127.0.0.1", 14540)
    assert parse_udp_url("udpin:0.0.0.0:14550") == ("in", "0.0.0.0", 14550)
    for bad in ("tcp:1.2.3.4:5", "udpout:127.0.0.1", "udpout:h:99999"):
        with pytest.raises(ValueError, match="url"):
            parse_udp_url(bad)
    assert isinstance(make_link("a", {"url": "udpout:127.0.0.1:9"}, Clock()), MavlinkLink)
    assert type(make_link("a", {"url": "udpout://127.0.0.1:9"}, Clock())).__name__ == \
        "MavsdkLink"
    assert len(signing_key("passphrase")) == 32 and signing_key("ab" * 32) == b"\xab" * 32


def test_px4_refuses_offboard_without_stream_then_grants_it() -> None:
    async def fly(fleet: Fleet) -> None:
        link = MavlinkLink("v", f"udpout:127.0.0.1:{fleet.ports[0]}", 1, "px4", Clock(SCALE))
        await link.open()
        try:
            assert await until(lambda: link.connected() and link.telemetry.position_ned_m)
            assert link.telemetry.mode == "HOLD" and link.telemetry.armed is False
            await link.arm()
            await link.takeoff(488.0 + 2.0, 2.0)
            assert await until(lambda: link.telemetry.position_ned_m[2] < -1.8, 15)
            with pytest.raises(CommandRefusedError) as err:
                await link.set_mode("offboard")  # no setpoint stream yet
            assert err.value.result == 1  # MAV_RESULT_TEMPORARILY_REJECTED
            sp = hold_setpoint(VehicleFrame(), [1.0, 0.0, 2.0])
            t_end = link.clock.now() + 1.3
            while link.clock.now() < t_end:  # > 1 s of stream at 20 Hz
                await link.send_setpoint(sp)
                await link.clock.sleep(0.05)
            await link.set_mode("offboard")
            assert fleet.vehicles[0].state.custom_mode == PX4_OFFBOARD
            await link.set_mode("hold")
            assert await until(lambda: link.telemetry.mode == "HOLD")
        finally:
            await link.close()

    with Fleet(1, 0, time_scale=SCALE, options=OPTS) as fleet:
        asyncio.run(asyncio.wait_for(fly(fleet), 60))


def test_link_survives_hostile_bytes_and_the_simulator_too() -> None:
    async def run(fleet: Fleet) -> None:
        link = MavlinkLink("v", f"udpout:127.0.0.1:{fleet.ports[0]}", 1, "ardupilot",
                           Clock(SCALE))
        await link.open()
        try:
            assert await until(link.connected)
            local = link._transport.get_extra_info("sockname")  # type: ignore[union-attr]
            rng = os.urandom
            junk = [b"", b"\xfd", b"\xfe\x09", b"\xfd" + rng(300), rng(60000),
                    b"\xfd\x09\x00\x00\x00\x01\x01\x00\x00\x00" + rng(20),  # bad CRC heartbeat
                    bytes(range(256)) * 8]
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
                for _ in range(20):
                    for j in junk:
                        s.sendto(j, local)  # a stranger (a connected socket drops it)
                        link._on_datagram(j, ("127.0.0.1", fleet.ports[0]))  # as if from it
                        link.send_raw(j)  # into the simulated vehicle
                    for j in (rng(50), rng(400)):
                        s.sendto(b"\xfd" + j, local)
            hb = link.telemetry.heartbeat_s
            assert await until(lambda: link.telemetry.heartbeat_s != hb, 5)
            assert link.stats["bad_frames"] + link.stats["parse_errors"] > 0
            await link.set_mode("guided")  # commands still work both ways
            await link.arm()
            assert await until(lambda: link.telemetry.armed is True)
            assert fleet.vehicles[0].autopilot.stats["bad_frames"] >= 0
        finally:
            await link.close()

    with Fleet(1, 0, autopilot="ardupilot", time_scale=SCALE, options=OPTS) as fleet:
        asyncio.run(asyncio.wait_for(run(fleet), 60))


SECRET = "corridor-test-key"


def test_signed_link_flies_a_verifying_autopilot_and_others_are_refused() -> None:
    async def run(fleet: Fleet) -> None:
        link = MavlinkLink("v", f"udpout:127.0.0.1:{fleet.ports[0]}", 1, "px4", Clock(SCALE),
                           signing_secret=SECRET, accept_unsigned=False)
        captured: list[bytes] = []
        orig = link._send

        def spy(msg) -> None:
            orig(msg)
            captured.append(bytes(msg.get_msgbuf()))
        link._send = spy  # type: ignore[method-assign]
        await link.open()
        try:
            assert await until(lambda: link.connected() and bool(link.telemetry.position_ned_m))
            await asyncio.sleep(0.6 / SCALE + 0.3)  # the simulated EKF needs 0.5 s
            await link.arm()  # the simulator verifies the signature and acts on it
            assert await until(lambda: link.telemetry.armed is True)
            assert captured and all(b[2] & 0x01 for b in captured)  # MAVLINK_IFLAG_SIGNED
            assert link.stats["bad_frames"] == 0  # every frame of the simulator was signed
        finally:
            await link.close()
        for secret in (None, "a-different-key"):  # unsigned, or signed with another key
            rogue = MavlinkLink("r", f"udpout:127.0.0.1:{fleet.ports[1]}", 2, "px4",
                                Clock(SCALE), signing_secret=secret, command_attempts=2)
            before = fleet.vehicles[1].autopilot.stats["rejected_signature"]
            await rogue.open()
            try:
                with pytest.raises(LinkError):
                    await rogue.arm()  # the vehicle acts on none of its frames ...
                assert fleet.vehicles[1].state.armed is False
                assert not rogue.connected()  # ... and does not even answer it
                assert fleet.vehicles[1].autopilot.stats["rejected_signature"] > before
            finally:
                await rogue.close()

    key = signing_key(SECRET)
    opts = AutopilotOptions(ekf_init_s=0.5, signing_key=key)
    with Fleet(2, 0, time_scale=SCALE, options=opts) as fleet:
        asyncio.run(asyncio.wait_for(run(fleet), 60))


def test_lost_after_three_seconds_without_heartbeat() -> None:
    async def run(fleet: Fleet) -> None:
        link = MavlinkLink("v", f"udpout:127.0.0.1:{fleet.ports[0]}", 1, "px4", Clock(SCALE))
        await link.open()
        try:
            assert await until(link.connected)
            with fleet.lock:
                fleet.vehicles[0].autopilot._send = lambda _b: None  # the radio goes silent
            t = time.monotonic()
            assert await until(lambda: not link.connected(), 5)
            lost_after = (time.monotonic() - t) * SCALE
            assert 2.0 <= lost_after <= 4.5  # 3 s of vehicle time (+ ≤ 1 s heartbeat phase)
        finally:
            await link.close()

    with Fleet(1, 0, time_scale=SCALE, options=OPTS) as fleet:
        asyncio.run(asyncio.wait_for(run(fleet), 60))

