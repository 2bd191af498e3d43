"""`SqlStore`, the store's one interface: missions and their plans here, the instance leases
(`store_leases`) and the airspace ledger (`store_airspace`) from their own modules.

Every state change is one transaction that updates the mission and appends its event, so a
crash never leaves a half-written record; the guarded changes (claim, save or fail only while
planning, requeue) write nothing when the mission moved on since (`StoreCore._transition`).
"""

from __future__ import annotations

import builtins
import time
import uuid

from gcs_service.store_airspace import AirspaceQueries
from gcs_service.store_core import Sql
from gcs_service.store_leases import LeaseQueries
from gcs_service.store_records import (
    COLUMNS,
    MissionRecord,
    UnreadableError,
    dumps,
    loads,
    log,
    record,
)

_PLANNING_BY = "status = 'planning' AND owner = ?"


class SqlStore(LeaseQueries, AirspaceQueries):
    """The repository's one interface, over a DB-API connection (see `StoreCore`)."""

    def create_mission(self, name: str, document: dict, digest: str, source: str,
                       idempotency_key: str | None,
                       idempotency_ttl_s: float | None = None) -> tuple[MissionRecord, bool]:
        """Insert a queued mission; returns (record, created).

        With an idempotency key already on file, returns the existing mission and False (the
        caller compares digests) — unless that mission is older than `idempotency_ttl_s`
        (None: keys never expire): then the key is released from it (the mission itself
        stays) and a new mission takes it.
        """
        now = time.time()
        mission_id = uuid.uuid4().hex
        with self._tx() as c:
            if idempotency_key is not None:
                row = c.execute(f"SELECT {COLUMNS} FROM missions WHERE idempotency_key = ?",
                                (idempotency_key,)).fetchone()
                if row is not None:
                    old = record(row)
                    if idempotency_ttl_s is None or now - old.created_at <= idempotency_ttl_s:
                        return old, False
                    c.execute("UPDATE missions SET idempotency_key = NULL WHERE id = ?",
                              (old.id,))
            c.execute(
                f"INSERT INTO missions ({COLUMNS}) VALUES (?, ?, 'queued', ?, ?, ?, ?, ?, ?, 0,"
                " NULL, NULL, NULL)",
                (mission_id, name, source, dumps(document), digest, idempotency_key, now, now),
            )
            self._event(c, mission_id, "status", {"status": "queued"}, now)
            rec = self._row(c, mission_id)
        assert rec is not None
        return rec, True

    def set_status(self, mission_id: str, status: str, *, error: dict | None = None,
                   summary: dict | None = None, count_attempt: bool = False,
                   owner: tuple[str, int] | None = None) -> MissionRecord:
        """Move a mission to `status` (with its error or summary) and log the event; KeyError
        when it is unknown.

        With `owner` (instance, lease epoch): only while that lease is current and the mission
        unowned or its own (else NotOwnerError, nothing written); the mission is then its."""
        columns: dict[str, object] = {
            "error": dumps(error) if error else None,
            "summary": Sql("COALESCE(?, summary)", (dumps(summary) if summary else None,)),
            "attempts": Sql("attempts + ?", (int(count_attempt),))}
        with self._tx() as c:
            if owner is not None:
                self._check_owner(c, mission_id, owner)
                columns.update(owner=owner[0], owner_epoch=int(owner[1]))
            rec = self._transition(c, mission_id, status, now=time.time(), columns=columns,
                                   event={"status": status, "error": error})
            if rec is None:
                raise KeyError(mission_id)
        return rec

    def claim_for_planning(self, mission_id: str, instance: str, *,
                           count_attempt: bool) -> MissionRecord | None:
        """Mark a queued mission `planning` by `instance`, unless another got it first (then
        None): of several instances that hold the same queued mission, exactly one plans it."""
        with self._tx() as c:
            return self._transition(
                c, mission_id, "planning", now=time.time(),
                event={"status": "planning", "error": None},
                columns={"error": None, "attempts": Sql("attempts + ?", (int(count_attempt),)),
                         "owner": instance},
                where="status = 'queued'")

    def requeue(self, mission_id: str, planning_by: str | None) -> MissionRecord | None:
        """A mission left `planning` by `planning_by` (a dead or restarted instance) back to
        `queued`, unless someone moved it since (then None)."""
        with self._tx() as c:
            return self._transition(
                c, mission_id, "queued", now=time.time(),
                event={"status": "queued", "error": None}, columns={"owner": None},
                where="status = 'planning' AND COALESCE(owner, '') = ?",
                where_args=(planning_by or "",))

    def save_plan(self, mission_id: str, plan_doc: dict, summary: dict) -> MissionRecord:
        """Store the plan and mark the mission planned, in one transaction (KeyError when the
        mission is unknown)."""
        rec = self._save_plan(mission_id, plan_doc, summary, None)
        assert rec is not None  # unguarded: KeyError, never None
        return rec

    def save_plan_if_planning(self, mission_id: str, plan_doc: dict, summary: dict,
                              instance: str) -> MissionRecord | None:
        """`save_plan`, only while the mission is `planning` by `instance` (its claim); None,
        nothing written, when it is not: a late answer (a planner that answered twice, a
        paused station whose claim was given to another) never overwrites what came since."""
        return self._save_plan(mission_id, plan_doc, summary, instance)

    def _save_plan(self, mission_id: str, plan_doc: dict, summary: dict,
                   instance: str | None) -> MissionRecord | None:
        now = time.time()
        plan_json = dumps(plan_doc)  # before anything is written: a NaN refuses the whole
        with self._tx() as c:
            rec = self._transition(
                c, mission_id, "planned", now=now, event={"status": "planned"},
                columns={"error": None, "summary": dumps(summary)},
                where=_PLANNING_BY if instance is not None else "",
                where_args=(instance,) if instance is not None else ())
            if rec is None:
                if instance is None:
                    raise KeyError(mission_id)
                return None
            c.execute("INSERT INTO plans (mission_id, document, created_at) VALUES (?, ?, ?) "
                      "ON CONFLICT (mission_id) DO UPDATE SET document = excluded.document, "
                      "created_at = excluded.created_at", (mission_id, plan_json, now))
        return rec

    def fail_if_planning(self, mission_id: str, error: dict,
                         instance: str) -> MissionRecord | None:
        """Mark the mission `failed` with `error`, only while it is `planning` by `instance`
        (None, nothing written, otherwise: see `save_plan_if_planning`)."""
        with self._tx() as c:
            return self._transition(
                c, mission_id, "failed", now=time.time(),
                event={"status": "failed", "error": error}, columns={"error": dumps(error)},
                where=_PLANNING_BY, where_args=(instance,))

    def get(self, mission_id: str) -> MissionRecord | None:
        """One mission, or None."""
        with self._read() as c:
            return self._row(c, mission_id)

    def plan(self, mission_id: str) -> dict | None:
        """The stored plan document, or None (also when the stored one is damaged)."""
        with self._read() as c:
            row = c.execute("SELECT document FROM plans WHERE mission_id = ?",
                            (mission_id,)).fetchone()
        if not row:
            return None
        try:
            plan = loads(row[0])
        except UnreadableError as exc:
            log.warning("unreadable stored plan", extra={"fields": {
                "mission_id": mission_id, "reason": str(exc)}})
            return None
        return plan if isinstance(plan, dict) else None

    def delete(self, mission_id: str) -> bool:
        """Remove a mission with its plan and events (one transaction); False if unknown."""
        with self._tx() as c:
            c.execute("DELETE FROM events WHERE mission_id = ?", (mission_id,))
            c.execute("DELETE FROM plans WHERE mission_id = ?", (mission_id,))
            c.execute("DELETE FROM reservations WHERE mission_id = ?", (mission_id,))
            gone = c.execute("DELETE FROM missions WHERE id = ?", (mission_id,)).rowcount
        return gone > 0

    def list(self, limit: int = 100, status: str | None = None) -> builtins.list[MissionRecord]:
        """Missions, newest first."""
        sql = f"SELECT {COLUMNS} FROM missions"
        args: tuple = ()
        if status is not None:
            sql += " WHERE status = ?"
            args = (status,)
        sql += f" ORDER BY created_at DESC, {self._ORDER} DESC LIMIT ?"
        with self._read() as c:
            rows = c.execute(sql, (*args, limit)).fetchall()
        return [record(r) for r in rows]

    def unfinished(self, instance: str | None = None) -> builtins.list[MissionRecord]:
        """Missions left queued or planning (by a crash or a stop), oldest first. With
        `instance`: queued ones, and those planning by it, by no one or by an instance whose
        lease expired (another live instance's are its own business)."""
        sql = f"SELECT {COLUMNS} FROM missions WHERE status IN ('queued', 'planning')"
        args: tuple = ()
        with self._read() as c:
            if instance is not None:
                now = self._now(c)
                sql += (" AND (status = 'queued' OR owner IS NULL OR owner = ? OR owner NOT IN "
                        "(SELECT instance FROM instances WHERE heartbeat_at + lease_s >= ?))")
                args = (instance, now)
            rows = c.execute(sql + f" ORDER BY created_at, {self._ORDER}", args).fetchall()
        return [record(r) for r in rows]

    def owner(self, mission_id: str) -> tuple[str | None, int | None]:
        """(instance, epoch) recorded as the mission's owner."""
        with self._read() as c:
            row = c.execute("SELECT owner, owner_epoch FROM missions WHERE id = ?",
                            (mission_id,)).fetchone()
        return (row[0], row[1]) if row else (None, None)
