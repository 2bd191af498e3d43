"""Issue 13, item 5: point clouds that only outline thick solids (sparse surface samples).

Without a declared spacing the planner keeps radius_m from each sample and says, in the plan
document's `warnings`, that the cloud is too sparse for that to mean anything; with
`map.point_cloud.point_spacing_m` each sample stands for the surface around it, and the plan
keeps its clearance from the solids themselves.
"""

from __future__ import annotations

import numpy as np
import pytest

from planning_core.document import plan_document
from planning_core.errors import NoPathError
from planning_core.mission import MissionError, parse_mission
from planning_core.pipeline import plan_mission
from planning_core.pointcloud import sample_spacing_m, sampling_warnings
from tests.planning_core.hardening_util import dense_check, mission_doc, primitive_distance, vehicle

# a 2 m thick wall (y ∈ [9, 11]) across the map, with a window x ∈ [13, 17], z ∈ [0.5, 3.5]
WALL = [{"type": "box", "min": [0, 9, 0], "max": [13, 11, 4]},
        {"type": "box", "min": [17, 9, 0], "max": [20, 11, 4]},
        {"type": "box", "min": [13, 9, 0], "max": [17, 11, 0.5]},
        {"type": "box", "min": [13, 9, 3.5], "max": [17, 11, 4]}]


def surface_samples(boxes: list[dict], step: float) -> np.ndarray:
    """Points on every face of every box, on a grid of `step` (edges included): every surface
    point lies within step / √2 of a sample."""
    out = []
    for b in boxes:
        lo, hi = np.array(b["min"], float), np.array(b["max"], float)
        axes = [np.linspace(lo[k], hi[k], max(2, int(np.ceil((hi[k] - lo[k]) / step)) + 1))
                for k in range(3)]
        for k in range(3):
            for side in (lo[k], hi[k]):
                u, v = (axes[j] for j in range(3) if j != k)
                U, V = np.meshgrid(u, v, indexing="ij")
                face = np.empty((U.size, 3))
                face[:, k] = side
                face[:, [j for j in range(3) if j != k]] = np.column_stack((U.ravel(), V.ravel()))
                out.append(face)
    return np.unique(np.vstack(out), axis=0)


def _doc(step: float, spacing: float | None, start=(4, 3, 2), goal=(4, 17, 2)) -> dict:
    pts = surface_samples(WALL, step)
    cloud: dict = {"points": pts.round(6).tolist()}
    if spacing is not None:
        cloud["point_spacing_m"] = spacing
    return mission_doc([vehicle("uav_0", list(start), list(goal))], bounds=([0, 0, 0],
                       [20, 20, 4]), point_cloud=cloud)


def _min_distance_to_wall(pdoc: dict) -> float:
    from planning_core.trajectory import PiecewisePolynomial

    traj = PiecewisePolynomial.from_json(pdoc["vehicles"][0]["trajectory"])
    pos = traj.evaluate(np.linspace(traj.t0_s, traj.end_time_s, 4000))
    return min(float(primitive_distance(ob, pos).min()) for ob in WALL)


def test_sparse_samples_are_planned_through_the_solid_but_with_a_warning():
    doc = _doc(step=1.0, spacing=None)  # samples 1 m apart, radius 0.3 m
    pdoc = plan_document(plan_mission(parse_mission(doc)))
    assert pdoc["certificate"]["feasible"]  # safe from every sample ...
    assert _min_distance_to_wall(pdoc) < 0.3  # ... but not from the solid it outlines
    assert len(pdoc["warnings"]) == 1
    assert "coarser than 2·radius_m" in pdoc["warnings"][0]
    assert "point_spacing_m" in pdoc["warnings"][0]


@pytest.mark.parametrize("step", [1.0, 0.6])
def test_declared_spacing_keeps_the_plan_off_the_solids(step):
    doc = _doc(step=step, spacing=step)  # every surface point within step/√2 < step of a sample
    plan = plan_mission(parse_mission(doc))
    pdoc = plan_document(plan)
    assert plan.feasible
    assert pdoc["warnings"] == []
    assert _min_distance_to_wall(pdoc) >= 0.3 - 1e-7  # through the window, not the wall
    dense_check(doc, pdoc)
    for ob in WALL:  # the independent check against the solids the cloud outlines
        dense_check({**doc, "map": {**doc["map"], "obstacles": [ob]}}, pdoc)


def test_declared_spacing_closes_a_solid_wall():
    closed = [{"type": "box", "min": [0, 9, 0], "max": [20, 11, 4]}]
    pts = surface_samples(closed, 1.0)
    doc = mission_doc([vehicle("uav_0", [4, 3, 2], [4, 17, 2])],
                      point_cloud={"points": pts.tolist(), "point_spacing_m": 1.0})
    with pytest.raises(NoPathError):
        plan_mission(parse_mission(doc))


def test_a_start_within_the_declared_spacing_is_refused_at_validation():
    doc = _doc(step=1.0, spacing=1.0, start=(4, 7.9, 2))  # 1.1 m < 0.3 + 1.0 from the face
    with pytest.raises(MissionError) as err:
        parse_mission(doc)
    assert err.value.field == "vehicles[0].start"
    assert "point_spacing_m" in str(err.value)


def test_point_spacing_must_be_a_non_negative_number():
    doc = _doc(step=1.0, spacing=-0.5)
    with pytest.raises(MissionError) as err:
        parse_mission(doc)
    assert err.value.field == "map.point_cloud.point_spacing_m"


def test_sampling_warnings_on_dense_sparse_and_misdeclared_clouds():
    pts = surface_samples(WALL, 0.5)
    assert sample_spacing_m(pts) == pytest.approx(0.5, rel=0.05)
    assert sampling_warnings(pts, 0.0, 0.3) == ()  # 0.5 m ≤ 2 × 0.3 m
    assert sampling_warnings(pts, 0.0, 0.2)  # 0.5 m > 2 × 0.2 m
    assert sampling_warnings(pts, 0.1, 0.2) == ()  # declared: 0.5 ≤ 2 × (0.2 + 0.1)
    sparse = surface_samples(WALL, 2.0)
    (msg,) = sampling_warnings(sparse, 0.3, 0.3)
    assert "cannot hold" in msg
