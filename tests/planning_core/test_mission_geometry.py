"""Mission validation of places and ranges: starts and goals against the bounds, the obstacles
and the point cloud; limits and ranges; duplicate ids — each naming the field at fault."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from planning_core.mission import (
    MissionError,
    load_mission,
    parse_mission,
)
from tests.planning_core.mission_docs import (
    Path_,
    _check,
    _error,
    _set,
    minimal_doc,
    valid_doc,
)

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
