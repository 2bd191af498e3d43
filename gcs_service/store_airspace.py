"""The airspace ledger's rows: each flying mission's reservations (vehicle, radius, trajectory,
open or ended), and the claim of a mission's airspace under the site's ledger lock.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from contextlib import contextmanager

from gcs_service.store_core import StoreCore
from gcs_service.store_records import Exec, NotOwnerError, dumps


class AirspaceQueries(StoreCore):
    """The reservation queries of `SqlStore`."""

    _RES_COLUMNS = ("mission_id", "vehicle_id", "instance", "radius_m", "margin_m", "origin",
                    "trajectory", "t_start", "t_end", "part")

    def put_reservations(self, mission_id: str, rows: list[dict],
                         c: Exec | None = None) -> None:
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
                          None if r["origin"] is None else dumps(r["origin"]),
                          dumps(r["trajectory"]), float(r["t_start"]),
                          None if r["t_end"] is None else float(r["t_end"]),
                          str(r.get("part", "flight"))))

    def reservations(self, active_at: float | None = None,
                     c: Exec | None = None) -> list[dict]:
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

    def claim_airspace(self, mission_id: str, rows: list[dict], instance: str,
                       epoch: int | None, c: Exec) -> None:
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
    def ledger(self) -> Iterator[Exec]:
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

