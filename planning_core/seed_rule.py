"""The seed's local temporal strategy (§3.6, §4.5, Algorithm 1), `delay_rule` "seed" (and the
clearing rule's per-pair variant of it): per round, the sampled conflicts in time order, a
delay into the loser's pieces before the conflict and a frozen-segment STO re-run."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace

import numpy as np

from planning_core.clearing import MAX_CLEARING_DELAY_S, choose_winner, clearing_delay
from planning_core.conflicts import _pair_conflicts, _required, detect_conflicts, exact_conflicts
from planning_core.deconflict_report import ConflictEvent, DeconflictionRound
from planning_core.errors import InternalPlanningError, PlanningError
from planning_core.mission import PlannerParams
from planning_core.refine import optimise_and_certify
from planning_core.trajectory import PiecewisePolynomial
from planning_core.vehicle_plan import VehiclePlan, metrics_of


def _clearing_for(plans: Sequence[VehiclePlan],
                  assignment: dict[tuple[int, int], tuple[int, int]], loser: int,
                  margin_m: float, params: PlannerParams, minimum_s: float) -> float:
    """Clearing delay of `loser` against every vehicle it has lost to."""
    beats = [w for (w, lo) in assignment.values() if lo == loser]
    return clearing_delay(plans[loser].trajectory, [plans[w].trajectory for w in beats],
                          [_required(plans, w, loser, margin_m) for w in beats],
                          params.conflict_dt_s, minimum_s)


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
    except Exception as exc:  # broad: any defect becomes an error naming the vehicle
        kind = type(exc).__name__ if not isinstance(exc, PlanningError) else "error"
        raise InternalPlanningError(
            f"vehicles[{index}] ({plan.vehicle.id}): deconfliction re-optimisation after a "
            f"{delay_s:.2f} s delay failed ({kind}: {exc})") from exc


def seed_rounds(plans: Sequence[VehiclePlan], params: PlannerParams
                ) -> tuple[list[VehiclePlan], list[DeconflictionRound]]:
    """Algorithm 1 for `params.max_rounds` rounds (or until the exact certificate finds no
    conflict): the plans after it and a row per injected delay."""
    current = list(plans)
    margin = params.safety_margin_m
    assignment: dict[tuple[int, int], tuple[int, int]] = {}
    rounds: list[DeconflictionRound] = []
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
            rounds.append(DeconflictionRound(
                round=r + 1, pair=(current[ev.i].vehicle.id, current[ev.j].vehicle.id),
                winner=current[winner].vehicle.id, loser=current[loser].vehicle.id,
                window_s=(ev.t_start_s, ev.t_end_s), delay_s=delay,
                loser_final_time_s=current[loser].trajectory.end_time_s,
                loser_feasible=bool(current[loser].certificate.feasible)))
    return current, rounds
