"""The fleet's exact separation certificate: batched pair minima, slot pruning and the
incremental checks of the schedule give the same numbers as `certify.min_separation` pair by
pair."""

from __future__ import annotations

import numpy as np

from planning_core.certify import min_separation
from planning_core.deconflict import exact_conflicts
from planning_core.mission import parse_mission
from planning_core.pipeline import plan_mission
from planning_core.scenarios import load_scenario
from planning_core.separation import SweptBoxes, min_separation_windows, pair_lower_bounds


def _brute(plans, margin):
    best, bad = np.inf, set()
    for i in range(len(plans)):
        for j in range(i + 1, len(plans)):
            d, _ = min_separation(plans[i].trajectory, plans[j].trajectory)
            best = min(best, d)
            if d < plans[i].vehicle.radius_m + plans[j].vehicle.radius_m + margin:
                bad.add((plans[i].vehicle.id, plans[j].vehicle.id))
    return best, bad


def test_batched_windows_equal_min_separation_one_by_one():
    plan = plan_mission(parse_mission(load_scenario("crossing", vehicles=6)))
    trajs = [v.trajectory for v in plan.initial_vehicles]
    rng = np.random.default_rng(5)
    items = []
    for _ in range(40):
        i, j = rng.choice(len(trajs), 2, replace=False)
        lo = float(rng.uniform(-1.0, 12.0))
        items.append((trajs[i], trajs[j], lo, lo + float(rng.uniform(0.0, 6.0))))
    d, t = min_separation_windows(items)
    for (a, b, lo, hi), dk, tk in zip(items, d, t, strict=True):
        want_d, want_t = min_separation(a, b, t_end_s=hi, t_start_s=lo)
        assert dk == want_d and tk == want_t


def test_slot_bounds_never_exceed_the_true_minimum():
    plan = plan_mission(parse_mission(load_scenario("wall_gap", vehicles=8)))
    trajs = [v.trajectory for v in plan.vehicles]
    lower = pair_lower_bounds([SweptBoxes.of(tr) for tr in trajs])
    for i in range(len(trajs)):
        for j in range(i + 1, len(trajs)):
            assert lower[i, j] <= min_separation(trajs[i], trajs[j])[0] + 1e-12


def test_fleet_certificate_equals_pair_by_pair_before_and_after_deconfliction():
    mission = parse_mission(load_scenario("crossing", vehicles=8))
    plan = plan_mission(mission)
    margin = mission.planner.safety_margin_m
    rep = plan.deconfliction
    # after: the incremental certificate of the schedule
    best, bad = _brute(plan.vehicles, margin)
    assert rep.min_separation_m == best and not bad and rep.conflict_free
    # before: every crossing pair meets in the centre
    conflicts, min_sep, _ = exact_conflicts(list(plan.initial_vehicles), margin)
    best0, bad0 = _brute(plan.initial_vehicles, margin)
    assert min_sep == best0 and {(c.vehicle_a, c.vehicle_b) for c in conflicts} == bad0
    assert len(bad0) > 0
