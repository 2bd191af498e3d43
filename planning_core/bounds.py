"""A lower bound on the total added delay of a fleet through one gap in a wall (bottleneck).

The wall. Box obstacles that share one slab lo ≤ x_axis ≤ hi and together cover the map's
cross-section except one rectangle (the opening) form a wall with one gap (`find_bottleneck`).
A vehicle whose start and goal lie on opposite sides must pass the slab through the gap, and
while its centre is in the slab it is confined to the gap shrunk by its radius: the rectangle
S (width W, height H) of the cross-section; two vehicles must stay D = 2 r_min + margin apart.

The bound (`bottleneck_delay_bound`), proof sketch:

1. *Presence.* Each crossing vehicle traverses the slab (length L along the axis) at speed
   ≤ v, so it spends at least ℓ / v inside any sub-slab of length ℓ ≤ L, all of it between
   its first entry into the slab and its last exit from it.
2. *Capacity.* At one instant, the centres inside a sub-slab of length ℓ are D apart and lie
   in S × [0, ℓ]. Cut the sub-slab into n layers of thickness t = ℓ / n < D: two centres in one
   layer are at least √(D² − t²) apart across the axis, so a layer holds at most
   M(S, √(D² − t²)) of them, M being the most points of a rectangle pairwise that far apart
   (exact for a square up to 9 points, from the proven optimal spreads of n points in a
   square; otherwise Oler's inequality M ≤ 2/√3 · A/d² + P/(2d) + 1). So at most
   K = n · M(S, √(D² − t²)) vehicles are in the sub-slab at once.
3. *Scheduling.* Vehicle k first enters the slab no earlier than r_k and last leaves it at
   C_k. Sort the C's: the i first to finish have releases whose j-th smallest is ≥ r_(j) (the
   j-th smallest of all), and the i − j + 1 of them released at or after it spend ≥ ℓ / v each
   in the sub-slab after r_(j), at most K at a time, before C_(i): so
   C_(i) ≥ max(r_(i) + L / v, max_j r_(j) + (i − j + 1) ℓ / (K v)) (`schedule_lower_bound`;
   exact when K = 1 and ℓ = L: first come, first served through one lane).
4. *Delay.* Relative to each vehicle's own free-flight plan (the undelayed plans, which are a
   deterministic function of the mission): a vehicle enters the slab no earlier than its
   free-flight plan does (r_k), and needs no less time from its last exit to its goal than that
   plan (e_k − C_k ≥ e⁰_k − x⁰_k, x⁰_k the plan's exit time). Then Σ (e_k − e⁰_k) ≥
   Σ_i C_(i) − Σ_k x⁰_k, and the bound is the largest right-hand side over the layerings tried
   (every one is valid), clipped at 0.

5. *Opposite directions* (`one_lane_entry_bound`, only when the diagonal w of S is below D).
   Each crossing vehicle has a clean traversal [a, b] of the slab (its axial coordinate at the
   entry face at a, at the exit face at b, inside in between). If two of opposite directions
   overlapped, the difference of their axial coordinates would change sign over the overlap
   (at its start one of them is on its entry face, at its end one is on its exit face), so at
   some instant both would be in the slab at one axial coordinate, laterally ≤ w < D apart:
   a conflict. So opposite directions traverse one at a time, and a traversal of the other
   direction starts ≥ L / v after the last one began. Two of one direction inside together
   are ≥ s = √(D² − w²) apart along the axis and cannot pass each other, so their entries are
   ≥ min(s, L) / v apart. The entries then satisfy e ≥ release, e_next ≥ e + s / v (same direction)
   or e + L / v (direction change); the least Σ e over such sequences (in release order within
   each direction, by exchange: a Pareto dynamic programme over the two queues) bounds
   Σ C ≥ Σ e + n L / v, and step 4 turns it into a delay bound. When w ≥ D (the 2 m gap of
   wall_gap: S is 1.4 m square, w = 1.98 m, D = 0.8 m) two vehicles of opposite directions
   can pass side by side, and no such term is valid: the gap's packing (36 vehicles/s at
   2 m/s) then exceeds the rate at which the free-flight plans reach it, and the bound is 0.

The lane model (`lane_model_delay`) is *not* a bound on every plan, only on plans that keep
each vehicle in one lane: M(S, D) lanes side by side (discs of radius D/2 centred in S), each
passing one vehicle per D / v at the wall's mid-plane; Σ (C_k − a_k) over the mid-plane
crossing times a_k of the free-flight plans, C from `lane_schedule`.
Staggered streams beat it (two layers of a 1.4 m square, 4 + 5 vehicles, 0.4 m apart along the
flight, carry 9 per 0.8 m against the lanes' 6), which is why it is reported as a model.

Step 4's two assumptions hold exactly for every plan made of departure delays, and for a
space-time route whenever it flies to and from the gap no faster than the free-flight plan
(the lattice flies at 0.8 v_max); the tests check the bound against every plan the planner
makes. Both directions are counted alike: a 2 m gap lets two vehicles pass side by side when
S holds two points D apart, so no extra headway between opposite directions is valid in
general (step 5 adds it only where S cannot hold two). Vehicles that do not cross the wall
add ≥ 0 and are left out.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from planning_core.mission import BoxObstacle, Mission
from planning_core.trajectory import PiecewisePolynomial

# max-min distance of n points in the unit square (n = 2..10), proven optimal
_SQUARE_SPREAD = (np.inf, np.inf, np.sqrt(2.0), np.sqrt(6.0) - np.sqrt(2.0), 1.0,
                  np.sqrt(2.0) / 2.0, np.sqrt(13.0) / 6.0, 4.0 - 2.0 * np.sqrt(3.0),
                  (np.sqrt(6.0) - np.sqrt(2.0)) / 2.0, 0.5, 0.421279543983903)
LAYERINGS_L = (1, 2, 3, 4, 5, 6, 8)  # sub-slab lengths tried: L · j / 8
SAMPLE_DT_S = 1e-3  # sampling of the free-flight plans' entry and exit (conservative side)


@dataclass(frozen=True)
class Bottleneck:
    """A wall across `axis` (0 x, 1 y, 2 z) over lo_m ≤ x_axis ≤ hi_m with one rectangular
    opening [open_lo_m, open_hi_m] in the other two axes (ascending axis order), metres."""

    axis: int
    lo_m: float
    hi_m: float
    open_lo_m: tuple[float, float]
    open_hi_m: tuple[float, float]


@dataclass(frozen=True)
class DelayBound:
    """The bound and what it was computed from: total added delay ≥ delay_s (s) (the lane
    model's figure: lane_model_delay_s, with `lanes` lanes); vehicles crossing the wall, pair
    distance D (m), speed v (m/s); the gap's proven throughput limit (vehicles/s) and the
    sub-slab that gives it: capacity K at once in a sub-slab of sub_slab_m in `layers`."""

    delay_s: float
    lane_model_delay_s: float
    crossing: int
    distance_m: float
    speed_mps: float
    throughput_per_s: float
    capacity: int
    sub_slab_m: float
    layers: int
    lanes: int
    bottleneck: Bottleneck

    def to_json(self) -> dict[str, Any]:
        b = self.bottleneck
        return {"delay_s": self.delay_s, "lane_model_delay_s": self.lane_model_delay_s,
                "crossing_vehicles": self.crossing,
                "pair_distance_m": self.distance_m, "speed_mps": self.speed_mps,
                "throughput_limit_per_s": _finite(self.throughput_per_s),
                "capacity": self.capacity, "sub_slab_m": self.sub_slab_m, "layers": self.layers,
                "lanes": self.lanes,
                "wall": {"axis": "xyz"[b.axis], "lo_m": b.lo_m, "hi_m": b.hi_m,
                         "opening_lo_m": list(b.open_lo_m), "opening_hi_m": list(b.open_hi_m)}}


def _finite(x: float) -> float | None:
    return float(x) if np.isfinite(x) else None


def find_bottleneck(mission: Mission) -> Bottleneck | None:
    """The wall with one rectangular opening that the most vehicles must cross (their start
    and goal on opposite sides), or None when the map has none (or nobody crosses it)."""
    lo_map = np.asarray(mission.map.bounds.min_m, float)
    hi_map = np.asarray(mission.map.bounds.max_m, float)
    groups: dict[tuple[int, float, float], list[BoxObstacle]] = {}
    for ob in mission.map.obstacles:
        if not isinstance(ob, BoxObstacle):
            continue
        for axis in range(3):
            key = (axis, float(ob.min_m[axis]), float(ob.max_m[axis]))
            if lo_map[axis] < key[1] < key[2] < hi_map[axis]:
                groups.setdefault(key, []).append(ob)
    best, best_n = None, 0
    for (axis, lo, hi), boxes in sorted(groups.items(), key=lambda kv: kv[0]):
        opening = _single_opening(boxes, axis, lo_map, hi_map)
        if opening is None:
            continue
        n = sum(1 for v in mission.vehicles if _side(v.start_m[axis], lo, hi)
                * _side(v.goal_m[axis], lo, hi) < 0)
        if n > best_n:
            best = Bottleneck(axis, lo, hi, opening[0], opening[1])
            best_n = n
    return best


def _side(x: float, lo: float, hi: float) -> int:
    return -1 if x < lo else (1 if x > hi else 0)


def _single_opening(boxes: Sequence[BoxObstacle], axis: int, lo_map: np.ndarray,
                    hi_map: np.ndarray) -> tuple[tuple[float, float], tuple[float, float]] | None:
    """The one free rectangle the boxes leave in the map's cross-section, if it is one."""
    a, b = [k for k in range(3) if k != axis]
    rects = [(max(o.min_m[a], lo_map[a]), min(o.max_m[a], hi_map[a]),
              max(o.min_m[b], lo_map[b]), min(o.max_m[b], hi_map[b])) for o in boxes]
    xs = np.unique([lo_map[a], hi_map[a], *[r[0] for r in rects], *[r[1] for r in rects]])
    zs = np.unique([lo_map[b], hi_map[b], *[r[2] for r in rects], *[r[3] for r in rects]])
    xs = xs[(xs >= lo_map[a]) & (xs <= hi_map[a])]
    zs = zs[(zs >= lo_map[b]) & (zs <= hi_map[b])]
    free = np.ones((len(xs) - 1, len(zs) - 1), bool)
    cx = 0.5 * (xs[:-1] + xs[1:])
    cz = 0.5 * (zs[:-1] + zs[1:])
    for x0, x1, z0, z1 in rects:
        free[np.ix_((cx > x0) & (cx < x1), (cz > z0) & (cz < z1))] = False
    if not free.any():
        return None
    ii, jj = np.nonzero(free)
    i0, i1, j0, j1 = ii.min(), ii.max(), jj.min(), jj.max()
    if not free[i0:i1 + 1, j0:j1 + 1].all() or free.sum() != (i1 - i0 + 1) * (j1 - j0 + 1):
        return None
    return (float(xs[i0]), float(zs[j0])), (float(xs[i1 + 1]), float(zs[j1 + 1]))


def max_points_apart(width_m: float, height_m: float, d_m: float) -> float:
    """An upper bound on how many points of a width × height rectangle can be pairwise ≥ d_m
    apart (exact for a square up to 9 points; else Oler's inequality); inf when d_m ≤ 0."""
    if width_m < 0 or height_m < 0:
        return 0.0
    if d_m <= 0:
        return np.inf
    if abs(width_m - height_m) <= 1e-12 * max(width_m, 1.0):
        side = width_m / d_m
        fits = [n for n in range(2, len(_SQUARE_SPREAD)) if _SQUARE_SPREAD[n] * side
                >= 1.0 - 1e-9]
        top = max(fits, default=1)
        if top < len(_SQUARE_SPREAD) - 1:
            return float(top)
    area, perimeter = width_m * height_m, 2.0 * (width_m + height_m)
    return float(np.floor(2.0 / np.sqrt(3.0) * area / d_m ** 2 + perimeter / (2.0 * d_m)
                          + 1.0 + 1e-9))


def schedule_lower_bound(releases_s: np.ndarray, capacity: int, presence_s: float,
                         traverse_s: float) -> np.ndarray:
    """Lower bounds (n,) on the sorted completion times C_(1) ≤ … ≤ C_(n) of jobs released at
    `releases_s` (n,), each present ≥ presence_s in a place holding `capacity` at once and
    needing ≥ traverse_s from release to completion (step 3 of the module docstring)."""
    r = np.sort(np.asarray(releases_s, float))
    n = r.size
    rate = presence_s / capacity
    i = np.arange(n)
    # max_j≤i (r_(j) − j·rate) + (i + 1)·rate
    best = np.maximum.accumulate(r - i * rate)
    return np.asarray(np.maximum(r + traverse_s, best + (i + 1) * rate))


def lane_schedule(crossings_s: np.ndarray, lanes: int, headway_s: float) -> np.ndarray:
    """The lane model's earliest sorted crossing times (n,): C_(i) ≥ a_(i) (the i-th crossing
    cannot precede the i-th earliest free-flight crossing) and C_(i) ≥ C_(i−lanes) + headway
    (of lanes + 1 successive crossings two share a lane)."""
    a = np.sort(np.asarray(crossings_s, float))
    c = a.copy()
    for i in range(lanes, a.size):
        c[i] = max(a[i], c[i - lanes] + headway_s)
    return c


def one_lane_entry_bound(releases_s: np.ndarray, forward: np.ndarray, same_s: float,
                         switch_s: float) -> float:
    """The least Σ e_k over entry times e_k ≥ releases_s[k] (n,) with successive entries
    ≥ same_s apart in one direction and ≥ switch_s apart where the direction (`forward`,
    (n,) bool) changes (step 5 of the module docstring): FIFO within each direction, a
    dynamic programme over (taken forward, taken backward, last direction) keeping the
    Pareto set of (Σ e, last entry)."""
    queues = [np.sort(np.asarray(releases_s, float)[np.asarray(forward, bool) == side])
              for side in (True, False)]
    n0, n1 = len(queues[0]), len(queues[1])
    front: dict[tuple[int, int, int], list[tuple[float, float]]] = {(0, 0, -1): [(0.0, -np.inf)]}
    for total in range(n0 + n1):
        for i in range(max(0, total - n1), min(n0, total) + 1):
            states = {last: front.pop((i, total - i, last), []) for last in (-1, 0, 1)}
            for last, kept_states in states.items():
                for side, idx in ((0, i), (1, total - i)):
                    if idx >= len(queues[side]) or not kept_states:
                        continue
                    gap = same_s if last in (-1, side) else switch_s
                    key = (i + (side == 0), total - i + (side == 1), side)
                    bucket = front.setdefault(key, [])
                    bucket.extend((cost + e, e) for cost, t_last in kept_states
                                  for e in (max(float(queues[side][idx]), t_last + gap),))
                    bucket.sort()
                    pareto, best_t = [], np.inf
                    for cost, e in bucket:
                        if e < best_t:
                            pareto.append((cost, e))
                            best_t = e
                    front[key] = pareto
    return float(min(c for states in front.values() for c, _ in states))


def _slab_times(traj: PiecewisePolynomial, neck: Bottleneck, forward: bool
                ) -> tuple[float, float]:
    """(first entry, last exit) of the free-flight plan into / out of the slab: the sample just
    before the first entry and the one just after the last exit (an earlier release, a later
    exit: both make the bound smaller)."""
    t = np.arange(traj.t0_s, traj.end_time_s + SAMPLE_DT_S, SAMPLE_DT_S)
    x = traj.evaluate(t)[:, neck.axis]
    entered = x >= neck.lo_m if forward else x <= neck.hi_m
    left = x > neck.hi_m if forward else x < neck.lo_m
    k_in = int(np.argmax(entered))
    inside = np.flatnonzero(~left)
    k_out = min(int(inside[-1]) + 1, len(t) - 1) if inside.size else 0
    return float(t[max(k_in - 1, 0)]), float(t[k_out])


def _plane_time(traj: PiecewisePolynomial, neck: Bottleneck, x_m: float) -> float:
    """First sampled time at which the free-flight plan reaches the plane x_axis = x_m."""
    t = np.arange(traj.t0_s, traj.end_time_s + SAMPLE_DT_S, SAMPLE_DT_S)
    x = traj.evaluate(t)[:, neck.axis] - x_m
    k = np.flatnonzero(np.sign(x[1:]) != np.sign(x[:-1]))
    return float(t[k[0]]) if k.size else float(t[-1])


def bottleneck_delay_bound(mission: Mission, free_flight: Sequence[PiecewisePolynomial]
                           ) -> DelayBound | None:
    """The lower bound on Σ over vehicles of (arrival − free-flight arrival), seconds, for the
    mission's wall with one gap (module docstring); None without such a wall. `free_flight`:
    each vehicle's undelayed trajectory, in the mission's order."""
    neck = find_bottleneck(mission)
    if neck is None:
        return None
    ax, lo, hi = neck.axis, neck.lo_m, neck.hi_m
    cross = [(v, tr) for v, tr in zip(mission.vehicles, free_flight, strict=True)
             if _side(v.start_m[ax], lo, hi) * _side(v.goal_m[ax], lo, hi) < 0]
    if not cross:
        return None
    r_min = min(v.radius_m for v, _ in cross)
    dist = 2.0 * r_min + mission.planner.safety_margin_m
    speed = max(v.v_max for v, _ in cross)
    width = neck.open_hi_m[0] - neck.open_lo_m[0] - 2.0 * r_min
    height = neck.open_hi_m[1] - neck.open_lo_m[1] - 2.0 * r_min
    length = hi - lo
    times = np.array([_slab_times(tr, neck, v.start_m[ax] < lo) for v, tr in cross])
    releases, exits = times[:, 0], times[:, 1]
    fits = width >= 0 and height >= 0
    lanes = max(int(max_points_apart(width, height, dist)), 1) if fits else 1
    mid = np.array([_plane_time(tr, neck, 0.5 * (lo + hi)) for _, tr in cross])
    lane = float(np.sum(lane_schedule(mid, lanes, dist / speed)) - np.sum(mid))
    bound, flow = 0.0, (np.inf, len(cross), length, 1)  # (vehicles/s, K, ℓ, layers)
    for j in LAYERINGS_L if fits else ():
        sub = length * j / 8.0
        for layers in range(1, 9):
            t = sub / layers
            if t >= dist:
                continue
            per_layer = max_points_apart(width, height, float(np.sqrt(dist ** 2 - t ** 2)))
            if not np.isfinite(per_layer):
                continue
            cap = max(int(per_layer), 1) * layers
            if cap * speed / sub < flow[0]:
                flow = (cap * speed / sub, cap, sub, layers)
            c = schedule_lower_bound(releases, cap, sub / speed, length / speed)
            bound = max(bound, float(np.sum(c) - np.sum(exits)))
    diag = float(np.hypot(width, height)) if fits else 0.0
    if diag < dist and len(cross) > 1:  # one at a time across the gap (step 5)
        forward = np.array([v.start_m[ax] < lo for v, _ in cross])
        entries = one_lane_entry_bound(releases, forward,
                                       min(float(np.sqrt(dist ** 2 - diag ** 2)), length)
                                       / speed,
                                       length / speed)
        bound = max(bound, entries + len(cross) * length / speed - float(np.sum(exits)))
    return DelayBound(bound, lane, len(cross), dist, speed, flow[0], flow[1], flow[2], flow[3],
                      lanes, neck)
