"""Property-based acceptance (issue 13): generated missions of boxes, cylinders and spheres.

- every plan whose certificate holds passes an independent dense check against the obstacle
  primitives, the bounds, and the speed and acceleration limits;
- planning the same mission twice gives the same plan document (runtimes aside);
- `python -m planning_core plan` never prints a traceback: it plans (exit 0) or refuses with one
  line (exit 2).
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from hypothesis import HealthCheck, assume, event, given, settings
from hypothesis import strategies as st

from planning_core.document import plan_document
from planning_core.errors import PlanningError
from planning_core.mission import MissionError, parse_mission
from planning_core.pipeline import plan_mission
from tests.planning_core.hardening_util import dense_check, mission_doc, vehicle

BOUNDS = ([0.0, 0.0, 0.0], [12.0, 12.0, 4.0])
ROOT = Path(__file__).resolve().parents[2]

coord = st.floats(0.5, 11.5, allow_nan=False).map(lambda x: round(x, 3))
height = st.floats(0.5, 3.5, allow_nan=False).map(lambda x: round(x, 3))
point = st.tuples(coord, coord, height).map(list)


@st.composite
def obstacles(draw: st.DrawFn) -> dict:
    kind = draw(st.sampled_from(["box", "cylinder", "sphere"]))
    c = draw(point)
    if kind == "box":
        size = [draw(st.floats(0.2, 4.0).map(lambda x: round(x, 3))) for _ in range(3)]
        return {"type": "box", "min": [c[k] - size[k] / 2 for k in range(3)],
                "max": [c[k] + size[k] / 2 for k in range(3)]}
    r = draw(st.floats(0.1, 1.5).map(lambda x: round(x, 3)))
    if kind == "sphere":
        return {"type": "sphere", "center": c, "radius": r}
    z0 = draw(st.floats(0.0, 2.0).map(lambda x: round(x, 3)))
    return {"type": "cylinder", "center": c[:2], "radius": r, "z_min": z0,
            "z_max": z0 + draw(st.floats(0.5, 4.0).map(lambda x: round(x, 3)))}


@st.composite
def missions(draw: st.DrawFn) -> dict:
    n = draw(st.integers(1, 2))
    radius = draw(st.sampled_from([0.2, 0.3]))
    vehicles = []
    for k in range(n):
        start = draw(point)
        # a few goals on (or next to) the start: the one-voxel class of issue 13
        goal = draw(st.one_of(point, st.just(start),
                              st.just([start[0] + 0.01, start[1], start[2]])))
        vehicles.append(vehicle(f"uav_{k}", start, goal, radius_m=radius,
                                v_max=draw(st.sampled_from([1.0, 2.5, 4.0, 6.0])),
                                a_max=draw(st.sampled_from([1.0, 3.0, 10.0]))))
    return mission_doc(vehicles, draw(st.lists(obstacles(), max_size=4)), bounds=BOUNDS,
                       resolution_m=draw(st.sampled_from([0.2, 0.25])),
                       planner={"delay_rule": draw(st.sampled_from(["seed", "clearing"]))})


def _without_runtimes(doc: object) -> object:
    if isinstance(doc, dict):
        return {k: _without_runtimes(v) for k, v in doc.items()
                if k not in ("runtime_s", "stage_times_s")}
    if isinstance(doc, list):
        return [_without_runtimes(v) for v in doc]
    return doc


def _certified_part(pdoc: dict) -> dict:
    """The vehicles whose own certificate holds (the others are never presented as safe)."""
    return {"vehicles": [v for v in pdoc["vehicles"] if v["certificate"]["feasible"]]}


@settings(max_examples=25, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
@given(missions())
def test_generated_missions_are_certified_dense_safe_and_deterministic(doc: dict) -> None:
    try:
        mission = parse_mission(doc)
    except MissionError:
        assume(False)
        return
    try:
        first = plan_document(plan_mission(mission))
    except PlanningError as exc:
        assert "internal" not in str(exc), str(exc)
        event("refused by the planner")
        return
    cert = first["certificate"]
    event(f"planned: trajectories {cert['trajectories_feasible']}, "
          f"separation {cert['separation_certified']}")
    dense_check(doc, _certified_part(first), dt_s=0.005)
    second = plan_document(plan_mission(parse_mission(doc)))
    assert _without_runtimes(first) == _without_runtimes(second)


@settings(max_examples=4, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(missions())
def test_cli_never_prints_a_traceback(tmp_path_factory: pytest.TempPathFactory,
                                      doc: dict) -> None:
    folder = tmp_path_factory.mktemp("gen")
    m_path, p_path = folder / "m.json", folder / "p.json"
    m_path.write_text(json.dumps(doc), encoding="utf-8")
    out = subprocess.run([sys.executable, "-m", "planning_core", "plan", str(m_path), "-o",
                          str(p_path), "--workers", "1"], capture_output=True, text=True,
                         cwd=ROOT, timeout=300)
    assert "Traceback" not in out.stderr and "Traceback" not in out.stdout
    if out.returncode == 0:
        summary = json.loads(out.stdout.strip().splitlines()[-1])
        pdoc = json.loads(p_path.read_text(encoding="utf-8"))
        assert summary["vehicles"] == len(doc["vehicles"])
        dense_check(doc, _certified_part(pdoc), dt_s=0.005)
    else:
        assert out.returncode == 2, out.stderr
        assert out.stderr.strip().splitlines()[-1].startswith("error: ")
