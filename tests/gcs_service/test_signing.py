"""Incoming MAVLink signatures over real UDP: with a signing key, the signed simulator is heard;
an unsigned injector and a wrongly keyed one, both claiming to be the vehicle, are dropped (no
heartbeat, position, mode or ACK from them) and counted — in the link and in the registry."""

from __future__ import annotations

import asyncio
import os
import socket
import time

os.environ["MAVLINK20"] = "1"
from pymavlink.dialects.v20 import common as mav

from gcs_service.execution import ExecutionConfig, MavlinkExecution
from gcs_service.links import Clock
from gcs_service.links.mavlink import MavlinkLink
from mavlink_edge.signing import SIGNING_EPOCH_S, signing_key
from planning_core.mission import LinkSpec
from sim_bridge import AutopilotOptions, Fleet

from .test_links import until

SCALE = 2.0
SECRET = "corridor-signing-test"


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _injector(secret: str | None, sysid: int = 1, compid: int = 1) -> mav.MAVLink:
    """An encoder posing as the vehicle (system 1, component 1) or the ground station, signed
    with ``secret`` and a timestamp 10 s ahead (a forgery that would move a replay window)."""
    enc = mav.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    if secret is not None:
        enc.signing.secret_key = signing_key(secret)
        enc.signing.link_id = 1
        enc.signing.timestamp = int((time.time() - SIGNING_EPOCH_S) * 1e5) + 10**6
        enc.signing.sign_outgoing = True
    return enc


def _forgeries(enc: mav.MAVLink) -> list[bytes]:
    return [bytes(m.pack(enc)) for m in (
        enc.heartbeat_encode(mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_PX4, 129, 99 << 16,
                             mav.MAV_STATE_ACTIVE),
        enc.local_position_ned_encode(10**7, 999.0, 999.0, -999.0, 0, 0, 0),
        enc.gps_global_origin_encode(0, 0, 0, 0),
        enc.command_ack_encode(mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 0, 255, 190))]


def test_signed_vehicle_heard_forgeries_dropped_and_counted() -> None:
    async def run(fleet: Fleet, port: int) -> None:
        ex = MavlinkExecution(ExecutionConfig(time_scale=SCALE, mavlink_signing_key=SECRET))
        link = ex._link("uav_0", LinkSpec(f"udpin:127.0.0.1:{port}", 1, "px4"))
        assert isinstance(link, MavlinkLink)
        try:
            await link.connect(20.0)  # the signed simulator: heartbeat, position, origin
            tel = link.telemetry
            assert link.stats["unsigned_dropped"] == link.stats["bad_signature_dropped"] == 0
            origin = tel.origin
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
                for secret in (None, "not-the-key"):
                    for frame in _forgeries(_injector(secret)) * 5:
                        s.sendto(frame, ("127.0.0.1", port))
                    gcs = _injector(secret, 255, 190)  # posing as us, to the vehicle
                    for _ in range(5):
                        s.sendto(bytes(gcs.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0,
                                                               0).pack(gcs)),
                                 ("127.0.0.1", fleet.ports[0]))
            assert await until(lambda: fleet.vehicles[0].autopilot.stats["rejected_signature"]
                               >= 5, 5)
            assert fleet.vehicles[0].state.armed is False
            assert await until(lambda: link.stats["unsigned_dropped"] >= 20
                               and link.stats["bad_signature_dropped"] >= 20, 5)
            # Nothing of theirs was believed: mode, position, origin, the peer address.
            assert tel.mode == "HOLD" and tel.custom_mode == 4 << 16 | 3 << 24
            assert tel.position_ned_m is not None and abs(tel.position_ned_m[0]) < 1.0
            assert tel.origin == origin
            assert link._peer is not None and link._peer[1] == fleet.ports[0]
            await link.arm()  # the real vehicle's ACK still comes through
            assert await until(lambda: tel.armed is True)
            ex._report(link, link.clock.now())
            view = next(v for v in ex.registry.views() if v["id"] == "uav_0")
            assert view["link_state"] == "connected"
            assert view["signing"]["unsigned_dropped"] >= 20
            assert view["signing"]["bad_signature_dropped"] >= 20
        finally:
            await ex.close()

    port = _free_udp_port()
    opts = AutopilotOptions(ekf_init_s=0.5, signing_key=signing_key(SECRET))
    with Fleet(1, 0, time_scale=SCALE, gcs_ports=[port], options=opts) as fleet:
        asyncio.run(asyncio.wait_for(run(fleet, port), 60))


def test_unsigned_link_reports_no_signing() -> None:
    link = MavlinkLink("v", "udpout:127.0.0.1:9", 1, "px4", Clock())
    assert link.link_report()["signing"] is None
