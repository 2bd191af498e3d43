"""This instance's lease on the missions it flies, and the fence that stops a superseded owner.

The lease is a heartbeat row in the store's `instances` table with an *epoch*. The instance
renews it every ``lease_s / 4``; another instance may take its flights over once ``lease_s``
passed (by the database's clock) since the last renewal — and the taker moves the epoch on, so
every later renewal or fenced write of the old owner fails (`gcs_service.takeover`).

Fencing, two layers:

* **Commands** (`FencedLink`): every command a vehicle link would send (setpoints, modes,
  arm, take-off, hold, land) first asks `Lease.check()`. Inside the locally known validity
  (``renewal sent + VALID_FRACTION · lease_s``, monotonic clock) it passes at once; past it —
  the process was paused (SIGSTOP), starved or cut off from the database — it renews
  synchronously before sending: if the epoch moved on (taken over) or the database cannot
  confirm it, `FencedError` and nothing is sent. A paused owner that wakes up after a takeover
  therefore sends not one setpoint more; one that merely stalled (nobody took over) goes on.
* **Records** (`OwnedStore`): status writes of the execution carry (instance, epoch) and are
  refused by the database (`NotOwnerError`) once the epoch moved on; its writes to the ledger
  pass `Lease.check()` (a launch decision checks the epoch inside its transaction).

The taker waits ``lease_s`` after the last renewal as the database recorded it; the owner
stopped trusting that renewal after ``VALID_FRACTION · lease_s`` counted from *before* it was
sent, so the two never overlap (clocks that run at the same rate; no clock offset matters).
"""

from __future__ import annotations

import asyncio
import logging
import math
import threading
import time
from collections.abc import Callable
from typing import Any

from gcs_service.links.base import LinkError
from gcs_service.store import SqlStore

log = logging.getLogger("gcs_service.lease")

VALID_FRACTION = 0.8
RENEW_FRACTION = 0.25
#: the VehicleLink methods that command the vehicle (everything else reads or connects)
COMMANDS = frozenset({"arm", "takeoff", "set_mode", "hold", "land", "return_home",
                      "send_setpoint", "send_setpoint_nowait", "command"})


class FencedError(LinkError):
    """This instance no longer holds its lease: another took its missions over (or the
    database could not confirm the lease). Nothing was sent (409: not this instance's)."""

    http_status = 409


class Lease:
    """The lease of `instance` in `store`, `lease_s` wall seconds long."""

    def __init__(self, store: SqlStore, instance: str, lease_s: float,
                 monotonic: Callable[[], float] = time.monotonic) -> None:
        self.store = store
        self.instance = instance
        self.lease_s = float(lease_s)
        self.epoch: int | None = None
        self.fenced = False
        self.valid_until = -math.inf
        self.renewals = 0
        self.refused = 0  # commands refused by the fence
        self._monotonic = monotonic
        self._lock = threading.Lock()
        self._last_attempt = -math.inf
        self.on_fenced: list[Callable[[], None]] = []

    def acquire(self) -> int:
        """Register (a new epoch: an earlier life of this instance name is fenced)."""
        t = self._monotonic()
        self.epoch = self.store.register_instance(self.instance, self.lease_s)
        self.valid_until = t + VALID_FRACTION * self.lease_s
        self.fenced = False
        log.info("lease acquired", extra={"fields": {
            "instance": self.instance, "epoch": self.epoch, "lease_s": self.lease_s}})
        return self.epoch

    @property
    def owner(self) -> tuple[str, int] | None:
        """(instance, epoch) while the lease is held."""
        return None if self.epoch is None else (self.instance, self.epoch)

    def renew(self) -> bool:
        """One heartbeat; False once fenced (then for good)."""
        if self.epoch is None or self.fenced:
            return False
        with self._lock:
            t = self._monotonic()
            self._last_attempt = t
            try:
                ok = self.store.renew_lease(self.instance, self.epoch)
            except Exception as exc:  # the database is unreachable: the lease is not renewed
                log.warning("lease not renewed", extra={"fields": {
                    "instance": self.instance, "reason": str(exc)[:200]}})
                return True  # not known to be fenced; `check` refuses once it runs out
            if ok:
                self.valid_until = max(self.valid_until, t + VALID_FRACTION * self.lease_s)
                self.renewals += 1
                return True
            self._fence()
            return False

    def _fence(self) -> None:
        if not self.fenced:
            self.fenced = True
            log.error("lease lost: another instance took this instance's missions over; "
                      "no further command is sent", extra={"fields": {
                          "instance": self.instance, "epoch": self.epoch}})
            for cb in list(self.on_fenced):
                try:
                    cb()
                except Exception:  # pragma: no cover - a callback's own bug
                    log.exception("on_fenced callback failed")

    def check(self, vehicle_id: str = "", what: str = "command") -> None:
        """Return if this instance may command now, else FencedError (see the module)."""
        if not self.fenced and self._monotonic() < self.valid_until:
            return
        if not self.fenced and \
                self._monotonic() - self._last_attempt >= RENEW_FRACTION * self.lease_s:
            self.renew()  # past the known validity: ask the database before sending (at most
            # once per renewal period: an unreachable database must not stall every command)
        if self.fenced or self._monotonic() >= self.valid_until:
            self.refused += 1
            why = "taken over by another instance" if self.fenced else \
                "the lease could not be renewed in time"
            raise FencedError(f"{vehicle_id}: {what} not sent: this instance "
                              f"({self.instance}, epoch {self.epoch}) lost its lease ({why})")

    def release(self) -> None:
        """A clean stop: end the lease now."""
        if self.epoch is not None and not self.fenced:
            try:
                self.store.release_lease(self.instance, self.epoch)
            except Exception:  # pragma: no cover - the database is gone anyway
                log.warning("lease not released")

    async def run(self) -> None:
        """Renew every RENEW_FRACTION · lease_s until fenced or cancelled."""
        period = RENEW_FRACTION * self.lease_s
        while not self.fenced:
            await asyncio.sleep(period)
            await asyncio.to_thread(self.renew)


class FencedLink:
    """A VehicleLink whose commands pass `Lease.check()` first; everything else (telemetry,
    connect, close, attributes) is the wrapped link's."""

    def __init__(self, inner: Any, lease: Lease) -> None:
        object.__setattr__(self, "_inner", inner)
        object.__setattr__(self, "_lease", lease)

    def __getattr__(self, name: str) -> Any:
        attr = getattr(self._inner, name)
        if name not in COMMANDS:
            return attr
        lease, inner = self._lease, self._inner
        if name == "send_setpoint_nowait":
            def send_nowait(*args: Any, **kw: Any) -> Any:
                lease.check(inner.vehicle_id, "setpoint")
                return attr(*args, **kw)
            return send_nowait

        async def commanded(*args: Any, **kw: Any) -> Any:
            lease.check(inner.vehicle_id, name)
            return await attr(*args, **kw)
        return commanded

    def __setattr__(self, name: str, value: Any) -> None:
        setattr(self._inner, name, value)


def fenced_link_factory(lease: Lease, inner: Callable[..., Any]) -> Callable[..., Any]:
    """A link factory (like `gcs_service.links.make_link`) whose links are fenced by `lease`."""
    def make(*args: Any, **kw: Any) -> FencedLink:
        return FencedLink(inner(*args, **kw), lease)
    return make


class OwnedStore:
    """The store as the execution sees it: its status writes carry this instance's lease, so
    the database refuses them once another instance took the mission over."""

    def __init__(self, store: SqlStore, lease: Lease) -> None:
        self._store = store
        self._lease = lease

    def __getattr__(self, name: str) -> Any:
        return getattr(self._store, name)

    def set_status(self, mission_id: str, status: str, **kw: Any) -> Any:
        return self._store.set_status(mission_id, status, owner=self._lease.owner, **kw)

    def put_reservations(self, mission_id: str, rows: list[dict], c: Any = None) -> None:
        if c is None:  # a ledger transaction (`c`) checks the epoch in the database itself
            self._lease.check(mission_id, "reservation")
        self._store.put_reservations(mission_id, rows, c)

    def end_reservations(self, mission_id: str, t_end: float,
                         vehicle_id: str | None = None) -> None:
        self._lease.check(mission_id, "reservation")
        self._store.end_reservations(mission_id, t_end, vehicle_id)
