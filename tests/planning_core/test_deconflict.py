"""Fleet deconfliction: the seed's loop on narrow_passage (`delay_rule: seed`), honest
failure, the clearing rule. The default rule (space and time) is in
test_deconflict_spacetime.py."""

from dataclasses import replace

import numpy as np
import pytest

from planning_core.certify import min_separation
from planning_core.deconflict import clearing_delay, deconflict, detect_conflicts
from planning_core.mission import parse_mission
from planning_core.pipeline import plan_mission
from planning_core.scenarios import load_scenario


def _dense_min_distance(a, b, dt=0.01):
    t = np.arange(min(a.t0_s, b.t0_s), max(a.end_time_s, b.end_time_s) + dt, dt)
    return float(np.min(np.linalg.norm(a.evaluate(t) - b.evaluate(t), axis=1)))


@pytest.fixture(scope="module")
def narrow():
    doc = load_scenario("narrow_passage")
    doc["planner"]["delay_rule"] = "seed"
    mission = parse_mission(doc)
    return mission, plan_mission(mission)


def test_narrow_passage_conflicts_before_and_is_certified_after(narrow):
    mission, plan = narrow
    rep = plan.deconfliction
    assert rep.initial_conflicts, "independent plans must meet in the passage"
    assert rep.rounds
    assert rep.conflict_free and not rep.conflicts
    margin = mission.planner.safety_margin_m
    for i, a in enumerate(plan.vehicles):
        for b in plan.vehicles[i + 1:]:
            required = a.vehicle.radius_m + b.vehicle.radius_m + margin
            d, _ = min_separation(a.trajectory, b.trajectory)
            assert d >= required
            assert _dense_min_distance(a.trajectory, b.trajectory) >= d - 1e-9
    assert plan.feasible  # every loser's re-optimised trajectory is certified too


def test_round_table_has_the_seed_columns(narrow):
    _, plan = narrow
    for row in plan.deconfliction.rounds:
        assert set(row.to_json()) >= {"round", "pair", "winner", "loser", "window_s", "delay_s",
                            "loser_final_time_s"}
        assert row.loser in row.pair and row.winner in row.pair
        assert row.window_s[0] <= row.window_s[1]
        assert row.delay_s >= 0.5  # Δt_min


def test_only_the_loser_changes_in_a_round(narrow):
    mission, plan = narrow
    initial = plan.initial_vehicles
    params = replace(mission.planner, max_rounds=1)
    after, report, _ = deconflict(initial, params)
    losers = {row.loser for row in report.rounds}
    assert losers
    for before, now in zip(initial, after, strict=True):
        same = (before.trajectory.t0_s == now.trajectory.t0_s
                and np.array_equal(before.trajectory.durations_s, now.trajectory.durations_s)
                and np.array_equal(before.trajectory.coefficients, now.trajectory.coefficients))
        assert same == (now.vehicle.id not in losers)


def test_frozen_segments_keep_the_delay(narrow):
    _, plan = narrow
    row = plan.deconfliction.rounds[0]
    loser = next(v for v in plan.vehicles if v.vehicle.id == row.loser)
    before = next(v for v in plan.initial_vehicles if v.vehicle.id == row.loser)
    # the loser arrives later than it did, and still at rest on its goal
    assert loser.trajectory.end_time_s > before.trajectory.end_time_s
    np.testing.assert_allclose(loser.trajectory.end_m, before.trajectory.end_m, atol=1e-6)


def test_seed_rule_that_cannot_clear_reports_conflicts():
    doc = load_scenario("wall_gap", vehicles=8)
    doc["planner"].update({"delay_rule": "seed", "max_rounds": 2, "ordering": "path_length"})
    plan = plan_mission(parse_mission(doc))
    rep = plan.deconfliction
    assert not rep.conflict_free
    assert rep.conflicts
    for c in rep.conflicts:
        assert c.min_distance_m < c.required_m


def test_clearing_rule_clears_wall_gap_exactly():
    doc = load_scenario("wall_gap", vehicles=8)
    doc["planner"]["delay_rule"] = "clearing"
    mission = parse_mission(doc)
    plan = plan_mission(mission)
    rep = plan.deconfliction
    assert rep.conflict_free
    assert rep.min_separation_m >= 0.8
    assert rep.initial_conflicts
    # departure delays only: every trajectory keeps its certified shape
    for before, now in zip(plan.initial_vehicles, plan.vehicles, strict=True):
        np.testing.assert_array_equal(before.trajectory.coefficients, now.trajectory.coefficients)
        assert now.trajectory.t0_s >= before.trajectory.t0_s
        assert now.certificate.feasible


def test_different_radii_and_late_start():
    doc = load_scenario("narrow_passage")
    doc["vehicles"][0]["radius_m"] = 0.4
    doc["vehicles"][2]["t0_s"] = 2.0
    mission = parse_mission(doc)
    plan = plan_mission(mission)
    assert plan.vehicles[2].trajectory.t0_s >= 2.0
    a, c = plan.vehicles[0], plan.vehicles[2]
    assert plan.deconfliction.conflict_free
    d, _ = min_separation(a.trajectory, c.trajectory)
    assert d >= 0.4 + 0.3 + mission.planner.safety_margin_m


def test_clearing_delay_is_the_smallest_clearing_shift(narrow):
    mission, plan = narrow
    a, b = plan.initial_vehicles[0].trajectory, plan.initial_vehicles[2].trajectory
    delay = clearing_delay(b, [a], [0.8], 0.1, 0.0)
    assert 0 < delay < 60
    events = detect_conflicts(plan.initial_vehicles, mission.planner.safety_margin_m, 0.05)
    assert any({e.i, e.j} == {0, 2} for e in events)


@pytest.mark.slow
def test_parallel_planning_gives_the_same_plan():
    from planning_core.document import plan_document

    mission = parse_mission(load_scenario("wall_gap", vehicles=6))

    def strip(doc):
        for v in doc["vehicles"]:
            v.pop("stage_times_s")
            v["metrics"].pop("runtime_s")
        doc.pop("runtime_s")
        doc["deconfliction"].pop("runtime_s")
        return doc

    one = strip(plan_document(plan_mission(mission, workers=1)))
    two = strip(plan_document(plan_mission(mission, workers=2)))
    assert one == two


def _dense_clearing_delay(loser, others, required_m, dt_s, minimum_s):
    """The definition of `clearing_delay`, on the dense sample-distance matrix."""
    from scipy.spatial.distance import cdist

    from planning_core.deconflict import CLEARING_BUFFER_M, MAX_CLEARING_DELAY_S

    dt = max(dt_s, 0.1)
    t_lo = min(loser.t0_s, *(o.t0_s for o in others))
    t_hi = max(loser.end_time_s, *(o.end_time_s for o in others)) + MAX_CLEARING_DELAY_S
    t = np.arange(t_lo, t_hi + dt, dt)
    L = loser.evaluate(t)
    n_shift = int(MAX_CLEARING_DELAY_S / dt) + 1
    bad = np.zeros(n_shift, bool)
    for other, req in zip(others, required_m, strict=True):
        B = cdist(other.evaluate(t), L) < req + CLEARING_BUFFER_M
        s, sp = np.nonzero(B)
        m = s - sp
        bad[m[(m >= 0) & (m < n_shift)]] = True
        if B[:, 0].any():
            bad[int(np.flatnonzero(B[:, 0])[0]):] = True
    m0 = int(np.ceil(minimum_s / dt - 1e-9))
    free = np.flatnonzero(~bad[m0:])
    return float((m0 + free[0]) * dt) if free.size else MAX_CLEARING_DELAY_S


def test_clearing_delay_equals_its_dense_definition():
    from planning_core.trajectory import PiecewisePolynomial

    mission = parse_mission(load_scenario("wall_gap", vehicles=6))
    plans = plan_mission(replace(mission, planner=replace(mission.planner, max_rounds=0))
                         ).vehicles
    rng = np.random.default_rng(7)
    for _ in range(25):
        k = int(rng.integers(len(plans)))
        ahead = [j for j in range(len(plans)) if j != k and rng.uniform() < 0.6] or [(k + 1) % 6]
        others = [PiecewisePolynomial(plans[j].trajectory.durations_s,
                                      plans[j].trajectory.coefficients,
                                      plans[j].trajectory.t0_s + float(rng.uniform(0, 8)))
                  for j in ahead]
        req = [float(rng.uniform(0.5, 1.5)) for _ in ahead]
        m0 = float(rng.uniform(0, 2))
        assert clearing_delay(plans[k].trajectory, others, req, 0.05, m0) == \
            _dense_clearing_delay(plans[k].trajectory, others, req, 0.05, m0)


def test_round_rows_serialise_to_the_plan_documents_rows(narrow):
    """The typed rows write the plan document's `deconfliction.rounds` as before: the seed's
    columns, JSON types, and the space-time rule's `resolution` only when it set one."""
    import json

    from planning_core.deconflict import DeconflictionRound
    from planning_core.document import plan_document

    _, plan = narrow
    doc = plan_document(plan)
    rows = doc["deconfliction"]["rounds"]
    assert rows == [r.to_json() for r in plan.deconfliction.rounds]
    assert json.loads(json.dumps(rows)) == rows
    row = DeconflictionRound(2, ("a", "b"), "a", "b", (1.0, 1.5), 0.5, 9.0, True)
    assert row.to_json() == {"round": 2, "pair": ["a", "b"], "winner": "a", "loser": "b",
                             "window_s": [1.0, 1.5], "delay_s": 0.5,
                             "loser_final_time_s": 9.0, "loser_feasible": True}
    unresolved = DeconflictionRound(1, ("a", "b"), "a", "b", (3.0, 3.0), 0.0, 9.0, False,
                                    "none", (1.0, 2.0, 3.0), "why")
    assert list(unresolved.to_json()) == ["round", "pair", "winner", "loser", "window_s",
                                          "delay_s", "resolution", "spot_m",
                                          "loser_final_time_s", "loser_feasible", "reason"]
