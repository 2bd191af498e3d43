"""The mission repository: missions, plans, events, airspace reservations and instance leases.

One interface (`SqlStore`), two back-ends: `Store` on an embedded SQLite file (WAL; the
default, one service instance per file) and `PostgresStore` (`gcs_service.store_postgres`,
several instances on one database). `open_store(database_url, data_dir)` picks one from the
`database_url` setting (`sqlite:///path`, `postgresql://...`, or empty: SQLite in `data_dir`).

Every state change is one transaction that updates the mission and appends its event, so a
crash never leaves a half-written record. The schema is created or migrated at open time
(`schema_version` holds the applied version); both back-ends run the same migrations
(`_MIGRATIONS`, written for SQLite and translated for PostgreSQL). SQLite: one connection,
guarded by a lock; calls are short.
"""

from __future__ import annotations

import builtins
import json
import logging
import re
import sqlite3
import threading
import time
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

from gcs_service.errors import GcsError

log = logging.getLogger("gcs_service.store")

DB_FILE = "gcs.sqlite3"
_SQLITE_HEADER = b"SQLite format 3\x00"
# a JSON escape of a UTF-16 surrogate: only then can a stored string hold a lone one
_SURROGATE_ESCAPE = re.compile(r"\\u[dD][89a-fA-F]")

# Migration k brings the schema from version k to k + 1. Append, never edit.
_MIGRATIONS: tuple[str, ...] = (
    """
    CREATE TABLE missions (
        id TEXT PRIMARY KEY,
        name TEXT NOT NULL,
        status TEXT NOT NULL,
        source TEXT NOT NULL,
        document TEXT NOT NULL,
        digest TEXT NOT NULL,
        idempotency_key TEXT UNIQUE,
        created_at REAL NOT NULL,
        updated_at REAL NOT NULL,
        attempts INTEGER NOT NULL DEFAULT 0,
        error TEXT,
        summary TEXT
    );
    CREATE INDEX missions_status ON missions(status, created_at);
    CREATE TABLE plans (
        mission_id TEXT PRIMARY KEY REFERENCES missions(id) ON DELETE CASCADE,
        document TEXT NOT NULL,
        created_at REAL NOT NULL
    );
    CREATE TABLE events (
        seq INTEGER PRIMARY KEY AUTOINCREMENT,
        mission_id TEXT NOT NULL REFERENCES missions(id) ON DELETE CASCADE,
        kind TEXT NOT NULL,
        data TEXT NOT NULL,
        created_at REAL NOT NULL
    );
    CREATE INDEX events_mission ON events(mission_id, seq);
    """,
    """
    CREATE TABLE reservations (
        mission_id TEXT NOT NULL REFERENCES missions(id) ON DELETE CASCADE,
        vehicle_id TEXT NOT NULL,
        instance TEXT NOT NULL,
        radius_m REAL NOT NULL,
        margin_m REAL NOT NULL,
        origin TEXT,
        trajectory TEXT NOT NULL,
        t_start REAL NOT NULL,
        t_end REAL,
        PRIMARY KEY (mission_id, vehicle_id)
    );
    CREATE INDEX reservations_end ON reservations(t_end);
    """,
    """
    ALTER TABLE missions ADD COLUMN owner TEXT;
    ALTER TABLE missions ADD COLUMN owner_epoch INTEGER;
    CREATE TABLE instances (
        instance TEXT PRIMARY KEY,
        epoch INTEGER NOT NULL,
        heartbeat_at REAL NOT NULL,
        lease_s REAL NOT NULL,
        started_at REAL NOT NULL
    );
    """,
    # several claims per vehicle ("flight"; "column-K": its take-off column while it climbs)
    """
    CREATE TABLE reservations_v4 (
        mission_id TEXT NOT NULL REFERENCES missions(id) ON DELETE CASCADE,
        vehicle_id TEXT NOT NULL,
        instance TEXT NOT NULL,
        radius_m REAL NOT NULL,
        margin_m REAL NOT NULL,
        origin TEXT,
        trajectory TEXT NOT NULL,
        t_start REAL NOT NULL,
        t_end REAL,
        part TEXT NOT NULL DEFAULT 'flight',
        PRIMARY KEY (mission_id, vehicle_id, part)
    );
    INSERT INTO reservations_v4 (mission_id, vehicle_id, instance, radius_m, margin_m, origin,
                                 trajectory, t_start, t_end, part)
        SELECT mission_id, vehicle_id, instance, radius_m, margin_m, origin, trajectory,
               t_start, t_end, 'flight' FROM reservations;
    DROP TABLE reservations;
    ALTER TABLE reservations_v4 RENAME TO reservations;
    CREATE INDEX reservations_end ON reservations(t_end);
    """,
)
SCHEMA_VERSION = len(_MIGRATIONS)


class StoreError(GcsError):
    """The database cannot be opened, or holds a schema newer than this code (503)."""

    http_status = 503


@dataclass(frozen=True)
class MissionRecord:
    """One row of `missions`, decoded."""

    id: str
    name: str
    status: str
    source: str
    document: dict
    digest: str
    idempotency_key: str | None
    created_at: float
    updated_at: float
    attempts: int
    error: dict | None
    summary: dict | None
    owner: str | None = None  # the instance planning or flying it

    def view(self) -> dict:
        """The public status object (HTTP `GET /v1/missions/{id}`, Zenoh status publication)."""
        return {
            "id": self.id, "name": self.name, "status": self.status, "source": self.source,
            "created_at": self.created_at, "updated_at": self.updated_at,
            "attempts": self.attempts, "error": self.error, "metrics": self.summary,
            "owner": self.owner,
        }


_COLUMNS = ("id, name, status, source, document, digest, idempotency_key, created_at, "
            "updated_at, attempts, error, summary, owner")


class _UnreadableError(Exception):
    """A stored JSON column that does not decode."""


def _scrub(obj: object) -> object:
    """`obj` with every lone surrogate in its strings replaced by U+FFFD."""
    if isinstance(obj, str):
        return obj.encode("utf-16", "surrogatepass").decode("utf-16", "replace")
    if isinstance(obj, list):
        return [_scrub(v) for v in obj]
    if isinstance(obj, dict):
        return {_scrub(k): _scrub(v) for k, v in obj.items()}
    return obj


def _loads(text: str | None) -> object:
    """Decode a stored JSON column so that it can always be served again: lone surrogates
    (stored before intake refused them) become U+FFFD; undecodable text raises _UnreadableError."""
    if text is None:
        return None
    try:
        obj = json.loads(text)
    except (ValueError, RecursionError) as exc:
        raise _UnreadableError(str(exc)) from None
    return _scrub(obj) if _SURROGATE_ESCAPE.search(text) else obj


def _record(row: tuple) -> MissionRecord:
    problems: list[str] = []

    def column(k: int, name: str, default: object) -> object:
        try:
            value = _loads(row[k]) if row[k] else None
        except _UnreadableError as exc:
            problems.append(f"{name} ({exc})")
            return default
        return value if value is not None else default

    document = column(4, "document", {})
    error = column(10, "error", None)
    summary = column(11, "summary", None)
    if problems:
        log.warning("unreadable stored columns", extra={"fields": {
            "mission_id": row[0], "columns": problems}})
        error = {"field": "document", "message": "this stored record is damaged: "
                 f"{', '.join(problems)} could not be read; delete the mission"}
    return MissionRecord(
        id=row[0], name=row[1], status=row[2], source=row[3],
        document=document if isinstance(document, dict) else {},
        digest=row[5], idempotency_key=row[6], created_at=row[7], updated_at=row[8],
        attempts=row[9], error=error if isinstance(error, dict) else None,
        summary=summary if isinstance(summary, dict) else None, owner=row[12],
    )


def check_database_file(path: Path) -> str | None:
    """Why the file at `path` is no database of ours to open (None: absent, or it looks sound).

    A zero-length file, a file without SQLite's header, a database that fails
    `PRAGMA quick_check` (a bad page, a truncated file) or one without our schema table.
    """
    if not path.exists():
        return None
    size = path.stat().st_size
    if size == 0:
        return (f"database {path} is an empty file (0 bytes), not a corridor-gcs database; "
                "move it away to start with a new one")
    with path.open("rb") as f:
        head = f.read(len(_SQLITE_HEADER))
    if head != _SQLITE_HEADER:
        return f"database {path} is not an SQLite database (its header is {head[:16]!r})"
    try:
        conn = sqlite3.connect(f"file:{path}?mode=ro", uri=True, timeout=10.0)
        try:
            rows = conn.execute("PRAGMA quick_check").fetchall()
            tables = {r[0] for r in conn.execute(
                "SELECT name FROM sqlite_master WHERE type = 'table'")}
        finally:
            conn.close()
    except sqlite3.Error as exc:
        return f"database {path} is damaged: {exc}"
    if rows != [("ok",)]:
        first = str(rows[0][0]).splitlines()[0] if rows else "no answer"
        return (f"database {path} is damaged (PRAGMA quick_check: {first}; {len(rows)} "
                "problem(s)); restore it from a backup or move it away")
    if tables and "schema_version" not in tables:
        return (f"database {path} is an SQLite database of something else (tables "
                f"{', '.join(sorted(tables)[:5])}), not corridor-gcs's")
    return None


def _dumps(obj: object) -> str:
    return json.dumps(obj, allow_nan=False, separators=(",", ":"))


class NotOwnerError(KeyError):
    """A write refused because this instance no longer owns the mission (its lease's epoch was
    superseded: another instance took the mission over). A KeyError, so callers that skip
    vanished missions skip fenced ones too."""


class _Exec(Protocol):
    def execute(self, sql: str, args: tuple | list = ...) -> Any: ...


#: statuses of a mission that an instance flies (its lease covers them)
FLYING_STATUSES = ("executing", "returning", "landing")


class SqlStore:
    """The repository's one interface, over a DB-API connection (`_tx`, `_read`).

    Subclasses say how to open a transaction (`_tx`: all-or-nothing, serialised against the
    other writers of this back-end), how to read (`_read`), and the database clock (`_now`).
    SQL is written once with `?` placeholders.
    """

    backend = ""
    _ORDER = "rowid"  # insertion order, the tie-break of equal created_at
    path: Path | None = None

    # -- back-end specifics
    @contextmanager
    def _tx(self) -> Iterator[_Exec]:  # pragma: no cover - abstract
        raise NotImplementedError
        yield

    @contextmanager
    def _read(self) -> Iterator[_Exec]:  # pragma: no cover - abstract
        raise NotImplementedError
        yield

    def _now(self, c: _Exec) -> float:
        """The database's clock (s since the epoch); leases are timed by it."""
        return time.time()

    def _migration_statements(self, script: str, index: int) -> list[str]:
        return [st for st in script.split(";") if st.strip()]

    def _lock_schema(self, c: _Exec) -> None:
        """Serialise concurrent migrations (several instances starting at once)."""

    def close(self) -> None:  # pragma: no cover - abstract
        raise NotImplementedError

    def ping(self) -> bool:  # pragma: no cover - abstract
        raise NotImplementedError

    @property
    def url(self) -> str:
        """Where the data lives (no password)."""
        return f"sqlite:///{self.path}"

    def _migrate(self) -> None:
        with self._tx() as c:
            self._lock_schema(c)
            c.execute("CREATE TABLE IF NOT EXISTS schema_version (version INTEGER NOT NULL)")
            row = c.execute("SELECT version FROM schema_version").fetchone()
            version = row[0] if row else 0
            if row is None:
                c.execute("INSERT INTO schema_version (version) VALUES (0)")
            if version > SCHEMA_VERSION:
                raise StoreError(f"database schema version {version} is newer than this "
                                 f"service ({SCHEMA_VERSION})")
            for k, script in enumerate(_MIGRATIONS[version:], start=version):
                for statement in self._migration_statements(script, k):
                    c.execute(statement)
            c.execute("UPDATE schema_version SET version = ?", (SCHEMA_VERSION,))

    def schema_version(self) -> int:
        """The schema version recorded in the database."""
        with self._read() as c:
            return int(c.execute("SELECT version FROM schema_version").fetchone()[0])

    # ------------------------------------------------------------------ missions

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
                row = c.execute(f"SELECT {_COLUMNS} FROM missions WHERE idempotency_key = ?",
                                (idempotency_key,)).fetchone()
                if row is not None:
                    old = _record(row)
                    if idempotency_ttl_s is None or now - old.created_at <= idempotency_ttl_s:
                        return old, False
                    c.execute("UPDATE missions SET idempotency_key = NULL WHERE id = ?",
                              (old.id,))
            c.execute(
                f"INSERT INTO missions ({_COLUMNS}) VALUES (?, ?, 'queued', ?, ?, ?, ?, ?, ?, 0,"
                " NULL, NULL, NULL)",
                (mission_id, name, source, _dumps(document), digest, idempotency_key, now, now),
            )
            self._event(c, mission_id, "status", {"status": "queued"}, now)
            row = c.execute(f"SELECT {_COLUMNS} FROM missions WHERE id = ?",
                            (mission_id,)).fetchone()
        return _record(row), True

    @staticmethod
    def _event(c: _Exec, mission_id: str, kind: str, data: dict, now: float) -> None:
        c.execute("INSERT INTO events (mission_id, kind, data, created_at) VALUES (?, ?, ?, ?)",
                  (mission_id, kind, _dumps(data), now))

    def _check_owner(self, c: _Exec, mission_id: str, owner: tuple[str, int]) -> None:
        """NotOwnerError unless `owner` (instance, epoch) holds its current lease and the
        mission is unowned or its own."""
        instance, epoch = owner
        row = c.execute("SELECT epoch FROM instances WHERE instance = ?", (instance,)).fetchone()
        if row is None or int(row[0]) != int(epoch):
            raise NotOwnerError(f"instance {instance} (epoch {epoch}) was fenced: its lease "
                                "was taken over")
        row = c.execute("SELECT m.owner, m.status, i.heartbeat_at + i.lease_s FROM missions m "
                        "LEFT JOIN instances i ON i.instance = m.owner WHERE m.id = ?",
                        (mission_id,)).fetchone()
        if row is not None and row[0] not in (None, instance) and row[1] in FLYING_STATUSES \
                and row[2] is not None and float(row[2]) >= self._now(c):
            raise NotOwnerError(f"mission {mission_id} is {row[1]} on instance {row[0]}")

    def set_status(self, mission_id: str, status: str, *, error: dict | None = None,
                   summary: dict | None = None, count_attempt: bool = False,
                   owner: tuple[str, int] | None = None) -> MissionRecord:
        """Move a mission to `status` (with its error or summary) and log the event.

        With `owner` (instance, lease epoch): only while that lease is current and the mission
        unowned or its own (else NotOwnerError, nothing written); the mission is then its."""
        now = time.time()
        with self._tx() as c:
            if owner is not None:
                self._check_owner(c, mission_id, owner)
                c.execute("UPDATE missions SET owner = ?, owner_epoch = ? WHERE id = ?",
                          (owner[0], int(owner[1]), mission_id))
            c.execute(
                "UPDATE missions SET status = ?, updated_at = ?, error = ?, "
                "summary = COALESCE(?, summary), attempts = attempts + ? WHERE id = ?",
                (status, now, _dumps(error) if error else None,
                 _dumps(summary) if summary else None, int(count_attempt), mission_id),
            )
            row = c.execute(f"SELECT {_COLUMNS} FROM missions WHERE id = ?",
                            (mission_id,)).fetchone()
            if row is None:
                raise KeyError(mission_id)
            self._event(c, mission_id, "status", {"status": status, "error": error}, now)
        return _record(row)

    def claim_for_planning(self, mission_id: str, instance: str, *,
                           count_attempt: bool) -> MissionRecord | None:
        """Mark a queued mission `planning` by `instance`, unless another got it first (then
        None): of several instances that hold the same queued mission, exactly one plans it."""
        now = time.time()
        with self._tx() as c:
            n = c.execute("UPDATE missions SET status = 'planning', updated_at = ?, error = NULL, "
                          "attempts = attempts + ?, owner = ? WHERE id = ? AND status = 'queued'",
                          (now, int(count_attempt), instance, mission_id)).rowcount
            if n != 1:
                return None
            self._event(c, mission_id, "status", {"status": "planning", "error": None}, now)
            row = c.execute(f"SELECT {_COLUMNS} FROM missions WHERE id = ?",
                            (mission_id,)).fetchone()
        return _record(row)

    def requeue(self, mission_id: str, planning_by: str | None) -> MissionRecord | None:
        """A mission left `planning` by `planning_by` (a dead or restarted instance) back to
        `queued`, unless someone moved it since (then None)."""
        now = time.time()
        with self._tx() as c:
            n = c.execute("UPDATE missions SET status = 'queued', updated_at = ?, owner = NULL "
                          "WHERE id = ? AND status = 'planning' AND COALESCE(owner, '') = ?",
                          (now, mission_id, planning_by or "")).rowcount
            if n != 1:
                return None
            self._event(c, mission_id, "status", {"status": "queued", "error": None}, now)
            row = c.execute(f"SELECT {_COLUMNS} FROM missions WHERE id = ?",
                            (mission_id,)).fetchone()
        return _record(row)

    def save_plan(self, mission_id: str, plan_doc: dict, summary: dict) -> MissionRecord:
        """Store the plan and mark the mission planned, in one transaction."""
        now = time.time()
        with self._tx() as c:
            c.execute("INSERT INTO plans (mission_id, document, created_at) VALUES (?, ?, ?) "
                      "ON CONFLICT (mission_id) DO UPDATE SET document = excluded.document, "
                      "created_at = excluded.created_at", (mission_id, _dumps(plan_doc), now))
            c.execute("UPDATE missions SET status = 'planned', updated_at = ?, error = NULL, "
                      "summary = ? WHERE id = ?", (now, _dumps(summary), mission_id))
            self._event(c, mission_id, "status", {"status": "planned"}, now)
            row = c.execute(f"SELECT {_COLUMNS} FROM missions WHERE id = ?",
                            (mission_id,)).fetchone()
        return _record(row)

    def save_plan_if_planning(self, mission_id: str, plan_doc: dict, summary: dict,
                              instance: str) -> MissionRecord | None:
        """`save_plan`, only while the mission is `planning` by `instance` (its claim); None,
        nothing written, when it is not: a late answer (a planner that answered twice, a
        paused station whose claim was given to another) never overwrites what came since."""
        now = time.time()
        with self._tx() as c:
            n = c.execute("UPDATE missions SET status = 'planned', updated_at = ?, error = NULL, "
                          "summary = ? WHERE id = ? AND status = 'planning' AND owner = ?",
                          (now, _dumps(summary), mission_id, instance)).rowcount
            if n != 1:
                return None
            c.execute("INSERT INTO plans (mission_id, document, created_at) VALUES (?, ?, ?) "
                      "ON CONFLICT (mission_id) DO UPDATE SET document = excluded.document, "
                      "created_at = excluded.created_at", (mission_id, _dumps(plan_doc), now))
            self._event(c, mission_id, "status", {"status": "planned"}, now)
            row = c.execute(f"SELECT {_COLUMNS} FROM missions WHERE id = ?",
                            (mission_id,)).fetchone()
        return _record(row)

    def fail_if_planning(self, mission_id: str, error: dict,
                         instance: str) -> MissionRecord | None:
        """Mark the mission `failed` with `error`, only while it is `planning` by `instance`
        (None, nothing written, otherwise: see `save_plan_if_planning`)."""
        now = time.time()
        with self._tx() as c:
            n = c.execute("UPDATE missions SET status = 'failed', updated_at = ?, error = ? "
                          "WHERE id = ? AND status = 'planning' AND owner = ?",
                          (now, _dumps(error), mission_id, instance)).rowcount
            if n != 1:
                return None
            self._event(c, mission_id, "status", {"status": "failed", "error": error}, now)
            row = c.execute(f"SELECT {_COLUMNS} FROM missions WHERE id = ?",
                            (mission_id,)).fetchone()
        return _record(row)

    def get(self, mission_id: str) -> MissionRecord | None:
        """One mission, or None."""
        with self._read() as c:
            row = c.execute(f"SELECT {_COLUMNS} FROM missions WHERE id = ?",
                            (mission_id,)).fetchone()
        return _record(row) if row else None

    def plan(self, mission_id: str) -> dict | None:
        """The stored plan document, or None (also when the stored one is damaged)."""
        with self._read() as c:
            row = c.execute("SELECT document FROM plans WHERE mission_id = ?",
                            (mission_id,)).fetchone()
        if not row:
            return None
        try:
            plan = _loads(row[0])
        except _UnreadableError as exc:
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
        sql = f"SELECT {_COLUMNS} FROM missions"
        args: tuple = ()
        if status is not None:
            sql += " WHERE status = ?"
            args = (status,)
        sql += f" ORDER BY created_at DESC, {self._ORDER} DESC LIMIT ?"
        with self._read() as c:
            rows = c.execute(sql, (*args, limit)).fetchall()
        return [_record(r) for r in rows]

    def unfinished(self, instance: str | None = None) -> builtins.list[MissionRecord]:
        """Missions left queued or planning (by a crash or a stop), oldest first. With
        `instance`: queued ones, and those planning by it, by no one or by an instance whose
        lease expired (another live instance's are its own business)."""
        sql = f"SELECT {_COLUMNS} FROM missions WHERE status IN ('queued', 'planning')"
        args: tuple = ()
        with self._read() as c:
            if instance is not None:
                now = self._now(c)
                sql += (" AND (status = 'queued' OR owner IS NULL OR owner = ? OR owner NOT IN "
                        "(SELECT instance FROM instances WHERE heartbeat_at + lease_s >= ?))")
                args = (instance, now)
            rows = c.execute(sql + f" ORDER BY created_at, {self._ORDER}", args).fetchall()
        return [_record(r) for r in rows]

    def owner(self, mission_id: str) -> tuple[str | None, int | None]:
        """(instance, epoch) recorded as the mission's owner."""
        with self._read() as c:
            row = c.execute("SELECT owner, owner_epoch FROM missions WHERE id = ?",
                            (mission_id,)).fetchone()
        return (row[0], row[1]) if row else (None, None)

    # ---------------------------------------------------------------- instance leases

    def register_instance(self, instance: str, lease_s: float) -> int:
        """Start (or restart) `instance`'s lease; returns its new epoch (one more than any
        before: a restarted instance fences its own previous life)."""
        with self._tx() as c:
            now = self._now(c)
            row = c.execute("SELECT epoch FROM instances WHERE instance = ?",
                            (instance,)).fetchone()
            epoch = 1 if row is None else int(row[0]) + 1
            if row is None:
                c.execute("INSERT INTO instances (instance, epoch, heartbeat_at, lease_s, "
                          "started_at) VALUES (?, ?, ?, ?, ?)",
                          (instance, epoch, now, float(lease_s), now))
            else:
                c.execute("UPDATE instances SET epoch = ?, heartbeat_at = ?, lease_s = ?, "
                          "started_at = ? WHERE instance = ?",
                          (epoch, now, float(lease_s), now, instance))
        return epoch

    def renew_lease(self, instance: str, epoch: int) -> bool:
        """Heartbeat: True while `instance` still holds the lease of `epoch` (False: it was
        fenced, another instance took its missions)."""
        with self._tx() as c:
            now = self._now(c)
            n = c.execute("UPDATE instances SET heartbeat_at = ? WHERE instance = ? AND "
                          "epoch = ?", (now, instance, int(epoch))).rowcount
        return n == 1

    def release_lease(self, instance: str, epoch: int) -> None:
        """A clean stop: the lease ends now (its missions may be taken at once)."""
        with self._tx() as c:
            c.execute("UPDATE instances SET heartbeat_at = 0 WHERE instance = ? AND epoch = ?",
                      (instance, int(epoch)))

    def instances(self) -> builtins.list[dict]:
        """Every instance's lease: instance, epoch, heartbeat_at, lease_s, started_at,
        expired (by the database clock), oldest first."""
        with self._read() as c:
            now = self._now(c)
            rows = c.execute("SELECT instance, epoch, heartbeat_at, lease_s, started_at FROM "
                             "instances ORDER BY started_at, instance").fetchall()
        return [{"instance": r[0], "epoch": int(r[1]), "heartbeat_at": float(r[2]),
                 "lease_s": float(r[3]), "started_at": float(r[4]),
                 "expired": float(r[2]) + float(r[3]) < now} for r in rows]

    def orphaned_flights(self) -> builtins.list[tuple[str, str, int]]:
        """(mission id, owner, owner's epoch) of flying missions whose owner's lease expired."""
        with self._read() as c:
            now = self._now(c)
            rows = c.execute(
                "SELECT m.id, m.owner, i.epoch FROM missions m JOIN instances i ON "
                "i.instance = m.owner WHERE m.status IN (?, ?, ?) AND "
                "i.heartbeat_at + i.lease_s < ? ORDER BY m.created_at",
                (*FLYING_STATUSES, now)).fetchall()
        return [(r[0], r[1], int(r[2])) for r in rows]

    def orphaned_plans(self, instance: str) -> builtins.list[tuple[str, str, str | None]]:
        """(id, status, owner) of every queued mission (any instance may plan it:
        `claim_for_planning` makes it once) and of those another instance left `planning`
        whose lease expired, oldest first."""
        with self._read() as c:
            now = self._now(c)
            rows = c.execute(
                "SELECT id, status, owner FROM missions WHERE status = 'queued' OR (status = "
                "'planning' AND owner IS NOT NULL AND owner <> ? AND owner NOT IN (SELECT "
                "instance FROM instances WHERE heartbeat_at + lease_s >= ?)) "
                f"ORDER BY created_at, {self._ORDER}", (instance, now)).fetchall()
        return [(r[0], r[1], r[2]) for r in rows]

    def take_over(self, dead: str, dead_epoch: int, instance: str,
                  epoch: int) -> builtins.list[str]:
        """Fence `dead` (its lease of `dead_epoch` expired: its epoch moves on, so nothing it
        writes is accepted any more) and make `instance` (epoch) the owner of every flying
        mission it owned, in one transaction; returns their ids ([] if its lease is not
        expired, or another instance took it first)."""
        with self._tx() as c:
            self._check_owner(c, "", (instance, epoch))
            now = self._now(c)
            n = c.execute("UPDATE instances SET epoch = epoch + 1 WHERE instance = ? AND "
                          "epoch = ? AND heartbeat_at + lease_s < ?",
                          (dead, int(dead_epoch), now)).rowcount
            if n != 1:
                return []
            rows = c.execute("SELECT id FROM missions WHERE owner = ? AND status IN (?, ?, ?) "
                             "ORDER BY created_at", (dead, *FLYING_STATUSES)).fetchall()
            ids = [r[0] for r in rows]
            for mid in ids:
                c.execute("UPDATE missions SET owner = ?, owner_epoch = ? WHERE id = ?",
                          (instance, int(epoch), mid))
                self._event(c, mid, "owner", {"from": dead, "to": instance}, now)
        return ids

    def adopt_flights(self, instance: str, epoch: int, from_owner: str | None = None
                      ) -> builtins.list[str]:
        """Make `instance` (epoch) the owner of the flying missions of `from_owner` (None:
        of everyone, for a store only one instance uses) — at start, before `recover`."""
        with self._tx() as c:
            self._check_owner(c, "", (instance, epoch))
            q = "SELECT id FROM missions WHERE status IN (?, ?, ?)"
            args: tuple = FLYING_STATUSES
            if from_owner is not None:
                q += " AND owner = ?"
                args = (*args, from_owner)
            ids = [r[0] for r in c.execute(q, args).fetchall()]
            for mid in ids:
                c.execute("UPDATE missions SET owner = ?, owner_epoch = ? WHERE id = ?",
                          (instance, int(epoch), mid))
        return ids

    # ---------------------------------------------------------------- airspace reservations
    _RES_COLUMNS = ("mission_id", "vehicle_id", "instance", "radius_m", "margin_m", "origin",
                    "trajectory", "t_start", "t_end", "part")

    def put_reservations(self, mission_id: str, rows: builtins.list[dict],
                         c: _Exec | None = None) -> None:
        """Replace every reservation of `mission_id` with `rows` (dicts of `_RES_COLUMNS`;
        `origin` and `trajectory` as JSON-able objects), in one transaction (`c`'s, when
        given: a ledger transaction, see `ledger`)."""
        if c is None:
            with self._tx() as tx:
                self.put_reservations(mission_id, rows, tx)
            return
        c.execute("DELETE FROM reservations WHERE mission_id = ?", (mission_id,))
        for r in rows:
            c.execute("INSERT INTO reservations (" + ", ".join(self._RES_COLUMNS) + ") "
                      "VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?)", (
                          mission_id, r["vehicle_id"], r["instance"], float(r["radius_m"]),
                          float(r["margin_m"]),
                          None if r["origin"] is None else _dumps(r["origin"]),
                          _dumps(r["trajectory"]), float(r["t_start"]),
                          None if r["t_end"] is None else float(r["t_end"]),
                          str(r.get("part", "flight"))))

    def reservations(self, active_at: float | None = None,
                     c: _Exec | None = None) -> builtins.list[dict]:
        """Reservations (dicts of `_RES_COLUMNS`, JSON decoded), those still open at
        `active_at` (t_end NULL or later) when given, oldest first."""
        if c is None:
            with self._read() as rc:
                return self.reservations(active_at, rc)
        q = "SELECT " + ", ".join(self._RES_COLUMNS) + " FROM reservations"
        args: tuple = ()
        if active_at is not None:
            q += " WHERE t_end IS NULL OR t_end > ?"
            args = (float(active_at),)
        rows = c.execute(q + " ORDER BY t_start, mission_id, vehicle_id, part", args).fetchall()
        out = []
        for row in rows:
            d = dict(zip(self._RES_COLUMNS, row, strict=True))
            d["origin"] = None if d["origin"] is None else json.loads(d["origin"])
            d["trajectory"] = json.loads(d["trajectory"])
            out.append(d)
        return out

    def claim_airspace(self, mission_id: str, rows: builtins.list[dict], instance: str,
                       epoch: int | None, c: _Exec) -> None:
        """Inside a ledger transaction `c`: NotOwnerError while another instance with a current
        lease holds open claims of the mission (it flies it), or when `instance`'s own lease
        (`epoch`) was taken over; else replace the mission's claims with `rows` and record
        `instance` as its owner."""
        if epoch is not None:
            self._check_owner(c, mission_id, (instance, epoch))
        row = c.execute(
            "SELECT r.instance, r.vehicle_id FROM reservations r JOIN instances i ON "
            "i.instance = r.instance WHERE r.mission_id = ? AND r.instance <> ? AND "
            "r.t_end IS NULL AND i.heartbeat_at + i.lease_s >= ? LIMIT 1",
            (mission_id, instance, self._now(c))).fetchone()
        if row is not None:
            raise NotOwnerError(f"mission {mission_id} is flown by instance {row[0]} (it "
                                f"holds vehicle {row[1]}'s claim); ask that instance")
        self.put_reservations(mission_id, rows, c)
        c.execute("UPDATE missions SET owner = ?, owner_epoch = ? WHERE id = ?",
                  (instance, epoch, mission_id))

    @contextmanager
    def ledger(self) -> Iterator[_Exec]:
        """A transaction that holds the site's ledger lock: no other instance decides a launch
        until it ends (SQLite: the database's write lock; PostgreSQL: an advisory lock).
        Blocks while another holds it: call it off the event loop."""
        with self._tx() as c:
            yield c

    def end_reservations(self, mission_id: str, t_end: float,
                         vehicle_id: str | None = None) -> None:
        """Close the open reservations of a mission (or of one of its vehicles) at `t_end`."""
        q = "UPDATE reservations SET t_end = ? WHERE mission_id = ? AND " \
            "(t_end IS NULL OR t_end > ?)"
        args: tuple = (float(t_end), mission_id, float(t_end))
        if vehicle_id is not None:
            q += " AND vehicle_id = ?"
            args += (vehicle_id,)
        with self._tx() as c:
            c.execute(q, args)

    def events(self, mission_id: str) -> builtins.list[dict]:
        """The mission's event log, oldest first."""
        with self._read() as c:
            rows = c.execute(
                "SELECT seq, kind, data, created_at FROM events WHERE mission_id = ? "
                "ORDER BY seq", (mission_id,)).fetchall()
        out = []
        for seq, kind, data, t in rows:
            try:
                value = _loads(data)
            except _UnreadableError:
                value = {"unreadable": True}
            out.append({"seq": seq, "kind": kind, "data": value, "created_at": t})
        return out


class Store(SqlStore):
    """The SQLite back-end. Open with `Store.open(data_dir)`; close with `close()`."""

    backend = "sqlite"

    def __init__(self, conn: sqlite3.Connection, path: Path) -> None:
        self._conn = conn
        self._lock = threading.RLock()
        self.path = path

    @classmethod
    def open(cls, data_dir: Path) -> Store:
        """Open (creating if needed) `data_dir/gcs.sqlite3`, in WAL mode, migrated."""
        data_dir.mkdir(parents=True, exist_ok=True)
        return cls.open_file(data_dir / DB_FILE)

    @classmethod
    def open_file(cls, path: Path) -> Store:
        """Open (creating if needed) the database file `path`, in WAL mode, migrated."""
        path.parent.mkdir(parents=True, exist_ok=True)
        problem = check_database_file(path)
        if problem:
            raise StoreError(problem)
        try:
            conn = sqlite3.connect(path, isolation_level=None, check_same_thread=False,
                                   timeout=10.0)
            # a damaged TEXT column (not UTF-8) reads as replacement characters, not an error
            conn.text_factory = lambda b: b.decode("utf-8", "replace")
            conn.execute("PRAGMA journal_mode=WAL")
            conn.execute("PRAGMA synchronous=FULL")
            conn.execute("PRAGMA foreign_keys=ON")
            store = cls(conn, path)
            store._migrate()
        except sqlite3.Error as exc:
            raise StoreError(f"cannot open database {path}: {exc}") from exc
        return store

    def close(self) -> None:
        """Close the connection (checkpointing the WAL)."""
        with self._lock:
            self._conn.close()

    @contextmanager
    def _tx(self) -> Iterator[_Exec]:
        with self._lock:
            self._conn.execute("BEGIN IMMEDIATE")
            try:
                yield self._conn
            except BaseException:
                self._conn.execute("ROLLBACK")
                raise
            self._conn.execute("COMMIT")

    @contextmanager
    def _read(self) -> Iterator[_Exec]:
        with self._lock:
            yield self._conn

    def ping(self) -> bool:
        """True when the database answers."""
        try:
            with self._lock:
                self._conn.execute("SELECT 1").fetchone()
        except sqlite3.Error:
            return False
        return True


def parse_database_url(url: str, data_dir: Path) -> tuple[str, str | Path]:
    """("sqlite", file path) or ("postgresql", URL) for the `database_url` setting; empty:
    SQLite in `data_dir`. ValueError naming the setting otherwise."""
    u = url.strip()
    if not u:
        return "sqlite", data_dir / DB_FILE
    if u.startswith("sqlite:///"):
        rest = u[len("sqlite:///"):]
        if not rest:
            raise ValueError("database_url: sqlite:/// needs a file path, e.g. "
                             "sqlite:///var/gcs.sqlite3")
        return "sqlite", Path(rest)  # sqlite:///rel/path, sqlite:////abs/path
    if u.startswith(("postgresql://", "postgres://")):
        return "postgresql", u
    raise ValueError(f"database_url: {u.split(':', 1)[0]!r} is not supported; use "
                     "sqlite:///path or postgresql://user@host:port/dbname")


def open_store(database_url: str, data_dir: Path, *, pool_size: int = 8) -> SqlStore:
    """The store the `database_url` setting names (see `parse_database_url`)."""
    kind, where = parse_database_url(database_url, data_dir)
    if kind == "sqlite":
        return Store.open_file(Path(where))
    from gcs_service.store_postgres import PostgresStore

    return PostgresStore.open(str(where), pool_size=pool_size)
