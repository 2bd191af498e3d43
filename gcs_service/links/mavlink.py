"""pymavlink link: one UDP endpoint per vehicle, MAVLink 2, driven by the asyncio loop.

URLs (pymavlink syntax): ``udpout:HOST:PORT`` (we send first, the vehicle answers to our source
port; PX4 SITL's 14540+i convention) or ``udpin:HOST:PORT`` / ``udp:HOST:PORT`` (we listen and
answer whoever talks with the target system id). In ``udpin`` mode a pymavlink ``mavudp`` would
send every write to every peer it has heard; this link instead remembers the address that the
target system id spoke from and writes only there, so one link is one vehicle.

pymavlink's encoder/decoder (``mavlink.MAVLink``) is used without its blocking socket wrapper:
datagrams arrive through `asyncio.DatagramProtocol`, each is parsed on its own (a truncated or
hostile frame cannot poison the next one), and any decoder exception is counted, not raised.

Telemetry is asked for, not assumed (`streams.StreamKeeper`: SET_MESSAGE_INTERVAL per message,
REQUEST_DATA_STREAM as the fallback, REQUEST_MESSAGE for the EKF origin; again after a reboot or
a link loss). With a signing secret, incoming frames that are unsigned or wrongly signed are
dropped before anything reads them (no heartbeat, position or ACK from them) and counted in
``stats["unsigned_dropped"]`` / ``stats["bad_signature_dropped"]``.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import os
import time
from typing import Any

os.environ["MAVLINK20"] = "1"  # must precede the first mavutil import
os.environ.setdefault("MAVLINK_DIALECT", "common")
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as _apm

from gcs_service.links.base import (
    HEARTBEAT_PERIOD_S,
    KEEP_SETPOINT_HZ,
    LOST_AFTER_S,
    Clock,
    CommandRefusedError,
    LinkError,
    ParamError,
    Telemetry,
)
from gcs_service.links.flavours import Flavour, flavour_for
from gcs_service.links.streams import StreamKeeper, wait_ready
from gcs_service.setpoints import Setpoint
from mavlink_edge.signing import setup_signing, signing_key
from planning_core.geodesy import Geodetic

mav = mavutil.mavlink
# ArduPilot's EKF_STATUS_REPORT (193) is in the ardupilotmega dialect only: decode it too (with
# its CRC and, with a key, its signature checked like any other message)
mav.mavlink_map.setdefault(_apm.MAVLINK_MSG_ID_EKF_STATUS_REPORT,
                           _apm.MAVLink_ekf_status_report_message)
log = logging.getLogger("gcs_service.links.mavlink")

MAX_DATAGRAM = 4096
def parse_udp_url(url: str) -> tuple[str, str, int]:
    """``udpout:H:P`` / ``udpin:H:P`` / ``udp:H:P`` → (mode "out"|"in", host, port)."""
    scheme, _, rest = url.partition(":")
    host, _, port = rest.rpartition(":")
    modes = {"udpout": "out", "udpin": "in", "udp": "in"}
    if scheme not in modes or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ValueError(f"link url {url!r}: expected udpout:HOST:PORT or udpin:HOST:PORT")
    return modes[scheme], host, int(port)


class _Proto(asyncio.DatagramProtocol):
    def __init__(self, link: MavlinkLink) -> None:
        self.link = link

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        self.link._on_datagram(data, addr)

    def error_received(self, exc: Exception) -> None:  # ICMP port unreachable etc.
        self.link.stats["socket_errors"] += 1


class MavlinkLink:
    """A `VehicleLink` over pymavlink (see the module docstring).

    Args:
        vehicle_id: the mission's vehicle id (for messages and the registry).
        url: ``udpout:HOST:PORT`` or ``udpin:HOST:PORT``.
        system_id: the vehicle's MAVLink system id (its autopilot is component 1).
        autopilot: "px4" or "ardupilot", or a `Flavour` (modes, hold, take-off, frames).
        clock: the shared scaled clock.
        gcs_system_id: our system id (255 by default), component 190 (MAV_COMP_ID_MISSIONPLANNER).
        signing_secret: optional MAVLink 2 signing secret (`signing_key`); outgoing frames are
            signed; incoming frames must be signed with it (unsigned ones are accepted only
            with ``accept_unsigned``, for a migration; wrongly signed ones never).
    """

    def __init__(self, vehicle_id: str, url: str, system_id: int = 1,
                 autopilot: str | Flavour = "px4", clock: Clock | None = None, *,
                 gcs_system_id: int = 255, signing_secret: str | None = None,
                 accept_unsigned: bool = False, command_timeout_s: float = 0.5,
                 command_attempts: int = 6) -> None:
        self.flavour = flavour_for(autopilot)
        self.vehicle_id, self.url, self.system_id = vehicle_id, url, system_id
        self.autopilot = self.flavour.name
        self.mode_, self.host, self.port = parse_udp_url(url)
        self.clock = clock or Clock()
        self.telemetry = Telemetry()
        self.command_timeout_s, self.command_attempts = command_timeout_s, command_attempts
        self._enc = mav.MAVLink(None, srcSystem=gcs_system_id, srcComponent=190)
        self._dec = mav.MAVLink(None)
        self._dec.robust_parsing = True
        self.signing = bool(signing_secret)
        if signing_secret:
            setup_signing(self._enc, self._dec, signing_key(signing_secret), system_id & 0xFF,
                          accept_unsigned)
        self._transport: asyncio.DatagramTransport | None = None
        self._peer: tuple[str, int] | None = (self.host, self.port) if self.mode_ == "out" \
            else None
        self._acks: dict[int, asyncio.Future[int]] = {}
        #: parameter name → futures waiting for its next PARAM_VALUE (wire value, type)
        self._param_waiters: dict[str, list[asyncio.Future[tuple[float, int]]]] = {}
        self._hb_task: asyncio.Task | None = None
        self._keeper_task: asyncio.Task | None = None
        self._kept_task: asyncio.Task | None = None  # `keep_setpoint`'s re-sender
        self._t0 = self.clock.now()
        self.global_frame_origin: Geodetic | None = None  # `use_global_setpoints`
        self.stats = {"datagrams": 0, "frames": 0, "bad_frames": 0, "parse_errors": 0,
                      "socket_errors": 0, "sent": 0, "foreign": 0, "unsigned_dropped": 0,
                      "bad_signature_dropped": 0}
        self.keeper = StreamKeeper(vehicle_id, self.flavour.streams, self.clock.now,
                                   self._keeper_command, self._request_data_stream,
                                   on_reboot=self.telemetry.forget_vehicle_state)

    # ------------------------------------------------------------------ lifecycle
    async def open(self) -> None:
        """Bind/connect the UDP socket and start the 1 Hz GCS heartbeat."""
        if self._transport is not None:
            return
        loop = asyncio.get_running_loop()
        try:
            if self.mode_ == "out":
                self._transport, _ = await loop.create_datagram_endpoint(
                    lambda: _Proto(self), remote_addr=(self.host, self.port))
            else:
                self._transport, _ = await loop.create_datagram_endpoint(
                    lambda: _Proto(self), local_addr=(self.host, self.port))
        except OSError as exc:
            raise LinkError(f"{self.vehicle_id}: cannot open {self.url}: {exc}") from exc
        self._hb_task = asyncio.create_task(self._heartbeat_loop(), name=f"hb-{self.vehicle_id}")
        self._keeper_task = asyncio.create_task(self.keeper.run(),
                                                name=f"streams-{self.vehicle_id}")

    async def connect(self, timeout_s: float) -> None:
        """`open`, then wait for a heartbeat, LOCAL_POSITION_NED and GPS_GLOBAL_ORIGIN;
        `LinkError` naming each one that did not come within ``timeout_s`` (clock s)."""
        await self.open()
        await wait_ready(self, self.keeper, timeout_s, self.url)

    async def close(self) -> None:
        """Stop the heartbeat, the stream keeper and a kept setpoint, close the socket;
        idempotent."""
        self._stop_keeping()
        for task in (self._hb_task, self._keeper_task):
            if task is not None:
                task.cancel()
                with contextlib.suppress(asyncio.CancelledError, Exception):
                    await task
        self._hb_task = self._keeper_task = None
        if self._transport is not None:
            self._transport.close()
            self._transport = None
        for fut in self._acks.values():
            if not fut.done():
                fut.cancel()

    def connected(self) -> bool:
        """True while an autopilot heartbeat was heard within the last 3 s (clock)."""
        age = self.telemetry.heartbeat_age_s(self.clock.now())
        return age is not None and age <= LOST_AFTER_S

    def missing_streams(self) -> list[str]:
        """Requested messages not (or no longer) arriving, with how they were asked for."""
        return self.keeper.missing()

    def link_report(self) -> dict:
        """Frame counters, signature drops (None without signing) and the stream keeper's."""
        st = self.stats
        return {"frames": st["frames"], "bad_frames": st["bad_frames"],
                "signing": {"unsigned_dropped": st["unsigned_dropped"],
                            "bad_signature_dropped": st["bad_signature_dropped"]}
                if self.signing else None,
                "streams": self.keeper.report()}

    async def _heartbeat_loop(self) -> None:
        t_next = self.clock.now()
        while True:
            self._send(self._enc.heartbeat_encode(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID,
                                                  0, 0, mav.MAV_STATE_ACTIVE))
            t_next += HEARTBEAT_PERIOD_S
            await self.clock.sleep_until(t_next)

    # ------------------------------------------------------------------ sending
    def _send(self, msg: Any) -> None:
        if self._transport is None or self._peer is None:
            return
        try:
            buf = msg.pack(self._enc)
            if self.mode_ == "out":
                self._transport.sendto(buf)
            else:
                self._transport.sendto(buf, self._peer)
            self.stats["sent"] += 1
        except OSError:
            self.stats["socket_errors"] += 1

    def _boot_ms(self) -> int:
        return int((self.clock.now() - self._t0) * 1000) & 0xFFFFFFFF

    def use_global_setpoints(self, mission_origin: Geodetic | None) -> None:
        """Send setpoints as GLOBAL_INT (lat/lon from ``mission_origin`` with the flavour's
        projection, AMSL altitude); None: LOCAL_NED."""
        self.global_frame_origin = mission_origin

    async def send_setpoint(self, sp: Setpoint) -> None:
        """SET_POSITION_TARGET_LOCAL_NED (MAV_FRAME_LOCAL_NED), or GLOBAL_INT after
        `use_global_setpoints` (MAV_FRAME_GLOBAL_INT, AMSL)."""
        self.send_setpoint_nowait(sp)

    def send_setpoint_nowait(self, sp: Setpoint) -> None:
        """`send_setpoint` without the coroutine (the streaming loop's fast path); ends a kept
        setpoint."""
        self._stop_keeping()
        self._send_setpoint(sp)

    def keep_setpoint(self, sp: Setpoint) -> None:
        """Re-send ``sp`` at `KEEP_SETPOINT_HZ` until the next setpoint, mode change or close."""
        self._stop_keeping()
        self._kept_task = asyncio.ensure_future(self._keep(sp))

    async def _keep(self, sp: Setpoint) -> None:
        t_next = self.clock.now()
        while True:
            self._send_setpoint(sp)
            t_next += 1.0 / KEEP_SETPOINT_HZ
            await self.clock.sleep_until(t_next)

    def _stop_keeping(self) -> None:
        if self._kept_task is not None:
            self._kept_task.cancel()
            self._kept_task = None

    def _send_setpoint(self, sp: Setpoint) -> None:
        yaw = 0.0 if math.isnan(sp.yaw_rad) else sp.yaw_rad
        (vn, ve, vd), (an, ae, ad) = sp.vel_ned_m_s, sp.acc_ned_m_s2
        if self.global_frame_origin is not None:
            lat, lon, alt = self.flavour.global_int(sp, self.global_frame_origin)
            msg = self._enc.set_position_target_global_int_encode(
                self._boot_ms(), self.system_id, 1, mav.MAV_FRAME_GLOBAL_INT, sp.type_mask,
                lat, lon, alt, vn, ve, vd, an, ae, ad, yaw, 0.0)
        else:
            x, y, z = sp.pos_ned_m
            msg = self._enc.set_position_target_local_ned_encode(
                self._boot_ms(), self.system_id, 1, mav.MAV_FRAME_LOCAL_NED, sp.type_mask,
                x, y, z, vn, ve, vd, an, ae, ad, yaw, 0.0)
        self._send(msg)

    async def command(self, command: int, *params: float, name: str = "",
                      attempts: int | None = None) -> int:
        """COMMAND_LONG, resent (confirmation 0, 1, …) until a final COMMAND_ACK.

        Returns MAV_RESULT_ACCEPTED; raises `CommandRefusedError` on another result or no ACK.
        """
        p = [*params, *([0.0] * (7 - len(params)))]
        label = name or str(command)
        loop = asyncio.get_running_loop()
        for confirmation in range(attempts or self.command_attempts):
            fut: asyncio.Future[int] = loop.create_future()
            self._acks[command] = fut
            self._send(self._enc.command_long_encode(self.system_id, 1, command,
                                                     confirmation & 0xFF, *p))
            try:
                result = await asyncio.wait_for(
                    fut, self.clock.to_wall(self.command_timeout_s * (1 + confirmation / 2)))
            except TimeoutError:
                continue
            finally:
                self._acks.pop(command, None)
            if result == mav.MAV_RESULT_IN_PROGRESS:
                continue
            if result != mav.MAV_RESULT_ACCEPTED:
                raise CommandRefusedError(self.vehicle_id, label, result,
                                     self.telemetry.statustext[-1]
                                     if self.telemetry.statustext else "")
            return result
        raise CommandRefusedError(self.vehicle_id, label, None)

    async def _keeper_command(self, command: int, params: tuple[float, ...]) -> int | None:
        try:
            return await self.command(command, *params, name=f"command {command}", attempts=3)
        except CommandRefusedError as exc:
            return exc.result

    def _request_data_stream(self, stream_id: int, rate_hz: float) -> None:
        self._send(self._enc.request_data_stream_encode(self.system_id, 1, stream_id,
                                                        max(1, round(rate_hz)), 1))

    async def request_message(self, msg_id: int) -> None:
        """MAV_CMD_REQUEST_MESSAGE (e.g. 49 GPS_GLOBAL_ORIGIN, 242 HOME_POSITION)."""
        await self.command(mav.MAV_CMD_REQUEST_MESSAGE, float(msg_id), name=f"request {msg_id}")

    async def _param_value(self, name: str, send: Any, timeout_s: float,
                           accept: Any = None) -> tuple[float, int]:
        """Send ``send`` (a message), resent every ``command_timeout_s``, until a PARAM_VALUE
        for ``name`` satisfies ``accept(value, type)`` (any, without it) or ``timeout_s``
        passes (clock s); ParamError then, saying whether any PARAM_VALUE came."""
        loop = asyncio.get_running_loop()
        deadline = self.clock.now() + timeout_s
        heard: tuple[float, int] | None = None
        while self.clock.now() < deadline:
            self._send(send)
            resend = min(deadline, self.clock.now() + self.command_timeout_s)
            while self.clock.now() < resend:
                fut: asyncio.Future[tuple[float, int]] = loop.create_future()
                self._param_waiters.setdefault(name, []).append(fut)
                try:
                    heard = await asyncio.wait_for(
                        fut, self.clock.to_wall(max(0.0, resend - self.clock.now())))
                except TimeoutError:
                    break
                finally:
                    waiting = self._param_waiters.get(name, [])
                    if fut in waiting:
                        waiting.remove(fut)
                if accept is None or accept(*heard):
                    return heard
        if heard is None:
            raise ParamError(self.vehicle_id, name, f"no PARAM_VALUE within {timeout_s:g} s "
                             "(unknown to the firmware?)")
        value = self.flavour.param_from_wire(*heard)
        raise ParamError(self.vehicle_id, name, f"the vehicle kept {value:g}")

    async def get_param(self, name: str, timeout_s: float = 3.0) -> float:
        """PARAM_REQUEST_READ by name until PARAM_VALUE answers; its value (integers decoded
        as the flavour encodes them)."""
        return self.flavour.param_from_wire(*await self._read_param(name, timeout_s))

    async def _read_param(self, name: str, timeout_s: float) -> tuple[float, int]:
        if not 0 < len(name) <= 16:
            raise ValueError(f"{self.vehicle_id}: parameter name {name!r}: 1 to 16 characters")
        msg = self._enc.param_request_read_encode(self.system_id, 1, name.encode(), -1)
        return await self._param_value(name, msg, timeout_s)

    async def set_param(self, name: str, value: float, timeout_s: float = 3.0) -> None:
        """PARAM_SET in the parameter's own type (read first), resent until the PARAM_VALUE
        echo carries ``value``; ParamError naming the parameter otherwise."""
        _, ptype = await self._read_param(name, timeout_s)
        try:
            wire = self.flavour.param_to_wire(value, ptype)
        except ValueError as exc:
            raise ParamError(self.vehicle_id, name, str(exc)) from None

        def taken(w: float, t: int) -> bool:
            return math.isclose(self.flavour.param_from_wire(w, t), value, rel_tol=1e-6,
                                abs_tol=1e-6)

        msg = self._enc.param_set_encode(self.system_id, 1, name.encode(), wire, ptype)
        await self._param_value(name, msg, timeout_s, taken)

    async def arm(self) -> None:
        """MAV_CMD_COMPONENT_ARM_DISARM(1)."""
        await self.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1.0, name="arm")

    async def takeoff(self, alt_amsl_m: float, alt_rel_home_m: float) -> None:
        """MAV_CMD_NAV_TAKEOFF; param 7 as the flavour takes it (PX4 AMSL, ArduPilot above
        home)."""
        alt = self.flavour.takeoff_param7(alt_amsl_m, alt_rel_home_m)
        await self.command(mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, alt,
                           name="takeoff")

    async def set_mode(self, mode: str) -> None:
        """DO_SET_MODE with the flavour's encoding of the mode key (`Flavour.modes`); ends a
        kept setpoint."""
        try:
            params = self.flavour.mode_params(mode)
        except ValueError as exc:
            raise ValueError(f"{self.vehicle_id}: {exc}") from None
        self._stop_keeping()
        await self.command(mav.MAV_CMD_DO_SET_MODE, *params, name=f"set mode {mode}")

    async def hold(self, sp: Setpoint | None) -> str | None:
        """Hold without a pilot, the flavour's way (`Flavour.hold`); the mode it holds in."""
        return await self.flavour.hold(self, sp)

    async def land(self) -> None:
        """Land where it is (`Flavour.land`)."""
        await self.flavour.land(self)

    async def return_home(self) -> None:
        """The firmware's return to launch (`Flavour.return_home`, RTL)."""
        await self.flavour.return_home(self)

    def send_raw(self, data: bytes) -> None:
        """Write raw bytes to the vehicle (tests of hostile input)."""
        if self._transport is not None and self._peer is not None:
            if self.mode_ == "out":
                self._transport.sendto(data)
            else:
                self._transport.sendto(data, self._peer)

    # ------------------------------------------------------------------ receiving
    def _on_datagram(self, data: bytes, addr: tuple[str, int]) -> None:
        self.stats["datagrams"] += 1
        dec = self._dec
        dec.buf, dec.buf_index, dec.expected_length = bytearray(), 0, mav.HEADER_LEN_V1 + 2
        try:
            msgs = dec.parse_buffer(data[:MAX_DATAGRAM]) or []
        except Exception:  # pymavlink raises on some malformed input; never let it escape
            self.stats["parse_errors"] += 1
            return
        for m in msgs:
            mtype = m.get_type()
            if mtype == "BAD_DATA" or mtype.startswith("UNKNOWN"):
                self.stats["bad_frames"] += 1
                if "signature" in str(getattr(m, "reason", "")):
                    raw = bytes(getattr(m, "data", b"") or b"")
                    signed = len(raw) > 2 and raw[0] == 0xFD and raw[2] & 0x01
                    self.stats["bad_signature_dropped" if signed else "unsigned_dropped"] += 1
                continue
            if m.get_srcSystem() != self.system_id:
                self.stats["foreign"] += 1
                continue
            self.stats["frames"] += 1
            if m.get_srcComponent() == 1:
                self.telemetry.note_seq(m.get_seq())
            if self.mode_ == "in":
                self._peer = addr
            try:
                self._handle(m, mtype)
            except Exception:  # broad: a hostile or odd frame is counted, never fatal
                self.stats["parse_errors"] += 1
                log.debug("%s: bad %s", self.vehicle_id, mtype, exc_info=True)

    def _handle(self, m: Any, mtype: str) -> None:
        t, k = self.telemetry, self.keeper
        now = self.clock.now()
        if mtype == "HEARTBEAT":
            if m.get_srcComponent() != 1 or m.autopilot == mav.MAV_AUTOPILOT_INVALID:
                return
            t.heartbeat_s, t.heartbeat_wall = now, time.monotonic()
            t.custom_mode = int(m.custom_mode)
            t.mode = self.flavour.mode_name(t.custom_mode)
            t.armed = bool(m.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED)
            k.heartbeat()
            return
        boot_ms = getattr(m, "time_boot_ms", None)
        k.seen(mtype, None if boot_ms is None else int(boot_ms))
        if mtype == "LOCAL_POSITION_NED":
            vals = (m.x, m.y, m.z, m.vx, m.vy, m.vz)
            if all(math.isfinite(v) and abs(v) < 1e6 for v in vals):
                t.position_ned_m = (m.x, m.y, m.z)
                t.velocity_ned_m_s = (m.vx, m.vy, m.vz)
                t.note_position(m.time_boot_ms / 1000.0, now)
        elif mtype == "GLOBAL_POSITION_INT":
            t.global_position = Geodetic(m.lat * 1e-7, m.lon * 1e-7, m.alt * 1e-3)
            t.relative_alt_m = m.relative_alt * 1e-3
            t.heading_deg = None if m.hdg == 65535 else m.hdg / 100.0
        elif mtype in ("EKF_STATUS_REPORT", "ESTIMATOR_STATUS"):
            t.ekf_flags = int(m.flags)
        elif mtype == "GPS_GLOBAL_ORIGIN":
            t.origin = Geodetic(m.latitude * 1e-7, m.longitude * 1e-7, m.altitude * 1e-3)
        elif mtype == "HOME_POSITION":
            t.home = Geodetic(m.latitude * 1e-7, m.longitude * 1e-7, m.altitude * 1e-3)
        elif mtype == "EXTENDED_SYS_STATE":
            t.landed_state = int(m.landed_state)
        elif mtype == "SYS_STATUS":
            t.battery_remaining_pct = int(m.battery_remaining)
            t.sensors_health = int(m.onboard_control_sensors_health)
            t.sensors_present = int(m.onboard_control_sensors_present)
            t.battery_voltage_v = None if m.voltage_battery == 65535 else m.voltage_battery / 1e3
        elif mtype == "GPS_RAW_INT":
            t.gps_fix_type, t.satellites = int(m.fix_type), int(m.satellites_visible)
        elif mtype == "COMMAND_ACK":
            fut = self._acks.get(int(m.command))
            if fut is not None and not fut.done():
                fut.set_result(int(m.result))
        elif mtype == "STATUSTEXT":
            text = m.text if isinstance(m.text, str) else bytes(m.text).decode("utf-8", "replace")
            t.statustext.append(text.rstrip("\x00"))
            t.statustext_log.append((time.time(), int(m.severity), text.rstrip("\x00")))
        elif mtype == "PARAM_VALUE":
            pid = m.param_id if isinstance(m.param_id, str) else bytes(m.param_id).decode(
                "ascii", "replace")
            for waiter in self._param_waiters.pop(pid.rstrip("\x00"), []):
                if not waiter.done():
                    waiter.set_result((float(m.param_value), int(m.param_type)))
