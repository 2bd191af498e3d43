"""Prioritised planning in space and time (`delay_rule` "spacetime", the default): list
scheduling over the vehicles, each placed one keeping its plan, departing later by its
clearing delay, or flying a space-time route (`spacetime.py` search, `separation.py`
corridors that separate by construction, the fixed-assignment SOCP) around the certified
trajectories placed before it; every choice is checked with the exact certificate."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from planning_core.certify import min_separation
from planning_core.clearing import (
    MAX_CLEARING_DELAY_S,
    _ClearanceTable,
    _priority_keys,
    _sorted_pair,
)
from planning_core.conflicts import _clear_of, _required, _window
from planning_core.deconflict_report import DeconflictionRound
from planning_core.mission import PlannerParams
from planning_core.occupancy import VoxelGrid
from planning_core.trajectory import PiecewisePolynomial
from planning_core.vehicle_plan import VehiclePlan, metrics_of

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


_Check = tuple[float, float, float]  # an exact pair check: (d, t, bound), `pair_min_separation`


@dataclass
class _RerouteContext:
    """What a space-time re-route needs beyond the plans: grids by radius, their summed-volume
    tables, and the mission's first instant."""

    grids: dict[float, VoxelGrid]
    summed: dict[float, np.ndarray]
    t_base_s: float
    # exact pair checks made while placing, (i, j) i < j -> (d, t, bound) (threshold: required)
    checked: dict[tuple[int, int], _Check] = field(default_factory=dict)

    def summed_for(self, radius_m: float) -> np.ndarray:
        if radius_m not in self.summed:
            from planning_core.corridor import summed_volume

            self.summed[radius_m] = summed_volume(self.grids[radius_m].occupied)
        return np.asarray(self.summed[radius_m])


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
                       ctx: _RerouteContext) -> tuple[list[VehiclePlan], list[DeconflictionRound]]:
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
    rows: list[DeconflictionRound] = []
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
        rows.append(DeconflictionRound(
            round=1, pair=_sorted_pair(current[binding].vehicle.id, current[k].vehicle.id),
            winner=current[binding].vehicle.id, loser=current[k].vehicle.id,
            window_s=_window(plans[binding], plans[k], margin, params),
            delay_s=chosen.trajectory.t0_s - tr.t0_s, resolution=resolution,
            loser_final_time_s=chosen.trajectory.end_time_s,
            loser_feasible=bool(chosen.certificate.feasible)))
    for k in remaining:  # unresolved: say who blocks it and where
        blockers = [j for j, d in zip(placed, own[k], strict=True) if d >= MAX_CLEARING_DELAY_S]
        j = blockers[-1] if blockers else placed[-1]
        d, t = min_separation(current[k].trajectory, current[j].trajectory)
        spot = current[k].trajectory.evaluate(np.array([t]))[0]
        rows.append(DeconflictionRound(
            round=1, pair=_sorted_pair(current[j].vehicle.id, current[k].vehicle.id),
            winner=current[j].vehicle.id, loser=current[k].vehicle.id, window_s=(t, t),
            delay_s=0.0, resolution="none", spot_m=(float(spot[0]), float(spot[1]),
                                                    float(spot[2])),
            loser_final_time_s=current[k].trajectory.end_time_s,
            loser_feasible=bool(current[k].certificate.feasible),
            reason=f"no departure delay and no space-time route keeps {current[k].vehicle.id}"
                   f" clear of {current[j].vehicle.id} (closest {d:.3f} m at t = {t:.2f} s)"))
    return current, rows


def _place(current: list[VehiclePlan], k: int, ahead: list[int], bad: np.ndarray,
           own: list[float], table: _ClearanceTable, ctx: _RerouteContext,
           params: PlannerParams) -> tuple[VehiclePlan | None, str, list[_Check]]:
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
    checked: list[_Check] = []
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
        route_checked: list[_Check] = []
        if routed is not None and _clear_of(routed.trajectory, others, req, swept,
                                            route_checked) and (
                not optional or routed.trajectory.end_time_s < delayed_end - gain):
            return routed, "route", route_checked
    if delay < MAX_CLEARING_DELAY_S:
        return replace(current[k], trajectory=tr.with_t0(tr.t0_s + delay)), "delay", checked
    return None, "none", []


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
    return float(v.t0_s + step * steps_to(d, cell))
