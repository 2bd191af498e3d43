"""What every figure draws with: the plotted vehicles read from a plan document, the map, the
corridors, colours, line styles and sampling. Units: metres, seconds, ENU."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from planning_core.errors import PlanningError
from planning_core.mission import BoxObstacle, CylinderObstacle, Mission, SphereObstacle
from planning_core.polytope import Polytope
from planning_core.trajectory import PiecewisePolynomial

SAMPLES = 2000
MAX_CLOUD_POINTS = 20000
AXES = "xyz"
PLANES = ((0, 1), (0, 2), (1, 2))




@dataclass
class PlottedVehicle:
    """What the figures need of one vehicle: plan-document data plus its mission limits."""

    id: str
    traj: PiecewisePolynomial
    initial: PiecewisePolynomial | None
    path: np.ndarray
    astar: np.ndarray
    corridor: list[np.ndarray]  # vertices (V, 3) of each polytope
    radius: float
    v_max: float | None
    a_max: float | None
    start: np.ndarray
    goal: np.ndarray


def polyline(raw: Any) -> np.ndarray:
    arr = np.asarray(raw if raw else np.zeros((0, 3)), dtype=float)
    return arr.reshape(-1, 3)


def plotted_vehicles(mission: Mission, plan_doc: Any,
                     progress: Callable[[str], None]) -> list[PlottedVehicle]:
    """Read the plan document's vehicles; raises PlanningError naming a malformed one."""
    specs = {v.id: v for v in mission.vehicles}
    raw = plan_doc.get("vehicles") if isinstance(plan_doc, dict) else None
    if not isinstance(raw, list) or not raw:
        raise PlanningError("plan.vehicles: expected a non-empty list")
    out = []
    for k, vd in enumerate(raw):
        vid = str(vd.get("id", f"vehicle_{k}")) if isinstance(vd, dict) else f"vehicle_{k}"
        try:
            traj = PiecewisePolynomial.from_json(vd.get("trajectory"))
            initial = vd.get("initial_trajectory")
            initial = PiecewisePolynomial.from_json(initial) if initial else None
            path, astar = polyline(vd.get("path")), polyline(vd.get("astar_path"))
        except (PlanningError, AttributeError, TypeError, ValueError) as exc:
            raise PlanningError(str(exc), field=f"plan.vehicles[{k}]", vehicle=vid) from None
        verts = []
        for j, poly in enumerate(vd.get("corridor") or []):
            try:
                verts.append(Polytope(np.asarray(poly["A"]), np.asarray(poly["b"])).vertices())
            except (PlanningError, ValueError, KeyError, TypeError) as exc:
                progress(f"  {vid}: corridor[{j}] not drawn ({exc})")
        spec = specs.get(vid)
        out.append(PlottedVehicle(
            vid, traj, initial, path, astar, verts,
            radius=spec.radius_m if spec else 0.0,
            v_max=spec.v_max if spec else None, a_max=spec.a_max if spec else None,
            start=np.asarray(spec.start_m) if spec else traj.start_m,
            goal=np.asarray(spec.goal_m) if spec else traj.end_m,
        ))
    return out


#: tab10 without its red (index 3): red is kept for limits, thresholds and violations
PALETTE = (0, 1, 2, 4, 5, 6, 7, 8, 9)

#: the comparison's method keys → what a reader of the figure is told
METHOD_NAMES = {
    "sto": "STO", "sto-l2": "STO (L2 corridor penalty)", "sto-l1": "STO (L1 corridor penalty)",
    "sto-log": "STO (log corridor penalty)", "sto-l2+socp": "STO + SOCP (hard limits)",
    "sto-l2+qp": "STO + QP (hard limits)", "miqp": "MIQP (uniform time allocation)",
    "miqp-uniform": "MIQP (uniform time allocation)",
    "miqp-sto-times": "MIQP (STO's time allocation)",
}


def method_name(key: str) -> str:
    """The legend's name of a comparison method key (the key itself when unknown)."""
    return METHOD_NAMES.get(key, key)


def vehicle_colour(k: int) -> Any:
    from matplotlib import colormaps

    return colormaps["tab10"](PALETTE[k % len(PALETTE)])


def same_trajectory(a: PiecewisePolynomial, b: PiecewisePolynomial) -> bool:
    """The same trajectory (durations and coefficients to 1e-9)."""
    return (a.durations_s.shape == b.durations_s.shape
            and a.coefficients.shape == b.coefficients.shape
            and bool(np.allclose(a.durations_s, b.durations_s, atol=1e-9))
            and bool(np.allclose(a.coefficients, b.coefficients, atol=1e-9))
            and abs(a.t0_s - b.t0_s) < 1e-9)


def new_figure(width: float, height: float) -> Any:
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    return Figure(figsize=(width, height), dpi=110, layout="constrained")


# ----------------------------------------------------------------------------- 2-D drawing


def obstacle_xy_distance(ob: Any, xy: np.ndarray) -> float:
    """Horizontal distance (m) from the points `xy` (K, 2) to obstacle `ob` (0 inside)."""
    if isinstance(ob, BoxObstacle):
        lo, hi = np.asarray(ob.min_m[:2]), np.asarray(ob.max_m[:2])
        d = np.maximum(np.maximum(lo - xy, xy - hi), 0.0)
        return float(np.min(np.linalg.norm(d, axis=1)))
    if isinstance(ob, CylinderObstacle):
        c, r = np.asarray(ob.center_xy_m), ob.radius_m
    else:
        c, r = np.asarray(ob.center_m[:2]), ob.radius_m
    return float(max(0.0, np.min(np.linalg.norm(xy - c, axis=1)) - r))


def draw_map(ax: Any, mission: Mission, plane: tuple[int, int] = (0, 1),
              near_xy: np.ndarray | None = None, near_m: float = 1.5,
              aspect: str = "equal") -> None:
    """Obstacles, point cloud and map bounds projected on `plane`, axis labels.

    In a side projection (XZ, YZ) many obstacles fall on top of each other (the forest's trees
    would be one wall): with `near_xy` (trajectory samples, (K, 2)), only the obstacles within
    `near_m` of them horizontally are drawn solid, the others faint.
    """
    from matplotlib.patches import Circle, Rectangle

    i, j = plane
    solid: dict[str, Any] = {"facecolor": "0.55", "edgecolor": "0.25", "alpha": 0.8,
                             "zorder": 3.5}
    faint: dict[str, Any] = {"facecolor": "0.55", "edgecolor": "none", "alpha": 0.12,
                             "zorder": 2.5}
    for ob in mission.map.obstacles:
        style = solid
        if near_xy is not None and plane != (0, 1) and len(near_xy):
            style = solid if obstacle_xy_distance(ob, near_xy) <= near_m else faint
        if isinstance(ob, BoxObstacle):
            lo, hi = ob.min_m, ob.max_m
            ax.add_patch(Rectangle((lo[i], lo[j]), hi[i] - lo[i], hi[j] - lo[j], **style))
        elif isinstance(ob, CylinderObstacle):
            c, r = ob.center_xy_m, ob.radius_m
            if plane == (0, 1):
                ax.add_patch(Circle(c, r, **style))
            else:
                ax.add_patch(Rectangle((c[i] - r, ob.z_min_m), 2 * r, ob.z_max_m - ob.z_min_m,
                                       **style))
        elif isinstance(ob, SphereObstacle):
            ax.add_patch(Circle((ob.center_m[i], ob.center_m[j]), ob.radius_m, **style))
    pts = mission.map.points_m
    if len(pts):
        step = max(1, len(pts) // MAX_CLOUD_POINTS)
        ax.scatter(pts[::step, i], pts[::step, j], s=4, c="0.2", marker=".", linewidths=0,
                   zorder=2, label="point cloud")
    lo, hi = mission.map.bounds.min_m, mission.map.bounds.max_m
    ax.add_patch(Rectangle((lo[i], lo[j]), hi[i] - lo[i], hi[j] - lo[j], fill=False,
                           edgecolor="k", linestyle="--", linewidth=1.2, zorder=1,
                           label="map bounds"))
    pad = 0.03 * max(hi[i] - lo[i], hi[j] - lo[j])
    pad_j = pad if aspect == "equal" else 0.05 * (hi[j] - lo[j])
    ax.set(xlim=(lo[i] - pad, hi[i] + pad), ylim=(lo[j] - pad_j, hi[j] + pad_j), aspect=aspect,
           xlabel=f"{AXES[i]} [m]", ylabel=f"{AXES[j]} [m]")
    ax.grid(True, alpha=0.3)


def draw_corridors(ax: Any, veh: PlottedVehicle, colour: Any, plane: tuple[int, int],
                    label: str | None = "corridor") -> None:
    """Each corridor polytope as the convex hull of its vertices projected on `plane`."""
    from matplotlib.patches import Polygon
    from scipy.spatial import ConvexHull, QhullError

    for verts in veh.corridor:
        pts = verts[:, list(plane)]
        try:
            outline = pts[ConvexHull(pts).vertices]
        except (QhullError, ValueError):
            continue
        ax.add_patch(Polygon(outline, closed=True, facecolor=colour, alpha=0.12,
                             edgecolor=colour, linewidth=0.9, zorder=3, label=label))
        label = None


def draw_endpoints(ax: Any, veh: PlottedVehicle, colour: Any, plane: tuple[int, int] = (0, 1),
                    labelled: bool = True, annotate: bool = False) -> None:
    i, j = plane
    ax.plot(*veh.start[[i, j]], "o", color=colour, markeredgecolor="k", markersize=8, zorder=6,
            label="start" if labelled else None)
    ax.plot(*veh.goal[[i, j]], "*", color=colour, markeredgecolor="k", markersize=13, zorder=6,
            label="goal" if labelled else None)
    if annotate:
        for p, what in ((veh.start, "start"), (veh.goal, "goal")):
            ax.annotate(f"{veh.id} {what}", p[[i, j]], xytext=(6, 6), textcoords="offset points",
                        fontsize=8, color="k", zorder=7)


def draw_legend(ax: Any, **kwargs: Any) -> None:
    """A de-duplicated legend, only when something is labelled."""
    handles, labels = ax.get_legend_handles_labels()
    unique = dict(zip(labels, handles, strict=True))
    if unique:
        ax.legend(unique.values(), unique.keys(), fontsize=8, **kwargs)


def unit(v: np.ndarray) -> np.ndarray:
    return v / max(float(np.linalg.norm(v)), 1e-9)


def sample_times(trajs: Sequence[PiecewisePolynomial]) -> np.ndarray:
    """SAMPLES mission times from min(0, t0) to just past the last trajectory's end."""
    lo = min(0.0, *(t.t0_s for t in trajs))
    hi = max(t.end_time_s for t in trajs)
    return np.linspace(lo, hi + 0.02 * (hi - lo), SAMPLES)


# ----------------------------------------------------------------------------- top views


def polytope_edges(verts: np.ndarray) -> list[np.ndarray]:
    """Edges (2, 3) of the convex polytope with these vertices (coplanar hull facets merged)."""
    from scipy.spatial import ConvexHull, QhullError

    try:
        hull = ConvexHull(verts)
    except (QhullError, ValueError):
        return []
    planes = np.round(hull.equations, 6)
    edges: dict[tuple[int, int], set[tuple[float, ...]]] = {}
    for simplex, plane in zip(hull.simplices, planes, strict=True):
        for a in range(3):
            e = tuple(sorted((int(simplex[a]), int(simplex[(a + 1) % 3]))))
            edges.setdefault(e, set()).add(tuple(plane))  # type: ignore[arg-type]
    return [verts[list(e)] for e, ps in edges.items() if len(ps) > 1]
