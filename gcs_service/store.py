"""The mission repository: missions, plans, events, airspace reservations and instance leases.

One interface (`SqlStore`), two back-ends: `Store` on an embedded SQLite file (WAL; the
default, one service instance per file) and `PostgresStore` (`gcs_service.store_postgres`,
several instances on one database). `open_store(database_url, data_dir)` picks one from the
`database_url` setting (`sqlite:///path`, `postgresql://...`, or empty: SQLite in `data_dir`).

The store is split along its seams; import its public names from here:

| module | holds |
|---|---|
| `store_records` | `MissionRecord`, the JSON columns, `StoreError`, `NotOwnerError` |
| `store_schema` | the migrations (`SCHEMA_VERSION`), written for SQLite |
| `store_core` | back-end hooks, migration at open, event log, the guarded `_transition` |
| `store_missions` | `SqlStore`: missions and plans |
| `store_leases`, `store_airspace` | instance leases and takeover; the airspace ledger |
| `store_sqlite`, `store_postgres` | the two back-ends |

Every state change is one transaction that updates the mission and appends its event, so a
crash never leaves a half-written record. The schema is created or migrated at open time
(`schema_version` holds the applied version); both back-ends run the same migrations.
"""

from __future__ import annotations

from pathlib import Path

from gcs_service.store_missions import SqlStore
from gcs_service.store_records import (
    FLYING_STATUSES,
    MissionRecord,
    NotOwnerError,
    StoreError,
)
from gcs_service.store_schema import SCHEMA_VERSION
from gcs_service.store_sqlite import DB_FILE, Store, check_database_file

__all__ = ["DB_FILE", "FLYING_STATUSES", "SCHEMA_VERSION", "MissionRecord", "NotOwnerError",
           "SqlStore", "Store", "StoreError", "check_database_file", "open_store",
           "parse_database_url"]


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
