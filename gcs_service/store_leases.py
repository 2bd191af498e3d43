"""Instance leases: each service instance's heartbeat in the shared database, the epochs that
fence an instance whose lease was taken over, and the takeover of its missions.

Leases are timed by the database's clock (`_now`), so instances on different machines agree.
"""

from __future__ import annotations

from gcs_service.store_core import StoreCore
from gcs_service.store_records import FLYING_STATUSES


class LeaseQueries(StoreCore):
    """The lease and takeover queries of `SqlStore`."""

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

    def instances(self) -> list[dict]:
        """Every instance's lease: instance, epoch, heartbeat_at, lease_s, started_at,
        expired (by the database clock), oldest first."""
        with self._read() as c:
            now = self._now(c)
            rows = c.execute("SELECT instance, epoch, heartbeat_at, lease_s, started_at FROM "
                             "instances ORDER BY started_at, instance").fetchall()
        return [{"instance": r[0], "epoch": int(r[1]), "heartbeat_at": float(r[2]),
                 "lease_s": float(r[3]), "started_at": float(r[4]),
                 "expired": float(r[2]) + float(r[3]) < now} for r in rows]

    def orphaned_flights(self) -> list[tuple[str, str, int]]:
        """(mission id, owner, owner's epoch) of flying missions whose owner's lease expired."""
        with self._read() as c:
            now = self._now(c)
            rows = c.execute(
                "SELECT m.id, m.owner, i.epoch FROM missions m JOIN instances i ON "
                "i.instance = m.owner WHERE m.status IN (?, ?, ?) AND "
                "i.heartbeat_at + i.lease_s < ? ORDER BY m.created_at",
                (*FLYING_STATUSES, now)).fetchall()
        return [(r[0], r[1], int(r[2])) for r in rows]

    def orphaned_plans(self, instance: str) -> list[tuple[str, str, str | None]]:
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
                  epoch: int) -> list[str]:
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
                      ) -> list[str]:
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

