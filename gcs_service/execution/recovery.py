"""Taking missions back: `Recovery.resume` rebuilds the run of a mission that is not flying
(in memory, or from its stored record after a restart) with its links connected;
`Recovery.recover` (at start, or on a takeover) holds every vehicle of a mission a dead
service left flying, where it is (its spot reserved), and marks it ``interrupted``."""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Collection
from typing import Any

import numpy as np

from gcs_service.authority import parse_stored_mission
from gcs_service.errors import ServiceError
from gcs_service.execution.config import ExecutionConfig
from gcs_service.execution.connect import Links
from gcs_service.execution.flight import Flight
from gcs_service.execution.publish import Publisher
from gcs_service.execution.run import RESUMABLE, MissionRun, on_ground
from gcs_service.links import LinkError
from gcs_service.pilot import AbortError

log = logging.getLogger("gcs_service.execution")
RECOVERED = ("executing", "returning", "landing")  # the statuses of a flight in progress


class Recovery:
    """Resumes and recovers the execution's `runs` from `store` (None: nothing to recover)."""

    def __init__(self, config: ExecutionConfig, store: Any, runs: dict[str, MissionRun],
                 links: Links, publisher: Publisher, flight: Flight) -> None:
        self.config, self.store, self.runs = config, store, runs
        self.links, self.publisher, self.flight = links, publisher, flight

    async def resume(self, mission_id: str, allow: tuple[str, ...] = RESUMABLE) -> MissionRun:
        """The run of a mission that is not flying now, with its links connected: the one in
        memory, or one rebuilt from the store (after a restart)."""
        rec = self.store.get(mission_id) if self.store is not None else None
        run = self.runs.get(mission_id)
        status = rec.status if rec is not None else ("completed" if run and run.done else None)
        if run is not None and not run.done:
            raise ServiceError(409, f"mission {mission_id} is {run.phase}: abort it first",
                               "status")
        if status not in allow:
            raise ServiceError(409, f"mission {mission_id} is {status}, not one of {allow}",
                               "status")
        if run is None:
            assert rec is not None
            mission = parse_stored_mission(rec.document)
            run = self.links.new_run(mission_id, mission, None, "hold")
            ex = (rec.summary or {}).get("execution") or {}
            for v in run.vehicles:
                for key, attr in (("launch_enu_m", "launch_enu_m"),
                                  ("takeoff_enu_m", "takeoff_enu_m")):
                    p = (ex.get(key) or {}).get(v.id)
                    if p is not None:
                        setattr(v, attr, np.asarray(p, float))
            self.runs[mission_id] = run
        run.done, run.abort, run.task = False, None, None
        run.solo_tasks, run.solo_claims, run.fleet_done = {}, {}, False
        run.rest_status = (rec.status, rec.error) if rec is not None else None
        self.publisher.ensure_telemetry()
        try:
            await self.links.connect_all(run, self.flight.pilot_cfg)
        except BaseException:
            run.done = True
            raise
        # the vehicles on the ground stay there; the fleet is the rest
        run.solo = {v.id: "landed" for v in run.vehicles if on_ground(v)}
        return run

    async def recover(self, reason: str = "the service restarted during the flight",
                      only: Collection[str] | None = None) -> list[str]:
        """Take back every mission found flying (a dead service's), hold every vehicle where
        it is, mark the mission ``interrupted``. Returns their ids. ``only``: just these
        missions (a takeover, `gcs_service.takeover`); else those owned by no other instance
        (several instances on one database)."""
        if self.store is None:
            return []
        taken = []
        for rec in self.store.list(limit=1000):
            if rec.status not in RECOVERED:
                continue
            if (rec.id not in only) if only is not None else \
                    getattr(rec, "owner", None) not in (None, self.config.instance):
                continue  # another live instance flies it (gcs_service.takeover)
            taken.append(rec.id)
            try:
                run = await self.resume(rec.id, allow=(rec.status,))
                await asyncio.gather(*(self.flight.hold_and_reserve(run, v)
                                       for v in run.vehicles))
                run.phase, run.done = "holding", True
                why = f"{reason} ({rec.status}); every " \
                    "vehicle was told to hold where it is"
            except (ServiceError, AbortError, LinkError) as exc:
                why = f"{reason} and could not reach the " \
                    f"fleet: {getattr(exc, 'message', exc)}"
            log.warning("mission %s interrupted: %s", rec.id, why)
            await self.publisher.status(rec.id, "interrupted",
                                        error={"field": "status", "message": why})
        return taken
