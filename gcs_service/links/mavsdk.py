"""MAVSDK 4.x link (ctypes binding, ``mavsdk.asyncio``; the 3.x ``System()`` API is gone).

URL: MAVSDK's own syntax with ``://`` — ``udpout://HOST:PORT`` (answer-mode vehicles, as
pymavlink's udpout) or ``udpin://HOST:PORT`` (vehicles pushing to us, PX4 SITL style).

Telemetry comes through the MavlinkDirect plugin (HEARTBEAT, LOCAL_POSITION_NED,
GLOBAL_POSITION_INT, GPS_GLOBAL_ORIGIN, HOME_POSITION, EXTENDED_SYS_STATE, SYS_STATUS, GPS_RAW_INT
as JSON), so heartbeat age, mode and the vehicle timestamps are measured exactly as on the
pymavlink link; it is asked for with the same `streams.StreamKeeper`, whose commands
(SET_MESSAGE_INTERVAL, REQUEST_MESSAGE 49 for the EKF origin, which PX4 sends only once at boot)
go out through ``MavlinkDirect.send_command`` (COMMAND_LONG, retried by MAVSDK until its ACK).
Commands use the Action plugin, setpoints the Offboard plugin (which re-sends the last setpoint
by itself at 20 Hz wall time); MAVSDK sends its own GCS heartbeat at 1 Hz with our system id
(``Configuration.create_manual``). MAVSDK retries commands internally; its failures raise
`CommandRefusedError`.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import math
import threading
import time
from typing import Any

from mavsdk.asyncio import Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.mavlink_direct import MavlinkDirectAsync
from mavsdk.asyncio.plugins.offboard import OffboardAsync
from mavsdk.asyncio.plugins.param import ParamAsync
from mavsdk.plugins.mavlink_direct import MavlinkDirectError, MavlinkMessage
from mavsdk.plugins.offboard import AccelerationNed, PositionNedYaw, VelocityNedYaw
from mavsdk.plugins.param import ParamError as MavsdkParamError
from mavsdk.plugins.param import ParamResult

from gcs_service.links.base import (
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
from planning_core.geodesy import Geodetic

log = logging.getLogger("gcs_service.links.mavsdk")
ARMED_FLAG = 128  # MAV_MODE_FLAG_SAFETY_ARMED
_LOG_HOOKED = False


def _route_mavsdk_logs() -> None:
    """Send MAVSDK's C++ log lines to Python logging instead of stdout (once per process)."""
    global _LOG_HOOKED
    if _LOG_HOOKED:
        return
    from mavsdk.logging import log_subscribe

    def handler(level: Any, message: str, _file: str | None, _line: int) -> bool:
        log.log(logging.WARNING if int(level) >= 2 else logging.DEBUG, "mavsdk: %s", message)
        return True

    log_subscribe(handler)
    _LOG_HOOKED = True


_WATCHED = ("HEARTBEAT", "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT", "GPS_GLOBAL_ORIGIN",
            "HOME_POSITION", "EXTENDED_SYS_STATE", "SYS_STATUS", "GPS_RAW_INT", "STATUSTEXT",
            "ESTIMATOR_STATUS", "EKF_STATUS_REPORT")
MAV_CMD_DO_SET_MODE = 176


COMMAND_DEADLINE_S = 6.0  # clock s: MAVSDK retries a command about 3 × 0.5 s before it fails


def _in_daemon_thread(fn: Any, *args: Any) -> asyncio.Future:
    """Run the blocking ``fn(*args)`` in a daemon thread; its result as a future of the
    running loop (a thread that never returns cannot keep the process alive)."""
    loop = asyncio.get_running_loop()
    fut: asyncio.Future = loop.create_future()

    def settle(ok: bool, value: Any) -> None:
        if fut.done():
            return
        if ok:
            fut.set_result(value)
        else:
            fut.set_exception(value)

    def run() -> None:
        try:
            out, ok = fn(*args), True
        except BaseException as exc:  # handed to the awaiting coroutine
            out, ok = exc, False
        with contextlib.suppress(RuntimeError):  # the loop closed meanwhile
            loop.call_soon_threadsafe(settle, ok, out)

    threading.Thread(target=run, name="mavsdk-command", daemon=True).start()
    return fut


class MavsdkLink:
    """A `VehicleLink` over MAVSDK (PX4 and ArduPilot flavours)."""

    def __init__(self, vehicle_id: str, url: str, system_id: int = 1,
                 autopilot: str | Flavour = "px4", clock: Clock | None = None, *,
                 gcs_system_id: int = 255, discover_timeout_s: float = 20.0) -> None:
        if "://" not in url:
            raise ValueError(f"link url {url!r}: MAVSDK urls look like udpout://HOST:PORT")
        self.flavour = flavour_for(autopilot)
        self.vehicle_id, self.url, self.system_id = vehicle_id, url, system_id
        self.autopilot = self.flavour.name
        self.clock = clock or Clock()
        self.telemetry = Telemetry()
        self.gcs_system_id = gcs_system_id
        self.discover_timeout_s = discover_timeout_s
        self._mavsdk: Mavsdk | None = None
        self._system: Any = None
        self._action: ActionAsync | None = None
        self._offboard: OffboardAsync | None = None
        self._direct: MavlinkDirectAsync | None = None
        self._param: ParamAsync | None = None
        self._tasks: list[asyncio.Task] = []
        self._offboard_active = False
        self._yaw_deg = 0.0
        self._sender: _SetpointSender | None = None
        self.stats = {"sent": 0, "frames": 0, "errors": 0}
        self.keeper = StreamKeeper(vehicle_id, self.flavour.streams, self.clock.now,
                                   self._keeper_command, None,
                                   on_reboot=self.telemetry.forget_vehicle_state)

    async def open(self) -> None:
        """Add the connection, wait for the autopilot, start the telemetry subscriptions."""
        if self._mavsdk is not None:
            return
        _route_mavsdk_logs()
        cfg = Configuration.create_manual(self.gcs_system_id, 190, True)
        self._mavsdk = Mavsdk(cfg)
        try:
            await self._mavsdk.add_any_connection(self.url)
            system = await self._mavsdk.first_autopilot(
                timeout_s=self.clock.to_wall(self.discover_timeout_s))
        except Exception as exc:  # broad: MAVSDK's server raises many kinds; one LinkError
            await self.close()
            raise LinkError(f"{self.vehicle_id}: cannot open {self.url}: {exc}") from exc
        if system is None:
            await self.close()
            raise LinkError(f"{self.vehicle_id}: no autopilot answered on {self.url}")
        self._system = system
        self._action, self._offboard = ActionAsync(system), OffboardAsync(system)
        self._direct = MavlinkDirectAsync(system)
        self._param = ParamAsync(system)
        for name in _WATCHED:
            self._tasks.append(asyncio.create_task(self._watch(name),
                                                   name=f"mavsdk-{self.vehicle_id}-{name}"))
        self._tasks.append(asyncio.create_task(self.keeper.run(),
                                               name=f"streams-{self.vehicle_id}"))

    async def connect(self, timeout_s: float) -> None:
        """`open`, then wait for a heartbeat, LOCAL_POSITION_NED and GPS_GLOBAL_ORIGIN;
        `LinkError` naming each one that did not come within ``timeout_s`` (clock s)."""
        await self.open()
        await wait_ready(self, self.keeper, timeout_s, self.url)

    def missing_streams(self) -> list[str]:
        """Requested messages not (or no longer) arriving, with how they were asked for."""
        return self.keeper.missing()

    def link_report(self) -> dict:
        """Frame counters and the stream keeper's (MAVSDK links are never signed)."""
        return {"frames": self.stats["frames"], "bad_frames": self.stats["errors"],
                "signing": None, "streams": self.keeper.report()}

    async def command_long(self, command: int, *params: float) -> int | None:
        """COMMAND_LONG through MavlinkDirect; the MAV_RESULT of its ACK, None without one."""
        direct = self._need(self._direct)
        p = [*params, *([0.0] * (7 - len(params)))]
        # NaN ("not given", e.g. NAV_TAKEOFF's latitude) travels as JSON null: MavlinkDirect
        # rejects a NaN token and puts null on the wire as NaN
        fields = {"target_system": self.system_id, "target_component": 1, "command": command,
                  "confirmation": 0, **{f"param{i + 1}": None if math.isnan(v) else float(v)
                                        for i, v in enumerate(p)}}
        msg = MavlinkMessage("COMMAND_LONG", self.gcs_system_id, 190, self.system_id, 1,
                             json.dumps(fields))
        try:
            # MAVSDK's own wrapper blocks a pool thread that the interpreter joins at exit: a
            # command to a vehicle that vanished then hangs the process for good. A daemon
            # thread and our own deadline instead.
            ack = await asyncio.wait_for(_in_daemon_thread(direct._plugin.send_command, msg),
                                         self.clock.to_wall(COMMAND_DEADLINE_S))
            return int(json.loads(ack.fields_json)["result"])
        except (MavlinkDirectError, ValueError, KeyError, TypeError, TimeoutError) as exc:
            log.debug("%s: command %d: %s", self.vehicle_id, command, exc or "no answer")
            return None

    async def _keeper_command(self, command: int, params: tuple[float, ...]) -> int | None:
        return await self.command_long(command, *params)

    async def request_message(self, msg_id: int) -> None:
        """MAV_CMD_REQUEST_MESSAGE (512) through MavlinkDirect."""
        result = await self.command_long(512, float(msg_id))
        if result != 0:
            raise CommandRefusedError(self.vehicle_id, f"request {msg_id}", result)

    async def _param_call(self, name: str, fn: Any, *args: Any) -> Any:
        """One blocking Param plugin call in a daemon thread, under `COMMAND_DEADLINE_S`."""
        try:
            return await asyncio.wait_for(_in_daemon_thread(fn, name, *args),
                                          self.clock.to_wall(COMMAND_DEADLINE_S))
        except TimeoutError:
            raise ParamError(self.vehicle_id, name, "no answer within "
                             f"{COMMAND_DEADLINE_S:g} s") from None

    async def _param_type(self, name: str) -> tuple[str, float]:
        """("float" | "int", value): MAVSDK reads a float parameter with get_param_float and
        answers WRONG_TYPE for an integer one."""
        plugin = self._need(self._param)._plugin
        try:
            return "float", float(await self._param_call(name, plugin.get_param_float))
        except MavsdkParamError as exc:
            if exc.result != ParamResult.WRONG_TYPE:
                raise ParamError(self.vehicle_id, name, f"MAVSDK {exc.result.name}") from None
        try:
            return "int", float(await self._param_call(name, plugin.get_param_int))
        except MavsdkParamError as exc:
            raise ParamError(self.vehicle_id, name, f"MAVSDK {exc.result.name}") from None

    async def get_param(self, name: str) -> float:
        """Param plugin: get_param_float, or get_param_int for an integer parameter."""
        return (await self._param_type(name))[1]

    async def set_param(self, name: str, value: float) -> None:
        """Param plugin: read the parameter's type first (PX4 ignores a PARAM_SET of another
        type), then set_param_float / set_param_int; MAVSDK waits for the PARAM_VALUE echo."""
        plugin = self._need(self._param)._plugin
        kind, _ = await self._param_type(name)
        if kind == "int" and not float(value).is_integer():
            raise ParamError(self.vehicle_id, name, f"{value!r} for an integer parameter")
        try:
            if kind == "int":
                await self._param_call(name, plugin.set_param_int, int(value))
            else:
                await self._param_call(name, plugin.set_param_float, float(value))
        except MavsdkParamError as exc:
            raise ParamError(self.vehicle_id, name, f"MAVSDK {exc.result.name}") from None

    async def close(self) -> None:
        """Cancel the subscriptions and destroy the plugins and the MAVSDK instance."""
        if self._sender is not None:
            self._sender.close()
            self._sender = None
        for t in self._tasks:
            t.cancel()
        for t in self._tasks:
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await t
        self._tasks.clear()
        for plugin in (self._offboard, self._action, self._direct, self._param):
            if plugin is not None:
                with contextlib.suppress(Exception):
                    plugin.destroy()
        self._offboard = self._action = self._direct = self._param = None
        if self._mavsdk is not None:
            with contextlib.suppress(Exception):
                self._mavsdk.destroy()
            self._mavsdk = None

    def connected(self) -> bool:
        """True while an autopilot heartbeat was heard within the last 3 s (clock)."""
        age = self.telemetry.heartbeat_age_s(self.clock.now())
        return age is not None and age <= LOST_AFTER_S

    async def _watch(self, name: str) -> None:
        assert self._direct is not None
        try:
            async for msg in self._direct.subscribe_message(name):
                if msg.system_id != self.system_id:
                    continue
                try:
                    fields = json.loads(msg.fields_json)
                    if name not in ("HEARTBEAT", "STATUSTEXT"):
                        boot = fields.get("time_boot_ms")
                        self.keeper.seen(name, None if boot is None else int(boot))
                    self._handle(name, msg.component_id, fields)
                    self.stats["frames"] += 1
                except (ValueError, KeyError, TypeError):
                    self.stats["errors"] += 1
        except asyncio.CancelledError:
            raise
        except Exception:  # broad: a dead subscription is logged, the link lives on
            log.exception("%s: MAVSDK subscription %s ended", self.vehicle_id, name)

    def _handle(self, name: str, comp: int, f: dict) -> None:
        t, now = self.telemetry, self.clock.now()
        if name == "HEARTBEAT":
            if comp != 1 or int(f["autopilot"]) == 8:  # MAV_AUTOPILOT_INVALID
                return
            t.heartbeat_s, t.heartbeat_wall = now, time.monotonic()
            t.custom_mode = int(f["custom_mode"])
            t.mode = self.flavour.mode_name(t.custom_mode)
            t.armed = bool(int(f["base_mode"]) & ARMED_FLAG)
            self.keeper.heartbeat()
        elif name == "LOCAL_POSITION_NED":
            vals = [float(f[k]) for k in ("x", "y", "z", "vx", "vy", "vz")]
            if all(math.isfinite(v) for v in vals):
                t.position_ned_m = (vals[0], vals[1], vals[2])
                t.velocity_ned_m_s = (vals[3], vals[4], vals[5])
                t.note_position(float(f["time_boot_ms"]) / 1000.0, now)
        elif name in ("GPS_GLOBAL_ORIGIN", "HOME_POSITION"):
            g = Geodetic(float(f["latitude"]) * 1e-7, float(f["longitude"]) * 1e-7,
                         float(f["altitude"]) * 1e-3)
            if name == "HOME_POSITION":
                t.home = g
            else:
                t.origin = g
        elif name == "EXTENDED_SYS_STATE":
            t.landed_state = int(f["landed_state"])
        elif name == "GLOBAL_POSITION_INT":
            t.global_position = Geodetic(float(f["lat"]) * 1e-7, float(f["lon"]) * 1e-7,
                                         float(f["alt"]) * 1e-3)
            t.relative_alt_m = float(f["relative_alt"]) * 1e-3
            hdg = int(f.get("hdg", 65535))
            t.heading_deg = None if hdg == 65535 else hdg / 100.0
        elif name in ("EKF_STATUS_REPORT", "ESTIMATOR_STATUS"):
            t.ekf_flags = int(f["flags"])
        elif name == "SYS_STATUS":
            t.battery_remaining_pct = int(f["battery_remaining"])
            t.sensors_health = int(f["onboard_control_sensors_health"])
            t.sensors_present = int(f.get("onboard_control_sensors_present", 0))
            volt = int(f.get("voltage_battery", 65535))
            t.battery_voltage_v = None if volt == 65535 else volt / 1e3
        elif name == "GPS_RAW_INT":
            t.gps_fix_type, t.satellites = int(f["fix_type"]), int(f["satellites_visible"])
        elif name == "STATUSTEXT":
            t.statustext.append(str(f.get("text", "")))
            t.statustext_log.append((time.time(), int(f.get("severity", 6)),
                                     str(f.get("text", ""))))

    def _need(self, plugin: Any) -> Any:
        if plugin is None:
            raise LinkError(f"{self.vehicle_id}: link not open")
        return plugin

    async def _call(self, what: str, plugin: Any, method: str) -> None:
        """One blocking Action/Offboard call (``plugin._plugin.<method>()``) in a daemon thread
        under `COMMAND_DEADLINE_S` (see `command_long`); its failure (ActionError,
        OffboardError, no answer) is a `CommandRefusedError` carrying the reason."""
        fn = getattr(self._need(plugin)._plugin, method)
        try:
            await asyncio.wait_for(_in_daemon_thread(fn),
                                   self.clock.to_wall(COMMAND_DEADLINE_S))
        except TimeoutError:
            raise CommandRefusedError(self.vehicle_id, what, None,
                                      f"no answer within {COMMAND_DEADLINE_S:g} s") from None
        except Exception as exc:  # ActionError / OffboardError carry the reason
            raise CommandRefusedError(self.vehicle_id, what, None, str(exc)) from exc

    async def arm(self) -> None:
        """Action.arm()."""
        await self._call("arm", self._action, "arm")

    async def hold(self, sp: Setpoint | None) -> str | None:
        """Hold without a pilot, the flavour's way (`Flavour.hold`); the mode it holds in."""
        return await self.flavour.hold(self, sp)

    async def land(self) -> None:
        """Land where it is (`Flavour.land`)."""
        await self.flavour.land(self)

    async def return_home(self) -> None:
        """Action.return_to_launch()."""
        self._offboard_active = False
        await self._call("return to launch", self._action, "return_to_launch")

    def use_global_setpoints(self, mission_origin: Geodetic | None) -> None:
        """MAVSDK's Offboard plugin sends LOCAL_NED only: GLOBAL_INT is not offered here."""
        if mission_origin is not None:
            log.warning("%s: GLOBAL_INT setpoints are not available on MAVSDK links; "
                        "sending LOCAL_NED", self.vehicle_id)

    async def takeoff(self, alt_amsl_m: float, alt_rel_home_m: float) -> None:
        """MAV_CMD_NAV_TAKEOFF through MavlinkDirect, param 7 as the flavour takes it (PX4
        AMSL, ArduPilot above home), as the pymavlink link sends it. (Action.takeoff() flies to
        MIS_TAKEOFF_ALT, which MAVSDK's set_takeoff_altitude sets as a parameter: on PX4 SITL
        those climbs ended 1.3-2.6 m up for targets of 1.5 and 2.5 m.)"""
        alt = self.flavour.takeoff_param7(alt_amsl_m, alt_rel_home_m)
        result = await self.command_long(22, 0.0, 0.0, 0.0, math.nan, math.nan, math.nan, alt)
        if result != 0:
            raise CommandRefusedError(self.vehicle_id, "takeoff", result,
                                      self.telemetry.statustext[-1]
                                      if self.telemetry.statustext else "")

    async def set_mode(self, mode: str) -> None:
        """PX4: offboard → Offboard.start() (MAVSDK needs a setpoint first: the execution
        streams before), hold → Offboard.stop() (→ Hold) and Action.hold(), land →
        Action.land(). ArduPilot, and any other mode: DO_SET_MODE with the flavour's encoding —
        GUIDED is entered before arming, when MAVSDK has no setpoint to start offboard with,
        and follows the setpoints the Offboard plugin streams once the first is set."""
        px4 = self.flavour.name == "px4"
        if px4 and mode == "offboard":
            await self._call("offboard start", self._offboard, "start")
            self._offboard_active = True
        elif px4 and mode == "hold":
            if self._offboard_active:
                self._offboard_active = False
                with contextlib.suppress(CommandRefusedError):
                    await self._call("offboard stop", self._offboard, "stop")
            await self._call("hold", self._action, "hold")
        elif px4 and mode == "land":
            self._offboard_active = False
            await self._call("land", self._action, "land")
        else:
            try:
                params = self.flavour.mode_params(mode)
            except ValueError as exc:
                raise ValueError(f"{self.vehicle_id}: {exc}") from None
            self._offboard_active = False
            result = await self.command_long(MAV_CMD_DO_SET_MODE, *params)
            if result != 0:
                raise CommandRefusedError(self.vehicle_id, f"set mode {mode}", result)

    def keep_setpoint(self, sp: Setpoint) -> None:
        """The Offboard plugin re-sends the last setpoint by itself (20 Hz) until offboard
        stops: sending ``sp`` is enough."""
        self.send_setpoint_nowait(sp)

    def send_setpoint_nowait(self, sp: Setpoint) -> None:
        """Hand ``sp`` to the link's setpoint thread (`_SetpointSender`): one send at a time,
        a newer setpoint replaces one not yet sent; never blocks the event loop."""
        off = self._need(self._offboard)
        if self._sender is None:
            self._sender = _SetpointSender(off._plugin, self.stats, f"mavsdk-sp-{self.vehicle_id}")
        if not math.isnan(sp.yaw_rad):
            self._yaw_deg = math.degrees(sp.yaw_rad)
        self._sender.put(sp, self._yaw_deg)

    async def send_setpoint(self, sp: Setpoint) -> None:
        """Offboard.set_position_velocity_acceleration_ned (yaw in degrees; MAVSDK always
        commands yaw, so an uncommanded yaw holds the last heading sent), from the link's own
        thread (`send_setpoint_nowait`)."""
        self.send_setpoint_nowait(sp)


class _SetpointSender:
    """A daemon thread that sends the newest setpoint given to it through the Offboard plugin.

    The plugin's calls block; on the asyncio default executor they queued behind the service's
    other blocking work (ledger transactions, certification), and on PX4 SITL one link's
    setpoints stopped for 3 s while the others flew on (issue 17): the vehicle held its last
    target until the tracking watchdog aborted the flight. A thread of its own per link."""

    def __init__(self, offboard: Any, stats: dict, name: str) -> None:
        self._offboard, self._stats = offboard, stats
        self._cv = threading.Condition()
        self._next: tuple[Setpoint, float] | None = None
        self._closed = False
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    def put(self, sp: Setpoint, yaw_deg: float) -> None:
        """Send ``sp`` next (replacing one not yet sent)."""
        with self._cv:
            self._next = (sp, yaw_deg)
            self._cv.notify()

    def close(self, wait_s: float = 1.0) -> None:
        """Stop the thread after its current send (waited for up to ``wait_s``, so the plugin
        is not destroyed under it)."""
        with self._cv:
            self._closed = True
            self._cv.notify()
        self._thread.join(wait_s)

    def _run(self) -> None:
        while True:
            with self._cv:
                while self._next is None and not self._closed:
                    self._cv.wait()
                if self._closed:
                    return
                assert self._next is not None
                (sp, yaw), self._next = self._next, None
            (n, e, d), (vn, ve, vd), (an, ae, ad) = sp.pos_ned_m, sp.vel_ned_m_s, sp.acc_ned_m_s2
            try:
                self._offboard.set_position_velocity_acceleration_ned(
                    PositionNedYaw(n, e, d, yaw), VelocityNedYaw(vn, ve, vd, yaw),
                    AccelerationNed(an, ae, ad))
                self._stats["sent"] += 1
            except Exception:  # broad: a failed send is counted; the stream goes on
                self._stats["errors"] += 1
