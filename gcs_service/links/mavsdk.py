"""MAVSDK 4.x link (ctypes binding, ``mavsdk.asyncio``; the 3.x ``System()`` API is gone).

URL: MAVSDK's own syntax with ``://`` — ``udpout://HOST:PORT`` (answer-mode vehicles, as
pymavlink's udpout) or ``udpin://HOST:PORT`` (vehicles pushing to us, PX4 SITL style).

Telemetry comes through the MavlinkDirect plugin (HEARTBEAT, LOCAL_POSITION_NED,
GPS_GLOBAL_ORIGIN, HOME_POSITION, EXTENDED_SYS_STATE as JSON), so heartbeat age, mode and the
vehicle timestamps are measured exactly as on the pymavlink link. Commands use the Action plugin,
setpoints the Offboard plugin (which re-sends the last setpoint by itself at 20 Hz wall time);
MAVSDK sends its own GCS heartbeat at 1 Hz with our system id (``Configuration.create_manual``).
MAVSDK retries commands internally; its failures raise `CommandRefusedError`.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import math
import time
from typing import Any

from mavsdk.asyncio import Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.mavlink_direct import MavlinkDirectAsync
from mavsdk.asyncio.plugins.offboard import OffboardAsync
from mavsdk.plugins.offboard import AccelerationNed, PositionNedYaw, VelocityNedYaw

from gcs_service.links.base import (
    LOST_AFTER_S,
    Clock,
    CommandRefusedError,
    LinkError,
    Telemetry,
    mode_name,
)
from gcs_service.setpoints import GeoPoint, Setpoint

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


_WATCHED = ("HEARTBEAT", "LOCAL_POSITION_NED", "GPS_GLOBAL_ORIGIN", "HOME_POSITION",
            "EXTENDED_SYS_STATE", "STATUSTEXT")


class MavsdkLink:
    """A `VehicleLink` over MAVSDK (PX4 flavour; ArduPilot works for arm/takeoff/guided)."""

    def __init__(self, vehicle_id: str, url: str, system_id: int = 1, autopilot: str = "px4",
                 clock: Clock | None = None, *, gcs_system_id: int = 255,
                 discover_timeout_s: float = 20.0) -> None:
        if "://" not in url:
            raise ValueError(f"link url {url!r}: MAVSDK urls look like udpout://HOST:PORT")
        self.vehicle_id, self.url, self.system_id, self.autopilot = (vehicle_id, url, system_id,
                                                                     autopilot)
        self.clock = clock or Clock()
        self.telemetry = Telemetry()
        self.gcs_system_id = gcs_system_id
        self.discover_timeout_s = discover_timeout_s
        self._mavsdk: Mavsdk | None = None
        self._system: Any = None
        self._action: ActionAsync | None = None
        self._offboard: OffboardAsync | None = None
        self._direct: MavlinkDirectAsync | None = None
        self._tasks: list[asyncio.Task] = []
        self._offboard_active = False
        self._yaw_deg = 0.0
        self.stats = {"sent": 0, "frames": 0, "errors": 0}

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
        except Exception as exc:
            await self.close()
            raise LinkError(f"{self.vehicle_id}: cannot open {self.url}: {exc}") from exc
        if system is None:
            await self.close()
            raise LinkError(f"{self.vehicle_id}: no autopilot answered on {self.url}")
        self._system = system
        self._action, self._offboard = ActionAsync(system), OffboardAsync(system)
        self._direct = MavlinkDirectAsync(system)
        for name in _WATCHED:
            self._tasks.append(asyncio.create_task(self._watch(name),
                                                   name=f"mavsdk-{self.vehicle_id}-{name}"))

    async def close(self) -> None:
        """Cancel the subscriptions and destroy the plugins and the MAVSDK instance."""
        for t in self._tasks:
            t.cancel()
        for t in self._tasks:
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await t
        self._tasks.clear()
        for plugin in (self._offboard, self._action, self._direct):
            if plugin is not None:
                with contextlib.suppress(Exception):
                    plugin.destroy()
        self._offboard = self._action = self._direct = None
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
                    self._handle(name, msg.component_id, json.loads(msg.fields_json))
                    self.stats["frames"] += 1
                except (ValueError, KeyError, TypeError):
                    self.stats["errors"] += 1
        except asyncio.CancelledError:
            raise
        except Exception:
            log.exception("%s: MAVSDK subscription %s ended", self.vehicle_id, name)

    def _handle(self, name: str, comp: int, f: dict) -> None:
        t, now = self.telemetry, self.clock.now()
        if name == "HEARTBEAT":
            if comp != 1 or int(f["autopilot"]) == 8:  # MAV_AUTOPILOT_INVALID
                return
            t.heartbeat_s, t.heartbeat_wall = now, time.monotonic()
            t.custom_mode = int(f["custom_mode"])
            t.mode = mode_name(self.autopilot, t.custom_mode)
            t.armed = bool(int(f["base_mode"]) & ARMED_FLAG)
        elif name == "LOCAL_POSITION_NED":
            vals = [float(f[k]) for k in ("x", "y", "z", "vx", "vy", "vz")]
            if all(math.isfinite(v) for v in vals):
                t.position_ned_m = (vals[0], vals[1], vals[2])
                t.velocity_ned_m_s = (vals[3], vals[4], vals[5])
                t.note_position(float(f["time_boot_ms"]) / 1000.0, now)
        elif name in ("GPS_GLOBAL_ORIGIN", "HOME_POSITION"):
            g = GeoPoint(float(f["latitude"]) * 1e-7, float(f["longitude"]) * 1e-7,
                         float(f["altitude"]) * 1e-3)
            if name == "HOME_POSITION":
                t.home = g
            else:
                t.origin = g
        elif name == "EXTENDED_SYS_STATE":
            t.landed_state = int(f["landed_state"])
        elif name == "STATUSTEXT":
            t.statustext.append(str(f.get("text", "")))

    def _need(self, plugin: Any) -> Any:
        if plugin is None:
            raise LinkError(f"{self.vehicle_id}: link not open")
        return plugin

    async def _call(self, what: str, coro: Any) -> None:
        try:
            await coro
        except Exception as exc:  # ActionError / OffboardError carry the reason
            raise CommandRefusedError(self.vehicle_id, what, None, str(exc)) from exc

    async def arm(self) -> None:
        """Action.arm()."""
        await self._call("arm", self._need(self._action).arm())

    async def takeoff(self, alt_amsl_m: float, alt_rel_home_m: float) -> None:
        """Action.takeoff() to the autopilot's own take-off altitude (MIS_TAKEOFF_ALT).

        MAVSDK sets the altitude through a parameter (`set_takeoff_altitude`), which not every
        autopilot (nor the simulator) offers; the execution flies to the start altitude in
        OFFBOARD afterwards, so the take-off height only needs to be a safe one.
        """
        await self._call("takeoff", self._need(self._action).takeoff())

    async def set_mode(self, mode: str) -> None:
        """offboard → Offboard.start(); hold → Offboard.stop() (→ Hold) or Action.hold();
        land → Action.land()."""
        if mode in ("offboard", "guided"):
            await self._call("offboard start", self._need(self._offboard).start())
            self._offboard_active = True
        elif mode == "hold":
            if self._offboard_active:
                self._offboard_active = False
                with contextlib.suppress(CommandRefusedError):
                    await self._call("offboard stop", self._need(self._offboard).stop())
            await self._call("hold", self._need(self._action).hold())
        elif mode == "land":
            self._offboard_active = False
            await self._call("land", self._need(self._action).land())
        else:
            raise ValueError(f"{self.vehicle_id}: unknown mode {mode!r}")

    async def send_setpoint(self, sp: Setpoint) -> None:
        """Offboard.set_position_velocity_acceleration_ned (yaw in degrees; MAVSDK always
        commands yaw, so an uncommanded yaw holds the last heading sent)."""
        off = self._need(self._offboard)
        if not math.isnan(sp.yaw_rad):
            self._yaw_deg = math.degrees(sp.yaw_rad)
        yaw = self._yaw_deg
        (n, e, d), (vn, ve, vd), (an, ae, ad) = sp.pos_ned_m, sp.vel_ned_m_s, sp.acc_ned_m_s2
        try:
            await off.set_position_velocity_acceleration_ned(
                PositionNedYaw(n, e, d, yaw), VelocityNedYaw(vn, ve, vd, yaw),
                AccelerationNed(an, ae, ad))
            self.stats["sent"] += 1
        except Exception:
            self.stats["errors"] += 1
