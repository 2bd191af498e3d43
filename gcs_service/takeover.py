"""Takeover: this instance's lease, and the flights of instances whose lease expired.

At start (`Takeover.start`, before `MavlinkExecution.recover`): the lease is acquired (a new
epoch), and the flying missions this instance name owned in an earlier life are adopted — on
SQLite, where one instance owns the file, every flying mission. Then, every ``poll_s``: the
lease is renewed (`gcs_service.lease.Lease.run`), missions a dead instance left queued or
planning are queued here (`MissionService.adopt_orphans`: each planned once), and every flying
mission whose owner's lease expired is taken over in one transaction (`SqlStore.take_over`:
the dead owner's epoch moves on, so it is fenced) and recovered exactly as after a restart:
links opened, every vehicle held where it is, the mission ``interrupted`` naming the old and
the new owner; abort, land and return are then answered here. When this instance finds
itself fenced, its own runs stop at once, sending nothing (their new owner holds them).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from typing import Any

from gcs_service.lease import Lease
from gcs_service.store import SqlStore

log = logging.getLogger("gcs_service.takeover")


class Takeover:
    """The lease of `instance` and the watch over the other instances' flights."""

    def __init__(self, store: SqlStore, lease: Lease, execution: Any = None,
                 poll_s: float | None = None, missions: Any = None) -> None:
        self.store = store
        self.lease = lease
        self.execution = execution
        self.missions = missions  # a MissionService: it also plans what dead instances left
        self.poll_s = poll_s if poll_s is not None else min(0.5, lease.lease_s / 4)
        self.taken: list[str] = []
        self._tasks: list[asyncio.Task] = []

    @property
    def shared(self) -> bool:
        return getattr(self.store, "backend", "sqlite") != "sqlite"

    async def start(self) -> None:
        """Acquire the lease, adopt this instance's earlier flights, start the watch."""
        lease = self.lease
        epoch = await asyncio.to_thread(lease.acquire)
        mine = await asyncio.to_thread(self.store.adopt_flights, lease.instance, epoch,
                                       lease.instance if self.shared else None)
        if mine:
            log.info("flights adopted at start", extra={"fields": {
                "instance": lease.instance, "missions": mine}})
        if self.execution is not None:
            airspace = getattr(self.execution, "airspace", None)
            if airspace is not None:
                airspace.epoch = epoch
            loop = asyncio.get_running_loop()
            def drop_runs() -> None:  # called from the lease's thread
                loop.call_soon_threadsafe(self._drop_runs)

            lease.on_fenced.append(drop_runs)
        self._tasks = [asyncio.create_task(lease.run(), name="lease")]
        if self.shared and (self.execution is not None or self.missions is not None):
            self._tasks.append(asyncio.create_task(self._watch(), name="takeover"))

    async def stop(self) -> None:
        """Stop the watch and the heartbeat; end the lease (a clean stop)."""
        for t in self._tasks:
            t.cancel()
        for t in self._tasks:
            with contextlib.suppress(asyncio.CancelledError):
                await t
        self._tasks.clear()
        await asyncio.to_thread(self.lease.release)

    def _drop_runs(self) -> None:
        """Fenced: stop every run of this instance (the fence keeps them from sending)."""
        for run in list(getattr(self.execution, "runs", {}).values()):
            if not run.done and run.task is not None:
                run.task.cancel()

    async def _watch(self) -> None:
        while not self.lease.fenced:
            await asyncio.sleep(self.poll_s)
            try:
                if self.execution is not None:
                    await self.sweep()
                if self.missions is not None:
                    await self.missions.adopt_orphans()
            except asyncio.CancelledError:
                raise
            except Exception:  # broad: one failed sweep must not end the takeover loop
                log.exception("takeover sweep failed")

    async def sweep(self) -> list[str]:
        """Take over the flights of every instance whose lease expired; their ids."""
        lease = self.lease
        if lease.epoch is None or lease.fenced:
            return []
        orphans = await asyncio.to_thread(self.store.orphaned_flights)
        taken: list[str] = []
        for dead, dead_epoch in sorted({(o, e) for _, o, e in orphans}):
            if dead == lease.instance:
                continue
            ids = await asyncio.to_thread(self.store.take_over, dead, dead_epoch,
                                          lease.instance, lease.epoch)
            if not ids:
                continue
            log.warning("took over the flights of an instance whose lease expired", extra={
                "fields": {"from": dead, "to": lease.instance, "missions": ids}})
            reason = (f"instance {dead} stopped renewing its lease during the flight; "
                      f"instance {lease.instance} took the mission over")
            await self.execution.recover(reason=reason, only=ids)
            taken += ids
        self.taken += taken
        return taken
