"""Helpers of the hardening tests: small missions and an independent dense check of a plan.

The dense check does not use the planner's own geometry: it samples the trajectory every few
milliseconds and measures the distance to each obstacle primitive with its own formulas.
"""

from __future__ import annotations

import math

import numpy as np

SCHEMA = "corridor-gcs/mission/v1"


def mission_doc(vehicles: list[dict], obstacles: list[dict] | None = None,
                bounds: tuple[list[float], list[float]] = ([0, 0, 0], [20, 20, 4]),
                resolution_m: float = 0.2, planner: dict | None = None,
                point_cloud: dict | None = None) -> dict:
    """A mission document (CONTRACTS.md §1)."""
    m: dict = {"bounds": {"min": list(bounds[0]), "max": list(bounds[1])},
               "resolution_m": resolution_m, "obstacles": list(obstacles or [])}
    if point_cloud is not None:
        m["point_cloud"] = point_cloud
    return {"schema": SCHEMA, "name": "hardening", "map": m, "vehicles": vehicles,
            "planner": dict(planner or {})}


def vehicle(vid: str, start: list[float], goal: list[float], v_max: float = 2.0,
            a_max: float = 2.0, radius_m: float = 0.3) -> dict:
    """One vehicle entry."""
    return {"id": vid, "start": [float(x) for x in start], "goal": [float(x) for x in goal],
            "radius_m": radius_m, "v_max": v_max, "a_max": a_max}


def _dist_box(p: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    g = np.maximum(np.maximum(lo - p, p - hi), 0.0)
    return np.sqrt(np.sum(g * g, axis=1))


def primitive_distance(ob: dict, p: np.ndarray) -> np.ndarray:
    """Distance (M,) from points p (M, 3) to one obstacle of a mission document."""
    if ob["type"] == "box":
        return _dist_box(p, np.array(ob["min"], float), np.array(ob["max"], float))
    if ob["type"] == "cylinder":
        cx, cy = ob["center"]
        dxy = np.maximum(np.hypot(p[:, 0] - cx, p[:, 1] - cy) - ob["radius"], 0.0)
        dz = np.maximum(np.maximum(ob["z_min"] - p[:, 2], p[:, 2] - ob["z_max"]), 0.0)
        return np.hypot(dxy, dz)
    c = np.array(ob["center"], float)
    return np.maximum(np.linalg.norm(p - c, axis=1) - ob["radius"], 0.0)


def dense_check(doc: dict, plan_doc: dict, dt_s: float = 0.002, tol: float = 1e-7) -> None:
    """Assert every vehicle of the plan document keeps its radius from every primitive and
    from the bounds, and its speed and acceleration limits, at samples dt_s apart (and at each
    piece's end)."""
    from planning_core.trajectory import PiecewisePolynomial

    specs = {v["id"]: v for v in doc["vehicles"]}
    lo = np.array(doc["map"]["bounds"]["min"], float)
    hi = np.array(doc["map"]["bounds"]["max"], float)
    cloud = np.array(doc["map"].get("point_cloud", {}).get("points", []), float).reshape(-1, 3)
    for entry in plan_doc["vehicles"]:
        spec = specs[entry["id"]]
        traj = PiecewisePolynomial.from_json(entry["trajectory"])
        n = max(2, math.ceil(traj.total_time_s / dt_s) + 1)
        t = np.concatenate((np.linspace(traj.t0_s, traj.end_time_s, n), traj.breakpoints_s))
        pos = traj.evaluate(t)
        r = spec["radius_m"]
        assert np.allclose(pos[0], spec["start"], atol=1e-6), entry["id"]
        assert np.allclose(traj.evaluate(np.array([traj.end_time_s]))[0], spec["goal"],
                           atol=1e-6), entry["id"]
        assert np.all(pos >= lo + r - tol) and np.all(pos <= hi - r + tol), entry["id"]
        for k, ob in enumerate(doc["map"]["obstacles"]):
            d = primitive_distance(ob, pos)
            assert d.min() >= r - tol, f"{entry['id']} within {d.min():.4f} m of obstacle {k}"
        for p in cloud:
            assert np.linalg.norm(pos - p, axis=1).min() >= r - tol, entry["id"]
        speed = np.linalg.norm(traj.evaluate(t, 1), axis=1)
        acc = np.linalg.norm(traj.evaluate(t, 2), axis=1)
        assert speed.max() <= spec["v_max"] * (1 + 1e-9) + tol, entry["id"]
        assert acc.max() <= spec["a_max"] * (1 + 1e-9) + tol, entry["id"]
