"""The JSON Schema of a mission document `corridor-gcs/mission/v1`, as the service validates it.

It states everything `planning_core.mission.parse_mission` checks field by field — the keys
(unknown ones refused), types, enumerations, signs and lengths — and, in `x-checks`, what a JSON
Schema cannot say (max above min, start and goal inside the bounds and clear of obstacles, the
service's own limits). It is served as the OpenAPI body of `POST /v1/missions` and at
`GET /v1/schema/mission`; a test keeps it in step with the validator.
"""

from __future__ import annotations

from typing import Any

from planning_core.mission import MISSION_SCHEMA

_NUM: dict[str, Any] = {"type": "number"}
_POS: dict[str, Any] = {"type": "number", "exclusiveMinimum": 0}
_NONNEG: dict[str, Any] = {"type": "number", "minimum": 0}


def _vec(n: int) -> dict[str, Any]:
    return {"type": "array", "items": _NUM, "minItems": n, "maxItems": n}


def _obj(props: dict[str, Any], required: list[str], **extra: Any) -> dict[str, Any]:
    return {"type": "object", "properties": props, "required": required,
            "additionalProperties": False, **extra}


def _enum(*values: str) -> dict[str, Any]:
    return {"type": "string", "enum": list(values)}


_OBSTACLE = {"oneOf": [
    _obj({"type": {"const": "box"}, "min": _vec(3), "max": _vec(3)}, ["type", "min", "max"],
         description="axis-aligned box; max above min on every axis"),
    _obj({"type": {"const": "cylinder"}, "center": _vec(2), "radius": _POS, "z_min": _NUM,
          "z_max": _NUM}, ["type", "center", "radius", "z_min", "z_max"],
         description="vertical cylinder; z_max above z_min"),
    _obj({"type": {"const": "sphere"}, "center": _vec(3), "radius": _POS},
         ["type", "center", "radius"]),
]}

_LINK = _obj({
    "url": {"type": "string", "description": "pymavlink (udpout:HOST:PORT) or MAVSDK "
            "(udpin://0.0.0.0:PORT) form"},
    "system_id": {"type": "integer", "minimum": 1, "maximum": 255},
    "autopilot": _enum("px4", "ardupilot"),
}, ["url"])

_VEHICLE = _obj({
    "id": {"type": "string", "minLength": 1},
    "start": _vec(3), "goal": _vec(3),
    "radius_m": _POS, "v_max": _POS, "a_max": _POS,
    "t0_s": _NONNEG,
    "tracking_allowance_m": _NONNEG,
    "link": {"anyOf": [_LINK, {"type": "null"}]},
}, ["id", "start", "goal", "radius_m", "v_max", "a_max"])

_PLANNER = _obj({
    "method": _enum("sto", "miqp"),
    "corridor_penalty": _enum("l2", "l1", "log"),
    "safety_margin_m": _NONNEG,
    "max_rounds": {"type": "integer", "minimum": 0},
    "conflict_dt_s": _POS,
    "delay_alpha": {"type": "number", "exclusiveMinimum": 0, "maximum": 1},
    "min_delay_s": _POS,
    "replan_time_weight": _POS,
    "ordering": _enum("path_length", "earliest_arrival"),
    "delay_rule": _enum("seed", "clearing"),
    "refine": _enum("qp", "none"),
    "miqp_solver": _enum("scip", "gurobi"),
    "miqp_times": _enum("uniform", "sto"),
}, [])


def mission_json_schema(max_vehicles: int, max_obstacles: int) -> dict[str, Any]:
    """The mission document's JSON Schema (draft 2020-12 subset that OpenAPI 3.1 takes)."""
    return _obj({
        "schema": {"const": MISSION_SCHEMA},
        "name": {"type": "string"},
        "origin": {"anyOf": [_obj({
            "lat_deg": {"type": "number", "minimum": -90, "maximum": 90},
            "lon_deg": {"type": "number", "minimum": -180, "maximum": 180},
            "alt_m": _NUM}, ["lat_deg", "lon_deg"]), {"type": "null"}]},
        "map": _obj({
            "bounds": _obj({"min": _vec(3), "max": _vec(3)}, ["min", "max"]),
            "resolution_m": _POS,
            "obstacles": {"type": "array", "items": _OBSTACLE, "maxItems": max_obstacles},
            "point_cloud": {"anyOf": [
                _obj({"points": {"type": "array", "items": _vec(3)}}, ["points"]),
                {"type": "null"}]},
        }, ["bounds", "resolution_m"]),
        "vehicles": {"type": "array", "items": _VEHICLE, "minItems": 1,
                     "maxItems": max_vehicles},
        "planner": {"anyOf": [_PLANNER, {"type": "null"}]},
    }, ["schema", "map", "vehicles"],
        title="corridor-gcs/mission/v1",
        description="A mission document (CONTRACTS.md §1). Unknown fields are refused. Strings "
        "must be valid Unicode (no lone surrogates); integers at most 300 digits.",
        **{"x-checks": [
            "map.bounds.max exceeds map.bounds.min on every axis; an obstacle's max its min",
            "every start and goal lies inside map.bounds and keeps radius_m from every obstacle",
            "vehicle ids are unique; the voxel count stays under the max_voxels setting",
            "map.point_cloud.path is refused by the service (send points inline)",
        ]})
