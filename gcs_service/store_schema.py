"""The store's schema: its migrations, written once for SQLite (PostgreSQL translates them).

Migration k brings the schema from version k to k + 1; `schema_version` in the database holds
the applied version. Append, never edit.
"""

from __future__ import annotations

MIGRATIONS: tuple[str, ...] = (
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
SCHEMA_VERSION = len(MIGRATIONS)
