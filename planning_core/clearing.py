"""Departure delays that clear a vehicle (the clearing rule and the schedules' test): the
smallest time shift of a certified trajectory that keeps it clear of others, sampled; the
priority order by earliest conflict and its winner (path length or earliest arrival)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace
from typing import Any

import numpy as np

from planning_core.conflicts import _required, _window, detect_conflicts
from planning_core.deconflict_report import ConflictEvent, DeconflictionRound
from planning_core.mission import PlannerParams
from planning_core.trajectory import PiecewisePolynomial
from planning_core.vehicle_plan import VehiclePlan

CLEARING_BUFFER_M = 0.25  # slack over the sampled clearance, for the re-optimisation's drift


MAX_CLEARING_DELAY_S = 120.0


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


# (trajectory, k-d tree of all its samples, of its moving samples, first and last moving index)
_Entry = tuple[PiecewisePolynomial, Any, Any, int, int]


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
        self._trees: dict[int, _Entry] = {}

    def _entry(self, traj: PiecewisePolynomial) -> _Entry:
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


def _ball(tree: Any, point: np.ndarray, r: float) -> np.ndarray:
    """Indices of the tree's points strictly closer than r to `point`."""
    idx = np.asarray(tree.query_ball_point(point, r), dtype=np.int64)
    if not idx.size:
        return idx
    return np.asarray(idx[np.linalg.norm(tree.data[idx] - point, axis=1) < r])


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
                        ) -> tuple[list[VehiclePlan], list[DeconflictionRound]]:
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
        rows: list[DeconflictionRound] = []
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
                rows.append(DeconflictionRound(
                    round=1 + moves,
                    pair=_sorted_pair(current[binding].vehicle.id, current[k].vehicle.id),
                    winner=current[binding].vehicle.id, loser=current[k].vehicle.id,
                    window_s=_window(plans[binding], plans[k], margin, params), delay_s=delay,
                    loser_final_time_s=current[k].trajectory.end_time_s,
                    loser_feasible=bool(current[k].certificate.feasible)))
        if blocked is None or moves >= len(plans) ** 2:
            return current, rows
        pos, blocker_pos = blocked
        order.insert(blocker_pos, order.pop(pos))
        moves += 1


def _binding_vehicle(plans: Sequence[VehiclePlan], k: int, ahead: Sequence[int],
                     margin_m: float, params: PlannerParams, delay_s: float) -> int:
    """The vehicle ahead that needs the largest part of k's delay."""
    tr = plans[k].trajectory
    undelayed = PiecewisePolynomial(tr.durations_s, tr.coefficients, tr.t0_s - delay_s)
    need = [clearing_delay(undelayed, [plans[j].trajectory], [_required(plans, j, k, margin_m)],
                           params.conflict_dt_s, 0.0) for j in ahead]
    return ahead[int(np.argmax(need))]


def _sorted_pair(a: str, b: str) -> tuple[str, str]:
    return (a, b) if a <= b else (b, a)
