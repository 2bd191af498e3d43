"""Fleet deconfliction: prioritised planning in space and time (the default, `delay_rule =
"spacetime"`), the clearing schedule, and the seed's local temporal strategy (§3.6, §4.5,
Algorithm 1).

Space and time (`schedule_spacetime`): list scheduling over the vehicles; each one placed keeps
its plan, departs later by its clearing delay, or flies a space-time route (`spacetime.py`
search, `separation.py` corridors that separate by construction, the fixed-assignment SOCP)
around the certified trajectories of those placed before it; every choice is checked with
the exact certificate, and those checks (each pair solved when the later of the two was
placed) are the fleet's certificate at the end, for every pair the schedule placed.

The seed's loop. Each round: detect pairwise conflicts by sampling at Δt_cd over the whole
mission (a vehicle waits at its start before t0 and hovers at its goal after landing), keep
the earliest event per unordered pair, sort by start time; for each event pick winner and
loser (kept per pair across rounds), inject Δt = max(α (t_e − t_s), Δt_min) into the
loser's pieces 0..k* in proportion to their durations (4.18), and re-optimise only the loser
with τ_{0..k*} frozen, waypoints from k* on frozen and a smaller time weight λ'_T
(frozen-segment STO, 4.37-4.38), then certify it.

Beyond the seed: the loop's stopping test and the reported `conflict_free` come from the exact
separation certificate (`certify.min_separation`), never from the coarse samples; a pair that
the samples miss but the certificate catches becomes an event around its closest approach.
With `delay_rule = "clearing"` the loser departs later by the smallest shift that clears it
(sampled) from every vehicle it has lost to, its certified trajectory unchanged; when no shift
can (the winner hovers on its path), the pair swaps roles. The seed's proportional delay
stalls on head-on encounters in a gap, whose conflict windows are a fraction of a second.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from planning_core.bounds import DelayBound
from planning_core.certify import min_separation
from planning_core.errors import InternalPlanningError, PlanningError
from planning_core.mission import PlannerParams
from planning_core.refine import optimise_and_certify
from planning_core.trajectory import PiecewisePolynomial
from planning_core.vehicle_plan import VehiclePlan, metrics_of


@dataclass(frozen=True)
class Conflict:
    """Two vehicles closer than required: minimum distance and when it happens."""

    vehicle_a: str
    vehicle_b: str
    min_distance_m: float
    required_m: float
    time_s: float


@dataclass(frozen=True)
class DeconflictionReport:
    """Rounds of the deconfliction loop and the exact separation certificate after it."""

    rounds: tuple[dict, ...] = ()
    min_separation_m: float = float("inf")
    conflict_free: bool = True
    conflicts: tuple[Conflict, ...] = ()
    runtime_s: float = 0.0
    initial_min_separation_m: float = float("inf")
    initial_conflicts: tuple[Conflict, ...] = ()
    total_added_delay_s: float = 0.0  # Σ (arrival − free-flight arrival) over the vehicles
    delay_bound: DelayBound | None = None  # for a wall with one gap (bounds.py), else None


@dataclass(frozen=True)
class ConflictEvent:
    """Vehicles i, j (indices) closer than required over [t_start_s, t_end_s]."""

    i: int
    j: int
    t_start_s: float
    t_end_s: float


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


def pair_min_separation(a: PiecewisePolynomial, b: PiecewisePolynomial, swept_a, swept_b,
                        threshold_m: float) -> tuple[float, float, float]:
    """(d, t, bound): the exact minimum distance d (at time t) of a and b over the windows in
    which their swept boxes come within threshold_m of each other; when d ≥ threshold_m
    (or there is no such window) the true minimum is only known to be ≥ min(d, bound),
    bound ≥ threshold_m being the boxes' own lower bound elsewhere."""
    from planning_core.separation import pairs_min_separation

    return pairs_min_separation([(a, b, swept_a, swept_b, threshold_m)])[0]


def _length_in_window(traj: PiecewisePolynomial, t_s: float, t_e: float, dt: float) -> float:
    """Seed eq. (3.16): path length travelled in the window, sampled at dt."""
    t = np.arange(t_s, t_e + dt, dt)
    if len(t) < 2:
        return 0.0
    p = traj.evaluate(t)
    return float(np.sum(np.linalg.norm(np.diff(p, axis=0), axis=1)))


def _arrival_time(traj: PiecewisePolynomial, point: np.ndarray, radius_m: float,
                  dt: float) -> float:
    """First mission time at which the trajectory comes within radius_m of `point`."""
    t = np.arange(traj.t0_s, traj.end_time_s + dt, dt)
    d = np.linalg.norm(traj.evaluate(t) - point, axis=1)
    inside = np.flatnonzero(d <= radius_m)
    return float(t[inside[0]]) if inside.size else float("inf")


def choose_winner(plans: Sequence[VehiclePlan], ev: ConflictEvent, params: PlannerParams
                  ) -> tuple[int, int]:
    """(winner, loser) by the seed's path-length rule or by earliest arrival."""
    ti, tj = plans[ev.i].trajectory, plans[ev.j].trajectory
    if params.ordering == "earliest_arrival":
        t_mid = 0.5 * (ev.t_start_s + ev.t_end_s)
        centre = 0.5 * (ti.evaluate(np.array([t_mid]))[0] + tj.evaluate(np.array([t_mid]))[0])
        req = _required(plans, ev.i, ev.j, params.safety_margin_m)
        ai = _arrival_time(ti, centre, req, params.conflict_dt_s)
        aj = _arrival_time(tj, centre, req, params.conflict_dt_s)
        return (ev.i, ev.j) if ai <= aj else (ev.j, ev.i)
    dt = params.conflict_dt_s
    li = _length_in_window(ti, ev.t_start_s, ev.t_end_s, dt)
    lj = _length_in_window(tj, ev.t_start_s, ev.t_end_s, dt)
    return (ev.i, ev.j) if li >= lj else (ev.j, ev.i)


CLEARING_BUFFER_M = 0.25  # slack over the sampled clearance, for the re-optimisation's drift
MAX_CLEARING_DELAY_S = 120.0


def clearing_delay(loser: PiecewisePolynomial, others: Sequence[PiecewisePolynomial],
                   required_m: Sequence[float], dt_s: float, minimum_s: float) -> float:
    """Smallest time shift δ ≥ minimum_s (on a dt grid) of `loser` that keeps it, sampled,
    at least required + CLEARING_BUFFER_M from each of `others`; MAX_CLEARING_DELAY_S if none.

    A shifted vehicle waits longer at its start; everyone hovers at its goal after landing.
    With B[s, s'] = (other at sample s is too close to the loser's original sample s'), shift
    m is bad when some B[s, s − m] holds, or when the other comes near the loser's start while
    the shifted loser still waits there.
    """
    from scipy.spatial import cKDTree

    dt = max(dt_s, 0.1)
    t_lo = min(loser.t0_s, *(o.t0_s for o in others))
    t_hi = max(loser.end_time_s, *(o.end_time_s for o in others)) + MAX_CLEARING_DELAY_S
    t = np.arange(t_lo, t_hi + dt, dt)
    L = loser.evaluate(t)
    loser_tree = cKDTree(L)
    n_shift = int(MAX_CLEARING_DELAY_S / dt) + 1
    bad = np.zeros(n_shift, bool)
    for other, req in zip(others, required_m, strict=True):
        # the close pairs (s, s') of B, from k-d trees instead of the dense |t|² matrix (which
        # took 8 of the 9 s of deconflicting wall_gap with 32 vehicles)
        r = req + CLEARING_BUFFER_M
        close = cKDTree(other.evaluate(t)).sparse_distance_matrix(
            loser_tree, r, output_type="ndarray")
        close = close[close["v"] < r]
        s, sp = close["i"].astype(np.int64), close["j"].astype(np.int64)
        m = s - sp
        m = m[(m >= 0) & (m < n_shift)]
        bad[m] = True
        at_start = s[sp == 0]
        if at_start.size:
            bad[int(at_start.min()):] = True
    m0 = int(np.ceil(minimum_s / dt - 1e-9))
    free = np.flatnonzero(~bad[m0:])
    return float((m0 + free[0]) * dt) if free.size else MAX_CLEARING_DELAY_S


class _ClearanceTable:
    """`clearing_delay`'s test on one time grid for a whole schedule: every trajectory is
    sampled and put in a k-d tree once (the schedule asks about the same ones O(N²) times),
    and one pass gives both the joint delay and each other vehicle's own."""

    def __init__(self, plans: Sequence[VehiclePlan], dt_s: float) -> None:
        from scipy.spatial import cKDTree

        self._kdtree = cKDTree
        self.dt = max(dt_s, 0.1)
        t_lo = min(p.trajectory.t0_s for p in plans)
        t_hi = max(p.trajectory.end_time_s for p in plans) + 2 * MAX_CLEARING_DELAY_S
        self.t = np.arange(t_lo, t_hi + self.dt, self.dt)
        self.n_shift = int(MAX_CLEARING_DELAY_S / self.dt) + 1
        self._trees: dict[int, tuple] = {}

    def _entry(self, traj: PiecewisePolynomial) -> tuple:
        """(traj, k-d tree of all samples, k-d tree of the moving samples, i0, i1): samples
        before i0 are the start, after i1 the goal."""
        hit = self._trees.get(id(traj))
        if hit is None or hit[0] is not traj:
            i0 = int(np.searchsorted(self.t, traj.t0_s, side="left"))
            i1 = max(int(np.searchsorted(self.t, traj.end_time_s, side="right")) - 1, i0)
            pos = traj.evaluate(self.t)
            hit = (traj, self._kdtree(pos), self._kdtree(pos[i0:i1 + 1]), i0, i1)
            self._trees[id(traj)] = hit
        return hit

    def bad(self, loser: PiecewisePolynomial, other: PiecewisePolynomial, req: float,
            buffer_m: float) -> np.ndarray:
        """Shifts m (on the grid) at which the shifted loser comes within r = req +
        buffer_m of `other` at some sample s, the loser's own (unshifted) sample being
        s − m: moving part against moving part (k-d trees); the loser's moving part against
        the other's wait at its start (samples s < o_i0: m < o_i0 − s') and hover at its goal
        (s > o_i1: m > o_i1 − s'); and the loser's wait at its start (m ≥ s − i0 for each
        sample s at which the other is near it) and hover at its goal (m ≤ s − i1)."""
        r = req + buffer_m
        _, _, moving, i0, i1 = self._entry(loser)
        _, full, o_moving, o_i0, o_i1 = self._entry(other)
        bad = np.zeros(self.n_shift, bool)
        close = o_moving.sparse_distance_matrix(moving, r, output_type="ndarray")
        close = close[close["v"] < r]
        m = (close["i"].astype(np.int64) + o_i0) - (close["j"].astype(np.int64) + i0)
        bad[m[(m >= 0) & (m < self.n_shift)]] = True
        for point, waiting in ((other.start_m, True), (other.end_m, False)):
            near = _ball(moving, point, r) + i0  # the loser's samples near that point
            if not near.size:
                continue
            if waiting:  # other at its start for s < o_i0
                bad[:max(min(o_i0 - int(near.min()), self.n_shift), 0)] = True
            else:  # other at its goal for s > o_i1
                bad[max(o_i1 + 1 - int(near.max()), 0):] = True
        near_start = _ball(full, loser.start_m, r)
        if near_start.size:
            bad[max(int(near_start.min()) - i0, 0):] = True
        near_goal = _ball(full, loser.end_m, r)
        if near_goal.size:
            bad[:max(int(near_goal.max()) - i1 + 1, 0)] = True
        return bad

    def _first_free(self, bad: np.ndarray) -> float:
        free = np.flatnonzero(~bad)
        return float(free[0] * self.dt) if free.size else MAX_CLEARING_DELAY_S

    def delays(self, loser: PiecewisePolynomial, others: Sequence[PiecewisePolynomial],
               required_m: Sequence[float], buffer_m: float = CLEARING_BUFFER_M
               ) -> tuple[np.ndarray, list[float]]:
        """(bad (n_shift,): the shifts that do not clear `loser` from all `others`, each
        one's own smallest clearing shift)."""
        joint = np.zeros(self.n_shift, bool)
        own = []
        for other, req in zip(others, required_m, strict=True):
            bad = self.bad(loser, other, req, buffer_m)
            joint |= bad
            own.append(self._first_free(bad))
        return joint, own

    def first_free(self, bad: np.ndarray, after_s: float = -1.0) -> float:
        """The smallest clearing shift beyond after_s (MAX_CLEARING_DELAY_S if none)."""
        m0 = int(np.floor(after_s / self.dt + 1e-9)) + 1 if after_s >= 0 else 0
        return self._first_free(bad[m0:]) + m0 * self.dt if m0 < self.n_shift \
            else MAX_CLEARING_DELAY_S


def _ball(tree, point: np.ndarray, r: float) -> np.ndarray:
    """Indices of the tree's points strictly closer than r to `point`."""
    idx = np.asarray(tree.query_ball_point(point, r), dtype=np.int64)
    if not idx.size:
        return idx
    return idx[np.linalg.norm(tree.data[idx] - point, axis=1) < r]


def _clearing_for(plans: Sequence[VehiclePlan], assignment: dict, loser: int, margin_m: float,
                  params: PlannerParams, minimum_s: float) -> float:
    """Clearing delay of `loser` against every vehicle it has lost to."""
    beats = [w for (w, lo) in assignment.values() if lo == loser]
    return clearing_delay(plans[loser].trajectory, [plans[w].trajectory for w in beats],
                          [_required(plans, w, loser, margin_m) for w in beats],
                          params.conflict_dt_s, minimum_s)


def _pair_conflicts(a: VehiclePlan, b: VehiclePlan, margin_m: float) -> bool:
    d, _ = min_separation(a.trajectory, b.trajectory)
    return d < a.vehicle.radius_m + b.vehicle.radius_m + margin_m


def _delay_loser(plan: VehiclePlan, t_conflict_s: float, delay_s: float,
                 params: PlannerParams) -> VehiclePlan:
    """Inject the delay into pieces 0..k* and re-optimise with frozen segments (4.36-4.38)."""
    traj = plan.trajectory
    T = np.array(traj.durations_s, dtype=float)
    local = t_conflict_s - traj.t0_s
    if local <= 0 or params.delay_rule == "clearing":
        # a departure delay: the same certified trajectory, started later (the clearing rule,
        # or a conflict that happens while the loser still waits at its start)
        new_t0 = traj.t0_s + delay_s
        moved = PiecewisePolynomial(traj.durations_s, traj.coefficients, new_t0)
        return replace(plan, trajectory=moved)
    ends = np.cumsum(T)
    k_star = min(int(np.searchsorted(ends, local, side="right")), len(T) - 1)
    head = T[: k_star + 1]
    T_new = T.copy()
    T_new[: k_star + 1] = head + delay_s * head / head.sum()
    n = len(T)
    free_q = np.zeros(n - 1, bool)
    free_q[:k_star] = True  # waypoints before the conflict piece move; the rest are frozen
    free_T = np.zeros(n, bool)
    free_T[k_star + 1:] = True
    sto_params = plan.sto_params
    assert sto_params is not None and plan.problem is not None
    sto_params = replace(sto_params, weight_time=sto_params.weight_time
                         * params.replan_time_weight)
    waypoints = plan.sto.waypoints_m
    result = optimise_and_certify(plan.problem, plan.corridor, plan.segment_corridor,
                                  plan.vehicle, sto_params, waypoints, T_new, free_q, free_T,
                                  t0_s=traj.t0_s, refine=params.refine)
    return replace(plan, trajectory=result.trajectory, certificate=result.certificate,
                   sto=replace(result.sto, durations_s=np.array(result.trajectory.durations_s)),
                   metrics=metrics_of(result.trajectory, result.certificate,
                                      plan.metrics.runtime_s + result.sto.runtime_s),
                   repairs=plan.repairs + result.repairs)


def _delay_loser_named(plan: VehiclePlan, index: int, t_conflict_s: float, delay_s: float,
                       params: PlannerParams) -> VehiclePlan:
    """`_delay_loser`, with any failure reported as a PlanningError naming the vehicle."""
    try:
        return _delay_loser(plan, t_conflict_s, delay_s, params)
    except Exception as exc:
        kind = type(exc).__name__ if not isinstance(exc, PlanningError) else "error"
        raise InternalPlanningError(
            f"vehicles[{index}] ({plan.vehicle.id}): deconfliction re-optimisation after a "
            f"{delay_s:.2f} s delay failed ({kind}: {exc})") from exc


def _priority_order(plans: Sequence[VehiclePlan], params: PlannerParams) -> list[int]:
    """Vehicles without conflicts first, then by their earliest conflict, its winner (by
    `params.ordering`) before its loser."""
    key = _priority_keys(plans, params)
    return sorted(range(len(plans)), key=lambda k: (key[k], k))


def _priority_keys(plans: Sequence[VehiclePlan], params: PlannerParams) -> dict[int, float]:
    """Each vehicle's earliest sampled conflict time (−inf without one), its winner by
    `params.ordering` 1 µs before its loser."""
    events = detect_conflicts(plans, params.safety_margin_m, params.conflict_dt_s)
    key = {k: -np.inf for k in range(len(plans))}
    seen: set[int] = set()
    for ev in events:  # sorted by start time: the first event of a vehicle is its earliest
        winner, loser = choose_winner(plans, ev, params)
        for k, rank in ((winner, 0), (loser, 1)):
            if k not in seen:
                seen.add(k)
                key[k] = ev.t_start_s + 1e-6 * rank
    return key


def schedule_departures(plans: Sequence[VehiclePlan], params: PlannerParams
                        ) -> tuple[list[VehiclePlan], list[dict]]:
    """Prioritised departure delays (the clearing rule): in priority order, each vehicle
    departs at the earliest shift that keeps it clear of every vehicle before it. A vehicle
    that no shift can clear (one before it hovers on its path, or waits on it) moves ahead of
    that vehicle, and the pass restarts; at most len(plans)² moves."""
    margin = params.safety_margin_m
    order = _priority_order(plans, params)
    base = list(plans)
    moves = 0
    while True:
        current = list(base)
        rows: list[dict] = []
        blocked = None
        for pos, k in enumerate(order):
            ahead = order[:pos]
            if not ahead:
                continue
            others = [current[j].trajectory for j in ahead]
            req = [_required(current, j, k, margin) for j in ahead]
            delay = clearing_delay(current[k].trajectory, others, req, params.conflict_dt_s, 0.0)
            if delay >= MAX_CLEARING_DELAY_S:
                blocker = next(j for j in reversed(ahead) if clearing_delay(
                    current[k].trajectory, [current[j].trajectory],
                    [_required(current, j, k, margin)], params.conflict_dt_s, 0.0)
                    >= MAX_CLEARING_DELAY_S)
                blocked = (pos, order.index(blocker))
                break
            if delay > 0:
                tr = current[k].trajectory
                current[k] = replace(current[k], trajectory=PiecewisePolynomial(
                    tr.durations_s, tr.coefficients, tr.t0_s + delay))
                binding = _binding_vehicle(current, k, ahead, margin, params, delay)
                rows.append({
                    "round": 1 + moves,
                    "pair": sorted([current[binding].vehicle.id, current[k].vehicle.id]),
                    "winner": current[binding].vehicle.id,
                    "loser": current[k].vehicle.id,
                    "window_s": list(_window(plans[binding], plans[k], margin, params)),
                    "delay_s": delay,
                    "loser_final_time_s": current[k].trajectory.end_time_s,
                    "loser_feasible": bool(current[k].certificate.feasible),
                })
        if blocked is None or moves >= len(plans) ** 2:
            return current, rows
        pos, blocker_pos = blocked
        order.insert(blocker_pos, order.pop(pos))
        moves += 1


SCHEDULE_BUFFER_M = 0.05  # sampled clearance over the required distance (then exact checks)
PLACE_TRIES = 3  # placements a vehicle may fail before it is left unresolved
EXACT_TRIES = 20  # clearing shifts tried in turn until the exact certificate agrees
REROUTE_DELAY_S = 2.0  # a delay beyond this is worth trying a space-time route for
REROUTE_MIN_GAIN_S = 0.5  # a route must arrive this much before the delayed plan, and
REROUTE_GAIN_FRACTION = 0.5  # this fraction of the delay (a slower route holds others up)
REROUTE_BUFFER_M = 0.1  # search clearance over the required distance (chords vs curves)
REROUTE_HORIZON_STEPS = 200  # lattice steps beyond the straight-line lower bound
LATTICE_SPEED_FRACTION = 0.8  # face-diagonal lattice speed / v_max
REROUTE_SLOWDOWNS = (1.0, 1.4, 2.0)  # lattice step multipliers tried in turn
# node budget of an optional search (a delay would clear the vehicle; a mandatory one has
# spacetime.MAX_NODES): in a queue at a bottleneck most optional searches find nothing that
# beats the delay after exhausting their budget (wall_gap 64: 26 of 27 at 100 000 nodes,
# 15 s CPU); the routes that do win in the crossings need a few thousand
OPTIONAL_MAX_NODES = 25_000


@dataclass
class _RerouteContext:
    """What a space-time re-route needs beyond the plans: grids by radius, their summed-volume
    tables, and the mission's first instant."""

    grids: dict
    summed: dict
    t_base_s: float
    # exact pair checks made while placing, (i, j) i < j -> (d, t, bound) (threshold: required)
    checked: dict = field(default_factory=dict)

    def summed_for(self, radius_m: float) -> np.ndarray:
        if radius_m not in self.summed:
            from planning_core.corridor import summed_volume

            self.summed[radius_m] = summed_volume(self.grids[radius_m].occupied)
        return self.summed[radius_m]


def reroute(plan: VehiclePlan, others: Sequence[PiecewisePolynomial],
            required_m: Sequence[float], ctx: _RerouteContext,
            arrive_by_s: float | None = None) -> VehiclePlan | None:
    """Re-plan `plan`'s vehicle in space and time around `others` (their certified
    trajectories, waits and hovers included): space-time A*, per-piece corridors with
    separating planes, the fixed-assignment SOCP, the exact certificate. None if no lattice
    route (arriving by `arrive_by_s`, when given: the search's horizon), no separable pieces
    or no certified SOCP solution within the budgets."""
    from planning_core.separation import build_pieces
    from planning_core.socp import solve_fixed_assignment_socp
    from planning_core.spacetime import MAX_NODES, space_time_search, steps_to
    from planning_core.vehicle_plan import certify_on_corridor

    v = plan.vehicle
    grid = ctx.grids.get(v.radius_m)
    if grid is None:
        return None
    summed = ctx.summed_for(v.radius_m)
    cell = 2.0 * grid.resolution_m
    req = np.asarray(required_m, float)
    for slow in REROUTE_SLOWDOWNS:
        step = slow * np.sqrt(2.0) * cell / (LATTICE_SPEED_FRACTION * v.v_max)
        horizon = REROUTE_HORIZON_STEPS
        if arrive_by_s is not None:
            floor_steps = steps_to(np.subtract(v.goal_m, v.start_m), cell)
            depart = np.ceil((v.t0_s - ctx.t_base_s) / step - 1e-9)
            horizon = min(horizon, int((arrive_by_s - ctx.t_base_s) / step - depart
                                       - floor_steps))
            if horizon < 0:
                return None
        path = space_time_search(grid, summed, np.asarray(v.start_m), np.asarray(v.goal_m),
                                 list(others), req, ctx.t_base_s, v.t0_s, cell, step,
                                 REROUTE_BUFFER_M, horizon,
                                 OPTIONAL_MAX_NODES if arrive_by_s is not None else MAX_NODES)
        if path is None:
            return None  # a slower lattice cannot find what a faster one did not
        pieces = build_pieces(path, grid, summed, list(others), req)
        if pieces is None:
            continue
        sigma = np.arange(len(pieces.durations_s))
        res = solve_fixed_assignment_socp(np.asarray(v.start_m), np.asarray(v.goal_m),
                                          pieces.polytopes(), sigma, pieces.durations_s,
                                          v.v_max, v.a_max)
        if not res.success or res.coefficients is None:
            continue
        traj = PiecewisePolynomial(pieces.durations_s, res.coefficients, pieces.t0_s)
        cert = certify_on_corridor(traj, pieces.corridor, sigma, v)
        if not cert.feasible:
            continue
        note = (f"re-routed in space and time ({len(sigma)} pieces, lattice "
                f"{cell:.2f} m / {step:.3f} s, {path.expanded} nodes)")
        return replace(plan, trajectory=traj, corridor=pieces.corridor, segment_corridor=sigma,
                       certificate=cert, pruned_path_m=pieces.keyframes_m,
                       metrics=metrics_of(traj, cert, plan.metrics.runtime_s),
                       repairs=(*plan.repairs, note))
    return None


def schedule_spacetime(plans: Sequence[VehiclePlan], params: PlannerParams,
                       ctx: _RerouteContext) -> tuple[list[VehiclePlan], list[dict]]:
    """Prioritised planning in space and time (the default rule), as list scheduling: the
    next vehicle placed is the one whose earliest conflict, pushed back by the delay it now
    needs, comes first (ties: index); so a follower through a gap goes before an oncoming
    vehicle that would have to wait longer, and directions batch. The placed vehicle keeps
    its plan, departs later by its clearing delay (sampled, then stepped on until the exact
    certificate agrees), or flies a space-time route around every vehicle placed before it —
    when no delay clears it, or when its delay exceeds REROUTE_DELAY_S and the route arrives
    at least max(REROUTE_MIN_GAIN_S, REROUTE_GAIN_FRACTION · delay) earlier. A vehicle that
    neither clears waits for later (more vehicles placed, but all of them fixed); if none of
    the rest clears, they keep their plans and the exact certificate reports the conflicts,
    with a row per unresolved vehicle naming the pair and the spot."""
    margin = params.safety_margin_m
    n = len(plans)
    key0 = _priority_keys(plans, params)
    table = _ClearanceTable(plans, params.conflict_dt_s)
    current = list(plans)
    placed: list[int] = []
    remaining = sorted(range(n), key=lambda k: (key0[k], k))
    joint = {k: np.zeros(table.n_shift, bool) for k in range(n)}
    own: dict[int, list[float]] = {k: [] for k in range(n)}
    failed: set[int] = set()  # no delay and no route cleared it (against `placed` then)
    tries = dict.fromkeys(range(n), 0)
    rows: list[dict] = []
    def rank(k: int) -> tuple[float, int]:
        if k in failed:
            return (np.inf, k)
        d = table.first_free(joint[k])
        if d >= MAX_CLEARING_DELAY_S:
            d = _lattice_arrival_floor(current[k], ctx) - current[k].trajectory.end_time_s
        return (key0[k] + max(d, 0.0), k)

    while remaining:
        k = min(remaining, key=rank)
        if k in failed:
            break  # nobody left can be placed
        ahead = list(placed)
        chosen, resolution, checked = _place(current, k, ahead, joint[k], own[k], table, ctx,
                                             params)
        if chosen is None:
            failed.add(k)
            tries[k] += 1
            continue
        failed.intersection_update({j for j in failed if tries[j] >= PLACE_TRIES})
        remaining.remove(k)
        tr = current[k].trajectory
        current[k] = chosen
        placed.append(k)
        for j, hit in zip(ahead, checked, strict=False):
            ctx.checked[(min(j, k), max(j, k))] = hit
        for j in remaining:
            bad = table.bad(current[j].trajectory, chosen.trajectory,
                            _required(current, j, k, margin), SCHEDULE_BUFFER_M)
            joint[j] |= bad
            own[j].append(table.first_free(bad))
        if resolution == "none":
            continue
        binding = ahead[int(np.argmax(own[k]))]
        rows.append({
            "round": 1,
            "pair": sorted([current[binding].vehicle.id, current[k].vehicle.id]),
            "winner": current[binding].vehicle.id,
            "loser": current[k].vehicle.id,
            "window_s": list(_window(plans[binding], plans[k], margin, params)),
            "delay_s": chosen.trajectory.t0_s - tr.t0_s,
            "resolution": resolution,
            "loser_final_time_s": chosen.trajectory.end_time_s,
            "loser_feasible": bool(chosen.certificate.feasible),
        })
    for k in remaining:  # unresolved: say who blocks it and where
        blockers = [j for j, d in zip(placed, own[k], strict=True) if d >= MAX_CLEARING_DELAY_S]
        j = blockers[-1] if blockers else placed[-1]
        d, t = min_separation(current[k].trajectory, current[j].trajectory)
        spot = current[k].trajectory.evaluate(np.array([t]))[0]
        rows.append({
            "round": 1, "pair": sorted([current[j].vehicle.id, current[k].vehicle.id]),
            "winner": current[j].vehicle.id, "loser": current[k].vehicle.id,
            "window_s": [t, t], "delay_s": 0.0, "resolution": "none",
            "spot_m": [float(x) for x in spot], "loser_final_time_s":
            current[k].trajectory.end_time_s, "loser_feasible":
            bool(current[k].certificate.feasible),
            "reason": f"no departure delay and no space-time route keeps {current[k].vehicle.id}"
                      f" clear of {current[j].vehicle.id} (closest {d:.3f} m at t = {t:.2f} s)",
        })
    return current, rows


def _place(current: list[VehiclePlan], k: int, ahead: list[int], bad: np.ndarray,
           own: list[float], table: _ClearanceTable, ctx: _RerouteContext,
           params: PlannerParams) -> tuple[VehiclePlan | None, str, list]:
    """Vehicle k against the vehicles `ahead` (bad: their joint sampled bad shifts): its
    plan (resolution "none"), delayed ("delay") or routed ("route"); None if neither clears.
    Third: the exact check of the choice against each vehicle ahead, (d, t, bound) from
    `pair_min_separation` with the required distance as threshold."""
    from planning_core.separation import SweptBoxes

    margin = params.safety_margin_m
    tr = current[k].trajectory
    if not ahead:
        return current[k], "none", []
    others = [current[j].trajectory for j in ahead]
    swept = [SweptBoxes.of(o) for o in others]
    req = [_required(current, j, k, margin) for j in ahead]
    delay = table.first_free(bad)
    # the samples may miss a closest approach: step on to the next clearing shift until the
    # exact certificate agrees (EXACT_TRIES at most)
    checked: list = []
    for _ in range(EXACT_TRIES):
        if delay >= MAX_CLEARING_DELAY_S or _clear_of(tr.with_t0(tr.t0_s + delay), others,
                                                      req, swept, checked):
            break
        delay = table.first_free(bad, delay)
    else:
        delay = MAX_CLEARING_DELAY_S
    if delay <= 0.0:
        return current[k], "none", checked
    delayed_end = tr.end_time_s + delay
    gain = max(REROUTE_MIN_GAIN_S, REROUTE_GAIN_FRACTION * delay)
    optional = delay < MAX_CLEARING_DELAY_S
    if not optional or (
            delay > REROUTE_DELAY_S
            and _lattice_arrival_floor(current[k], ctx) < delayed_end - gain):
        routed = reroute(current[k], others, req, ctx,
                         delayed_end - gain if optional else None)
        route_checked: list = []
        if routed is not None and _clear_of(routed.trajectory, others, req, swept,
                                            route_checked) and (
                not optional or routed.trajectory.end_time_s < delayed_end - gain):
            return routed, "route", route_checked
    if delay < MAX_CLEARING_DELAY_S:
        return replace(current[k], trajectory=tr.with_t0(tr.t0_s + delay)), "delay", checked
    return None, "none", []


def _clear_of(traj: PiecewisePolynomial, others: Sequence[PiecewisePolynomial],
              required_m: Sequence[float], swept: Sequence, out: list | None = None) -> bool:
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


def _lattice_arrival_floor(plan: VehiclePlan, ctx: _RerouteContext) -> float:
    """Earliest arrival any lattice route could have (straight-line steps from departure)."""
    from planning_core.spacetime import steps_to

    v = plan.vehicle
    grid = ctx.grids.get(v.radius_m)
    if grid is None:
        return float("inf")
    cell = 2.0 * grid.resolution_m
    step = np.sqrt(2.0) * cell / (LATTICE_SPEED_FRACTION * v.v_max)
    d = np.asarray(v.goal_m, float) - np.asarray(v.start_m, float)
    return v.t0_s + step * steps_to(d, cell)


def _binding_vehicle(plans: Sequence[VehiclePlan], k: int, ahead: Sequence[int],
                     margin_m: float, params: PlannerParams, delay_s: float) -> int:
    """The vehicle ahead that needs the largest part of k's delay."""
    tr = plans[k].trajectory
    undelayed = PiecewisePolynomial(tr.durations_s, tr.coefficients, tr.t0_s - delay_s)
    need = [clearing_delay(undelayed, [plans[j].trajectory], [_required(plans, j, k, margin_m)],
                           params.conflict_dt_s, 0.0) for j in ahead]
    return ahead[int(np.argmax(need))]


def _window(a: VehiclePlan, b: VehiclePlan, margin_m: float, params: PlannerParams
            ) -> tuple[float, float]:
    """The first sampled conflict window of a pair in their undelayed plans (or its minimum)."""
    ev = detect_conflicts([a, b], margin_m, params.conflict_dt_s)
    if ev:
        return ev[0].t_start_s, ev[0].t_end_s
    _, t = min_separation(a.trajectory, b.trajectory)
    return t, t


def deconflict(plans: Sequence[VehiclePlan], params: PlannerParams,
               grids: dict | None = None
               ) -> tuple[tuple[VehiclePlan, ...], DeconflictionReport, tuple[VehiclePlan, ...]]:
    """Algorithm 1, the clearing schedule or prioritised space-time planning (`delay_rule`
    "seed", "clearing", "spacetime"), with the exact separation certificate. `grids`: the
    occupancy grid of each vehicle radius (needed for "spacetime" re-routes; without them it
    falls back to delays).

    Returns (plans, report, initial plans).
    """
    if params.delay_rule == "spacetime":
        t_start = time.perf_counter()
        if params.max_rounds == 0:  # R_max = 0: no deconfliction, only the certificate
            conflicts, min_sep, _ = exact_conflicts(plans, params.safety_margin_m)
            return tuple(plans), DeconflictionReport(
                (), min_sep, not conflicts, tuple(conflicts),
                runtime_s=time.perf_counter() - t_start), tuple(plans)
        ctx = _RerouteContext(dict(grids or {}), {},
                              min(p.trajectory.t0_s for p in plans))
        current, rows = schedule_spacetime(plans, params, ctx)
        # incremental: each pair was solved exactly when the later of the two was placed
        conflicts, min_sep, _ = exact_conflicts(current, params.safety_margin_m, ctx.checked)
        report = DeconflictionReport(tuple(rows), min_sep, not conflicts, tuple(conflicts),
                                     runtime_s=time.perf_counter() - t_start)
        return tuple(current), report, tuple(plans)
    if params.delay_rule == "clearing":
        t_start = time.perf_counter()
        current, rows = schedule_departures(plans, params)
        conflicts, min_sep, _ = exact_conflicts(current, params.safety_margin_m)
        report = DeconflictionReport(tuple(rows), min_sep, not conflicts, tuple(conflicts),
                                     runtime_s=time.perf_counter() - t_start)
        return tuple(current), report, tuple(plans)
    initial = tuple(plans)
    current = list(plans)
    margin = params.safety_margin_m
    assignment: dict[tuple[int, int], tuple[int, int]] = {}
    rounds: list[dict] = []
    t_start = time.perf_counter()
    for r in range(params.max_rounds):
        events = detect_conflicts(current, margin, params.conflict_dt_s)
        exact, _, times = exact_conflicts(current, margin)
        if not exact:
            break
        sampled_pairs = {(e.i, e.j) for e in events}
        for (i, j), t in times.items():
            if (i, j) not in sampled_pairs:
                h = params.conflict_dt_s
                events.append(ConflictEvent(i, j, t - h, t + h))
        events.sort(key=lambda e: (e.t_start_s, e.i, e.j))
        changed: set[int] = set()
        for ev in events:
            pair = (ev.i, ev.j)
            if (ev.i in changed or ev.j in changed) and not _pair_conflicts(
                    current[ev.i], current[ev.j], margin):
                continue  # an earlier change in this round already cleared the pair
            if pair not in assignment:
                assignment[pair] = choose_winner(current, ev, params)
            winner, loser = assignment[pair]
            delay = max(params.delay_alpha * (ev.t_end_s - ev.t_start_s), params.min_delay_s)
            if params.delay_rule == "clearing":
                shift = _clearing_for(current, assignment, loser, margin, params, delay)
                if shift >= MAX_CLEARING_DELAY_S:
                    # no delay of the loser clears it (e.g. the winner hovers on its path):
                    # the pair swaps roles when delaying the winner can clear it
                    assignment[pair] = (loser, winner)
                    swapped = _clearing_for(current, assignment, winner, margin, params, delay)
                    if swapped < MAX_CLEARING_DELAY_S:
                        winner, loser, shift = loser, winner, swapped
                    else:
                        assignment[pair] = (winner, loser)
                        shift = delay
                delay = shift
            changed.add(loser)
            current[loser] = _delay_loser_named(current[loser], loser, ev.t_start_s, delay,
                                                params)
            rounds.append({
                "round": r + 1,
                "pair": [current[ev.i].vehicle.id, current[ev.j].vehicle.id],
                "winner": current[winner].vehicle.id,
                "loser": current[loser].vehicle.id,
                "window_s": [ev.t_start_s, ev.t_end_s],
                "delay_s": delay,
                "loser_final_time_s": current[loser].trajectory.end_time_s,
                "loser_feasible": bool(current[loser].certificate.feasible),
            })
    conflicts, min_sep, _ = exact_conflicts(current, margin)
    report = DeconflictionReport(tuple(rounds), min_sep, not conflicts, tuple(conflicts),
                                 runtime_s=time.perf_counter() - t_start)
    return tuple(current), report, initial
