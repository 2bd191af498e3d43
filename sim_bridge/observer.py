"""A second MAVLink link to one real SITL vehicle: readiness, its own positions, a few commands.

`FirmwareObserver` runs a thread with one UDP socket (system id 254, component 190), sends a
1 Hz heartbeat and asks — on its own link only, the ground station's link keeps the firmware's
default stream rates — for LOCAL_POSITION_NED at 25 Hz and SYS_STATUS, GPS_RAW_INT,
EXTENDED_SYS_STATE at 2 Hz (MAV_CMD_SET_MESSAGE_INTERVAL), and for GPS_GLOBAL_ORIGIN until it
comes. It records every LOCAL_POSITION_NED with the vehicle's timestamp (``time_boot_ms``) and
our ``time.monotonic()`` of reception, so the firmware's own track can be put on our clock
(`to_monotonic`: the least-latency offset in 2-s windows, interpolated — the SIH clock runs
slower than wall time under load) and compared with a plan or another vehicle.

URLs: ``udpin:HOST:PORT`` (bind and answer the vehicle, ArduCopter ``--serial1 udpclient``) or
``udpout:HOST:PORT`` (send first, PX4's ground-station link on 18570+i).
"""

from __future__ import annotations

import contextlib
import csv
import math
import os
import selectors
import socket
import struct
import threading
import time
from collections import deque
from pathlib import Path
from typing import Any

import numpy as np

os.environ["MAVLINK20"] = "1"  # before the first mavutil import
os.environ.setdefault("MAVLINK_DIALECT", "common")
from pymavlink import mavutil

from mavlink_edge.heartbeat import HEARTBEAT_LOST_S

mav = mavutil.mavlink
OBSERVER_SYSID, OBSERVER_COMPID = 254, 190
PREARM_BIT = 0x10000000  # MAV_SYS_STATUS_PREARM_CHECK
#: LOCAL_POSITION_NED, POSITION_TARGET_LOCAL_NED, SYS_STATUS, GPS_RAW_INT, EXTENDED_SYS_STATE
STREAMS_HZ = {32: 25.0, 85: 10.0, 1: 2.0, 24: 2.0, 245: 2.0}
ON_GROUND, IN_AIR = 1, 2
WINDOW_S = 2.0
TRACK_COLUMNS = ["mono_s", "boot_s", "north_m", "east_m", "down_m", "vn_m_s", "ve_m_s",
                 "vd_m_s", "custom_mode", "armed"]
TARGET_COLUMNS = ["mono_s", "boot_s", "north_m", "east_m", "down_m"]


class FirmwareObserver:
    """Watches one vehicle over its second link (see the module docstring)."""

    def __init__(self, url: str, sysid: int, firmware: str, log_path: Path | None = None) -> None:
        scheme, _, rest = url.partition(":")
        host, _, port = rest.rpartition(":")
        if scheme not in ("udpin", "udpout"):
            raise ValueError(f"observer url {url!r}: expected udpin:H:P or udpout:H:P")
        self.sysid, self.firmware, self.log_path = sysid, firmware, log_path
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        if scheme == "udpin":
            self.sock.bind((host, int(port)))
            self.peer: tuple[str, int] | None = None
        else:
            self.sock.bind(("127.0.0.1", 0))
            self.peer = (host, int(port))
        self.sock.setblocking(False)
        self._enc = mav.MAVLink(None, srcSystem=OBSERVER_SYSID, srcComponent=OBSERVER_COMPID)
        self._dec = mav.MAVLink(None)
        self._dec.robust_parsing = True
        self.lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True,
                                        name=f"observer-{firmware}-{sysid}")
        # state (under lock)
        self.heartbeat_mono: float | None = None
        self.custom_mode: int | None = None
        self.armed = False
        self.sensors_health = self.sensors_present = 0
        self.gps_fix = 0
        self.origin: tuple[float, float, float] | None = None  # lat, lon deg, alt m AMSL
        self.landed_state: int | None = None
        self.track: list[tuple[float, ...]] = []  # TRACK_COLUMNS
        self.targets: list[tuple[float, ...]] = []  # mono, boot, north, east, down (its target)
        self.statustext: deque[str] = deque(maxlen=50)
        self._acks: dict[int, int] = {}
        self._params: dict[str, float] = {}
        self._param_types: dict[str, int] = {}
        self._streams_seen: set[int] = set()

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> FirmwareObserver:
        """Start the receive/heartbeat thread."""
        self._thread.start()
        return self

    def stop(self) -> None:
        """Stop the thread, close the socket, write the track CSV (``log_path``) and the
    firmware's position targets beside it (``targets.csv``)."""
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(5.0)
        self.sock.close()
        if self.log_path is not None:
            with contextlib.suppress(OSError):
                self.log_path.parent.mkdir(parents=True, exist_ok=True)
                with self.log_path.open("w", newline="") as f:
                    w = csv.writer(f)
                    w.writerow(TRACK_COLUMNS)
                    w.writerows(self.track_rows())
                with self.log_path.with_name("targets.csv").open("w", newline="") as f:
                    w = csv.writer(f)
                    w.writerow(TARGET_COLUMNS)
                    with self.lock:
                        w.writerows(self.targets)

    def _run(self) -> None:
        sel = selectors.DefaultSelector()
        sel.register(self.sock, selectors.EVENT_READ)
        next_hb = next_req = 0.0
        while not self._stop.is_set():
            now = time.monotonic()
            if now >= next_hb:
                next_hb = now + 1.0
                self._send(self._enc.heartbeat_encode(mav.MAV_TYPE_GCS,
                                                      mav.MAV_AUTOPILOT_INVALID, 0, 0,
                                                      mav.MAV_STATE_ACTIVE))
            if now >= next_req and self.heartbeat_mono is not None:
                next_req = now + 2.0
                self._request_streams()
            for _key, _ev in sel.select(0.05):
                for _ in range(256):
                    try:
                        data, addr = self.sock.recvfrom(65536)
                    except (BlockingIOError, InterruptedError):
                        break
                    except OSError:
                        break
                    self._on_datagram(data, addr)
        sel.close()

    # ------------------------------------------------------------------ sending
    def _send(self, msg: Any) -> None:
        if self.peer is None:
            return
        with contextlib.suppress(OSError):
            self.sock.sendto(msg.pack(self._enc), self.peer)

    def _request_streams(self) -> None:
        with self.lock:
            missing = [m for m in STREAMS_HZ if m not in self._streams_seen]
            need_origin = self.origin is None
        for msg_id in missing:
            self._send(self._enc.command_long_encode(
                self.sysid, 1, mav.MAV_CMD_SET_MESSAGE_INTERVAL, 0, float(msg_id),
                1e6 / STREAMS_HZ[msg_id], 0, 0, 0, 0, 0))
        if need_origin:
            self._send(self._enc.command_long_encode(
                self.sysid, 1, mav.MAV_CMD_REQUEST_MESSAGE, 0, 49.0, 0, 0, 0, 0, 0, 0))

    def command(self, command: int, *params: float, timeout_s: float = 5.0) -> int | None:
        """COMMAND_LONG (resent every 0.5 s) → its MAV_RESULT, or None without an ACK."""
        p = [*params, *([0.0] * (7 - len(params)))]
        deadline = time.monotonic() + timeout_s
        with self.lock:
            self._acks.pop(command, None)
        while time.monotonic() < deadline:
            self._send(self._enc.command_long_encode(self.sysid, 1, command, 0, *p))
            t_resend = time.monotonic() + 0.5
            while time.monotonic() < min(t_resend, deadline):
                with self.lock:
                    if command in self._acks:
                        res = self._acks.pop(command)
                        if res != mav.MAV_RESULT_IN_PROGRESS:
                            return res
                time.sleep(0.02)
        return None

    def set_param(self, name: str, value: float, timeout_s: float = 5.0) -> bool:
        """PARAM_SET in the parameter's own type (read first: PX4 sends integers as their bytes
        in the float, ArduPilot as the cast value) until the vehicle echoes the value."""
        deadline = time.monotonic() + timeout_s
        while self._param_type(name) is None and time.monotonic() < deadline:
            self._send(self._enc.param_request_read_encode(self.sysid, 1, name.encode(), -1))
            time.sleep(0.3)
        ptype = self._param_type(name)
        if ptype is None:
            return False
        wire = self._to_wire(value, ptype)
        with self.lock:
            self._params.pop(name, None)
        while time.monotonic() < deadline:
            self._send(self._enc.param_set_encode(self.sysid, 1, name.encode(), wire, ptype))
            t_resend = time.monotonic() + 0.5
            while time.monotonic() < t_resend:
                with self.lock:
                    got = self._params.get(name)
                if got is not None and math.isclose(self._from_wire(got, ptype), value,
                                                    rel_tol=1e-5, abs_tol=1e-6):
                    return True
                time.sleep(0.02)
        return False

    def _param_type(self, name: str) -> int | None:
        with self.lock:
            return self._param_types.get(name)

    def _to_wire(self, value: float, ptype: int) -> float:
        if ptype == mav.MAV_PARAM_TYPE_REAL32:
            return float(value)
        if self.firmware != "px4":
            return float(int(value))
        return float(struct.unpack("<f", struct.pack("<i", int(value)))[0])

    def _from_wire(self, wire: float, ptype: int) -> float:
        if ptype == mav.MAV_PARAM_TYPE_REAL32 or self.firmware != "px4":
            return float(wire)
        return float(struct.unpack("<i", struct.pack("<f", wire))[0])

    def land(self) -> int | None:
        """Switch to the firmware's LAND mode (PX4 AUTO.LAND, ArduCopter LAND) → MAV_RESULT."""
        flag = float(mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)
        main, sub = (4.0, 6.0) if self.firmware == "px4" else (9.0, 0.0)
        return self.command(mav.MAV_CMD_DO_SET_MODE, flag, main, sub)

    # ------------------------------------------------------------------ receiving
    def _on_datagram(self, data: bytes, addr: tuple[str, int]) -> None:
        dec = self._dec
        dec.buf, dec.buf_index, dec.expected_length = bytearray(), 0, mav.HEADER_LEN_V1 + 2
        try:
            msgs = dec.parse_buffer(data) or []
        except Exception:  # broad: a datagram pymavlink cannot parse is ignored
            return
        now = time.monotonic()
        for m in msgs:
            if m.get_type() == "BAD_DATA" or m.get_srcSystem() != self.sysid:
                continue
            if self.peer is None or self.peer != addr:
                self.peer = addr
            with self.lock:
                self._handle(m, now)

    def _handle(self, m: Any, now: float) -> None:
        t = m.get_type()
        msg_id = m.get_msgId()
        if msg_id in STREAMS_HZ:
            self._streams_seen.add(msg_id)
        if t == "HEARTBEAT":
            if m.get_srcComponent() == 1 and m.autopilot != mav.MAV_AUTOPILOT_INVALID:
                self.heartbeat_mono = now
                self.custom_mode = int(m.custom_mode)
                self.armed = bool(m.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED)
        elif t == "LOCAL_POSITION_NED":
            self.track.append((now, m.time_boot_ms / 1e3, m.x, m.y, m.z, m.vx, m.vy, m.vz,
                               float(self.custom_mode or 0), float(self.armed)))
        elif t == "POSITION_TARGET_LOCAL_NED":
            self.targets.append((now, m.time_boot_ms / 1e3, m.x, m.y, m.z))
        elif t == "SYS_STATUS":
            self.sensors_present = int(m.onboard_control_sensors_present)
            self.sensors_health = int(m.onboard_control_sensors_health)
        elif t == "GPS_RAW_INT":
            self.gps_fix = int(m.fix_type)
        elif t == "GPS_GLOBAL_ORIGIN":
            self.origin = (m.latitude * 1e-7, m.longitude * 1e-7, m.altitude * 1e-3)
        elif t == "EXTENDED_SYS_STATE":
            self.landed_state = int(m.landed_state)
        elif t == "COMMAND_ACK":
            self._acks[int(m.command)] = int(m.result)
        elif t == "PARAM_VALUE":
            name = m.param_id if isinstance(m.param_id, str) else m.param_id.decode()
            self._params[name.rstrip("\x00")] = float(m.param_value)
            self._param_types[name.rstrip("\x00")] = int(m.param_type)
        elif t == "STATUSTEXT":
            text = m.text if isinstance(m.text, str) else bytes(m.text).decode("utf-8", "replace")
            self.statustext.append(text.rstrip("\x00"))

    # ------------------------------------------------------------------ readings
    def why_not_ready(self) -> str:
        """What is missing before the vehicle can arm ("" when ready)."""
        now = time.monotonic()
        with self.lock:
            if self.heartbeat_mono is None or now - self.heartbeat_mono > HEARTBEAT_LOST_S:
                return "no heartbeat"
            if self.gps_fix < 3:
                return f"GPS fix type {self.gps_fix}"
            if self.origin is None:
                return "no EKF origin (GPS_GLOBAL_ORIGIN)"
            if not self.track or now - self.track[-1][0] > 1.0:
                return "no LOCAL_POSITION_NED"
            if not self.sensors_health & PREARM_BIT:
                last = self.statustext[-1] if self.statustext else ""
                return f"pre-arm checks failing (last STATUSTEXT: {last!r})"
        return ""

    def ready(self) -> bool:
        """Heartbeat, 3-D fix, EKF origin, local position and pre-arm checks passed."""
        return not self.why_not_ready()

    def track_rows(self) -> list[tuple[float, ...]]:
        """A copy of the recorded LOCAL_POSITION_NED rows (TRACK_COLUMNS)."""
        with self.lock:
            return list(self.track)

    def track_array(self, since_mono_s: float = -math.inf) -> np.ndarray:
        """Rows received at or after ``since_mono_s`` as an (M, 10) array (TRACK_COLUMNS)."""
        rows = [r for r in self.track_rows() if r[0] >= since_mono_s]
        return np.array(rows, dtype=float).reshape(-1, len(TRACK_COLUMNS))

    def to_monotonic(self, boot_s: np.ndarray) -> np.ndarray:
        """Vehicle timestamps (s since its boot) → our ``time.monotonic()`` (s).

        The offset (reception − vehicle time) is taken at its minimum (least latency) in each
        2-s window of vehicle time and interpolated between windows, so a vehicle clock that
        runs slower than ours stays mapped continuously."""
        a = self.track_array()
        if len(a) == 0:
            raise ValueError("no LOCAL_POSITION_NED received yet")
        boot, off = a[:, 1], a[:, 0] - a[:, 1]
        bins = np.floor(boot / WINDOW_S)
        knots_t, knots_off = [], []
        for b in np.unique(bins):
            sel = np.flatnonzero(bins == b)
            k = sel[np.argmin(off[sel])]
            knots_t.append(boot[k])
            knots_off.append(off[k])
        return np.asarray(boot_s, dtype=float) + np.interp(boot_s, knots_t, knots_off)

    def position(self) -> tuple[float, float, float] | None:
        """The latest local NED position (m), or None."""
        with self.lock:
            return tuple(self.track[-1][2:5]) if self.track else None  # type: ignore[return-value]
