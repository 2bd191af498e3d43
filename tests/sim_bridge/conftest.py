"""Shared helpers for the sim_bridge tests: a small pymavlink ground station and port helpers."""

from __future__ import annotations

import os
import socket
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager

os.environ["MAVLINK20"] = "1"
os.environ.setdefault("MAVLINK_DIALECT", "common")
from pymavlink import mavutil

mavlink = mavutil.mavlink

SetpointFn = Callable[[], tuple[tuple[float, float, float], tuple[float, float, float] | None,
                              tuple[float, float, float] | None]]


def free_udp_port() -> int:
    """An ephemeral UDP port on 127.0.0.1 that was free a moment ago."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Gcs:
    """Minimal pymavlink ground station on ``udpout:127.0.0.1:port`` (one vehicle)."""

    def __init__(self, port: int, target_sysid: int = 1, sysid: int = 255) -> None:
        self.target = target_sysid
        self.m = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=sysid,
                                            source_component=190)
        self._lock = threading.Lock()
        self.heartbeat()

    def heartbeat(self) -> None:
        with self._lock:
            self.m.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)

    def wait(self, mtype: str, timeout_s: float = 5.0,
             cond: Callable[[object], bool] | None = None):
        """Next message of ``mtype`` from the target satisfying ``cond``, or None."""
        deadline = time.monotonic() + timeout_s
        while (left := deadline - time.monotonic()) > 0:
            msg = self.m.recv_match(type=mtype, blocking=True, timeout=min(left, 0.5))
            if msg is None:
                self.heartbeat()
                continue
            if msg.get_srcSystem() == self.target and (cond is None or cond(msg)):
                return msg
        return None

    def fresh(self, mtype: str, after_sim_s: float, timeout_s: float = 5.0):
        """Next ``mtype`` stamped (time_boot_ms = simulated time) at or after ``after_sim_s``."""
        return self.wait(mtype, timeout_s, lambda m: m.time_boot_ms / 1e3 >= after_sim_s)

    def command(self, command: int, *params: float, timeout_s: float = 1.0,
                attempts: int = 3) -> int | None:
        """Send COMMAND_LONG (resent with confirmation+1 like real ground stations, UDP may drop
        it); the MAV_RESULT of its COMMAND_ACK, or None."""
        p = [*params, *([0.0] * (7 - len(params)))]
        for confirmation in range(attempts):
            with self._lock:
                self.m.mav.command_long_send(self.target, 1, command, confirmation, *p)
            ack = self.wait("COMMAND_ACK", timeout_s, lambda a: a.command == command)
            if ack is not None:
                return ack.result
        return None

    def set_mode(self, custom_main: int, px4_sub: int = 0) -> int | None:
        return self.command(mavlink.MAV_CMD_DO_SET_MODE,
                            mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, custom_main, px4_sub)

    def send_setpoint(self, pos, vel=None, acc=None, yaw: float | None = None) -> None:
        mask = 0x0C00 if yaw is None else 0x0800
        if vel is None:
            mask |= 0b111000
        if acc is None:
            mask |= 0b111000000
        v, a = vel or (0.0, 0.0, 0.0), acc or (0.0, 0.0, 0.0)
        with self._lock:
            self.m.mav.set_position_target_local_ned_send(
                0, self.target, 1, mavlink.MAV_FRAME_LOCAL_NED, mask, *pos, *v, *a,
                yaw or 0.0, 0.0)

    @contextmanager
    def streaming(self, fn: SetpointFn, rate_hz: float = 20.0) -> Iterator[None]:
        """Stream ``fn()`` setpoints at ``rate_hz`` (wall) on absolute deadlines."""
        stop = threading.Event()

        def loop() -> None:
            t_next = time.monotonic()
            n = 0
            while not stop.is_set():
                self.send_setpoint(*fn())
                n += 1
                if n % int(rate_hz) == 0:
                    self.heartbeat()
                t_next += 1.0 / rate_hz
                stop.wait(max(0.0, t_next - time.monotonic()))

        th = threading.Thread(target=loop, daemon=True)
        th.start()
        try:
            yield
        finally:
            stop.set()
            th.join()

    def close(self) -> None:
        self.m.close()


class InProcLink:
    """Drive one autopilot of an *unstarted* Fleet deterministically: frames go straight into
    ``Autopilot.receive``, simulated time advances only in ``run`` (unpaced, no sockets)."""

    def __init__(self, fleet, index: int = 0) -> None:
        self.fleet = fleet
        self.ap = fleet.vehicles[index].autopilot
        self.enc = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
        self.dec = mavlink.MAVLink(None)
        self.dec.robust_parsing = True
        self.out: list = []
        forward = self.ap._send

        def capture(buf: bytes) -> None:
            self.out.extend(self.dec.parse_buffer(buf) or [])
            forward(buf)

        self.ap._send = capture

    def send(self, msg) -> None:
        self.ap.now_s = self.fleet.sim_time_s
        self.ap.receive(bytes(msg.pack(self.enc)))

    def run(self, sim_s: float) -> None:
        self.fleet.run(sim_seconds=sim_s, paced=False)

    def command(self, command: int, *params: float) -> int | None:
        p = [*params, *([0.0] * (7 - len(params)))]
        self.out.clear()
        self.send(self.enc.command_long_encode(self.ap.sysid, 1, command, 0, *p))
        acks = [m for m in self.out if m.get_type() == "COMMAND_ACK" and m.command == command]
        return acks[-1].result if acks else None

    def setpoint(self, pos, vel=None, acc=None, frame: int = mavlink.MAV_FRAME_LOCAL_NED) -> None:
        mask = 0x0C00 | (0b111000 if vel is None else 0) | (0b111000000 if acc is None else 0)
        v, a = vel if vel is not None else (0, 0, 0), acc if acc is not None else (0, 0, 0)
        self.send(self.enc.set_position_target_local_ned_encode(
            0, self.ap.sysid, 1, frame, mask, *pos, *v, *a, 0.0, 0.0))
