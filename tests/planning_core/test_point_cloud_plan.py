"""A mission whose obstacles come only from a point-cloud file plans, certified and clear."""

import json

import numpy as np
from scipy.spatial import cKDTree

from planning_core.mission import load_mission
from planning_core.pipeline import plan_mission
from planning_core.pointcloud import write_pcd, write_ply


def _wall_with_window(step=0.1):
    """Points of a wall at x = 6 across y ∈ [0, 6], z ∈ [0, 3], with a 2 × 1.6 m window."""
    ys, zs = np.meshgrid(np.arange(0, 6 + 1e-9, step), np.arange(0, 3 + 1e-9, step))
    pts = np.column_stack([np.full(ys.size, 6.0), ys.ravel(), zs.ravel()])
    window = (np.abs(pts[:, 1] - 3.0) < 1.0) & (np.abs(pts[:, 2] - 1.5) < 0.8)
    return pts[~window]


def _mission(tmp_path, name):
    doc = {"schema": "corridor-gcs/mission/v1", "name": "cloud",
           "map": {"bounds": {"min": [0, 0, 0], "max": [12, 6, 3]}, "resolution_m": 0.1,
                   "point_cloud": {"path": name}},
           "vehicles": [{"id": "a", "start": [1, 1, 1.5], "goal": [11, 5, 1.5],
                         "radius_m": 0.25, "v_max": 2.0, "a_max": 2.0}]}
    (tmp_path / "m.json").write_text(json.dumps(doc))
    return load_mission(tmp_path / "m.json")


def test_plan_through_a_window_in_a_point_cloud(tmp_path):
    pts = _wall_with_window()
    write_ply(tmp_path / "wall.ply", pts, binary=True)
    write_pcd(tmp_path / "wall.pcd", pts, data="binary")
    for name in ("wall.ply", "wall.pcd"):
        mission = _mission(tmp_path, name)
        assert len(mission.map.points_m) == len(pts)
        vp = plan_mission(mission).vehicles[0]
        assert vp.certificate.feasible
        traj = vp.trajectory
        t = np.arange(traj.t0_s, traj.end_time_s, 0.005)
        p = traj.evaluate(t)
        # it goes through the window, never closer than radius_m to any point of the cloud
        d, _ = cKDTree(pts).query(p)
        assert d.min() >= 0.25 - 1e-9
        crossing = p[np.argmin(np.abs(p[:, 0] - 6.0))]
        assert abs(crossing[1] - 3.0) < 1.0 and abs(crossing[2] - 1.5) < 0.8
