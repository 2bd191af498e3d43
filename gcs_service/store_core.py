"""The store's core: the back-end hooks, the migration at open time, the event log and the one
guarded transition every status change goes through.

A back-end (`Store` on SQLite, `PostgresStore`) says how to open a transaction (`_tx`:
all-or-nothing, serialised against the other writers), how to read (`_read`) and whose clock
times the leases (`_now`). SQL is written once with `?` placeholders.
"""

from __future__ import annotations

import time
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path
from typing import NamedTuple

from gcs_service.store_records import (
    COLUMNS,
    FLYING_STATUSES,
    Exec,
    MissionRecord,
    NotOwnerError,
    StoreError,
    UnreadableError,
    dumps,
    loads,
    record,
)
from gcs_service.store_schema import MIGRATIONS, SCHEMA_VERSION


class Sql(NamedTuple):
    """A column's new value as an SQL expression with its own `?` arguments, for
    `_transition(columns=...)` (e.g. `Sql("attempts + ?", (1,))`)."""

    expr: str
    args: tuple = ()


class StoreCore:
    """What every query of the store stands on; see the module docstring."""

    backend = ""
    _ORDER = "rowid"  # insertion order, the tie-break of equal created_at
    path: Path | None = None

    # -- back-end specifics
    @contextmanager
    def _tx(self) -> Iterator[Exec]:  # pragma: no cover - abstract
        raise NotImplementedError
        yield

    @contextmanager
    def _read(self) -> Iterator[Exec]:  # pragma: no cover - abstract
        raise NotImplementedError
        yield

    def _now(self, c: Exec) -> float:
        """The database's clock (s since the epoch); leases are timed by it."""
        return time.time()

    def _migration_statements(self, script: str, index: int) -> list[str]:
        return [st for st in script.split(";") if st.strip()]

    def _lock_schema(self, c: Exec) -> None:
        """Serialise concurrent migrations (several instances starting at once)."""

    def close(self) -> None:  # pragma: no cover - abstract
        raise NotImplementedError

    def ping(self) -> bool:  # pragma: no cover - abstract
        raise NotImplementedError

    @property
    def url(self) -> str:
        """Where the data lives (no password)."""
        return f"sqlite:///{self.path}"

    # -- schema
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
            for k, script in enumerate(MIGRATIONS[version:], start=version):
                for statement in self._migration_statements(script, k):
                    c.execute(statement)
            c.execute("UPDATE schema_version SET version = ?", (SCHEMA_VERSION,))

    def schema_version(self) -> int:
        """The schema version recorded in the database."""
        with self._read() as c:
            return int(c.execute("SELECT version FROM schema_version").fetchone()[0])

    # -- rows, events and the guarded transition
    @staticmethod
    def _row(c: Exec, mission_id: str) -> MissionRecord | None:
        row = c.execute(f"SELECT {COLUMNS} FROM missions WHERE id = ?",
                        (mission_id,)).fetchone()
        return record(row) if row else None

    @staticmethod
    def _event(c: Exec, mission_id: str, kind: str, data: dict, now: float) -> None:
        c.execute("INSERT INTO events (mission_id, kind, data, created_at) VALUES (?, ?, ?, ?)",
                  (mission_id, kind, dumps(data), now))

    def _transition(self, c: Exec, mission_id: str, status: str, *, now: float,
                    event: dict, columns: Mapping[str, object] | None = None,
                    where: str = "", where_args: tuple = ()) -> MissionRecord | None:
        """Inside transaction `c`: move the mission to `status` (and `columns`: name → value,
        or an `Sql` expression) only while `where` (an SQL condition with `where_args`) holds;
        None, nothing written, when no row matched; else log the status `event` and return
        the row as it now is."""
        assigns = ["status = ?", "updated_at = ?"]
        args: list[object] = [status, now]
        for name, value in (columns or {}).items():
            if isinstance(value, Sql):
                assigns.append(f"{name} = {value.expr}")
                args.extend(value.args)
            else:
                assigns.append(f"{name} = ?")
                args.append(value)
        sql = f"UPDATE missions SET {', '.join(assigns)} WHERE id = ?"
        args.append(mission_id)
        if where:
            sql += f" AND {where}"
            args.extend(where_args)
        if c.execute(sql, args).rowcount != 1:
            return None
        self._event(c, mission_id, "status", event, now)
        return self._row(c, mission_id)

    def _check_owner(self, c: Exec, mission_id: str, owner: tuple[str, int]) -> None:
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

    def events(self, mission_id: str) -> list[dict]:
        """The mission's event log, oldest first."""
        with self._read() as c:
            rows = c.execute(
                "SELECT seq, kind, data, created_at FROM events WHERE mission_id = ? "
                "ORDER BY seq", (mission_id,)).fetchall()
        out = []
        for seq, kind, data, t in rows:
            try:
                value = loads(data)
            except UnreadableError:
                value = {"unreadable": True}
            out.append({"seq": seq, "kind": kind, "data": value, "created_at": t})
        return out
