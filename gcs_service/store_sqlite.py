"""The SQLite back-end of the store: one file per service instance, WAL, one connection guarded
by a lock (calls are short), and the check that a file is a sound database of ours.
"""

from __future__ import annotations

import sqlite3
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from gcs_service.store_missions import SqlStore
from gcs_service.store_records import Exec, StoreError

DB_FILE = "gcs.sqlite3"
_SQLITE_HEADER = b"SQLite format 3\x00"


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
    def _tx(self) -> Iterator[Exec]:
        with self._lock:
            self._conn.execute("BEGIN IMMEDIATE")
            try:
                yield self._conn
            except BaseException:
                self._conn.execute("ROLLBACK")
                raise
            self._conn.execute("COMMIT")

    @contextmanager
    def _read(self) -> Iterator[Exec]:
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
