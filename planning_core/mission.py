"""Mission document `corridor-gcs/mission/v1`: parse and validate into frozen dataclasses.

`parse_mission(doc)` turns a JSON-like dict into a `Mission` or raises one `MissionError`
whose `field` names the place at fault (`vehicles[2].goal`) and whose message says why.
Frames: local ENU, metres, seconds.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from planning_core.fields import MissionError as MissionError
from planning_core.fields import (
    check_object,
    read_int,
    read_number,
    read_str,
    read_vec,
    type_name,
)
from planning_core.geodesy import Geodetic
from planning_core.vehicle_spec import LinkSpec as LinkSpec
from planning_core.vehicle_spec import Vec3 as Vec3
from planning_core.vehicle_spec import VehicleSpec as VehicleSpec
from planning_core.vehicle_spec import parse_vehicle

MISSION_SCHEMA = "corridor-gcs/mission/v1"


@dataclass(frozen=True)
class Bounds:
    """Axis-aligned workspace box, metres ENU."""

    min_m: Vec3
    max_m: Vec3


@dataclass(frozen=True)
class BoxObstacle:
    """Axis-aligned box obstacle [min_m, max_m], metres ENU."""

    min_m: Vec3
    max_m: Vec3


@dataclass(frozen=True)
class CylinderObstacle:
    """Vertical cylinder: disc of `radius_m` about `center_xy_m`, from `z_min_m` to `z_max_m`."""

    center_xy_m: tuple[float, float]
    radius_m: float
    z_min_m: float
    z_max_m: float


@dataclass(frozen=True)
class SphereObstacle:
    """Ball of `radius_m` about `center_m`."""

    center_m: Vec3
    radius_m: float


Obstacle = BoxObstacle | CylinderObstacle | SphereObstacle


@dataclass(frozen=True, eq=False)
class MapSpec:
    """The obstacle map. `points_m`: (M, 3) float64 obstacle points (M may be 0).

    `point_spacing_m` (≥ 0): the cloud's declared sampling — every point of an obstacle's
    surface lies within this distance of a sample — so each sample stands for a ball of that
    radius (0: the samples are the obstacles, as given).
    """

    bounds: Bounds
    resolution_m: float
    obstacles: tuple[Obstacle, ...] = ()
    points_m: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    point_spacing_m: float = 0.0


@dataclass(frozen=True)
class PlannerParams:
    """Planner settings; every field has a documented default.

    method: "sto" (soft penalties, L-BFGS) or "miqp" (fixed times, hard constraints).
    corridor_penalty: "l2", "l1" or "log" (seed eqs. 4.13-4.15).
    safety_margin_m: d_safe added to r_i + r_j between vehicles.
    max_rounds: R_max, deconfliction rounds.
    conflict_dt_s: Δt_cd, sampling step of conflict detection.
    delay_alpha: α of the delay rule Δt = max(α (t_e - t_s), Δt_min).
    min_delay_s: Δt_min.
    replan_time_weight: λ'_T of the frozen-segment re-optimisation (< the normal λ_T).
    ordering: "path_length" (the seed's rule) or "earliest_arrival".
    delay_rule: "seed" (Δt = max(α (t_e − t_s), Δt_min) spread over pieces 0..k*, then the
        frozen-segment re-optimisation) or "clearing" (a departure delay of the loser by the
        smallest time shift that clears it from every vehicle it lost to; the seed's rule
        stalls on head-on encounters, whose windows are short) or "spacetime" (the default:
        prioritised planning — the clearing delay, or a space-time re-route around the
        vehicles ranked above when no delay clears it or the route arrives earlier).
    refine: "none" (STO alone; the hard fixed-assignment refinement runs only as the repair
        step when the exact certificate fails) or "qp" (always run it after STO: STO's times
        and corridor assignment, hard constraints — the SOCP with the seed's exact
        control-point cones, else the QP with inscribed polytopes —, lower jerk when feasible).
    """

    method: str = "sto"
    corridor_penalty: str = "l2"
    safety_margin_m: float = 0.2
    max_rounds: int = 10
    conflict_dt_s: float = 0.05
    delay_alpha: float = 0.3
    min_delay_s: float = 0.5
    replan_time_weight: float = 0.5
    ordering: str = "path_length"
    delay_rule: str = "spacetime"
    refine: str = "none"
    miqp_solver: str = "scip"
    miqp_times: str = "uniform"


@dataclass(frozen=True)
class Mission:
    """A validated mission."""

    name: str
    map: MapSpec
    vehicles: tuple[VehicleSpec, ...]
    planner: PlannerParams = PlannerParams()
    origin: Geodetic | None = None


# ---------------------------------------------------------------- parsing helpers


# ---------------------------------------------------------------- sections


def _parse_obstacle(raw: Any, where: str) -> Obstacle:
    if not isinstance(raw, dict):
        raise MissionError(where, f"expected an object, got {type_name(raw)}")
    if "type" not in raw:
        raise MissionError(f"{where}.type", "missing required field")
    kind = read_str(raw.get("type"), f"{where}.type", ("box", "cylinder", "sphere"))
    if kind == "box":
        check_object(raw, where, {"type", "min", "max"}, set())
        lo, hi = read_vec(raw["min"], f"{where}.min"), read_vec(raw["max"], f"{where}.max")
        for k in range(3):
            if hi[k] <= lo[k]:
                raise MissionError(f"{where}.max[{k}]", "must exceed min")
        return BoxObstacle(lo, hi)  # type: ignore[arg-type]
    if kind == "cylinder":
        check_object(raw, where, {"type", "center", "radius", "z_min", "z_max"}, set())
        center = read_vec(raw["center"], f"{where}.center", 2)
        radius = read_number(raw["radius"], f"{where}.radius", positive=True)
        z0 = read_number(raw["z_min"], f"{where}.z_min")
        z1 = read_number(raw["z_max"], f"{where}.z_max")
        if z1 <= z0:
            raise MissionError(f"{where}.z_max", "must exceed z_min")
        return CylinderObstacle(center, radius, z0, z1)  # type: ignore[arg-type]
    check_object(raw, where, {"type", "center", "radius"}, set())
    return SphereObstacle(
        read_vec(raw["center"], f"{where}.center"),  # type: ignore[arg-type]
        read_number(raw["radius"], f"{where}.radius", positive=True),
    )


def _parse_point_cloud(raw: Any, where: str, base_dir: Path | None
                       ) -> tuple[np.ndarray, float]:
    """(points (M, 3), point_spacing_m) of `map.point_cloud`."""
    check_object(raw, where, set(), {"path", "points", "point_spacing_m"})
    spacing = read_number(raw.get("point_spacing_m", 0.0), f"{where}.point_spacing_m", nonneg=True)
    return _point_cloud_points(raw, where, base_dir), spacing


def _point_cloud_points(raw: dict[str, Any], where: str, base_dir: Path | None) -> np.ndarray:
    from planning_core.pointcloud import PointCloudError, read_point_cloud

    if ("path" in raw) == ("points" in raw):
        raise MissionError(where, "give exactly one of 'path' or 'points'")
    if "points" in raw:
        pts = raw["points"]
        if not isinstance(pts, list):
            raise MissionError(f"{where}.points", "expected a list of [x, y, z]")
        arr = np.array([read_vec(p, f"{where}.points[{k}]") for k, p in enumerate(pts)])
        return arr.reshape(-1, 3).astype(np.float64)
    path = Path(read_str(raw["path"], f"{where}.path"))
    if not path.is_absolute() and base_dir is not None:
        path = base_dir / path
    try:
        pts = read_point_cloud(path)
    except (OSError, ValueError, PointCloudError) as exc:
        raise MissionError(f"{where}.path", f"cannot read point cloud {path}: {exc}") from None
    if not np.all(np.isfinite(pts)):
        raise MissionError(f"{where}.path", "point cloud holds NaN or infinite coordinates")
    return pts


def _parse_map(raw: Any, base_dir: Path | None) -> MapSpec:
    check_object(raw, "map", {"bounds", "resolution_m"}, {"obstacles", "point_cloud"})
    b = check_object(raw["bounds"], "map.bounds", {"min", "max"}, set())
    lo, hi = read_vec(b["min"], "map.bounds.min"), read_vec(b["max"], "map.bounds.max")
    for k in range(3):
        if hi[k] <= lo[k]:
            raise MissionError(f"map.bounds.max[{k}]", "must exceed map.bounds.min")
    res = read_number(raw["resolution_m"], "map.resolution_m", positive=True)
    obstacles_raw = raw.get("obstacles", [])
    if not isinstance(obstacles_raw, list):
        raise MissionError("map.obstacles", "expected a list")
    obstacles = tuple(
        _parse_obstacle(o, f"map.obstacles[{k}]") for k, o in enumerate(obstacles_raw)
    )
    points, spacing = np.zeros((0, 3)), 0.0
    if "point_cloud" in raw and raw["point_cloud"] is not None:
        points, spacing = _parse_point_cloud(raw["point_cloud"], "map.point_cloud", base_dir)
    return MapSpec(Bounds(lo, hi), res, obstacles, points, spacing)  # type: ignore[arg-type]


def _parse_planner(raw: Any) -> PlannerParams:
    d = PlannerParams()
    fields = {
        "method",
        "corridor_penalty",
        "safety_margin_m",
        "max_rounds",
        "conflict_dt_s",
        "delay_alpha",
        "min_delay_s",
        "replan_time_weight",
        "ordering",
        "delay_rule",
        "refine",
        "miqp_solver",
        "miqp_times",
    }
    check_object(raw, "planner", set(), fields)
    alpha = read_number(raw.get("delay_alpha", d.delay_alpha), "planner.delay_alpha", positive=True)
    if alpha > 1:
        raise MissionError("planner.delay_alpha", "must lie in (0, 1]")
    return PlannerParams(
        method=read_str(raw.get("method", d.method), "planner.method", ("sto", "miqp")),
        corridor_penalty=read_str(
            raw.get("corridor_penalty", d.corridor_penalty),
            "planner.corridor_penalty",
            ("l2", "l1", "log"),
        ),
        safety_margin_m=read_number(
            raw.get("safety_margin_m", d.safety_margin_m), "planner.safety_margin_m", nonneg=True
        ),
        max_rounds=read_int(raw.get("max_rounds", d.max_rounds), "planner.max_rounds", 0),
        conflict_dt_s=read_number(
            raw.get("conflict_dt_s", d.conflict_dt_s), "planner.conflict_dt_s", positive=True
        ),
        delay_alpha=alpha,
        min_delay_s=read_number(raw.get("min_delay_s", d.min_delay_s), "planner.min_delay_s",
                         positive=True),
        replan_time_weight=read_number(
            raw.get("replan_time_weight", d.replan_time_weight),
            "planner.replan_time_weight",
            positive=True,
        ),
        ordering=read_str(
            raw.get("ordering", d.ordering), "planner.ordering", ("path_length", "earliest_arrival")
        ),
        delay_rule=read_str(raw.get("delay_rule", d.delay_rule), "planner.delay_rule",
                        ("seed", "clearing", "spacetime")),
        refine=read_str(raw.get("refine", d.refine), "planner.refine", ("qp", "none")),
        miqp_solver=_miqp_solver(raw.get("miqp_solver", d.miqp_solver)),
        miqp_times=read_str(raw.get("miqp_times", d.miqp_times), "planner.miqp_times",
                        ("uniform", "sto")),
    )


def _miqp_solver(raw: object) -> str:
    """planner.miqp_solver: "scip" or "gurobi"; gurobi only when gurobipy can be imported."""
    solver = read_str(raw, "planner.miqp_solver", ("scip", "gurobi"))
    if solver == "gurobi":
        import importlib.util

        if importlib.util.find_spec("gurobipy") is None:
            raise MissionError("planner.miqp_solver",
                               "'gurobi' needs gurobipy, which is not installed here; use 'scip'")
    return solver


def _check_point(mission_map: MapSpec, p: Vec3, radius_m: float, where: str,
                 allowance_m: float = 0.0) -> None:
    """Raise when `p` (with clearance `radius_m` + `allowance_m`, the vehicle's tracking
    allowance) is outside the bounds or inside an obstacle."""
    r = radius_m + allowance_m
    size = "radius_m + tracking_allowance_m" if allowance_m else "radius_m"
    label = f"{size} {r:g} m" if allowance_m else f"radius {r:g} m"
    lo, hi = mission_map.bounds.min_m, mission_map.bounds.max_m
    for k in range(3):
        if not (lo[k] + r <= p[k] <= hi[k] - r):
            raise MissionError(
                where,
                f"outside map.bounds (axis {'xyz'[k]} = {p[k]:g} must lie in "
                f"[{lo[k] + r:g}, {hi[k] - r:g}] for {label})",
            )
    x = np.asarray(p, dtype=float)
    for k, ob in enumerate(mission_map.obstacles):
        if _distance_to_obstacle(ob, x) < r:
            kind = {BoxObstacle: "box", CylinderObstacle: "cylinder", SphereObstacle: "sphere"}[
                type(ob)
            ]
            raise MissionError(where, f"inside obstacle {k} ({kind}) or within {size} of it")
    pts = mission_map.points_m
    if len(pts):
        diff = pts - x
        d = float(np.min(np.hypot(np.hypot(diff[:, 0], diff[:, 1]), diff[:, 2])))
        spacing = mission_map.point_spacing_m
        if d < r + spacing:
            what = f"{size} + map.point_cloud.point_spacing_m" if spacing else size
            raise MissionError(where, f"within {what} of the point cloud ({d:.3f} m)")


def _distance_to_obstacle(ob: Obstacle, x: np.ndarray) -> float:
    """Euclidean distance from point `x` (3,) to the obstacle's solid (0 inside)."""
    if isinstance(ob, BoxObstacle):
        gap = np.maximum(np.maximum(np.asarray(ob.min_m) - x, x - np.asarray(ob.max_m)), 0.0)
        return math.hypot(*gap)
    if isinstance(ob, CylinderObstacle):
        dxy = max(float(np.hypot(x[0] - ob.center_xy_m[0], x[1] - ob.center_xy_m[1]))
                  - ob.radius_m, 0.0)
        dz = max(ob.z_min_m - x[2], x[2] - ob.z_max_m, 0.0)
        return float(np.hypot(dxy, dz))
    return max(math.dist(x, ob.center_m) - ob.radius_m, 0.0)


def distance_to_obstacle(ob: Obstacle, x: np.ndarray) -> float:
    """Public form of the point-to-obstacle distance, metres (0 inside the obstacle)."""
    return _distance_to_obstacle(ob, np.asarray(x, dtype=float))


def _check_endpoint_spacing(vehicles: tuple[VehicleSpec, ...], margin_m: float) -> None:
    """Raise when two starts (or two goals) are closer than r_i + a_i + r_j + a_j +
    safety_margin_m (a: the tracking allowances):
    both vehicles wait at their starts before departure and hover at their goals after
    arrival, so no plan could keep them apart."""
    for end in ("start", "goal"):
        pts = np.array([getattr(v, f"{end}_m") for v in vehicles], dtype=float)
        radii = np.array([v.planned_radius_m for v in vehicles], dtype=float)
        size = ("radius_m + tracking_allowance_m of each" if any(
            v.tracking_allowance_m for v in vehicles) else "radius_m + radius_m")
        for j in range(1, len(vehicles)):
            d = np.linalg.norm(pts[:j] - pts[j], axis=1)
            need = radii[:j] + radii[j] + margin_m
            bad = np.flatnonzero(d < need - 1e-9)
            if bad.size:
                i = int(bad[0])
                raise MissionError(
                    f"vehicles[{j}].{end}",
                    f"{d[i]:.3f} m from the {end} of vehicles[{i}] ({vehicles[i].id!r}); "
                    f"{vehicles[j].id!r} and {vehicles[i].id!r} need {need[i]:.3f} m "
                    f"({size} + planner.safety_margin_m): both "
                    f"{'wait at their starts' if end == 'start' else 'hover at their goals'}")


def parse_mission(doc: Any, base_dir: Path | None = None) -> Mission:
    """Validate a mission document (a dict from JSON) and return a `Mission`.

    Raises MissionError naming the field at fault. `base_dir` resolves relative point-cloud paths.
    """
    check_object(doc, "", {"schema", "map", "vehicles"}, {"name", "origin", "planner"})
    if doc["schema"] != MISSION_SCHEMA:
        raise MissionError("schema", f"must be {MISSION_SCHEMA!r}, got {doc['schema']!r}")
    name = read_str(doc.get("name", "mission"), "name")
    origin = None
    if doc.get("origin") is not None:
        o = check_object(doc["origin"], "origin", {"lat_deg", "lon_deg"}, {"alt_m"})
        lat = read_number(o["lat_deg"], "origin.lat_deg")
        lon = read_number(o["lon_deg"], "origin.lon_deg")
        if not -90 <= lat <= 90:
            raise MissionError("origin.lat_deg", "must lie in [-90, 90]")
        if not -180 <= lon <= 180:
            raise MissionError("origin.lon_deg", "must lie in [-180, 180]")
        origin = Geodetic(lat, lon, read_number(o.get("alt_m", 0.0), "origin.alt_m"))
    mission_map = _parse_map(doc["map"], base_dir)
    planner_raw = doc.get("planner")
    planner = _parse_planner({} if planner_raw is None else planner_raw)
    raw_vehicles = doc["vehicles"]
    if not isinstance(raw_vehicles, list) or not raw_vehicles:
        raise MissionError("vehicles", "expected a non-empty list")
    vehicles = tuple(parse_vehicle(v, f"vehicles[{k}]") for k, v in enumerate(raw_vehicles))
    seen: dict[str, int] = {}
    for k, v in enumerate(vehicles):
        if v.id in seen:
            raise MissionError(
                f"vehicles[{k}].id", f"duplicate id {v.id!r} (also vehicles[{seen[v.id]}])"
            )
        seen[v.id] = k
        for end in ("start", "goal"):
            _check_point(mission_map, getattr(v, f"{end}_m"), v.radius_m,
                         f"vehicles[{k}].{end}", v.tracking_allowance_m)
    _check_endpoint_spacing(vehicles, planner.safety_margin_m)
    return Mission(name=name, map=mission_map, vehicles=vehicles, planner=planner, origin=origin)


def load_mission(path: str | Path) -> Mission:
    """Read and validate a mission JSON file; raises MissionError on any fault."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise MissionError("", f"cannot read mission file {p}: {exc.strerror or exc}") from None
    except UnicodeDecodeError as exc:
        raise MissionError("", f"{p}: not UTF-8 text ({exc.reason} at byte {exc.start})") from None
    try:
        # NaN / Infinity / -Infinity tokens parse to floats, so that parse_mission rejects them
        # with the field they sit in (`vehicles[0].start[1]: must be finite ...`).
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        raise MissionError("", f"{p}: not valid JSON ({exc.msg} at line {exc.lineno})") from None
    except (ValueError, RecursionError) as exc:
        raise MissionError("", f"{p}: not valid JSON ({exc})") from None
    return parse_mission(doc, base_dir=p.parent)
