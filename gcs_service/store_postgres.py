"""The PostgreSQL back-end of the store (psycopg 3 and its connection pool).

Several service instances share one database: missions, plans, events, the airspace ledger and
the instances' leases. Same schema and migrations as SQLite (`gcs_service.store_schema.MIGRATIONS`,
translated: REAL → DOUBLE PRECISION, AUTOINCREMENT keys → BIGSERIAL, plus an insertion-order
column `missions.seq`), run under an advisory lock so that instances starting together
migrate once. Transactions are READ COMMITTED; the launch decision takes the site's ledger
lock (`ledger`: a transaction-scoped advisory lock), so two instances never interleave a
check and its reservation. Times of leases come from the database's clock.
"""

from __future__ import annotations

import re
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import psycopg
from psycopg import errors as pg_errors
from psycopg_pool import ConnectionPool, PoolTimeout

from gcs_service.store_missions import SqlStore
from gcs_service.store_records import Exec, MissionRecord, StoreError

SCHEMA_LOCK_KEY = 0x6763_7301  # advisory lock ids: schema migrations, the site's ledger
LEDGER_LOCK_KEY = 0x6763_7302
LEDGER_LOCK_TIMEOUT_S = 60.0


def redact(url: str) -> str:
    """`url` without its password."""
    return re.sub(r"(://[^:/@]*):[^@]*@", r"\1:***@", url)


def _translate(script: str) -> str:
    s = script.replace("INTEGER PRIMARY KEY AUTOINCREMENT", "BIGSERIAL PRIMARY KEY")
    return re.sub(r"\bREAL\b", "DOUBLE PRECISION", s)


class _PgExec:
    """A connection that takes the store's `?` placeholders."""

    def __init__(self, conn: psycopg.Connection) -> None:
        self.conn = conn

    def execute(self, sql: str, args: tuple | list = ()) -> Any:
        return self.conn.execute(sql.replace("?", "%s"), tuple(args) or None)


class PostgresStore(SqlStore):
    """The store on a PostgreSQL server. Open with `PostgresStore.open(url)`."""

    backend = "postgresql"
    _ORDER = "seq"

    def __init__(self, pool: ConnectionPool, url: str) -> None:
        self.pool = pool
        self._url = url

    @classmethod
    def open(cls, url: str, pool_size: int = 8, timeout_s: float = 10.0) -> PostgresStore:
        """Connect (a pool of up to `pool_size` connections) and migrate; StoreError naming
        the server (without its password) when it cannot be reached."""
        try:
            psycopg.connect(url, connect_timeout=max(1, int(timeout_s))).close()
        except psycopg.Error as exc:
            raise StoreError(f"cannot open database {redact(url)}: "
                             f"{str(exc).strip().splitlines()[0]}") from None
        pool = ConnectionPool(url, min_size=1, max_size=max(2, pool_size), open=False,
                              kwargs={"autocommit": True}, timeout=timeout_s,
                              name="gcs-store")
        try:
            pool.open(wait=True, timeout=timeout_s)
            store = cls(pool, url)
            store._migrate()
        except (psycopg.Error, PoolTimeout) as exc:
            pool.close()
            raise StoreError(f"cannot open database {redact(url)}: {exc}") from None
        except BaseException:
            pool.close()
            raise
        return store

    @property
    def url(self) -> str:
        return redact(self._url)

    def close(self) -> None:
        """Close every pooled connection."""
        self.pool.close()

    @contextmanager
    def _tx(self) -> Iterator[Exec]:
        with self.pool.connection() as conn, conn.transaction():
            yield _PgExec(conn)

    @contextmanager
    def _read(self) -> Iterator[Exec]:
        with self.pool.connection() as conn:
            yield _PgExec(conn)

    def _now(self, c: Exec) -> float:
        return float(c.execute("SELECT extract(epoch FROM clock_timestamp())").fetchone()[0])

    def _migration_statements(self, script: str, index: int) -> list[str]:
        out = super()._migration_statements(_translate(script), index)
        if index == 0:
            out.append("ALTER TABLE missions ADD COLUMN seq BIGSERIAL")
        return out

    def _lock_schema(self, c: Exec) -> None:
        c.execute("SELECT pg_advisory_xact_lock(?)", (SCHEMA_LOCK_KEY,))

    @contextmanager
    def ledger(self) -> Iterator[Exec]:
        """A transaction holding the site's ledger lock (advisory, released at its end);
        waits at most LEDGER_LOCK_TIMEOUT_S for another instance's decision."""
        with self._tx() as c:
            c.execute(f"SET LOCAL lock_timeout = '{int(LEDGER_LOCK_TIMEOUT_S * 1000)}ms'")
            c.execute("SELECT pg_advisory_xact_lock(?)", (LEDGER_LOCK_KEY,))
            yield c

    def ping(self) -> bool:
        try:
            with self._read() as c:
                c.execute("SELECT 1").fetchone()
        except (psycopg.Error, PoolTimeout):
            return False
        return True

    def create_mission(self, name: str, document: dict, digest: str, source: str,
                       idempotency_key: str | None,
                       idempotency_ttl_s: float | None = None) -> tuple[MissionRecord, bool]:
        # two instances inserting one new idempotency key at once: the second one's insert
        # violates the key's uniqueness; done again, it finds the first one's mission
        try:
            return super().create_mission(name, document, digest, source, idempotency_key,
                                          idempotency_ttl_s)
        except pg_errors.UniqueViolation:
            return super().create_mission(name, document, digest, source, idempotency_key,
                                          idempotency_ttl_s)
