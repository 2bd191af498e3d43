"""The airspace ledger: every flying vehicle's 4-D reservation, and the launch check against it.

A reservation is one vehicle's certified trajectory placed on the ledger's clock, with its
radius and its mission's safety margin: from the trajectory's first instant until ``t_end_s``
(None = open: the vehicle holds the trajectory's last point until the reservation is ended,
e.g. when it lands). Missions are placed in one service-wide frame by their geodetic
``origin`` (flat-earth offset between origins, the same projection as the frames); missions
without an origin are taken to share the service's local frame.

A launch is granted only if every leg of the new mission keeps r_i + r_j + max(margins) from
every active reservation at every instant, certified exactly (`min_separation` over the overlap
of the two time spans, hovering included). `first_conflict` names the mission and vehicle in the
way; `earliest_delay` finds the smallest delay (on a `step_s` grid, each candidate certified
exactly) after which the mission is separated from everything reserved.

Ledger clock: ``time.time() * time_scale`` seconds (vehicle seconds since the epoch; persists
across restarts; instances that share a ledger need synchronised clocks, e.g. NTP).
Reservations live in the store (`SqlStore.put_reservations`) and carry the instance that made
them. A launch's check and its reservation happen inside `Airspace.decision()`: this instance's
lock and, on a shared database (PostgreSQL), one transaction holding the site's ledger lock, so
no two launches — of this instance or of any other on the same database — interleave.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import time
from collections.abc import AsyncIterator, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from gcs_service.errors import ServiceError
from gcs_service.store import NotOwnerError, SqlStore
from planning_core.certify import min_separation
from planning_core.geodesy import Geodetic, ned_from_geodetic
from planning_core.trajectory import PiecewisePolynomial

CERT_TOL = 1e-6


@dataclass(frozen=True, eq=False)
class Reservation:
    """One vehicle's claim on the airspace; trajectory in its mission's ENU, times on the
    ledger clock (s)."""

    mission_id: str
    vehicle_id: str
    radius_m: float
    margin_m: float
    origin: Geodetic | None
    trajectory: PiecewisePolynomial
    t_end_s: float | None = None
    instance: str = ""
    #: which of the vehicle's claims: "flight" (its timeline, hold spot) or "column-K" (a
    #: sphere of its take-off column while it climbs)
    part: str = "flight"

    @property
    def t_start_s(self) -> float:
        return self.trajectory.t0_s

    def shifted(self, dt_s: float) -> Reservation:
        """The same claim `dt_s` later."""
        tr = self.trajectory
        return Reservation(self.mission_id, self.vehicle_id, self.radius_m, self.margin_m,
                           self.origin, PiecewisePolynomial(tr.durations_s, tr.coefficients,
                                                            tr.t0_s + dt_s),
                           None if self.t_end_s is None else self.t_end_s + dt_s, self.instance,
                           self.part)

    def to_row(self) -> dict:
        """The store's row (see `Store.put_reservations`)."""
        o = self.origin
        return {"vehicle_id": self.vehicle_id, "instance": self.instance,
                "radius_m": self.radius_m, "margin_m": self.margin_m,
                "origin": None if o is None else {"lat_deg": o.lat_deg, "lon_deg": o.lon_deg,
                                                  "alt_m": o.alt_m},
                "trajectory": self.trajectory.to_json(), "t_start": self.t_start_s,
                "t_end": self.t_end_s, "part": self.part}

    @classmethod
    def from_row(cls, row: dict) -> Reservation:
        o = row["origin"]
        return cls(row["mission_id"], row["vehicle_id"], float(row["radius_m"]),
                   float(row["margin_m"]), None if o is None else Geodetic.from_json(o),
                   PiecewisePolynomial.from_json(row["trajectory"]),
                   None if row["t_end"] is None else float(row["t_end"]), row["instance"],
                   row.get("part") or "flight")


def hover(point_m: np.ndarray | Sequence[float], t_start_s: float) -> PiecewisePolynomial:
    """A trajectory that holds `point_m` (3,) from `t_start_s` (one constant piece)."""
    c = np.zeros((1, 3, 6))
    c[0, :, 0] = point_m
    return PiecewisePolynomial(np.array([1e-3]), c, t_start_s)


COLUMN_STEP_M = 0.5  # a take-off column is claimed as spheres this far apart (at most)


def column_claims(mission_id: str, vehicle_id: str, radius_m: float, margin_m: float,
                  origin: Geodetic | None, bottom_m: np.ndarray | Sequence[float],
                  top_m: np.ndarray | Sequence[float], t_start_s: float, t_end_s: float,
                  instance: str = "") -> list[Reservation]:
    """The claims of a vertical take-off column (mission ENU `bottom_m` → `top_m`) from
    `t_start_s` to `t_end_s`: n = ceil(height / COLUMN_STEP_M) spheres centred along it, each
    of radius ``radius_m + height / (2 n)`` — together they cover every point the vehicle can
    be at while it climbs, whatever its speed. None for a column shorter than a millimetre."""
    lo, hi = np.asarray(bottom_m, float), np.asarray(top_m, float)
    height = float(hi[2] - lo[2])
    if height < 1e-3 or t_end_s <= t_start_s:
        return []
    n = max(1, math.ceil(height / COLUMN_STEP_M))
    out = []
    for k in range(n):
        centre = lo + (k + 0.5) / n * (hi - lo)
        out.append(Reservation(mission_id, vehicle_id, radius_m + height / (2 * n), margin_m,
                               origin, hover(centre, t_start_s), t_end_s, instance,
                               f"column-{k}"))
    return out


def segment_claims(mission_id: str, vehicle_id: str, radius_m: float, margin_m: float,
                   origin: Geodetic | None, a_m: np.ndarray | Sequence[float],
                   b_m: np.ndarray | Sequence[float], t_start_s: float, t_end_s: float,
                   instance: str = "", part: str = "brake") -> list[Reservation]:
    """The claims of a straight move `a_m` → `b_m` (mission ENU, any direction, e.g. a vehicle
    braking to its hold spot) from `t_start_s` to `t_end_s`: spheres at most COLUMN_STEP_M
    apart along it whose radii cover every point of the segment (as `column_claims`); none for
    a segment shorter than a millimetre."""
    lo, hi = np.asarray(a_m, float), np.asarray(b_m, float)
    length = float(np.linalg.norm(hi - lo))
    if length < 1e-3 or t_end_s <= t_start_s:
        return []
    n = max(1, math.ceil(length / COLUMN_STEP_M))
    return [Reservation(mission_id, vehicle_id, radius_m + length / (2 * n), margin_m, origin,
                        hover(lo + (k + 0.5) / n * (hi - lo), t_start_s), t_end_s, instance,
                        f"{part}-{k}") for k in range(n)]


def _offset_enu_m(frm: Geodetic | None, to: Geodetic | None) -> np.ndarray:
    """Where `frm`'s ENU origin lies in `to`'s ENU frame (metres)."""
    if frm is None or to is None:
        return np.zeros(3)
    n, e = ned_from_geodetic(frm.lat_deg, frm.lon_deg, to.lat_deg, to.lon_deg)
    return np.array([e, n, frm.alt_m - to.alt_m])


def separation(a: Reservation, b: Reservation) -> tuple[float, float] | None:
    """Exact minimum distance (m) between two claims over the overlap of their spans, and
    when; None if the spans do not overlap."""
    span = _span(a, b)
    if span is None:
        return None
    lo, hi = span
    off = _offset_enu_m(b.origin, a.origin)
    tb = b.trajectory
    c = np.array(tb.coefficients)
    c[:, :, 0] += off
    moved = PiecewisePolynomial(tb.durations_s, c, tb.t0_s)
    if hi - lo < 1e-9:
        t = np.array([lo])
        return float(np.linalg.norm(a.trajectory.evaluate(t)[0] - moved.evaluate(t)[0])), lo
    return min_separation(a.trajectory, moved, t_end_s=hi, t_start_s=lo)


def _span(a: Reservation, b: Reservation) -> tuple[float, float] | None:
    lo = max(a.t_start_s, b.t_start_s)
    ends = [t for t in (a.t_end_s, b.t_end_s) if t is not None]
    hi = min(ends) if ends else max(a.trajectory.end_time_s, b.trajectory.end_time_s) + 1.0
    return None if hi < lo else (lo, hi)


def sampled_shortfall(a: Reservation, b: Reservation, need_m: float,
                      dt_s: float = 0.1) -> tuple[float, float] | None:
    """(distance, time) of a sampled instant at which the two claims are closer than `need_m`
    (a true violation: the samples are real positions), or None if no sample is. A quick screen
    before the exact check."""
    span = _span(a, b)
    if span is None:
        return None
    lo, hi = span
    t = np.linspace(lo, hi, max(2, min(20_000, int((hi - lo) / dt_s) + 2)))
    pb = b.trajectory.evaluate(t) + _offset_enu_m(b.origin, a.origin)
    d = np.linalg.norm(a.trajectory.evaluate(t) - pb, axis=1)
    k = int(np.argmin(d))
    return (float(d[k]), float(t[k])) if d[k] < need_m - CERT_TOL else None


def _bernstein_box(r: Reservation) -> tuple[np.ndarray, np.ndarray]:
    """An axis-aligned box (lo (3,), hi (3,), metres, r's mission ENU) that holds every point
    of the claim at every instant: the hull of each piece's Bernstein coefficients (a
    polynomial on [0, T] lies in the convex hull of its Bernstein coefficients), which also
    holds the start and end points it rests at before and after."""
    tr = r.trajectory
    c = np.asarray(tr.coefficients, float)  # (N, 3, D+1), ascending powers of local time
    m = c.shape[2]
    deg = m - 1
    powers = np.asarray(tr.durations_s, float)[:, None] ** np.arange(m)[None, :]  # (N, D+1)
    a = c * powers[:, None, :]  # coefficients in u = τ / T on [0, 1]
    # b_i = Σ_{k≤i} C(i,k) / C(deg,k) a_k
    conv = np.array([[math.comb(i, k) / math.comb(deg, k) if k <= i else 0.0
                      for k in range(m)] for i in range(m)])
    b = np.einsum("ik,pdk->pdi", conv, a)  # (N, 3, D+1)
    return b.min(axis=(0, 2)), b.max(axis=(0, 2))


def _boxes_apart_m(a: Reservation, b: Reservation,
                   cache: dict[int, tuple[np.ndarray, np.ndarray]]) -> float:
    """A lower bound of the distance between the two claims at any instant (box gap, m)."""
    for r in (a, b):
        if id(r) not in cache:
            cache[id(r)] = _bernstein_box(r)
    alo, ahi = cache[id(a)]
    off = _offset_enu_m(b.origin, a.origin)
    blo, bhi = cache[id(b)][0] + off, cache[id(b)][1] + off
    gap = np.maximum(0.0, np.maximum(alo - bhi, blo - ahi))
    return float(np.linalg.norm(gap))


def first_conflict(candidate: Sequence[Reservation], active: Sequence[Reservation], *,
                   same_mission: bool = False) -> str | None:
    """The first shortfall of separation between `candidate` and `active` claims (a message
    naming both missions and vehicles), or None when every pair keeps its distance (certified
    exactly; pairs whose enclosing boxes are farther apart than required are certified by
    that alone, and a sampled screen finds most shortfalls first, cheaply). Pairs of one
    mission are skipped (its plan certified them), unless `same_mission`: then only pairs of
    one vehicle are (a vehicle's own leg against the rest of its fleet)."""
    def apart(c: Reservation, r: Reservation) -> bool:
        if same_mission:
            return (r.mission_id, r.vehicle_id) != (c.mission_id, c.vehicle_id)
        return r.mission_id != c.mission_id

    boxes: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    pairs = [(c, r, r.radius_m + c.radius_m + max(r.margin_m, c.margin_m))
             for c in candidate for r in active if apart(c, r)]
    pairs = [(c, r, need) for c, r, need in pairs if _boxes_apart_m(r, c, boxes) < need]
    for c, r, need in pairs:
        hit = sampled_shortfall(r, c, need)
        if hit is not None:  # a real shortfall: name its exact worst instant
            return _conflict_message(c, r, need, *(separation(r, c) or hit))
    for c, r, need in pairs:
        got = separation(r, c)
        if got is not None and got[0] < need - CERT_TOL:
            return _conflict_message(c, r, need, *got)
    return None


def _conflict_message(c: Reservation, r: Reservation, need_m: float, d_m: float,
                      t_s: float) -> str:
    return (f"{c.vehicle_id} would come {d_m:.2f} m from vehicle {r.vehicle_id} of mission "
            f"{r.mission_id} (required {need_m:.2f} m) {max(0.0, t_s - c.t_start_s):.1f} s "
            "after its launch")


def earliest_delay(candidate: Sequence[Reservation], active: Sequence[Reservation], *,
                   step_s: float = 1.0, horizon_s: float = 1800.0) -> float | None:
    """The smallest delay k·step_s ≤ horizon_s at which `candidate` is separated from every
    active claim (each candidate delay certified exactly), or None."""
    for k in range(math.floor(horizon_s / step_s) + 1):
        dt = k * step_s
        if first_conflict([c.shifted(dt) for c in candidate], active) is None:
            return dt
    return None


def moved_since_planned(positions_m: dict[str, np.ndarray],
                        trajectories: dict[str, PiecewisePolynomial],
                        tolerance_m: float = 1.0) -> str | None:
    """Why legs planned from where the vehicles were are stale now (a vehicle is more than
    `tolerance_m` away horizontally from its leg's first point: another station may have flown
    it while this launch waited for the ledger), or None."""
    for vid, tr in trajectories.items():
        here = positions_m.get(vid)
        if here is None:
            continue
        d = float(np.linalg.norm(np.asarray(here, float)[:2] - np.asarray(tr.start_m)[:2]))
        if d > tolerance_m:
            return (f"vehicle {vid} is {d:.1f} m from where this launch was planned (it moved "
                    "while the launch waited for the airspace ledger: another station may have "
                    "flown it); launch again")
    return None


class Airspace:
    """The ledger over the store; `decision()` serialises a launch's check and reservation
    (`lock` within this instance, the store's ledger lock across instances)."""

    def __init__(self, store: SqlStore, time_scale: float = 1.0, instance: str = "") -> None:
        self.store = store
        self.time_scale = float(time_scale)
        self.instance = instance
        self.epoch: int | None = None  # this instance's lease epoch, once it holds one
        self.lock = asyncio.Lock()
        self._tx: Any = None  # the open ledger transaction during a decision

    @property
    def shared(self) -> bool:
        """True when other instances may write this ledger (a PostgreSQL store)."""
        return getattr(self.store, "backend", "sqlite") != "sqlite"

    @contextlib.asynccontextmanager
    async def decision(self) -> AsyncIterator[None]:
        """Hold the ledger for one launch decision: `active()` reads and `reserve()` writes
        inside it are one transaction that no other launch (of any instance) interleaves with.
        The lock is waited for off the event loop."""
        async with self.lock:
            if not self.shared:
                yield
                return
            cm = self.store.ledger()
            loop = asyncio.get_running_loop()
            entered = loop.run_in_executor(None, cm.__enter__)
            try:
                tx = await asyncio.shield(entered)
            except asyncio.CancelledError:  # the lock may still be granted in its thread:
                entered.add_done_callback(lambda f: None if f.cancelled() or f.exception()
                                          else loop.run_in_executor(None, cm.__exit__,
                                                                    None, None, None))
                raise  # ... and is then given back at once, never held by nobody
            self._tx = tx
            try:
                yield
            except BaseException as exc:
                self._tx = None
                await asyncio.to_thread(cm.__exit__, type(exc), exc, exc.__traceback__)
                raise
            self._tx = None
            await asyncio.to_thread(cm.__exit__, None, None, None)

    def now_s(self) -> float:
        """The ledger clock, vehicle seconds since the epoch."""
        return time.time() * self.time_scale

    def active(self, now_s: float | None = None) -> list[Reservation]:
        """Claims still open now."""
        t = self.now_s() if now_s is None else now_s
        return [Reservation.from_row(r) for r in self.store.reservations(active_at=t,
                                                                         c=self._tx)]

    def reserve(self, mission_id: str, claims: Sequence[Reservation]) -> None:
        """Replace the mission's claims (one transaction; inside `decision()`, its
        transaction). On a shared ledger: 409 while another live instance holds open claims of
        this mission (it flies it), and the mission becomes this instance's."""
        rows = [{**c.to_row(), "instance": self.instance or c.instance} for c in claims]
        if self._tx is None:
            self.store.put_reservations(mission_id, rows)
            return
        try:
            self.store.claim_airspace(mission_id, rows, self.instance, self.epoch, self._tx)
        except NotOwnerError as exc:
            raise ServiceError(409, str(exc.args[0]), "status") from None

    def end(self, mission_id: str, vehicle_id: str | None = None,
            t_s: float | None = None) -> None:
        """End the mission's (or one vehicle's) claims now or at `t_s`."""
        self.store.end_reservations(mission_id, self.now_s() if t_s is None else t_s,
                                    vehicle_id)

    def hold(self, mission_id: str, vehicle_id: str, point_m: np.ndarray | Sequence[float],
             radius_m: float, margin_m: float, origin: Geodetic | None) -> None:
        """From now on the vehicle holds `point_m` (its mission ENU) until the claim ends."""
        now = self.now_s()
        rows = [r for r in self.store.reservations() if r["mission_id"] == mission_id
                and r["vehicle_id"] != vehicle_id]
        claim = Reservation(mission_id, vehicle_id, radius_m, margin_m, origin,
                            hover(point_m, now), None, self.instance)
        self.store.put_reservations(mission_id, [*rows, claim.to_row()])

    def replace_vehicle(self, mission_id: str, vehicle_id: str,
                        claims: Sequence[Reservation]) -> None:
        """Replace every claim of one vehicle of the mission with `claims` (a per-vehicle
        hold, landing or return); the other vehicles' claims stay. Inside `decision()`, in its
        transaction."""
        rows = [r for r in self.store.reservations(c=self._tx) if r["mission_id"] == mission_id
                and r["vehicle_id"] != vehicle_id]
        self.store.put_reservations(mission_id, [*rows, *(
            {**c.to_row(), "instance": self.instance or c.instance} for c in claims)],
            c=self._tx)

    def add(self, mission_id: str, vehicle_id: str, claims: Sequence[Reservation]) -> None:
        """Add `claims` of one vehicle to the mission's (its claims of the same parts are
        replaced; every other claim stays)."""
        parts = {c.part for c in claims}
        rows = [r for r in self.store.reservations() if r["mission_id"] == mission_id
                and not (r["vehicle_id"] == vehicle_id and (r.get("part") or "flight") in parts)]
        self.store.put_reservations(mission_id, [*rows, *(
            {**c.to_row(), "instance": self.instance or c.instance} for c in claims)])
