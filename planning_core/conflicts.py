"""Pairwise conflicts of a fleet: sampled windows (the seed's detection at Δt_cd) and the exact
separation certificate over the windows the swept boxes leave (`separation.py`)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

from planning_core.certify import min_separation
from planning_core.deconflict_report import Conflict, ConflictEvent
from planning_core.mission import PlannerParams
from planning_core.trajectory import PiecewisePolynomial
from planning_core.vehicle_plan import VehiclePlan

if TYPE_CHECKING:  # `separation` (and numba, through `spacetime`) loads with the first fleet
    from planning_core.separation import SweptBoxes


def _required(plans: Sequence[VehiclePlan], i: int, j: int, margin_m: float) -> float:
    return plans[i].vehicle.radius_m + plans[j].vehicle.radius_m + margin_m


def _mission_window(trajs: Sequence[PiecewisePolynomial]) -> tuple[float, float]:
    return min(t.t0_s for t in trajs), max(t.end_time_s for t in trajs)


def detect_conflicts(plans: Sequence[VehiclePlan], margin_m: float,
                     dt_s: float) -> list[ConflictEvent]:
    """Earliest sampled conflict window per unordered pair, sorted by start time."""
    trajs = [p.trajectory for p in plans]
    t_lo, t_hi = _mission_window(trajs)
    t = np.arange(t_lo, t_hi + dt_s, dt_s)
    pos = np.stack([tr.evaluate(t) for tr in trajs], axis=1)  # (S, n, 3)
    events = []
    n = len(plans)
    for i in range(n):
        d = np.linalg.norm(pos[:, i + 1:] - pos[:, i:i + 1], axis=2)  # (S, n-i-1)
        for jj in range(d.shape[1]):
            j = i + 1 + jj
            close = d[:, jj] < _required(plans, i, j, margin_m)
            if not close.any():
                continue
            first = int(np.argmax(close))
            last = first
            while last + 1 < len(t) and close[last + 1]:
                last += 1
            events.append(ConflictEvent(i, j, float(t[first]), float(t[last])))
    return sorted(events, key=lambda e: (e.t_start_s, e.i, e.j))


def exact_conflicts(plans: Sequence[VehiclePlan], margin_m: float,
                    known: dict[tuple[int, int], tuple[float, float, float]] | None = None
                    ) -> tuple[list[Conflict], float, dict[tuple[int, int], float]]:
    """Exact pairwise minimum distances: conflicts, fleet minimum, and each conflict's time.

    Each pair is solved exactly only over the time windows in which its swept boxes come
    within the required distance (elsewhere the boxes prove it kept): a pair closer than
    required there is a conflict, at its exact minimum. The fleet minimum is exact too: a pair
    whose minimum is not yet known exactly (its windows keep more than the boxes' bound
    elsewhere) is solved again, over the windows closer than the fleet minimum found so far,
    in the order of its lower bound, until that bound reaches the minimum. `known`: pairs
    (i < j) already solved this way, (d, t, bound) from `pair_min_separation` with the required
    distance as threshold (the incremental certificate of the schedule)."""

    from planning_core.separation import SweptBoxes, pair_lower_bounds, pairs_min_separation

    swept = [SweptBoxes.of(p.trajectory) for p in plans]
    lower = pair_lower_bounds(swept)

    conflicts = []
    min_sep = float("inf")
    times: dict[tuple[int, int], float] = {}
    unsure = []
    results: dict[tuple[int, int], tuple[float, float, float]] = {}
    todo = []
    for i in range(len(plans)):
        for j in range(i + 1, len(plans)):
            req = _required(plans, i, j, margin_m)
            hit = None if known is None else known.get((i, j))
            if hit is None and lower[i, j] >= req:
                hit = (float("inf"), float("nan"), float(lower[i, j]))  # never near
            if hit is None:
                todo.append((i, j, req))
            else:
                results[(i, j)] = hit
    solved = pairs_min_separation([(plans[i].trajectory, plans[j].trajectory, swept[i],
                                    swept[j], req) for i, j, req in todo])
    results.update({(i, j): r for (i, j, _), r in zip(todo, solved, strict=True)})
    for (i, j), (d, t, bound) in sorted(results.items()):
        req = _required(plans, i, j, margin_m)
        if d < req:
            conflicts.append(Conflict(plans[i].vehicle.id, plans[j].vehicle.id, d, req, t))
            times[(i, j)] = t
        if d <= bound:
            min_sep = min(min_sep, d)  # exact: elsewhere the boxes keep at least `bound`
        else:
            unsure.append((bound, i, j))
    for bound, i, j in sorted(unsure):
        if bound >= min_sep:
            break
        d, _, _ = pair_min_separation(plans[i].trajectory, plans[j].trajectory, swept[i],
                                      swept[j], min_sep)
        min_sep = min(min_sep, d)
    return conflicts, min_sep, times


def pair_min_separation(a: PiecewisePolynomial, b: PiecewisePolynomial, swept_a: SweptBoxes,
                        swept_b: SweptBoxes,
                        threshold_m: float) -> tuple[float, float, float]:
    """(d, t, bound): the exact minimum distance d (at time t) of a and b over the windows in
    which their swept boxes come within threshold_m of each other; when d ≥ threshold_m
    (or there is no such window) the true minimum is only known to be ≥ min(d, bound),
    bound ≥ threshold_m being the boxes' own lower bound elsewhere."""

    from planning_core.separation import pairs_min_separation

    return pairs_min_separation([(a, b, swept_a, swept_b, threshold_m)])[0]


def _clear_of(traj: PiecewisePolynomial, others: Sequence[PiecewisePolynomial],
              required_m: Sequence[float], swept: Sequence[SweptBoxes],
              out: list[tuple[float, float, float]] | None = None) -> bool:
    """Exact: `traj` keeps required_m[j] from every others[j] at every instant (solved only
    where the swept boxes come closer than that, all pairs in one batch); when it does, `out`
    (if given) receives each pair's (d, t, bound)."""

    from planning_core.separation import SweptBoxes, pairs_min_separation

    mine = SweptBoxes.of(traj)
    res = pairs_min_separation([(traj, other, mine, sw, req) for other, req, sw
                                in zip(others, required_m, swept, strict=True)])
    clear = all(d >= req for (d, _, _), req in zip(res, required_m, strict=True))
    if clear and out is not None:
        out[:] = res
    return clear


def _pair_conflicts(a: VehiclePlan, b: VehiclePlan, margin_m: float) -> bool:
    d, _ = min_separation(a.trajectory, b.trajectory)
    return d < a.vehicle.radius_m + b.vehicle.radius_m + margin_m


def _window(a: VehiclePlan, b: VehiclePlan, margin_m: float, params: PlannerParams
            ) -> tuple[float, float]:
    """The first sampled conflict window of a pair in their undelayed plans (or its minimum)."""
    ev = detect_conflicts([a, b], margin_m, params.conflict_dt_s)
    if ev:
        return ev[0].t_start_s, ev[0].t_end_s
    _, t = min_separation(a.trajectory, b.trajectory)
    return t, t
