"""What the execution tells the outside: each mission's status record (the store, the live
stream, Zenoh) and each vehicle's telemetry and setpoints (the registry behind
/v1/vehicles, and Zenoh ``vehicles/{id}/telemetry`` / ``.../setpoint``)."""

from __future__ import annotations

import asyncio
import contextlib
from typing import Any

from gcs_service.execution.config import ExecutionConfig
from gcs_service.execution.run import MissionRun
from gcs_service.links import Clock, VehicleLink
from gcs_service.setpoints import VehicleFrame, ned_to_enu
from gcs_service.vehicles import VehicleRegistry, VehicleState, telemetry_fields

MAX_PENDING = 200  # Zenoh publications in flight before new ones are dropped


class Publisher:
    """``store``/``hub``/``bus``: the service's (each optional); ``runs``, ``current`` and
    ``frames`` are the execution's own maps, read here (runs by mission id, the link and the
    newest frame by vehicle id)."""

    def __init__(self, config: ExecutionConfig, clock: Clock, registry: VehicleRegistry, *,
                 store: Any, hub: Any, bus: Any, runs: dict[str, MissionRun],
                 current: dict[str, VehicleLink], frames: dict[str, VehicleFrame]) -> None:
        self.config, self.clock, self.registry = config, clock, registry
        self.store, self.hub, self.bus = store, hub, bus
        self.runs, self.current, self.frames = runs, current, frames
        self._telemetry_task: asyncio.Task | None = None
        self._pending: set[asyncio.Task] = set()

    async def status(self, mission_id: str, status: str, error: dict | None = None,
                     execution: dict | None = None) -> None:
        """Record the mission's status (with its execution block) and announce it."""
        if self.store is None:
            return
        summary = None
        if execution is not None:
            rec = self.store.get(mission_id)
            summary = {**((rec.summary or {}) if rec else {}), "execution": execution}
        try:
            rec = self.store.set_status(mission_id, status, error=error, summary=summary)
        except KeyError:
            return
        view = rec.view()
        if self.hub is not None:
            self.hub.publish({"type": "mission", "data": view})
        if self.bus is not None:
            await self.bus.publish_status(mission_id, view)

    def publish(self, key: str, obj: dict) -> None:
        """Publish on Zenoh without waiting (dropped while `MAX_PENDING` are in flight)."""
        if self.bus is None or len(self._pending) > MAX_PENDING:
            return
        task = asyncio.ensure_future(self.bus.publish(key, obj))
        self._pending.add(task)
        task.add_done_callback(self._pending.discard)

    def ensure_telemetry(self) -> None:
        """Start the telemetry feed (every current link, ``telemetry_rate_hz``) if it is not
        running."""
        if self._telemetry_task is None or self._telemetry_task.done():
            self._telemetry_task = asyncio.create_task(self._telemetry_loop(), name="telemetry")

    async def close(self) -> None:
        """Stop the telemetry feed."""
        if self._telemetry_task is not None:
            self._telemetry_task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._telemetry_task

    async def _telemetry_loop(self) -> None:
        period = 1.0 / self.config.telemetry_rate_hz
        t_next = self.clock.now()
        while True:
            now = self.clock.now()
            for link in list(self.current.values()):
                self.report(link, now)
            t_next = max(t_next + period, self.clock.now())
            await self.clock.sleep_until(t_next)

    def assignment(self, vehicle_id: str) -> tuple[str | None, str | None]:
        """(mission, what the vehicle does in it) of the newest run that has it (a flying one
        first)."""
        runs = [r for r in self.runs.values() if any(v.id == vehicle_id for v in r.vehicles)]
        if not runs:
            return None, None
        run = max(runs, key=lambda r: (not r.done, r.started_wall))
        return run.mission_id, run.vehicle_states()[vehicle_id]

    def report(self, link: VehicleLink, now: float) -> None:
        """The vehicle's state now into the registry, and its telemetry on Zenoh."""
        t, vid = link.telemetry, link.vehicle_id
        if t.heartbeat_s is None and t.position_ned_m is None:
            return
        frame = self.frames.get(vid)
        enu = None
        if t.position_ned_m is not None:
            p = frame.to_enu(t.position_ned_m) if frame else ned_to_enu(t.position_ned_m)
            enu = (float(p[0]), float(p[1]), float(p[2]))
        state = "connected" if link.connected() else ("lost" if t.heartbeat_s else "unknown")
        report = link.link_report()
        mission_id, task = self.assignment(vid)
        self.registry.update(VehicleState(vid, state, t.heartbeat_wall, t.mode, t.armed, enu,
                                          signing=report.get("signing"),
                                          missing_streams=tuple(report["streams"]["missing"]),
                                          **telemetry_fields(t, link.autopilot),
                                          mission_id=mission_id, task=task))
        self.publish(f"vehicles/{vid}/telemetry", {
            "id": vid, "link_state": state, "heartbeat_age_s": t.heartbeat_age_s(now),
            "mode": t.mode, "armed": t.armed, "position_enu_m": list(enu) if enu else None,
            "position_ned_m": list(t.position_ned_m) if t.position_ned_m else None,
            "velocity_ned_m_s": list(t.velocity_ned_m_s) if t.velocity_ned_m_s else None,
            "landed_state": link.flavour.landed_state(t), "link": report})
