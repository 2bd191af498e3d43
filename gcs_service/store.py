"""SQLite repository (WAL): missions, plans and events; survives restarts and `kill -9`.

Every state change is one transaction that updates the mission and appends its event, so a
crash never leaves a half-written record. The schema is created or migrated at open time
(`schema_version` holds the applied version). One connection, guarded by a lock; calls are short.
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
)
SCHEMA_VERSION = len(_MIGRATIONS)


class StoreError(Exception):
    """The database cannot be opened, or holds a schema newer than this code."""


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

    def view(self) -> dict:
        """The public status object (HTTP `GET /v1/missions/{id}`, Zenoh status publication)."""
        return {
            "id": self.id, "name": self.name, "status": self.status, "source": self.source,
            "created_at": self.created_at, "updated_at": self.updated_at,
            "attempts": self.attempts, "error": self.error, "metrics": self.summary,
        }


_COLUMNS = ("id, name, status, source, document, digest, idempotency_key, created_at, "
            "updated_at, attempts, error, summary")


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
        summary=summary if isinstance(summary, dict) else None,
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


class Store:
    """The mission repository. Open with `Store.open(data_dir)`; close with `close()`."""

    def __init__(self, conn: sqlite3.Connection, path: Path) -> None:
        self._conn = conn
        self._lock = threading.Lock()
        self.path = path

    @classmethod
    def open(cls, data_dir: Path) -> Store:
        """Open (creating if needed) `data_dir/gcs.sqlite3`, in WAL mode, migrated."""
        data_dir.mkdir(parents=True, exist_ok=True)
        path = data_dir / DB_FILE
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
    def _tx(self) -> Iterator[sqlite3.Connection]:
        with self._lock:
            self._conn.execute("BEGIN IMMEDIATE")
            try:
                yield self._conn
            except BaseException:
                self._conn.execute("ROLLBACK")
                raise
            self._conn.execute("COMMIT")

    def _migrate(self) -> None:
        with self._tx() as c:
            c.execute("CREATE TABLE IF NOT EXISTS schema_version (version INTEGER NOT NULL)")
            row = c.execute("SELECT version FROM schema_version").fetchone()
            version = row[0] if row else 0
            if row is None:
                c.execute("INSERT INTO schema_version (version) VALUES (0)")
            if version > SCHEMA_VERSION:
                raise StoreError(f"database schema version {version} is newer than this "
                                 f"service ({SCHEMA_VERSION})")
            for script in _MIGRATIONS[version:]:
                for statement in script.split(";"):
                    if statement.strip():
                        c.execute(statement)
            c.execute("UPDATE schema_version SET version = ?", (SCHEMA_VERSION,))

    def schema_version(self) -> int:
        """The schema version recorded in the database."""
        with self._lock:
            return int(self._conn.execute("SELECT version FROM schema_version").fetchone()[0])

    def ping(self) -> bool:
        """True when the database answers."""
        try:
            with self._lock:
                self._conn.execute("SELECT 1").fetchone()
        except sqlite3.Error:
            return False
        return True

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
                " NULL, NULL)",
                (mission_id, name, source, _dumps(document), digest, idempotency_key, now, now),
            )
            self._event(c, mission_id, "status", {"status": "queued"}, now)
            row = c.execute(f"SELECT {_COLUMNS} FROM missions WHERE id = ?",
                            (mission_id,)).fetchone()
        return _record(row), True

    @staticmethod
    def _event(c: sqlite3.Connection, mission_id: str, kind: str, data: dict, now: float) -> None:
        c.execute("INSERT INTO events (mission_id, kind, data, created_at) VALUES (?, ?, ?, ?)",
                  (mission_id, kind, _dumps(data), now))

    def set_status(self, mission_id: str, status: str, *, error: dict | None = None,
                   summary: dict | None = None, count_attempt: bool = False) -> MissionRecord:
        """Move a mission to `status` (with its error or summary) and log the event."""
        now = time.time()
        with self._tx() as c:
            c.execute(
                "UPDATE missions SET status = ?, updated_at = ?, error = ?, "
                "summary = COALESCE(?, summary), attempts = attempts + ? WHERE id = ?",
                (status, now, _dumps(error) if error else None,
                 _dumps(summary) if summary else None, int(count_attempt), mission_id),
            )
            self._event(c, mission_id, "status", {"status": status, "error": error}, now)
            row = c.execute(f"SELECT {_COLUMNS} FROM missions WHERE id = ?",
                            (mission_id,)).fetchone()
        if row is None:
            raise KeyError(mission_id)
        return _record(row)

    def save_plan(self, mission_id: str, plan_doc: dict, summary: dict) -> MissionRecord:
        """Store the plan and mark the mission planned, in one transaction."""
        now = time.time()
        with self._tx() as c:
            c.execute("INSERT OR REPLACE INTO plans (mission_id, document, created_at) "
                      "VALUES (?, ?, ?)", (mission_id, _dumps(plan_doc), now))
            c.execute("UPDATE missions SET status = 'planned', updated_at = ?, error = NULL, "
                      "summary = ? WHERE id = ?", (now, _dumps(summary), mission_id))
            self._event(c, mission_id, "status", {"status": "planned"}, now)
            row = c.execute(f"SELECT {_COLUMNS} FROM missions WHERE id = ?",
                            (mission_id,)).fetchone()
        return _record(row)

    def get(self, mission_id: str) -> MissionRecord | None:
        """One mission, or None."""
        with self._lock:
            row = self._conn.execute(f"SELECT {_COLUMNS} FROM missions WHERE id = ?",
                                     (mission_id,)).fetchone()
        return _record(row) if row else None

    def plan(self, mission_id: str) -> dict | None:
        """The stored plan document, or None (also when the stored one is damaged)."""
        with self._lock:
            row = self._conn.execute("SELECT document FROM plans WHERE mission_id = ?",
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
            gone = c.execute("DELETE FROM missions WHERE id = ?", (mission_id,)).rowcount
        return gone > 0

    def list(self, limit: int = 100, status: str | None = None) -> list[MissionRecord]:
        """Missions, newest first."""
        sql = f"SELECT {_COLUMNS} FROM missions"
        args: tuple = ()
        if status is not None:
            sql += " WHERE status = ?"
            args = (status,)
        sql += " ORDER BY created_at DESC, rowid DESC LIMIT ?"
        with self._lock:
            rows = self._conn.execute(sql, (*args, limit)).fetchall()
        return [_record(r) for r in rows]

    def unfinished(self) -> list[MissionRecord]:
        """Missions left queued or planning (by a crash or a stop), oldest first."""
        with self._lock:
            rows = self._conn.execute(
                f"SELECT {_COLUMNS} FROM missions WHERE status IN ('queued', 'planning') "
                "ORDER BY created_at, rowid").fetchall()
        return [_record(r) for r in rows]

    # ---------------------------------------------------------------- airspace reservations
    _RES_COLUMNS = ("mission_id", "vehicle_id", "instance", "radius_m", "margin_m", "origin",
                    "trajectory", "t_start", "t_end")

    def put_reservations(self, mission_id: str, rows: builtins.list[dict]) -> None:
        """Replace every reservation of `mission_id` with `rows` (dicts of `_RES_COLUMNS`;
        `origin` and `trajectory` as JSON-able objects), in one transaction."""
        with self._tx() as c:
            c.execute("DELETE FROM reservations WHERE mission_id = ?", (mission_id,))
            for r in rows:
                c.execute("INSERT INTO reservations VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)", (
                    mission_id, r["vehicle_id"], r["instance"], float(r["radius_m"]),
                    float(r["margin_m"]), None if r["origin"] is None else _dumps(r["origin"]),
                    _dumps(r["trajectory"]), float(r["t_start"]),
                    None if r["t_end"] is None else float(r["t_end"])))

    def reservations(self, active_at: float | None = None) -> builtins.list[dict]:
        """Reservations (dicts of `_RES_COLUMNS`, JSON decoded), those still open at
        `active_at` (t_end NULL or later) when given, oldest first."""
        q = "SELECT " + ", ".join(self._RES_COLUMNS) + " FROM reservations"
        args: tuple = ()
        if active_at is not None:
            q += " WHERE t_end IS NULL OR t_end > ?"
            args = (float(active_at),)
        with self._lock:
            rows = self._conn.execute(q + " ORDER BY t_start, mission_id, vehicle_id",
                                      args).fetchall()
        out = []
        for row in rows:
            d = dict(zip(self._RES_COLUMNS, row, strict=True))
            d["origin"] = None if d["origin"] is None else json.loads(d["origin"])
            d["trajectory"] = json.loads(d["trajectory"])
            out.append(d)
        return out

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

    def events(self, mission_id: str) -> list[dict]:
        """The mission's event log, oldest first."""
        with self._lock:
            rows = self._conn.execute(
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
