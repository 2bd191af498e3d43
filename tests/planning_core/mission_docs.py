"""Mission documents for the parsing tests: a valid one with every section, a minimal one, and
helpers to edit a document by path and to check the one `MissionError` it must give."""

from __future__ import annotations

from typing import Any

import pytest

from planning_core.errors import PlanningError
from planning_core.mission import MISSION_SCHEMA, MissionError, parse_mission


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
