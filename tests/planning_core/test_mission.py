"""Mission document `corridor-gcs/mission/v1` (CONTRACTS.md §1): parsing and validation.

A valid document becomes frozen dataclasses; every bad one gives exactly one `MissionError`
whose `field` names the place at fault and whose message says why — never anything else.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from planning_core.mission import (
    BoxObstacle,
    CylinderObstacle,
    Geodetic,
    LinkSpec,
    Mission,
    MissionError,
    PlannerParams,
    SphereObstacle,
    VehicleSpec,
    load_mission,
    parse_mission,
)
from planning_core.scenarios import load_scenario, scenario_names
from tests.planning_core.mission_docs import (
    Path_,
    _check,
    _del,
    _error,
    _get,
    _set,
    minimal_doc,
    valid_doc,
)

# ---------------------------------------------------------------- valid documents


def test_valid_mission_round_trips_into_dataclasses() -> None:
    doc = valid_doc()
    before = copy.deepcopy(doc)
    m = parse_mission(doc)
    assert doc == before, "parse_mission must not mutate its input"
    assert isinstance(m, Mission)
    assert m.name == "test-mission"
    assert m.origin == Geodetic(48.1351, 11.582, 520.0)
    assert m.map.bounds.min_m == (0.0, 0.0, 0.0)
    assert m.map.bounds.max_m == (20.0, 10.0, 5.0)
    assert all(isinstance(v, float) for v in m.map.bounds.max_m)
    assert m.map.resolution_m == 0.2
    assert m.map.obstacles == (
        BoxObstacle((8.0, 0.0, 0.0), (10.0, 4.0, 5.0)),
        CylinderObstacle((15.0, 7.0), 0.5, 0.0, 4.0),
        SphereObstacle((4.0, 7.0, 2.5), 1.0),
    )
    pts = m.map.points_m
    assert pts.shape == (2, 3) and pts.dtype == np.float64
    np.testing.assert_array_equal(pts, [[17, 2, 1], [17, 2, 1.2]])
    v0, v1 = m.vehicles
    assert v0 == VehicleSpec("uav_0", (1.0, 1.0, 1.5), (19.0, 1.0, 1.5), 0.3, 2.0, 2.5, 1.5,
                             LinkSpec("udpout:127.0.0.1:14540", 3, "ardupilot"))
    assert v1.id == "uav_1" and v1.t0_s == 0.0 and v1.link is None
    assert (v1.radius_m, v1.v_max, v1.a_max) == (0.25, 1.5, 1.0)
    default = PlannerParams()
    assert m.planner == dataclasses.replace(default, method="miqp", max_rounds=3)
    with pytest.raises(dataclasses.FrozenInstanceError):
        m.vehicles[0].v_max = 3.0  # type: ignore[misc]


def test_minimal_mission_takes_every_default() -> None:
    m = parse_mission(minimal_doc())
    assert m.name == "mission"
    assert m.origin is None
    assert m.map.obstacles == ()
    assert m.map.points_m.shape == (0, 3)
    p = m.planner
    assert p == PlannerParams()
    assert (p.method, p.corridor_penalty, p.safety_margin_m, p.max_rounds) == ("sto", "l2",
                                                                              0.2, 10)
    assert (p.conflict_dt_s, p.delay_alpha, p.min_delay_s) == (0.05, 0.3, 0.5)
    assert (p.replan_time_weight, p.ordering) == (0.5, "path_length")
    link = parse_mission(_set(minimal_doc(), ("vehicles", 0, "link"), {"url": "udp:x:1"}))
    assert link.vehicles[0].link == LinkSpec("udp:x:1", 1, "px4")


def test_every_planner_field_is_read() -> None:
    planner = {"method": "sto", "corridor_penalty": "log", "safety_margin_m": 0.0,
               "max_rounds": 0, "conflict_dt_s": 0.1, "delay_alpha": 1.0, "min_delay_s": 0.25,
               "replan_time_weight": 0.1, "ordering": "earliest_arrival",
               "delay_rule": "clearing", "refine": "qp", "miqp_solver": "scip",
               "miqp_times": "sto"}
    m = parse_mission(_set(minimal_doc(), ("planner",), planner))
    assert m.planner == PlannerParams(
        method="sto", corridor_penalty="log", safety_margin_m=0.0, max_rounds=0,
        conflict_dt_s=0.1, delay_alpha=1.0, min_delay_s=0.25, replan_time_weight=0.1,
        ordering="earliest_arrival", delay_rule="clearing", refine="qp", miqp_solver="scip",
        miqp_times="sto",
    )


def test_gurobi_solver_is_accepted_only_where_gurobipy_is_installed(monkeypatch) -> None:
    import importlib.util

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec",
                        lambda name, *a: None if name == "gurobipy" else real(name, *a))
    doc = _set(minimal_doc(), ("planner",), {"method": "miqp", "miqp_solver": "gurobi"})
    _check(_error(doc), "planner.miqp_solver", "needs gurobipy, which is not installed")
    monkeypatch.undo()
    if real("gurobipy") is not None:
        assert parse_mission(doc).planner.miqp_solver == "gurobi"


@pytest.mark.parametrize(
    ("path", "value"),
    [
        (("planner",), None),
        (("planner",), {}),
        (("origin",), None),
        (("origin",), {"lat_deg": -90, "lon_deg": 180}),
        (("origin",), {"lat_deg": 90, "lon_deg": -180}),
        (("vehicles", 0, "link"), None),
        (("vehicles", 0, "t0_s"), 0),
        (("map", "obstacles"), []),
        (("map", "point_cloud"), None),
        (("map", "point_cloud"), {"points": []}),
        # exactly radius_m from the bounds is allowed
        (("vehicles", 0, "start"), [0.3, 0.3, 0.3]),
        (("vehicles", 0, "goal"), [11.7, 5.7, 2.7]),
    ],
)
def test_accepted_edge_values(path: Path_, value: Any) -> None:
    assert isinstance(parse_mission(_set(minimal_doc(), path, value)), Mission)


@pytest.mark.parametrize("name", scenario_names())
def test_builtin_scenarios_are_valid(name: str) -> None:
    m = parse_mission(load_scenario(name))
    assert m.vehicles
    assert load_scenario(name) == load_scenario(name)


@pytest.mark.parametrize("n", [1, 2, 3, 8, 13])
def test_wall_gap_scenario_sizes_are_valid(n: int) -> None:
    m = parse_mission(load_scenario("wall_gap", vehicles=n))
    assert len(m.vehicles) == n
    assert len({v.id for v in m.vehicles}) == n


# ---------------------------------------------------------------- missing fields

MISSING = [
    (("schema",), "schema"),
    (("map",), "map"),
    (("vehicles",), "vehicles"),
    (("map", "bounds"), "map.bounds"),
    (("map", "resolution_m"), "map.resolution_m"),
    (("map", "bounds", "min"), "map.bounds.min"),
    (("map", "bounds", "max"), "map.bounds.max"),
    (("map", "obstacles", 0, "type"), "map.obstacles[0].type"),
    (("map", "obstacles", 0, "min"), "map.obstacles[0].min"),
    (("map", "obstacles", 0, "max"), "map.obstacles[0].max"),
    (("map", "obstacles", 1, "center"), "map.obstacles[1].center"),
    (("map", "obstacles", 1, "radius"), "map.obstacles[1].radius"),
    (("map", "obstacles", 1, "z_min"), "map.obstacles[1].z_min"),
    (("map", "obstacles", 1, "z_max"), "map.obstacles[1].z_max"),
    (("map", "obstacles", 2, "center"), "map.obstacles[2].center"),
    (("map", "obstacles", 2, "radius"), "map.obstacles[2].radius"),
    (("origin", "lat_deg"), "origin.lat_deg"),
    (("origin", "lon_deg"), "origin.lon_deg"),
    (("vehicles", 0, "link", "url"), "vehicles[0].link.url"),
] + [
    (("vehicles", i, key), f"vehicles[{i}].{key}")
    for i in (0, 1)
    for key in ("id", "start", "goal", "radius_m", "v_max", "a_max")
]


@pytest.mark.parametrize(("path", "field"), MISSING, ids=[f for _, f in MISSING])
def test_missing_required_field(path: Path_, field: str) -> None:
    _check(_error(_del(valid_doc(), path)), field, "missing required field")


@pytest.mark.parametrize("key", ["points", "path"])
def test_point_cloud_needs_exactly_one_source(key: str) -> None:
    doc = valid_doc()
    doc["map"]["point_cloud"] = {} if key == "points" else {"points": [], "path": "x.ply"}
    _check(_error(doc), "map.point_cloud", "exactly one of 'path' or 'points'")


# ---------------------------------------------------------------- unknown fields

UNKNOWN = [
    ((), ""),
    (("map",), "map."),
    (("map", "bounds"), "map.bounds."),
    (("map", "obstacles", 0), "map.obstacles[0]."),
    (("map", "obstacles", 1), "map.obstacles[1]."),
    (("map", "obstacles", 2), "map.obstacles[2]."),
    (("map", "point_cloud"), "map.point_cloud."),
    (("vehicles", 1), "vehicles[1]."),
    (("vehicles", 0, "link"), "vehicles[0].link."),
    (("planner",), "planner."),
    (("origin",), "origin."),
]


@pytest.mark.parametrize(("path", "prefix"), UNKNOWN, ids=[p or "top" for _, p in UNKNOWN])
def test_unknown_field(path: Path_, prefix: str) -> None:
    doc = valid_doc()
    _get(doc, path)["colour"] = "red"
    _check(_error(doc), f"{prefix}colour", "unknown field")


@pytest.mark.parametrize(
    ("path", "typo"),
    [
        (("vehicles", 0), "radius"),  # a near-miss of radius_m is not silently ignored
        (("planner",), "penalty"),
        (("planner",), "safety_margin"),
        (("map",), "resolution"),
    ],
)
def test_typo_of_a_known_field_is_an_error(path: Path_, typo: str) -> None:
    doc = valid_doc()
    _get(doc, path)[typo] = 1
    prefix = {("vehicles", 0): "vehicles[0].", ("planner",): "planner.", ("map",): "map."}
    _check(_error(doc), prefix[path] + typo, "unknown field")


# ---------------------------------------------------------------- wrong types

WRONG_TYPES = [
    (("vehicles", 0, "v_max"), "2", "vehicles[0].v_max", "expected a number, got str"),
    (("vehicles", 0, "v_max"), True, "vehicles[0].v_max", "expected a number, got bool"),
    (("vehicles", 1, "a_max"), False, "vehicles[1].a_max", "expected a number, got bool"),
    (("vehicles", 0, "radius_m"), None, "vehicles[0].radius_m", "expected a number, got null"),
    (("vehicles", 0, "radius_m"), [0.3], "vehicles[0].radius_m", "expected a number, got list"),
    (("map", "resolution_m"), "0.2", "map.resolution_m", "expected a number, got str"),
    (("vehicles", 0, "t0_s"), "now", "vehicles[0].t0_s", "expected a number, got str"),
    (("vehicles", 0, "start"), [1, 2], "vehicles[0].start", "expected a list of 3 numbers"),
    (("vehicles", 0, "start"), [1, 2, 3, 4], "vehicles[0].start",
     "expected a list of 3 numbers"),
    (("vehicles", 1, "goal"), {"x": 1, "y": 2, "z": 3}, "vehicles[1].goal",
     "expected a list of 3 numbers"),
    (("vehicles", 1, "goal"), "1,2,3", "vehicles[1].goal", "expected a list of 3 numbers"),
    (("vehicles", 0, "start"), [1, "2", 3], "vehicles[0].start[1]",
     "expected a number, got str"),
    (("vehicles", 0, "start"), [1, 2, True], "vehicles[0].start[2]",
     "expected a number, got bool"),
    (("map", "bounds", "max"), [20, 10], "map.bounds.max", "expected a list of 3 numbers"),
    (("map", "bounds", "min"), [0, None, 0], "map.bounds.min[1]", "expected a number, got null"),
    (("map", "obstacles", 1, "center"), [15, 7, 0], "map.obstacles[1].center",
     "expected a list of 2 numbers"),
    (("map", "obstacles", 2, "center"), [4, 7], "map.obstacles[2].center",
     "expected a list of 3 numbers"),
    (("map", "obstacles", 2, "radius"), "1", "map.obstacles[2].radius",
     "expected a number, got str"),
    (("map", "obstacles", 0, "type"), "cone", "map.obstacles[0].type",
     "must be one of box, cylinder, sphere"),
    (("map", "obstacles", 0, "type"), 1, "map.obstacles[0].type", "expected a string, got int"),
    (("map", "obstacles", 0), "box", "map.obstacles[0]", "expected an object, got str"),
    (("map", "obstacles"), {"type": "box"}, "map.obstacles", "expected a list"),
    (("map", "obstacles"), None, "map.obstacles", "expected a list"),
    (("map",), "map.json", "map", "expected an object, got str"),
    (("map",), [], "map", "expected an object, got list"),
    (("map", "bounds"), [[0, 0, 0], [20, 10, 5]], "map.bounds", "expected an object, got list"),
    (("map", "point_cloud"), [[17, 2, 1]], "map.point_cloud", "expected an object, got list"),
    (("map", "point_cloud", "points"), "pts", "map.point_cloud.points",
     "expected a list of [x, y, z]"),
    (("map", "point_cloud", "points"), [[17, 2, 1], [17, 2]], "map.point_cloud.points[1]",
     "expected a list of 3 numbers"),
    (("vehicles",), {"uav_0": {}}, "vehicles", "expected a non-empty list"),
    (("vehicles",), "uav_0", "vehicles", "expected a non-empty list"),
    (("vehicles", 1), ["uav_1"], "vehicles[1]", "expected an object, got list"),
    (("vehicles", 0, "id"), 7, "vehicles[0].id", "expected a string, got int"),
    (("vehicles", 0, "id"), "", "vehicles[0].id", "must not be empty"),
    (("vehicles", 0, "link"), "udp:1", "vehicles[0].link", "expected an object, got str"),
    (("vehicles", 0, "link", "url"), 14540, "vehicles[0].link.url", "expected a string"),
    (("vehicles", 0, "link", "system_id"), 1.5, "vehicles[0].link.system_id",
     "expected an integer, got float"),
    (("vehicles", 0, "link", "system_id"), True, "vehicles[0].link.system_id",
     "expected an integer, got bool"),
    (("vehicles", 0, "link", "system_id"), 0, "vehicles[0].link.system_id",
     "must be at least 1"),
    (("vehicles", 0, "link", "autopilot"), "inav", "vehicles[0].link.autopilot",
     "must be one of px4, ardupilot"),
    (("planner",), "fast", "planner", "expected an object, got str"),
    (("planner",), [], "planner", "expected an object, got list"),
    (("planner",), 0, "planner", "expected an object, got int"),
    (("planner", "max_rounds"), 2.0, "planner.max_rounds", "expected an integer, got float"),
    (("planner", "max_rounds"), "10", "planner.max_rounds", "expected an integer, got str"),
    (("planner", "method"), 1, "planner.method", "expected a string, got int"),
    (("planner", "safety_margin_m"), "0.2", "planner.safety_margin_m", "expected a number"),
    (("origin",), "munich", "origin", "expected an object, got str"),
    (("origin", "lat_deg"), "48.1", "origin.lat_deg", "expected a number, got str"),
    (("name",), 5, "name", "expected a string, got int"),
    (("name",), None, "name", "expected a string, got null"),
]


@pytest.mark.parametrize(
    ("path", "value", "field", "match"), WRONG_TYPES,
    ids=[f"{f}={v!r}" for _, v, f, _ in WRONG_TYPES],
)
def test_wrong_type(path: Path_, value: Any, field: str, match: str) -> None:
    _check(_error(_set(valid_doc(), path, value)), field, match)


@pytest.mark.parametrize("top", [[], [valid_doc()], "mission", 42, None, True])
def test_top_level_must_be_an_object(top: Any) -> None:
    err = _error(top)
    _check(err, "", "expected an object")


# ---------------------------------------------------------------- NaN and infinity

NON_FINITE_PATHS = [
    (("vehicles", 0, "start", 2), "vehicles[0].start[2]"),
    (("vehicles", 1, "goal", 0), "vehicles[1].goal[0]"),
    (("vehicles", 1, "v_max"), "vehicles[1].v_max"),
    (("vehicles", 0, "a_max"), "vehicles[0].a_max"),
    (("vehicles", 0, "radius_m"), "vehicles[0].radius_m"),
    (("vehicles", 0, "t0_s"), "vehicles[0].t0_s"),
    (("map", "resolution_m"), "map.resolution_m"),
    (("map", "bounds", "max", 0), "map.bounds.max[0]"),
    (("map", "bounds", "min", 1), "map.bounds.min[1]"),
    (("map", "obstacles", 0, "min", 2), "map.obstacles[0].min[2]"),
    (("map", "obstacles", 1, "z_max"), "map.obstacles[1].z_max"),
    (("map", "obstacles", 2, "radius"), "map.obstacles[2].radius"),
    (("map", "point_cloud", "points", 1, 0), "map.point_cloud.points[1][0]"),
    (("planner", "safety_margin_m"), "planner.safety_margin_m"),
    (("planner", "delay_alpha"), "planner.delay_alpha"),
    (("planner", "conflict_dt_s"), "planner.conflict_dt_s"),
    (("origin", "alt_m"), "origin.alt_m"),
    (("origin", "lat_deg"), "origin.lat_deg"),
]
NON_FINITE = [math.nan, math.inf, -math.inf]


@pytest.mark.parametrize("value", NON_FINITE, ids=["nan", "inf", "-inf"])
@pytest.mark.parametrize(("path", "field"), NON_FINITE_PATHS, ids=[f for _, f in NON_FINITE_PATHS])
def test_non_finite_number_in_dict(path: Path_, field: str, value: float) -> None:
    _check(_error(_set(valid_doc(), path, value)), field, "must be finite")


def test_integer_too_large_for_a_float() -> None:
    doc = _set(valid_doc(), ("vehicles", 1, "v_max"), 10**400)
    _check(_error(doc), "vehicles[1].v_max", "must be finite")


@pytest.mark.parametrize(
    ("token", "path", "field"),
    [
        ("NaN", ("vehicles", 1, "goal", 1), "vehicles[1].goal[1]"),
        ("Infinity", ("vehicles", 0, "v_max"), "vehicles[0].v_max"),
        ("-Infinity", ("map", "bounds", "min", 0), "map.bounds.min[0]"),
        ("NaN", ("map", "resolution_m"), "map.resolution_m"),
        ("Infinity", ("planner", "min_delay_s"), "planner.min_delay_s"),
        ("1" + "0" * 400, ("vehicles", 0, "a_max"), "vehicles[0].a_max"),
    ],
)
def test_non_finite_json_token_in_file(tmp_path: Path, token: str, path: Path_,
                                       field: str) -> None:
    doc = _set(valid_doc(), path, "@@TOKEN@@")
    text = json.dumps(doc).replace('"@@TOKEN@@"', token)
    assert token in text
    f = tmp_path / "m.json"
    f.write_text(text, encoding="utf-8")
    with pytest.raises(MissionError) as info:
        load_mission(f)
    _check(info.value, field, "must be finite")
