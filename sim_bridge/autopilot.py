"""MAVLink 2 autopilot emulator: one instance per simulated vehicle (component 1).

Common to both flavours (``flavours.Px4Autopilot``, ``flavours.ArduPilotAutopilot``): parsing of
incoming datagrams (each datagram parsed on its own, bad CRC / garbage / truncated frames dropped
and counted), arming with the usual checks and auto-disarm, COMMAND_LONG / COMMAND_INT with a
COMMAND_ACK for every command addressed to us (unknown ones get MAV_RESULT_UNSUPPORTED),
SET_MESSAGE_INTERVAL (511), REQUEST_MESSAGE (512), REQUEST_AUTOPILOT_CAPABILITIES (520),
REQUEST_DATA_STREAM (66, for flavours with stream groups), SET_MODE, TIMESYNC, the parameter
protocol (PARAM_REQUEST_READ by name or index, PARAM_REQUEST_LIST, PARAM_SET answered by the
PARAM_VALUE echo, as both firmwares do; an unknown name gets no answer), setpoints
(SET_POSITION_TARGET_LOCAL_NED / _GLOBAL_INT with type_mask) and telemetry streams at rates in
simulated time. The flavour subclass owns the modes, its default stream rates (what the firmware
sends unasked), the messages it announces once when its EKF origin is set, and its flat-earth
projection (``ned_from_geodetic`` / ``geodetic_from_ned``).

Frames: the local NED origin is the vehicle's power-up point (its EKF origin, reported in
GPS_GLOBAL_ORIGIN); home (HOME_POSITION) is set there too and moved to the current position at
each arming, as PX4 and ArduPilot do. All times are simulated seconds (``now_s``).

The seams: this module parses, dispatches and handles the commands; ``params`` holds the
parameter protocol, ``setpoints`` the position targets, ``telemetry`` the message builders,
``flavours`` the modes of each firmware and ``dynamics`` the vehicles' motion.
"""

from __future__ import annotations

import logging
import math
import os
from collections.abc import Callable
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mav

from mavlink_edge.signing import setup_signing, signing_key  # noqa: F401 (signing_key re-exported)
from planning_core.geodesy import Geodetic, geodetic_from_ned, ned_from_geodetic

from .dynamics import FleetDynamics
from .options import AutopilotOptions
from .params import PARAM_DEFAULTS, PARAM_REAL32, ParamsMixin
from .setpoints import Setpoint, SetpointMixin
from .telemetry import TelemetryMixin

log = logging.getLogger("sim_bridge")

EKF_STATUS_REPORT_ID = 193  # ardupilotmega dialect (ArduPilot only)
FORCE_MAGIC = 21196
MAX_PARSE_BYTES = 8192  # a UDP datagram beyond this is treated as hostile and cut


@dataclass(frozen=True)
class AutopilotSnapshot:
    """Snapshot of one simulated vehicle (local NED about its origin; SI units)."""

    sysid: int
    autopilot: str
    mode: str
    custom_mode: int
    armed: bool
    landed_state: int
    position_ned_m: tuple[float, float, float]
    velocity_ned_m_s: tuple[float, float, float]
    attitude_rad: tuple[float, float, float]  # roll, pitch, yaw
    target_pos_ned_m: tuple[float, float, float]
    position: Geodetic
    origin: Geodetic
    home: Geodetic
    setpoints_received: int
    sim_time_s: float

    @property
    def in_air(self) -> bool:
        return self.landed_state != mav.MAV_LANDED_STATE_ON_GROUND


class Autopilot(TelemetryMixin, SetpointMixin, ParamsMixin):
    """Behaviour common to the flavours. Subclasses set ``autopilot_type``, ``flavour`` and
    implement the mode methods. ``send`` gets each encoded frame; ``has_peer`` says whether
    anyone listens (frames are not encoded otherwise)."""

    flavour = "base"
    autopilot_type = mav.MAV_AUTOPILOT_GENERIC
    deny_result = mav.MAV_RESULT_DENIED
    #: messages sent once, when the EKF origin is set (then only at their rate or on request)
    announce_on_origin: ClassVar[tuple[int, ...]] = ()
    #: REQUEST_DATA_STREAM group → its messages (empty: the firmware ignores the request)
    data_streams: ClassVar[dict[int, tuple[int, ...]]] = {}
    #: this firmware's local ↔ geodetic projection (planning_core.geodesy)
    ned_from_geodetic = staticmethod(ned_from_geodetic)
    geodetic_from_ned = staticmethod(geodetic_from_ned)
    #: msgid → default interval (simulated s); None = only on request.
    default_intervals: ClassVar[dict[int, float | None]] = {
        mav.MAVLINK_MSG_ID_HEARTBEAT: 1.0, mav.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
        mav.MAVLINK_MSG_ID_GPS_RAW_INT: 0.5, mav.MAVLINK_MSG_ID_ATTITUDE: 0.05,
        mav.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 0.1,
        mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 1 / 30,
        mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 0.1, mav.MAVLINK_MSG_ID_HOME_POSITION: 2.0,
        mav.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN: 5.0, mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 0.5,
        mav.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED: 0.2,
        mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION: None,
    }

    def __init__(self, index: int, sysid: int, dyn: FleetDynamics, origin: Geodetic,
                 send: Callable[[bytes], None], has_peer: Callable[[], bool],
                 options: AutopilotOptions | None = None, now_s: float = 0.0) -> None:
        self.i, self.sysid, self.dyn = index, sysid, dyn
        self.opt = options or AutopilotOptions()
        self.origin = origin
        self.home = origin
        self._send, self._has_peer = send, has_peer
        self._enc = mav.MAVLink(None, srcSystem=sysid, srcComponent=1)
        self._dec = mav.MAVLink(None, srcSystem=sysid, srcComponent=1)
        self._dec.robust_parsing = True
        if self.opt.signing_key is not None:
            if len(self.opt.signing_key) != 32:
                raise ValueError("signing_key: MAVLink 2 signing needs a 32-byte key")
            setup_signing(self._enc, self._dec, self.opt.signing_key, sysid & 0xFF,
                          self.opt.accept_unsigned)
        self.boot_s = now_s
        self.now_s = now_s
        self.custom_mode = 0
        self.armed_at_s = 0.0
        self.flown = False
        self.last_airborne_s = 0.0
        self.setpoint: Setpoint | None = None
        self.setpoints_received = 0
        self.stream_start_s = -math.inf
        self.stats = {"frames": 0, "bad_frames": 0, "cut_datagrams": 0, "handler_errors": 0,
                      "ignored_setpoints": 0, "local_setpoints": 0, "global_setpoints": 0,
                      "rejected_signature": 0}
        self.intervals = dict(self.default_intervals)
        self.params: dict[str, tuple[float, int]] = dict(PARAM_DEFAULTS.get(self.flavour, {}))
        if "MIS_TAKEOFF_ALT" in self.params:  # PX4's take-off height is the options'
            self.params["MIS_TAKEOFF_ALT"] = (self.opt.takeoff_alt_m, PARAM_REAL32)
        self._announced = False
        self._next_due = {m: now_s for m in self.intervals}
        self._emitters: dict[int, Callable[[], mav.MAVLink_message | None]] = {
            mav.MAVLINK_MSG_ID_HEARTBEAT: self._heartbeat,
            mav.MAVLINK_MSG_ID_SYS_STATUS: self._sys_status,
            mav.MAVLINK_MSG_ID_GPS_RAW_INT: self._gps_raw,
            mav.MAVLINK_MSG_ID_ATTITUDE: self._attitude,
            mav.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: self._attitude_q,
            mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED: self._local_position,
            mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: self._global_position,
            mav.MAVLINK_MSG_ID_HOME_POSITION: self._home_position,
            mav.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN: self._gps_origin,
            mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: self._ext_sys_state,
            mav.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED: self._position_target,
            mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION: self._autopilot_version,
            mav.MAVLINK_MSG_ID_ESTIMATOR_STATUS: self._estimator_status,
            EKF_STATUS_REPORT_ID: self._ekf_status_report,
        }
        # only the messages this firmware knows (its estimator's: ESTIMATOR_STATUS or
        # EKF_STATUS_REPORT); the others are unsupported, as on the real firmware
        self._emitters = {k: fn for k, fn in self._emitters.items()
                          if k in self.default_intervals}
        self._commands: dict[int, Callable[[tuple[float, ...]], int]] = {
            mav.MAV_CMD_COMPONENT_ARM_DISARM: self._cmd_arm,
            mav.MAV_CMD_DO_SET_MODE: self._cmd_set_mode,
            mav.MAV_CMD_NAV_TAKEOFF: lambda p: self.takeoff(p[6]),
            mav.MAV_CMD_NAV_LAND: lambda p: self.land(),
            mav.MAV_CMD_SET_MESSAGE_INTERVAL: self._cmd_interval,
            mav.MAV_CMD_REQUEST_MESSAGE: self._cmd_request_message,
            mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: lambda p: self._cmd_request_message(
                (float(mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION),)),
        }
        dyn.hold_here(index)

    # ------------------------------------------------------------------ flavour hooks
    def mode_name(self) -> str:
        return str(self.custom_mode)

    def request_mode(self, base_mode: int, main: int, sub: int) -> int:
        return mav.MAV_RESULT_UNSUPPORTED

    def takeoff(self, alt_param: float) -> int:
        return mav.MAV_RESULT_UNSUPPORTED

    def land(self) -> int:
        return mav.MAV_RESULT_UNSUPPORTED

    def update_mode(self) -> None:
        """Per-tick mode logic (takeoff completion, failsafes)."""

    def mode_flags(self) -> int:
        return mav.MAV_MODE_FLAG_STABILIZE_ENABLED

    def landing(self) -> bool:
        return False

    def taking_off(self) -> bool:
        return False

    # ------------------------------------------------------------------ properties
    @property
    def armed(self) -> bool:
        return bool(self.dyn.armed[self.i])

    @property
    def ekf_ready(self) -> bool:
        return self.now_s - self.boot_s >= self.opt.ekf_init_s

    @property
    def landed(self) -> bool:
        return bool(self.dyn.landed[self.i])

    def landed_state(self) -> int:
        if self.landed:
            return mav.MAV_LANDED_STATE_ON_GROUND
        if self.taking_off():
            return mav.MAV_LANDED_STATE_TAKEOFF
        if self.landing():
            return mav.MAV_LANDED_STATE_LANDING
        return mav.MAV_LANDED_STATE_IN_AIR

    def position_geodetic(self) -> Geodetic:
        n, e, d = (float(x) for x in self.dyn.pos_ned_m[self.i])
        lat, lon = self.geodetic_from_ned(n, e, self.origin.lat_deg, self.origin.lon_deg)
        return Geodetic(lat, lon, self.origin.alt_m - d)

    def snapshot(self) -> AutopilotSnapshot:
        d = self.dyn
        return AutopilotSnapshot(
            sysid=self.sysid, autopilot=self.flavour, mode=self.mode_name(),
            custom_mode=self.custom_mode, armed=self.armed, landed_state=self.landed_state(),
            position_ned_m=_vec3(d.pos_ned_m[self.i]),
            velocity_ned_m_s=_vec3(d.vel_ned_m_s[self.i]),
            attitude_rad=(float(d.roll_rad[self.i]), float(d.pitch_rad[self.i]),
                          float(d.yaw_rad[self.i])),
            target_pos_ned_m=_vec3(d.target_pos_ned_m[self.i]),
            position=self.position_geodetic(), origin=self.origin, home=self.home,
            setpoints_received=self.setpoints_received, sim_time_s=self.now_s)

    # ------------------------------------------------------------------ input
    def receive(self, data: bytes) -> bool:
        """Parse one datagram and act on it; True if it held at least one valid frame."""
        if len(data) > MAX_PARSE_BYTES:
            self.stats["cut_datagrams"] += 1
            data = data[:MAX_PARSE_BYTES]
        dec = self._dec
        dec.buf, dec.buf_index, dec.expected_length = bytearray(), 0, mav.HEADER_LEN_V1 + 2
        try:
            msgs = dec.parse_buffer(data) or []
        except Exception:  # a parser bug must not take the vehicle down
            self.stats["bad_frames"] += 1
            return False
        valid = False
        for m in msgs:
            mtype = m.get_type()
            if mtype in ("BAD_DATA", "UNKNOWN") or mtype.startswith("UNKNOWN"):
                self.stats["bad_frames"] += 1
                if "signature" in str(getattr(m, "reason", "")).lower():
                    self.stats["rejected_signature"] += 1
                continue
            valid = True
            self.stats["frames"] += 1
            try:
                self.handle(m)
            except Exception:  # broad: a hostile message must not take the vehicle down
                self.stats["handler_errors"] += 1
                log.debug("sys %d: error handling %s", self.sysid, mtype, exc_info=True)
        return valid

    def handle(self, m: mav.MAVLink_message) -> None:
        """Dispatch one decoded message."""
        mid = m.get_msgId()
        if mid in (mav.MAVLINK_MSG_ID_COMMAND_LONG, mav.MAVLINK_MSG_ID_COMMAND_INT):
            if not self._for_us(m):
                return
            if mid == mav.MAVLINK_MSG_ID_COMMAND_LONG:
                p = (m.param1, m.param2, m.param3, m.param4, m.param5, m.param6, m.param7)
            else:
                p = (m.param1, m.param2, m.param3, m.param4, float(m.x), float(m.y), m.z)
            handler = self._commands.get(m.command)
            result = handler(p) if handler else mav.MAV_RESULT_UNSUPPORTED
            self._emit(self._enc.command_ack_encode(m.command, result, 0, 0, m.get_srcSystem(),
                                                    m.get_srcComponent()))
            if m.command in (mav.MAV_CMD_REQUEST_MESSAGE,
                             mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES) and (
                    result == mav.MAV_RESULT_ACCEPTED):
                msg_id = (mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION if m.command ==
                          mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES else int(p[0]))
                self._emit_now(msg_id)
        elif mid == mav.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED:
            if self._for_us(m):
                self._setpoint_local(m)
        elif mid == mav.MAVLINK_MSG_ID_SET_POSITION_TARGET_GLOBAL_INT:
            if self._for_us(m):
                self._setpoint_global(m)
        elif mid == mav.MAVLINK_MSG_ID_SET_MODE:
            if m.target_system == self.sysid:
                self.handle_set_mode(m)
        elif mid == mav.MAVLINK_MSG_ID_REQUEST_DATA_STREAM:
            if m.target_system in (0, self.sysid) and m.target_component in (0, 1):
                self.request_data_stream(m.req_stream_id, m.req_message_rate, m.start_stop)
        elif mid in (mav.MAVLINK_MSG_ID_PARAM_REQUEST_READ, mav.MAVLINK_MSG_ID_PARAM_SET,
                     mav.MAVLINK_MSG_ID_PARAM_REQUEST_LIST):
            if self._for_us(m):
                self.handle_param(m)
        elif mid == mav.MAVLINK_MSG_ID_TIMESYNC and m.tc1 == 0:
            now_ns = int((self.now_s - self.boot_s) * 1e9)
            self._emit(self._enc.timesync_encode(now_ns, m.ts1))

    def handle_set_mode(self, m: mav.MAVLink_message) -> None:
        """SET_MODE message: flavour decodes ``custom_mode``; the ack names DO_SET_MODE."""
        main, sub = (m.custom_mode >> 16) & 0xFF, (m.custom_mode >> 24) & 0xFF
        result = self.request_mode(m.base_mode, main, sub)
        self._emit(self._enc.command_ack_encode(mav.MAV_CMD_DO_SET_MODE, result, 0, 0,
                                                m.get_srcSystem(), m.get_srcComponent()))

    def _for_us(self, m: mav.MAVLink_message) -> bool:
        return m.target_system in (0, self.sysid) and m.target_component in (0, 1)

    # ------------------------------------------------------------------ commands
    def _cmd_arm(self, p: tuple[float, ...]) -> int:
        force = int(p[1]) == FORCE_MAGIC if math.isfinite(p[1]) else False
        if p[0] == 1.0:
            return self.arm(force)
        if p[0] == 0.0:
            return self.disarm(force)
        return mav.MAV_RESULT_DENIED

    def arm(self, force: bool = False) -> int:
        if self.armed:
            return mav.MAV_RESULT_ACCEPTED
        if not force and (not self.ekf_ready or not self.can_arm()):
            self.statustext(mav.MAV_SEVERITY_CRITICAL, "Arming denied: not ready")
            return self.deny_result
        self.dyn.armed[self.i] = True
        self.armed_at_s, self.flown = self.now_s, False
        self.home = self.position_geodetic()
        self.dyn.hold_here(self.i)
        self.on_armed()
        self._emit_now(mav.MAVLINK_MSG_ID_HOME_POSITION)
        log.info("sys %d: armed", self.sysid)
        return mav.MAV_RESULT_ACCEPTED

    def can_arm(self) -> bool:
        return True

    def on_armed(self) -> None:
        """Flavour hook after arming."""

    def disarm(self, force: bool = False, reason: str = "") -> int:
        if not self.armed:
            return mav.MAV_RESULT_ACCEPTED
        if not self.landed and not force:
            self.statustext(mav.MAV_SEVERITY_CRITICAL, "Disarming denied: not landed")
            return self.deny_result
        self.dyn.armed[self.i] = False
        log.info("sys %d: disarmed %s", self.sysid, reason)
        return mav.MAV_RESULT_ACCEPTED

    def _cmd_set_mode(self, p: tuple[float, ...]) -> int:
        if not all(math.isfinite(x) and 0 <= x < 2**32 for x in p[:3]):
            return mav.MAV_RESULT_DENIED
        return self.request_mode(int(p[0]), int(p[1]), int(p[2]))

    def _cmd_interval(self, p: tuple[float, ...]) -> int:
        if not (math.isfinite(p[0]) and math.isfinite(p[1]) and 0 <= p[0] < 2**24):
            return mav.MAV_RESULT_DENIED
        msg_id, interval_us = int(p[0]), p[1]
        if msg_id not in self._emitters:
            return mav.MAV_RESULT_UNSUPPORTED
        if interval_us < 0:
            self.intervals[msg_id] = None
        elif interval_us == 0:
            self.intervals[msg_id] = self.default_intervals[msg_id]
        else:
            self.intervals[msg_id] = max(interval_us * 1e-6, 0.005)
        self._next_due[msg_id] = self.now_s
        return mav.MAV_RESULT_ACCEPTED

    def request_data_stream(self, stream_id: int, rate_hz: int, start: int) -> None:
        """REQUEST_DATA_STREAM: every message of the group (0 = all groups) at ``rate_hz``
        (stop with ``start`` 0 or rate 0); ignored by flavours without groups (PX4)."""
        groups = list(self.data_streams) if stream_id == 0 else [stream_id]
        for g in groups:
            for msg_id in self.data_streams.get(g, ()):
                on = bool(start) and rate_hz > 0
                self.intervals[msg_id] = 1.0 / rate_hz if on else None
                self._next_due[msg_id] = self.now_s

    def _cmd_request_message(self, p: tuple[float, ...]) -> int:
        if not (math.isfinite(p[0]) and 0 <= p[0] < 2**24) or int(p[0]) not in self._emitters:
            return mav.MAV_RESULT_UNSUPPORTED
        return mav.MAV_RESULT_ACCEPTED

    # ------------------------------------------------------------------ periodic
    def tick(self, now_s: float) -> None:
        """Mode logic, auto-disarm and due telemetry at simulated time ``now_s``."""
        self.now_s = now_s
        if not self.landed:
            self.flown, self.last_airborne_s = True, now_s
        try:
            self.update_mode()
        except Exception:  # broad: the tick (disarm, telemetry) goes on; counted and logged
            self.stats["handler_errors"] += 1
            log.debug("sys %d: mode update failed", self.sysid, exc_info=True)
        if self.armed and self.landed:
            pre = self.opt.disarm_preflight_s
            if self.flown and now_s - self.last_airborne_s >= self.opt.disarm_land_s:
                self.disarm(reason="(landed)")
            elif not self.flown and pre is not None and now_s - self.armed_at_s >= pre:
                self.disarm(reason="(no takeoff)")
        if not self._has_peer():
            self._announced = self._announced or self.ekf_ready  # said to nobody
            return
        if not self._announced and self.ekf_ready:
            self._announced = True
            for msg_id in self.announce_on_origin:
                self._emit_now(msg_id)
        for msg_id, interval in self.intervals.items():
            if interval is None or now_s < self._next_due[msg_id]:
                continue
            nxt = self._next_due[msg_id] + interval
            self._next_due[msg_id] = nxt if nxt > now_s else now_s + interval
            self._emit_now(msg_id)

    def _emit_now(self, msg_id: int) -> None:
        emitter = self._emitters.get(msg_id)
        try:
            msg = emitter() if emitter else None
            if msg is not None:
                self._emit(msg)
        except Exception:  # e.g. a field out of its wire range: drop this one message
            self.stats["handler_errors"] += 1
            log.debug("sys %d: cannot encode message %d", self.sysid, msg_id, exc_info=True)

    def _emit(self, msg: mav.MAVLink_message) -> None:
        buf = msg.pack(self._enc)
        self._enc.seq = (self._enc.seq + 1) % 256
        self._send(bytes(buf))

    def statustext(self, severity: int, text: str) -> None:
        log.info("sys %d: %s", self.sysid, text)
        self._emit(self._enc.statustext_encode(severity, text.encode()[:50]))

def _vec3(v: np.ndarray) -> tuple[float, float, float]:
    """A (3,) array as a tuple of three floats."""
    return float(v[0]), float(v[1]), float(v[2])


