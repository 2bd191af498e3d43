"""Malformed and hostile bytes must not crash (or wedge) the simulator."""

from __future__ import annotations

import math
import random
import socket
import time

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from sim_bridge import Fleet

from .conftest import Gcs, InProcLink, mavlink

SPECIAL_FLOATS = [math.nan, math.inf, -math.inf, 3.4e38, -3.4e38, 1e-45, -0.0, 0.0, 1.0, 6.0,
                  21196.0, 1e6, -1e6, 4.0, 400.0]
HANDLED = ["COMMAND_LONG", "COMMAND_INT", "SET_POSITION_TARGET_LOCAL_NED",
           "SET_POSITION_TARGET_GLOBAL_INT", "SET_MODE", "TIMESYNC", "HEARTBEAT"]
COMMANDS = [400, 176, 22, 21, 511, 512, 520, 0, 65535, 31000]


def _random_message(rng: random.Random, enc):
    name = rng.choice(HANDLED)
    cls = next(c for c in mavlink.mavlink_map.values() if c.msgname == name)
    args = []
    for fname, ftype, alen in zip(cls.fieldnames, cls.fieldtypes, cls.array_lengths,
                                  strict=True):
        def value(ftype=ftype, fname=fname):
            if fname == "target_system":
                return rng.choice([1, 1, 1, 0, 2, 255])
            if fname == "target_component":
                return rng.choice([1, 0, 190])
            if fname == "command":
                return rng.choice(COMMANDS)
            if ftype in ("float", "double"):
                return rng.choice([*SPECIAL_FLOATS, rng.uniform(-1e4, 1e4)])
            bits = {"uint8_t": 8, "int8_t": 8, "uint16_t": 16, "int16_t": 16, "uint32_t": 32,
                    "int32_t": 32, "uint64_t": 64, "int64_t": 64, "char": 7}[ftype]
            lo, hi = (-(1 << (bits - 1)), (1 << (bits - 1)) - 1) if ftype[0] == "i" else (
                0, (1 << bits) - 1)
            return rng.choice([lo, hi, 0, 1, rng.randint(lo, hi)])
        args.append([value() for _ in range(alen)] if alen else value())
    if name == "SET_MODE":
        args = [1, rng.choice([1, 0, 255]), rng.choice([6 << 16, 3 << 24 | 4 << 16, 4, 9,
                                                       rng.randint(0, 2**32 - 1)])]
    return cls(*args)


def _assert_sane(fleet: Fleet) -> None:
    d = fleet.dyn
    for arr in (d.pos_ned_m, d.vel_ned_m_s, d.roll_rad, d.pitch_rad, d.yaw_rad, d.thrust_m_s2):
        assert np.isfinite(arr).all()
    for v in fleet.vehicles:
        assert v.autopilot.stats["handler_errors"] == 0, v.autopilot.stats


def test_fuzzed_field_values_with_valid_crc() -> None:
    """Thousands of well-formed frames with extreme field values into both flavours."""
    fleet = Fleet(2, 0, autopilot=["px4", "ardupilot"])
    try:
        links = [InProcLink(fleet, 0), InProcLink(fleet, 1)]
        links[0].run(1.2)
        rng = random.Random(6)
        for k in range(3000):
            link = links[k % 2]
            link.send(_random_message(rng, link.enc))
            if k % 25 == 0:
                link.run(0.05)
        links[0].run(2.0)
        _assert_sane(fleet)
        # Still a working autopilot afterwards.
        link = links[0]
        link.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 4, 3)
        assert link.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, 21196) == 0
        assert link.command(31999) == mavlink.MAV_RESULT_UNSUPPORTED
    finally:
        fleet.stop()


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.one_of(
    st.binary(max_size=400),
    st.binary(max_size=300).map(lambda b: b"\xfd" + b),
    st.binary(max_size=300).map(lambda b: b"\xfe" + b)), min_size=1, max_size=4))
def test_random_bytes_never_raise(chunks: list[bytes]) -> None:
    ap = _SHARED["fleet"].vehicles[0].autopilot
    for c in chunks:
        assert ap.receive(c) in (True, False)
    assert ap.stats["handler_errors"] == 0


_SHARED: dict[str, Fleet] = {}


def setup_module() -> None:
    _SHARED["fleet"] = Fleet(1, 0)


def teardown_module() -> None:
    _SHARED.pop("fleet").stop()


def _valid_frame(sysid: int = 255) -> bytes:
    enc = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=190)
    return bytes(enc.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(enc))


def test_truncated_bad_crc_and_prefixed_frames() -> None:
    fleet = Fleet(1, 0)
    try:
        ap = fleet.vehicles[0].autopilot
        frame = _valid_frame()
        bad_crc = frame[:-1] + bytes([frame[-1] ^ 0xFF])
        bad_flags = frame[:2] + b"\x80" + frame[3:]
        signed = frame[:2] + b"\x01" + frame[3:] + bytes(13)
        for data in (frame[:5], frame[:-3], bad_crc, bad_flags, signed, b"\xfd", b"\xfe\x00",
                     b"\x00" * 100, b"\xfd\xff" + b"\x00" * 8):
            assert ap.receive(data) is False
        assert not ap.armed
        assert ap.stats["bad_frames"] >= 4
        # A valid frame after garbage in the same datagram still counts; across datagrams the
        # parser starts clean, so a truncated frame cannot swallow the next datagram.
        assert ap.receive(frame[:-3]) is False
        fleet.run(1.5, paced=False)
        ap.now_s = fleet.sim_time_s
        assert ap.receive(b"\x01\x02garbage" + frame) is True
        assert ap.armed
    finally:
        fleet.stop()


def test_udp_flood_of_garbage_and_huge_datagrams() -> None:
    with Fleet(2, 0, time_scale=2.0) as fleet:
        gcs = Gcs(fleet.ports[0])
        attacker = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            assert gcs.wait("HEARTBEAT") is not None
            rng = random.Random(1)
            frame = _valid_frame()
            for k in range(3000):
                kind = k % 5
                if kind == 0:
                    data = rng.randbytes(rng.randint(1, 1500))
                elif kind == 1:
                    data = frame[: rng.randint(1, len(frame) - 1)]
                elif kind == 2:
                    data = frame[:-2] + rng.randbytes(2)
                elif kind == 3:
                    data = b"\xfd" * rng.randint(1, 3000)
                else:
                    data = rng.randbytes(65000) if k % 50 == 4 else b"\xfe" + rng.randbytes(300)
                for port in fleet.ports:
                    attacker.sendto(data, ("127.0.0.1", port))
            sim0 = fleet.sim_time_s
            assert gcs.command(31999) == mavlink.MAV_RESULT_UNSUPPORTED  # still answering
            assert gcs.wait("HEARTBEAT", 3) is not None
            time.sleep(0.3)
            assert fleet.sim_time_s > sim0  # the loop keeps stepping
            assert fleet._thread is not None and fleet._thread.is_alive()
            attacker_addr = ("127.0.0.1", attacker.getsockname()[1])
            for v in fleet.vehicles:
                assert attacker_addr not in v.endpoint.peers  # garbage does not make a peer
                assert v.autopilot.stats["handler_errors"] == 0
                assert v.autopilot.stats["bad_frames"] > 100
            _assert_sane(fleet)
        finally:
            attacker.close()
            gcs.close()
