"""Mission document `corridor-gcs/mission/v1` (CONTRACTS.md §1): parsing and validation.

A valid document becomes frozen dataclasses; every bad one gives exactly one `MissionError`
whose `field` names the place at fault and whose message says why — never anything else.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import math
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from planning_core.errors import PlanningError
from planning_core.mission import (
    MISSION_SCHEMA,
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

# ---------------------------------------------------------------- a valid document


def valid_doc() -> dict:
    """Every section and every obstacle kind; both vehicles clear of everything."""
    return {
        "schema": MISSION_SCHEMA,
        "name": "test-mission",
        "origin": {"lat_deg": 48.1351, "lon_deg": 11.582, "alt_m": 520.0},
        "map": {
            "bounds": {"min": [0, 0, 0], "max": [20, 10, 5]},
            "resolution_m": 0.2,
            "obstacles": [
                {"type": "box", "min": [8, 0, 0], "max": [10, 4, 5]},
                {"type": "cylinder", "center": [15, 7], "radius": 0.5, "z_min": 0, "z_max": 4},
                {"type": "sphere", "center": [4, 7, 2.5], "radius": 1.0},
            ],
            "point_cloud": {"points": [[17, 2, 1], [17, 2, 1.2]]},
        },
        "vehicles": [
            {"id": "uav_0", "start": [1, 1, 1.5], "goal": [19, 1, 1.5],
             "radius_m": 0.3, "v_max": 2.0, "a_max": 2.5, "t0_s": 1.5,
             "link": {"url": "udpout:127.0.0.1:14540", "system_id": 3,
                      "autopilot": "ardupilot"}},
            {"id": "uav_1", "start": [1, 8, 2], "goal": [19, 9, 2],
             "radius_m": 0.25, "v_max": 1.5, "a_max": 1.0},
        ],
        "planner": {"method": "miqp", "max_rounds": 3},
    }


def minimal_doc() -> dict:
    return {
        "schema": MISSION_SCHEMA,
        "map": {"bounds": {"min": [0, 0, 0], "max": [12, 6, 3]}, "resolution_m": 0.2},
        "vehicles": [{"id": "a", "start": [1, 1, 1.5], "goal": [11, 5, 1.5],
                      "radius_m": 0.3, "v_max": 2, "a_max": 2}],
    }


Path_ = tuple[str | int, ...]


def _get(doc: Any, path: Path_) -> Any:
    for step in path:
        doc = doc[step]
    return doc


def _set(doc: dict, path: Path_, value: Any) -> dict:
    _get(doc, path[:-1])[path[-1]] = value
    return doc


def _del(doc: dict, path: Path_) -> dict:
    del _get(doc, path[:-1])[path[-1]]
    return doc


def _error(doc: Any) -> MissionError:
    with pytest.raises(MissionError) as info:
        parse_mission(doc)
    return info.value


def _check(err: MissionError, field: str, match: str) -> None:
    assert err.field == field, f"field {err.field!r} != {field!r} ({err})"
    assert match.lower() in err.reason.lower(), f"{match!r} not in {err.reason!r}"
    assert str(err) == (f"{field}: {err.reason}" if field else err.reason)
    assert isinstance(err, PlanningError)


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


# ---------------------------------------------------------------- geometry: bounds


@pytest.mark.parametrize(
    ("vehicle", "end", "point", "axis"),
    [
        (0, "start", [-1, 1, 1.5], "x"),
        (0, "start", [1, 11, 1.5], "y"),
        (0, "goal", [19, 1, 7], "z"),
        (1, "goal", [19, 9, -0.5], "z"),
        # inside the bounds but within radius_m (0.3 / 0.25) of them
        (0, "start", [0.2, 1, 1.5], "x"),
        (0, "goal", [19, 1, 4.75], "z"),
        (1, "start", [1, 9.8, 2], "y"),
        (1, "goal", [19.9, 9, 2], "x"),
        (1, "start", [1, 8, 0.1], "z"),
    ],
)
def test_start_or_goal_outside_bounds(vehicle: int, end: str, point: list, axis: str) -> None:
    err = _error(_set(valid_doc(), ("vehicles", vehicle, end), point))
    _check(err, f"vehicles[{vehicle}].{end}", "outside map.bounds")
    assert f"axis {axis}" in err.reason
    assert "radius" in err.reason


def test_radius_larger_than_the_bounds() -> None:
    doc = _set(minimal_doc(), ("vehicles", 0, "radius_m"), 2.0)  # z extent is only 3 m
    _check(_error(doc), "vehicles[0].start", "outside map.bounds")


# ---------------------------------------------------------------- geometry: obstacles

INSIDE = [
    # (vehicle, end, point, obstacle index, kind); vehicles[1].radius_m = 0.25
    (1, "goal", [9, 2, 2], 0, "box"),
    (0, "start", [8, 0.5, 2], 0, "box"),  # on the surface
    (1, "goal", [10.2, 2, 2], 0, "box"),  # 0.2 m from a face
    (1, "start", [7.85, 4.1, 2], 0, "box"),  # 0.18 m from an edge
    (0, "goal", [15, 7, 2], 1, "cylinder"),
    (1, "goal", [15.7, 7, 2], 1, "cylinder"),  # 0.2 m from the side
    (1, "start", [15, 7, 4.1], 1, "cylinder"),  # 0.1 m above the top
    (0, "start", [4, 7, 2.5], 2, "sphere"),
    (1, "start", [4, 5.9, 2.5], 2, "sphere"),  # 0.1 m outside the surface
]


@pytest.mark.parametrize(("vehicle", "end", "point", "index", "kind"), INSIDE)
def test_start_or_goal_inside_an_obstacle(vehicle: int, end: str, point: list, index: int,
                                          kind: str) -> None:
    err = _error(_set(valid_doc(), ("vehicles", vehicle, end), point))
    _check(err, f"vehicles[{vehicle}].{end}", f"inside obstacle {index} ({kind})")
    assert str(err).startswith(f"vehicles[{vehicle}].{end}: inside obstacle {index} ({kind})")


@pytest.mark.parametrize(
    "point",
    [
        [10.3, 2, 2],  # 0.3 m from the box > 0.25
        [15.8, 7, 2],  # 0.3 m from the cylinder's side
        [15, 7, 4.3],  # 0.3 m above the cylinder's top
        [4, 5.7, 2.5],  # 0.3 m from the sphere
    ],
)
def test_just_clear_of_an_obstacle_is_accepted(point: list) -> None:
    assert parse_mission(_set(valid_doc(), ("vehicles", 1, "goal"), point))


def test_obstacle_index_is_the_one_at_fault() -> None:
    doc = valid_doc()
    doc["map"]["obstacles"].insert(0, {"type": "sphere", "center": [12, 8, 1], "radius": 0.5})
    doc["map"]["obstacles"].append({"type": "box", "min": [13, 0, 0], "max": [14, 1, 1]})
    _set(doc, ("vehicles", 1, "goal"), [13.5, 0.5, 0.5])
    _check(_error(doc), "vehicles[1].goal", "inside obstacle 4 (box)")


@pytest.mark.parametrize("point", [[17, 2, 1.1], [17.2, 2, 1], [17, 2, 1.3]])
def test_start_or_goal_within_radius_of_the_point_cloud(point: list) -> None:
    err = _error(_set(valid_doc(), ("vehicles", 0, "goal"), point))
    _check(err, "vehicles[0].goal", "within radius_m of the point cloud")


def test_point_cloud_file_is_resolved_against_the_mission_folder(tmp_path: Path) -> None:
    (tmp_path / "maps").mkdir()
    (tmp_path / "maps" / "site.ply").write_text(
        "ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\n"
        "property float z\nend_header\n17 2 1\n17 2 1.2\n", encoding="ascii")
    doc = _set(valid_doc(), ("map", "point_cloud"), {"path": "maps/site.ply"})
    (tmp_path / "m.json").write_text(json.dumps(doc), encoding="utf-8")
    m = load_mission(tmp_path / "m.json")
    np.testing.assert_allclose(m.map.points_m, [[17, 2, 1], [17, 2, 1.2]], atol=1e-6)
    _set(doc, ("vehicles", 0, "start"), [17, 2, 0.9])
    (tmp_path / "m.json").write_text(json.dumps(doc), encoding="utf-8")
    with pytest.raises(MissionError) as info:
        load_mission(tmp_path / "m.json")
    _check(info.value, "vehicles[0].start", "point cloud")


@pytest.mark.parametrize("path", ["missing.ply", "a\x00b.ply", ""])
def test_unreadable_point_cloud_path(path: str) -> None:
    doc = _set(valid_doc(), ("map", "point_cloud"), {"path": path})
    _check(_error(doc), "map.point_cloud.path", "cannot read point cloud")


# ---------------------------------------------------------------- limits and ranges

LIMITS = [
    (("vehicles", 0, "radius_m"), 0, "vehicles[0].radius_m", "must be positive, got 0"),
    (("vehicles", 1, "radius_m"), -0.1, "vehicles[1].radius_m", "must be positive, got -0.1"),
    (("vehicles", 0, "v_max"), 0, "vehicles[0].v_max", "must be positive"),
    (("vehicles", 1, "v_max"), -2, "vehicles[1].v_max", "must be positive, got -2"),
    (("vehicles", 0, "a_max"), 0.0, "vehicles[0].a_max", "must be positive"),
    (("vehicles", 1, "a_max"), -1, "vehicles[1].a_max", "must be positive"),
    (("map", "resolution_m"), 0, "map.resolution_m", "must be positive"),
    (("map", "resolution_m"), -0.2, "map.resolution_m", "must be positive"),
    (("map", "obstacles", 1, "radius"), 0, "map.obstacles[1].radius", "must be positive"),
    (("map", "obstacles", 2, "radius"), -1, "map.obstacles[2].radius", "must be positive"),
    (("vehicles", 0, "t0_s"), -1, "vehicles[0].t0_s", "must be non-negative, got -1"),
    (("planner", "safety_margin_m"), -0.1, "planner.safety_margin_m", "must be non-negative"),
    (("planner", "conflict_dt_s"), 0, "planner.conflict_dt_s", "must be positive"),
    (("planner", "min_delay_s"), 0, "planner.min_delay_s", "must be positive"),
    (("planner", "replan_time_weight"), -0.5, "planner.replan_time_weight",
     "must be positive"),
    (("planner", "delay_alpha"), 0, "planner.delay_alpha", "must be positive"),
    (("planner", "delay_alpha"), -0.3, "planner.delay_alpha", "must be positive"),
    (("planner", "delay_alpha"), 1.01, "planner.delay_alpha", "must lie in (0, 1]"),
    (("planner", "max_rounds"), -1, "planner.max_rounds", "must be at least 0, got -1"),
    (("planner", "method"), "rrt", "planner.method", "must be one of sto, miqp; got 'rrt'"),
    (("planner", "method"), "STO", "planner.method", "must be one of sto, miqp"),
    (("planner", "corridor_penalty"), "l3", "planner.corridor_penalty",
     "must be one of l2, l1, log; got 'l3'"),
    (("planner", "ordering"), "random", "planner.ordering",
     "must be one of path_length, earliest_arrival"),
    (("planner", "miqp_solver"), "cplex", "planner.miqp_solver",
     "must be one of scip, gurobi; got 'cplex'"),
    (("planner", "miqp_times"), "random", "planner.miqp_times",
     "must be one of uniform, sto; got 'random'"),
    (("origin", "lat_deg"), 90.5, "origin.lat_deg", "must lie in [-90, 90]"),
    (("origin", "lat_deg"), -91, "origin.lat_deg", "must lie in [-90, 90]"),
    (("origin", "lon_deg"), 180.1, "origin.lon_deg", "must lie in [-180, 180]"),
    (("origin", "lon_deg"), -181, "origin.lon_deg", "must lie in [-180, 180]"),
    (("schema",), "corridor-gcs/mission/v2", "schema", "must be 'corridor-gcs/mission/v1'"),
    (("schema",), "corridor-gcs/plan/v1", "schema", "got 'corridor-gcs/plan/v1'"),
    (("schema",), 1, "schema", "must be 'corridor-gcs/mission/v1'"),
    (("vehicles",), [], "vehicles", "expected a non-empty list"),
]


@pytest.mark.parametrize(
    ("path", "value", "field", "match"), LIMITS, ids=[f"{f}={v!r}" for _, v, f, _ in LIMITS]
)
def test_out_of_range_value(path: Path_, value: Any, field: str, match: str) -> None:
    _check(_error(_set(valid_doc(), path, value)), field, match)


@pytest.mark.parametrize(
    ("path", "value", "field", "match"),
    [
        (("map", "obstacles", 0, "max"), [10, 0, 5], "map.obstacles[0].max[1]", "must exceed min"),
        (("map", "obstacles", 0, "max"), [7, 4, 5], "map.obstacles[0].max[0]", "must exceed min"),
        (("map", "obstacles", 1, "z_max"), 0, "map.obstacles[1].z_max", "must exceed z_min"),
        (("map", "obstacles", 1, "z_max"), -1, "map.obstacles[1].z_max", "must exceed z_min"),
        (("map", "bounds", "max"), [20, 10, 0], "map.bounds.max[2]", "must exceed map.bounds.min"),
        (("map", "bounds", "max"), [-1, 10, 5], "map.bounds.max[0]", "must exceed map.bounds.min"),
    ],
)
def test_empty_or_inverted_extent(path: Path_, value: Any, field: str, match: str) -> None:
    _check(_error(_set(valid_doc(), path, value)), field, match)


# ---------------------------------------------------------------- duplicate ids


def test_duplicate_ids_name_both_indexes() -> None:
    doc = valid_doc()
    doc["vehicles"][1]["id"] = "uav_0"
    err = _error(doc)
    _check(err, "vehicles[1].id", "duplicate id 'uav_0'")
    assert "vehicles[0]" in err.reason


def test_duplicate_ids_far_apart() -> None:
    doc = valid_doc()
    doc["vehicles"].append({"id": "uav_1", "start": [1, 5, 2], "goal": [19, 5, 2],
                            "radius_m": 0.3, "v_max": 1, "a_max": 1})
    doc["vehicles"].append({"id": "uav_0", "start": [12, 5, 2], "goal": [19, 6, 3],
                            "radius_m": 0.3, "v_max": 1, "a_max": 1})
    err = _error(doc)
    _check(err, "vehicles[2].id", "duplicate id 'uav_1'")
    assert "vehicles[1]" in err.reason


# ---------------------------------------------------------------- files


def test_load_mission_valid_file(tmp_path: Path) -> None:
    f = tmp_path / "m.json"
    f.write_text(json.dumps(valid_doc(), indent=2), encoding="utf-8")
    assert load_mission(f).vehicles == parse_mission(valid_doc()).vehicles
    assert load_mission(str(f)).name == "test-mission"


@pytest.mark.parametrize(
    ("content", "match"),
    [
        (b'{"schema": "corridor-gcs/mission/v1",', "not valid JSON"),
        (b"{'schema': 1}", "not valid JSON"),
        (b"", "not valid JSON"),
        (b"\xff\xfe{}", "not UTF-8"),
        (b"[" * 100_000 + b"]" * 100_000, "not valid JSON"),
    ],
    ids=["truncated", "single-quotes", "empty", "binary", "deeply-nested"],
)
def test_malformed_json_file(tmp_path: Path, content: bytes, match: str) -> None:
    f = tmp_path / "m.json"
    f.write_bytes(content)
    with pytest.raises(MissionError) as info:
        load_mission(f)
    assert info.value.field == ""
    assert match in str(info.value)
    assert str(f) in str(info.value)


def test_malformed_json_names_the_line(tmp_path: Path) -> None:
    f = tmp_path / "m.json"
    f.write_text('{\n "schema": "corridor-gcs/mission/v1",\n "map": {,\n}', encoding="utf-8")
    with pytest.raises(MissionError, match="line 3"):
        load_mission(f)


def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(MissionError) as info:
        load_mission(tmp_path / "nope.json")
    assert info.value.field == ""
    assert "cannot read mission file" in str(info.value) and "nope.json" in str(info.value)


def test_directory_instead_of_file(tmp_path: Path) -> None:
    with pytest.raises(MissionError, match="cannot read mission file"):
        load_mission(tmp_path)


@pytest.mark.parametrize("text", ["[1, 2]", '"mission"', "null", "3"])
def test_non_object_top_level_file(tmp_path: Path, text: str) -> None:
    f = tmp_path / "m.json"
    f.write_text(text, encoding="utf-8")
    with pytest.raises(MissionError, match="expected an object"):
        load_mission(f)


# ---------------------------------------------------------------- fuzzing

_floats = st.one_of(
    st.floats(min_value=-1e6, max_value=1e6),
    st.sampled_from([math.nan, math.inf, -math.inf, 0.0, -0.0, 1e-300]),
)
_leaves = st.one_of(
    st.none(), st.booleans(), st.integers(-10, 60), st.integers(), _floats,
    st.text(max_size=6), st.sampled_from(["box", "cylinder", "sphere", "sto", "l1", "px4"]),
)
_json = st.recursive(
    _leaves,
    lambda inner: st.one_of(
        st.lists(inner, max_size=4),
        st.dictionaries(st.sampled_from(["type", "min", "max", "id", "x", "points"]), inner,
                        max_size=3),
    ),
    max_leaves=8,
)


def _containers(doc: Any, path: Path_ = ()) -> list[Path_]:
    out: list[Path_] = []
    if isinstance(doc, dict | list):
        out.append(path)
        items = doc.items() if isinstance(doc, dict) else enumerate(doc)
        for k, v in items:
            out.extend(_containers(v, (*path, k)))
    return out


def _mutate(data: st.DataObject, doc: dict) -> dict:
    paths = _containers(doc)
    path = data.draw(st.sampled_from(paths))
    node = _get(doc, path)
    action = data.draw(st.sampled_from(["replace", "delete", "insert", "numeric"]))
    keys = list(node) if isinstance(node, dict) else list(range(len(node)))
    if action == "insert" or not keys:
        if isinstance(node, dict):
            node[data.draw(st.text(max_size=8))] = data.draw(_json)
        else:
            node.insert(data.draw(st.integers(0, len(node))), data.draw(_json))
        return doc
    key = data.draw(st.sampled_from(keys))
    if action == "delete":
        del node[key]
    elif action == "numeric":
        node[key] = data.draw(_floats | st.integers(-100, 100) | st.just(10**400))
    else:
        node[key] = data.draw(_json)
    return doc


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data(), n=st.integers(1, 4))
def test_fuzzed_documents_raise_only_mission_error(data: st.DataObject, n: int) -> None:
    doc = valid_doc()
    for _ in range(n):
        doc = _mutate(data, doc)
    try:
        m = parse_mission(doc)
    except MissionError as exc:
        assert isinstance(exc.field, str)
        assert str(exc)
    else:
        assert isinstance(m, Mission)


@settings(max_examples=150, deadline=None)
@given(content=st.one_of(
    st.binary(max_size=80),
    st.builds(lambda d: json.dumps(d).encode(), _json),
    st.builds(lambda cut: json.dumps(valid_doc()).encode()[:cut], st.integers(0, 1500)),
))
def test_fuzzed_files_raise_only_mission_error(content: bytes) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        f = Path(tmp) / "m.json"
        f.write_bytes(content)
        try:
            m = load_mission(f)
        except MissionError as exc:
            assert str(exc)
        else:
            assert isinstance(m, Mission)
