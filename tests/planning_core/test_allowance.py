"""The tracking allowance (`vehicles[k].tracking_allowance_m`): parsed, checked at the
endpoints, planned and certified as radius + allowance; nothing changes when it is 0."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from planning_core.allowance import planned_separation_m, planning_mission, required_in_flight_m
from planning_core.certify import min_separation
from planning_core.document import plan_document
from planning_core.mission import MissionError, distance_to_obstacle, parse_mission
from planning_core.pipeline import plan_mission
from planning_core.scenarios import load_scenario

ALLOWANCE_M = 0.2


def _doc(allowance: float | None = None) -> dict:
    doc = load_scenario("narrow_passage")
    if allowance is not None:
        for v in doc["vehicles"]:
            v["tracking_allowance_m"] = allowance
    return doc


def _strip_times(doc: dict) -> dict:
    """A plan document without its wall-clock figures."""
    out = copy.deepcopy(doc)
    out.pop("runtime_s")
    out["deconfliction"].pop("runtime_s")
    for v in out["vehicles"]:
        v.pop("stage_times_s")
        v["metrics"].pop("runtime_s")
    return out


def test_parsed_with_a_default_of_zero() -> None:
    m = parse_mission(_doc())
    assert all(v.tracking_allowance_m == 0.0 for v in m.vehicles)
    assert planning_mission(m) is m
    m2 = parse_mission(_doc(0.25))
    v = m2.vehicles[1]
    assert v.tracking_allowance_m == 0.25
    assert v.planned_radius_m == pytest.approx(0.55)
    other = m2.vehicles[0]
    assert required_in_flight_m(v, other, 0.2) == pytest.approx(0.8)
    assert planned_separation_m(v, other, 0.2) == pytest.approx(1.3)
    planned = planning_mission(m2).vehicles[1]
    assert planned.radius_m == pytest.approx(0.55) and planned.tracking_allowance_m == 0.0


@pytest.mark.parametrize("value, why", [(-0.1, "must be non-negative"),
                                        ("0.2", "expected a number"),
                                        (float("nan"), "must be finite")])
def test_a_bad_allowance_names_the_field(value: object, why: str) -> None:
    doc = _doc()
    doc["vehicles"][2]["tracking_allowance_m"] = value
    with pytest.raises(MissionError, match=why) as err:
        parse_mission(doc)
    assert err.value.field == "vehicles[2].tracking_allowance_m"


def test_the_endpoints_keep_radius_plus_allowance() -> None:
    doc = _doc()
    doc["vehicles"][0]["start"] = [17.55, 4, 1.5]  # 0.45 m from the wall: clear for r = 0.3
    parse_mission(doc)
    doc["vehicles"][0]["tracking_allowance_m"] = 0.2  # but not for r + a = 0.5
    with pytest.raises(MissionError, match="radius_m \\+ tracking_allowance_m") as err:
        parse_mission(doc)
    assert err.value.field == "vehicles[0].start"
    doc = _doc()
    doc["vehicles"][1]["start"] = [2, 5.0, 1.5]  # 1.0 m from uav_0's start: 0.8 m needed
    parse_mission(doc)
    doc["vehicles"][1]["tracking_allowance_m"] = 0.2  # 1.0 m needed
    doc["vehicles"][0]["tracking_allowance_m"] = 0.1
    with pytest.raises(MissionError, match=r"need 1\.100 m") as err:
        parse_mission(doc)
    assert err.value.field == "vehicles[1].start"


def test_zero_allowance_plans_exactly_as_before() -> None:
    doc = _doc()
    doc["vehicles"] = doc["vehicles"][:1]  # one vehicle keeps it quick
    before = plan_document(plan_mission(parse_mission(doc)))
    doc["vehicles"][0]["tracking_allowance_m"] = 0.0
    after = plan_document(plan_mission(parse_mission(doc)))
    assert "tracking_allowance_m" not in after["vehicles"][0]
    assert _strip_times(after) == _strip_times(before)


@pytest.fixture(scope="module")
def plans() -> tuple:
    return (plan_mission(parse_mission(_doc())),
            plan_mission(parse_mission(_doc(ALLOWANCE_M))))


def test_an_allowance_widens_the_certified_separation(plans: tuple) -> None:
    bare, wide = plans
    margin = wide.mission.planner.safety_margin_m
    need_flight = 2 * 0.3 + margin
    need_plan = 2 * (0.3 + ALLOWANCE_M) + margin
    assert bare.deconfliction.min_separation_m < need_plan  # narrow_passage keeps ~0.93 m
    assert wide.feasible and wide.deconfliction.conflict_free
    assert wide.deconfliction.min_separation_m >= need_plan - 1e-9
    for i, a in enumerate(wide.vehicles):
        for b in wide.vehicles[i + 1:]:
            d, _ = min_separation(a.trajectory, b.trajectory)
            assert d >= need_plan - 1e-9 > need_flight
    doc = plan_document(wide)
    for v in doc["vehicles"]:
        assert v["radius_m"] == 0.3 and v["tracking_allowance_m"] == ALLOWANCE_M
        assert v["planned_radius_m"] == pytest.approx(0.5)
    assert doc["mission"] == wide.mission.name
    assert wide.mission.vehicles[0].radius_m == 0.3  # the plan keeps the mission as given


def _clearance_m(plan) -> float:
    """The smallest distance of the (single) vehicle's trajectory from an obstacle (m)."""
    tr = plan.vehicles[0].trajectory
    pts = tr.evaluate(np.linspace(tr.t0_s, tr.end_time_s, 1500))
    return min(distance_to_obstacle(ob, p) for ob in plan.mission.map.obstacles for p in pts)


def test_an_allowance_widens_the_obstacle_clearance() -> None:
    doc = _doc()
    doc["vehicles"] = doc["vehicles"][:1]  # uav_0 turns through the passage, near its corner
    bare = plan_mission(parse_mission(doc))
    doc["vehicles"][0]["tracking_allowance_m"] = 0.5
    wide = plan_mission(parse_mission(doc))
    assert _clearance_m(bare) < 0.8  # r = 0.3 only
    assert wide.feasible and wide.vehicles[0].certificate.feasible
    assert _clearance_m(wide) >= 0.3 + 0.5 - 0.02  # sampled: within 2 cm of the certified r + a
    tr = wide.vehicles[0].trajectory
    pts = tr.evaluate(np.linspace(tr.t0_s, tr.end_time_s, 1500))
    lo, hi = np.array(wide.mission.map.bounds.min_m), np.array(wide.mission.map.bounds.max_m)
    assert np.all(pts >= lo + 0.8 - 1e-6) and np.all(pts <= hi - 0.8 + 1e-6)
