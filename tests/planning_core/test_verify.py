"""Re-certification of plan documents: our own plans pass, every doctored one is caught."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from planning_core.document import plan_document
from planning_core.mission import parse_mission
from planning_core.pipeline import plan_mission
from planning_core.scenarios import load_scenario
from planning_core.verify import verify_plan


@pytest.fixture(scope="module")
def narrow():
    doc = load_scenario("narrow_passage")
    mission = parse_mission(doc)
    return doc, mission, plan_document(plan_mission(mission))


def test_our_plan_verifies(narrow):
    _, mission, plan = narrow
    verdict = verify_plan(mission, plan)
    assert verdict.ok and verdict.reasons == ()
    assert verdict.min_separation_m == pytest.approx(plan["deconfliction"]["min_separation_m"])


def test_an_undeconflicted_plan_is_not_conflict_free(narrow):
    doc, _, _ = narrow
    raw = copy.deepcopy(doc)
    raw.setdefault("planner", {})["max_rounds"] = 0
    mission = parse_mission(raw)
    verdict = verify_plan(mission, plan_document(plan_mission(mission)))
    assert verdict.feasible and not verdict.conflict_free and not verdict.ok
    assert any(" and " in r and "required" in r for r in verdict.reasons)


def test_a_faster_plan_breaks_the_speed_limit(narrow):
    _, mission, plan = narrow
    bad = copy.deepcopy(plan)
    traj = bad["vehicles"][1]["trajectory"]
    k = np.arange(6)
    traj["durations_s"] = [0.5 * t for t in traj["durations_s"]]
    traj["coefficients"] = (np.asarray(traj["coefficients"]) / 0.5 ** k).tolist()
    verdict = verify_plan(mission, bad)
    assert not verdict.feasible
    assert any(r.startswith("uav_1: speed") for r in verdict.reasons)


def test_a_corridor_through_a_block_is_refused(narrow):
    """A doctored plan: one box over the whole map, the trajectory straight through a block."""
    _, mission, plan = narrow
    bad = copy.deepcopy(plan)
    v = bad["vehicles"][0]
    lo, hi = mission.map.bounds.min_m, mission.map.bounds.max_m
    v["corridor"] = [{"A": [[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]],
                      "b": [hi[0], -lo[0], hi[1], -lo[1], hi[2], -lo[2]]}]
    v["segment_corridor"] = [0] * len(v["trajectory"]["durations_s"])
    verdict = verify_plan(mission, bad)
    assert not verdict.feasible
    assert any("uav_0: corridor polytope 0 is not free" in r for r in verdict.reasons)


def test_a_plan_that_starts_elsewhere_or_moving_is_refused(narrow):
    _, mission, plan = narrow
    bad = copy.deepcopy(plan)
    c = np.asarray(bad["vehicles"][2]["trajectory"]["coefficients"])
    c[0, :, 0] += [0.5, 0.0, 0.0]  # first piece shifted: start moved, and a jump at piece 1
    c[0, :, 1] += [0.3, 0.0, 0.0]  # and a velocity at the start
    bad["vehicles"][2]["trajectory"]["coefficients"] = c.tolist()
    reasons = verify_plan(mission, bad).reasons
    assert any("uav_2: trajectory start is" in r for r in reasons)
    assert any("uav_2: not at rest at its start" in r for r in reasons)


@pytest.mark.parametrize("mutate", [
    lambda p: p.update(vehicles="nope"),
    lambda p: p["vehicles"].pop(),
    lambda p: p["vehicles"].append(copy.deepcopy(p["vehicles"][0])),
    lambda p: p["vehicles"][0].update(id="ghost"),
    lambda p: p["vehicles"][0].update(trajectory={"durations_s": [1.0]}),
    lambda p: p["vehicles"][0].update(corridor=[{"A": [[1, 0]], "b": [1]}]),
    lambda p: p["vehicles"][0].update(segment_corridor=[99]),
    lambda p: p["vehicles"][0]["trajectory"].update(t0_s=-5.0),
])
def test_malformed_plans_give_reasons_not_exceptions(narrow, mutate):
    _, mission, plan = narrow
    bad = copy.deepcopy(plan)
    mutate(bad)
    verdict = verify_plan(mission, bad)
    assert not verdict.ok and verdict.reasons
