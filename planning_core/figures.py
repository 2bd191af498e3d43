"""Report figures (PNG) like the seed thesis's Figures 5.1-5.12, drawn from a plan document.

Every plan gets Figures 5.1-5.4 (top view with paths and corridors; ‖v‖, ‖a‖ profiles with the
limits and any top-level ``comparison`` trajectories; isometric 3-D view; XY/XZ/YZ views). Plans
with two or more vehicles also get 5.5-5.12; the "before deconfliction" ones (5.9, 5.10) use each
vehicle's optional ``initial_trajectory`` and are skipped when no vehicle has one, in which case
5.11 shows the instant of minimum separation of the final trajectories. Matplotlib is imported
lazily (Agg, no pyplot state). Units: metres, seconds, ENU.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from itertools import product
from pathlib import Path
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
class _Vehicle:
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


def _polyline(raw: Any) -> np.ndarray:
    arr = np.asarray(raw if raw else np.zeros((0, 3)), dtype=float)
    return arr.reshape(-1, 3)


def _vehicles(mission: Mission, plan_doc: Any, progress: Callable[[str], None]) -> list[_Vehicle]:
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
            path, astar = _polyline(vd.get("path")), _polyline(vd.get("astar_path"))
        except (PlanningError, AttributeError, TypeError, ValueError) as exc:
            raise PlanningError(str(exc), field=f"plan.vehicles[{k}]", vehicle=vid) from None
        verts = []
        for j, poly in enumerate(vd.get("corridor") or []):
            try:
                verts.append(Polytope(np.asarray(poly["A"]), np.asarray(poly["b"])).vertices())
            except (PlanningError, ValueError, KeyError, TypeError) as exc:
                progress(f"  {vid}: corridor[{j}] not drawn ({exc})")
        spec = specs.get(vid)
        out.append(_Vehicle(
            vid, traj, initial, path, astar, verts,
            radius=spec.radius_m if spec else 0.0,
            v_max=spec.v_max if spec else None, a_max=spec.a_max if spec else None,
            start=np.asarray(spec.start_m) if spec else traj.start_m,
            goal=np.asarray(spec.goal_m) if spec else traj.end_m,
        ))
    return out


#: tab10 without its red (index 3): red is kept for limits, thresholds and violations
_PALETTE = (0, 1, 2, 4, 5, 6, 7, 8, 9)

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


def _colour(k: int) -> Any:
    from matplotlib import colormaps

    return colormaps["tab10"](_PALETTE[k % len(_PALETTE)])


def _same(a: PiecewisePolynomial, b: PiecewisePolynomial) -> bool:
    """The same trajectory (durations and coefficients to 1e-9)."""
    return (a.durations_s.shape == b.durations_s.shape
            and a.coefficients.shape == b.coefficients.shape
            and bool(np.allclose(a.durations_s, b.durations_s, atol=1e-9))
            and bool(np.allclose(a.coefficients, b.coefficients, atol=1e-9))
            and abs(a.t0_s - b.t0_s) < 1e-9)


def _new_figure(width: float, height: float) -> Any:
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    return Figure(figsize=(width, height), dpi=110, layout="constrained")


# ----------------------------------------------------------------------------- 2-D drawing


def _obstacle_xy_distance(ob: Any, xy: np.ndarray) -> float:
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


def _draw_map(ax: Any, mission: Mission, plane: tuple[int, int] = (0, 1),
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
            style = solid if _obstacle_xy_distance(ob, near_xy) <= near_m else faint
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


def _draw_corridors(ax: Any, veh: _Vehicle, colour: Any, plane: tuple[int, int],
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


def _draw_endpoints(ax: Any, veh: _Vehicle, colour: Any, plane: tuple[int, int] = (0, 1),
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


def _legend(ax: Any, **kwargs: Any) -> None:
    """A de-duplicated legend, only when something is labelled."""
    handles, labels = ax.get_legend_handles_labels()
    unique = dict(zip(labels, handles, strict=True))
    if unique:
        ax.legend(unique.values(), unique.keys(), fontsize=8, **kwargs)


def _unit(v: np.ndarray) -> np.ndarray:
    return v / max(float(np.linalg.norm(v)), 1e-9)


def _times(trajs: Sequence[PiecewisePolynomial]) -> np.ndarray:
    """SAMPLES mission times from min(0, t0) to just past the last trajectory's end."""
    lo = min(0.0, *(t.t0_s for t in trajs))
    hi = max(t.end_time_s for t in trajs)
    return np.linspace(lo, hi + 0.02 * (hi - lo), SAMPLES)


# ----------------------------------------------------------------------------- top views

_XY_TITLES = {
    "map": "map, A* path, pruned path and safe flight corridors (top view)",
    "environment": "workspace, obstacles, start and goal of every vehicle",
    "initial_paths": "initial A* paths per vehicle",
    "corridors": "safe flight corridors per vehicle",
    "trajectories": "independently optimised trajectories with corridors and paths",
}
_XY_LAYERS = {"map": "cap", "environment": "", "initial_paths": "a", "corridors": "c",
              "trajectories": "cpt"}  # c corridors, a A* path, p pruned path, t trajectory


def _fig_xy(mission: Mission, vehicles: list[_Vehicle], what: str) -> Any:
    """Figures 5.1 and 5.5-5.8: top view of the map with the layers that `what` names."""
    fig = _new_figure(10, 6.5)
    ax = fig.add_subplot()
    _draw_map(ax, mission)
    layers, multi = _XY_LAYERS[what], len(vehicles) > 1
    t = _times([v.traj for v in vehicles])
    for k, v in enumerate(vehicles):
        c = _colour(k)
        c_cor, c_astar, c_path = (c, c, c) if multi else ("tab:blue", "tab:orange", "tab:red")
        tag = f" {v.id}" if multi else ""
        if "c" in layers:
            _draw_corridors(ax, v, c_cor, (0, 1), f"corridor{tag}")
        if "a" in layers and len(v.astar):
            ax.plot(v.astar[:, 0], v.astar[:, 1], ":" if "p" in layers else "-", color=c_astar,
                    linewidth=2, zorder=4, label=f"A* path{tag}")
        if "p" in layers and len(v.path):
            ax.plot(v.path[:, 0], v.path[:, 1], "-o" if "t" not in layers else ":", color=c_path,
                    markersize=4, linewidth=1.5, zorder=5, label=f"pruned path{tag}")
        if "t" in layers:
            p = v.traj.evaluate(t)
            ax.plot(p[:, 0], p[:, 1], "-", color=c, linewidth=2.2, zorder=5,
                    label=f"trajectory{tag}")
        _draw_endpoints(ax, v, c if multi else "tab:green", labelled=k == 0,
                        annotate=what == "environment")
    ax.set_title(f"{mission.name}: {_XY_TITLES[what]}")
    _legend(ax, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    return fig


# ----------------------------------------------------------------------------- profiles, 3-D


def _comparison(plan_doc: dict, vehicles: Sequence[_Vehicle] = ()
                ) -> list[tuple[str, PiecewisePolynomial]]:
    """The optional top-level `comparison` trajectories [(legend name, trajectory)]; bad ones
    skipped, and so are those identical to a vehicle's own trajectory (drawn once, as the plan)."""
    out = []
    for entry in plan_doc.get("comparison") or []:
        try:
            name = method_name(str(entry.get("method", "comparison")))
            tr = PiecewisePolynomial.from_json(entry["trajectory"])
        except (PlanningError, KeyError, TypeError, AttributeError):
            continue
        if not any(_same(tr, v.traj) for v in vehicles):
            out.append((name, tr))
    return out


def _plan_label(mission: Mission, plan_doc: dict, v: _Vehicle, compare: bool) -> str:
    """A vehicle's trajectory in a legend: with the method that made it in a comparison."""
    if not compare:
        return v.id
    same = [method_name(str(e.get("method"))) for e in plan_doc.get("comparison") or []
            if isinstance(e, dict) and isinstance(e.get("trajectory"), dict)
            and _same_json(e["trajectory"], v.traj)]
    what = same[0] if same else method_name(mission.planner.method)
    return f"{what}: the plan ({v.id})"


def _same_json(raw: dict, traj: PiecewisePolynomial) -> bool:
    try:
        return _same(PiecewisePolynomial.from_json(raw), traj)
    except (PlanningError, KeyError, TypeError, ValueError):
        return False


_STYLES = ("-.", "--", ":", (0, (5, 1, 1, 1)), (0, (3, 1, 1, 1, 1, 1)))


def _fig_profiles(mission: Mission, plan_doc: dict, vehicles: list[_Vehicle]) -> Any:
    """Figure 5.2: ‖v‖ and ‖a‖ against time with v_max, a_max; comparison trajectories overlaid
    (each method once, by its name; the limits alone in red)."""
    extra = _comparison(plan_doc, vehicles)
    compare = bool(plan_doc.get("comparison"))
    series: list[tuple[str, PiecewisePolynomial, Any, Any]] = [
        (_plan_label(mission, plan_doc, v, compare), v.traj, _colour(k), "-")
        for k, v in enumerate(vehicles)]
    series += [(name, tr, _colour(len(vehicles) + k), _STYLES[k % len(_STYLES)])
               for k, (name, tr) in enumerate(extra)]
    t = _times([tr for _, tr, _, _ in series])
    fig = _new_figure(10, 6.5)
    axes = fig.subplots(2, 1, sharex=True)
    for ax, order, attr in ((axes[0], 1, "v_max"), (axes[1], 2, "a_max")):
        top = 0.0
        for name, tr, c, style in series:
            mag = np.linalg.norm(tr.evaluate(t, order), axis=1)
            ax.plot(t, mag, linestyle=style, color=c, linewidth=2.2 if style == "-" else 1.5,
                    label=name)
            top = max(top, float(mag.max()))
        for val in sorted({getattr(v, attr) for v in vehicles if getattr(v, attr) is not None}):
            ax.axhline(val, color="tab:red", linestyle="--", linewidth=1.3,
                       label=f"${attr[0]}_{{max}}$ = {val:g}")
            top = max(top, val)
        ax.set_ylim(0, 1.15 * max(top, 1e-6))
        ax.grid(True, alpha=0.3)
        _legend(ax, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    axes[0].set(ylabel="speed ‖v‖ [m/s]", title="Velocity and acceleration magnitude profiles"
                + (" of every method (the plan solid)" if extra else ""))
    axes[1].set(ylabel="acceleration ‖a‖ [m/s²]", xlabel="mission time t [s]", xlim=(t[0], t[-1]))
    return fig


def _polytope_edges(verts: np.ndarray) -> list[np.ndarray]:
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


def _fig_3d(mission: Mission, vehicles: list[_Vehicle], plan_doc: dict | None = None) -> Any:
    """Figure 5.3: isometric 3-D view, trajectories coloured by speed; in compare mode the other
    methods' trajectories overlaid."""
    from matplotlib.colors import Normalize
    from mpl_toolkits.mplot3d.art3d import Line3DCollection

    fig = _new_figure(10, 7.5)
    ax = fig.add_subplot(projection="3d")
    extra = _comparison(plan_doc or {}, vehicles)
    obstacle_edges = []
    for ob in mission.map.obstacles:
        if isinstance(ob, BoxObstacle):
            obstacle_edges += _polytope_edges(np.array(list(product(*zip(ob.min_m, ob.max_m,
                                                                         strict=True)))))
        elif isinstance(ob, CylinderObstacle):
            th, z = np.meshgrid(np.linspace(0, 2 * np.pi, 25), [ob.z_min_m, ob.z_max_m])
            ax.plot_surface(ob.center_xy_m[0] + ob.radius_m * np.cos(th),
                            ob.center_xy_m[1] + ob.radius_m * np.sin(th), z,
                            color="0.5", alpha=0.45, linewidth=0)
        elif isinstance(ob, SphereObstacle):
            u, w = np.meshgrid(np.linspace(0, 2 * np.pi, 20), np.linspace(0, np.pi, 12))
            c, r = ob.center_m, ob.radius_m
            ax.plot_wireframe(c[0] + r * np.cos(u) * np.sin(w), c[1] + r * np.sin(u) * np.sin(w),
                              c[2] + r * np.cos(w), color="0.4", linewidth=0.5)
    if obstacle_edges:
        ax.add_collection3d(Line3DCollection(obstacle_edges, colors="0.25", linewidths=1.2,
                                             label="obstacles"))
    pts = mission.map.points_m
    if len(pts):
        step = max(1, len(pts) // MAX_CLOUD_POINTS)
        ax.scatter(pts[::step, 0], pts[::step, 1], pts[::step, 2], s=1, c="0.3",
                   label="point cloud")
    multi = len(vehicles) > 1
    t = _times([v.traj for v in vehicles])
    samples = [(v.traj.evaluate(t), np.linalg.norm(v.traj.evaluate(t, 1), axis=1))
               for v in vehicles]
    norm = Normalize(0.0, max(max(s.max() for _, s in samples), 1e-6))
    for k, (v, (p, speed)) in enumerate(zip(vehicles, samples, strict=True)):
        colour = _colour(k) if multi else "tab:blue"
        edges = [e for verts in v.corridor for e in _polytope_edges(verts)]
        if edges:
            ax.add_collection3d(Line3DCollection(edges, colors=[colour], linewidths=0.6, alpha=0.45,
                                                 label=f"corridor ({v.id})" if multi else
                                                 "corridor"))
        segs = np.stack((p[:-1], p[1:]), axis=1)
        line = Line3DCollection(segs, cmap="viridis", norm=norm, linewidths=2.5,
                                label=_plan_label(mission, plan_doc or {}, v, bool(extra))
                                if extra else None)
        line.set_array(0.5 * (speed[:-1] + speed[1:]))
        ax.add_collection3d(line)
        ax.scatter(*v.start, color="tab:green", s=40, edgecolors="k", depthshade=False,
                   label="start" if k == 0 else None)
        ax.scatter(*v.goal, color="tab:red", marker="*", s=120, edgecolors="k",
                   depthshade=False, label="goal" if k == 0 else None)
        if multi:
            ax.text(*v.start, f" {v.id}", fontsize=8)
    for k, (name, tr) in enumerate(extra):  # compare mode: every other method, thin, by name
        q = tr.evaluate(np.linspace(tr.t0_s, tr.end_time_s, SAMPLES))
        ax.plot(q[:, 0], q[:, 1], q[:, 2], linestyle=_STYLES[k % len(_STYLES)],
                color=_colour(len(vehicles) + k), linewidth=1.3, label=name)
    fig.colorbar(line, ax=ax, shrink=0.6, pad=0.08, label="speed ‖v‖ [m/s] (the plan)")
    from matplotlib.ticker import MaxNLocator

    lo, hi = np.asarray(mission.map.bounds.min_m), np.asarray(mission.map.bounds.max_m)
    ext = hi - lo
    # a flat map (forest: 50 × 50 × 5 m) gets its height stretched to stay readable
    z_box = max(float(ext[2]), 0.25 * float(max(ext[0], ext[1])))
    k_z = z_box / max(float(ext[2]), 1e-9)
    title = "Trajectory in 3-D (isometric view), coloured by speed"
    if extra:
        title += ", with the other methods"
    if k_z > 1.05:
        title += f"\n(z exaggerated ×{k_z:.1f})"
    ax.set(xlim=(lo[0], hi[0]), ylim=(lo[1], hi[1]), zlim=(lo[2], hi[2]), xlabel="x [m]",
           ylabel="y [m]", zlabel="z [m]", title=title)
    ax.zaxis.set_major_locator(MaxNLocator(nbins=4))
    ax.set_box_aspect((float(ext[0]), float(ext[1]), z_box))
    ax.view_init(elev=35.264, azim=-55)
    _legend(ax, loc="upper left")
    return fig


def _fig_orthogonal(mission: Mission, plan_doc: dict, vehicles: list[_Vehicle]) -> Any:
    """Figure 5.4: XY, XZ and YZ projections of trajectories, corridors and obstacles.

    The XZ and YZ strips get at least a third of the XY view's height (z stretched, said in
    their titles) so that they can be read on a flat map; in them only the obstacles near a
    trajectory are solid."""
    lo, hi = np.asarray(mission.map.bounds.min_m), np.asarray(mission.map.bounds.max_m)
    ext = hi - lo
    strip = max(float(ext[2]), float(ext[1]) / 3.0)
    height = 2.2 + 7.5 * (float(ext[1]) + 2 * strip) / max(float(ext[0]), 1e-9)
    fig = _new_figure(10, min(max(height, 7.0), 16.0))
    axes = fig.subplots(3, 1, height_ratios=[float(ext[1]), strip, strip])
    extra = _comparison(plan_doc, vehicles)
    compare = bool(plan_doc.get("comparison"))
    t = _times([v.traj for v in vehicles])
    near = np.concatenate([v.traj.evaluate(t)[:, :2] for v in vehicles]
                          + [tr.evaluate(t)[:, :2] for _, tr in extra])
    for ax, plane in zip(axes, PLANES, strict=True):
        side = plane != (0, 1)
        _draw_map(ax, mission, plane, near_xy=near if side else None,
                  aspect="auto" if side and strip > ext[2] * 1.05 else "equal")
        i, j = plane
        for k, v in enumerate(vehicles):
            c = _colour(k)
            _draw_corridors(ax, v, c, plane, "corridor" if k == 0 else None)
            p = v.traj.evaluate(t)
            ax.plot(p[:, i], p[:, j], color=c, linewidth=2, zorder=5,
                    label=_plan_label(mission, plan_doc, v, compare) if compare
                    else f"trajectory {v.id}")
            _draw_endpoints(ax, v, c, plane, labelled=k == 0)
        for k, (name, tr) in enumerate(extra):
            p = tr.evaluate(t)
            ax.plot(p[:, i], p[:, j], linestyle=_STYLES[k % len(_STYLES)],
                    color=_colour(len(vehicles) + k), linewidth=1.5, zorder=5, label=name)
        title = f"{AXES[i].upper()}{AXES[j].upper()} projection"
        if side and strip > ext[2] * 1.05:
            k_z = strip / float(ext[2]) * float(ext[i]) / float(ext[0])
            title += (f" (z exaggerated ≈×{k_z:.1f}; obstacles within 1.5 m of a trajectory "
                      "solid, others faint)")
        ax.set_title(title, fontsize=10)
    _legend(axes[0], loc="upper left", bbox_to_anchor=(1.01, 1.0))
    fig.suptitle("Orthogonal views of the trajectory and the safe flight corridors")
    return fig


# ----------------------------------------------------------------------------- multi-vehicle


def _pairs(vehicles: list[_Vehicle], margin: float) -> list[tuple[int, int, float]]:
    """Every pair (i, j, r_i + r_j + margin)."""
    return [(i, j, vehicles[i].radius + vehicles[j].radius + margin)
            for i in range(len(vehicles)) for j in range(i + 1, len(vehicles))]


def _trajs(vehicles: list[_Vehicle], before: bool) -> list[PiecewisePolynomial]:
    return [(v.initial or v.traj) if before else v.traj for v in vehicles]


def _critical_instant(vehicles: list[_Vehicle], margin: float, before: bool) -> float:
    """Exact mission time of the worst pair separation relative to its threshold."""
    from planning_core.certify import min_separation

    trajs = _trajs(vehicles, before)
    worst = min(((*min_separation(trajs[i], trajs[j]), req)
                 for i, j, req in _pairs(vehicles, margin)), key=lambda x: x[0] - x[2])
    return float(worst[1])


def _fig_separation(vehicles: list[_Vehicle], margin: float, before: bool) -> Any:
    """Figures 5.9 / 5.12: pairwise distance against time with each pair's threshold."""
    fig = _new_figure(10, 5.5)
    ax = fig.add_subplot()
    t = _times([v.traj for v in vehicles] + [v.initial for v in vehicles if v.initial])
    pos = [tr.evaluate(t) for tr in _trajs(vehicles, before)]
    pairs = _pairs(vehicles, margin)
    thresholds: dict[float, list[int]] = {}
    top = 0.0
    styles = ("-", "--", "-.", ":")
    drawn: list[tuple[str, np.ndarray]] = []
    for k, (i, j, req) in enumerate(pairs):
        d = np.linalg.norm(pos[i] - pos[j], axis=1)
        top = max(top, float(d.max()), req)
        name = f"{vehicles[i].id} – {vehicles[j].id}"
        twin = next((n for n, other in drawn if np.max(np.abs(other - d)) < 0.01), None)
        drawn.append((name, d))
        # pairs whose curves coincide stay visible: earlier pairs wider and below, later ones
        # thinner, dashed and on top
        width = max(1.4, 3.6 - 0.7 * k) if len(pairs) > 1 else 1.8
        ax.plot(t, d, color=_colour(k), linewidth=width, linestyle=styles[k % len(styles)],
                zorder=2 + 0.01 * k,
                label=f"{name} (min {d.min():.2f} m)"
                + (f", the same curve as {twin}" if twin else ""))
        ax.fill_between(t, d, req, where=d < req, color="tab:red", alpha=0.35, interpolate=True,
                        label="violation" if np.any(d < req) else None)
        thresholds.setdefault(round(req, 6), []).append(k)
    for req, ks in thresholds.items():
        i, j, _ = pairs[ks[0]]
        who = f"{vehicles[i].id} – {vehicles[j].id}" if len(ks) == 1 else "all pairs"
        if len(ks) not in (1, len(pairs)):
            who = f"{len(ks)} pairs"
        ax.axhline(req, color=_colour(ks[0]) if len(ks) == 1 else "k", linestyle="--",
                   linewidth=1.3, label=f"threshold {req:.2f} m ({who})")
    ax.set(ylim=(0, top * 1.08), xlim=(t[0], t[-1]), xlabel="mission time t [s]",
           ylabel="separation ‖p_i − p_j‖ [m]", title="Pairwise separation "
           f"{'before' if before else 'after'} conflict resolution (dashed: r_i + r_j + margin)")
    ax.grid(True, alpha=0.3)
    _legend(ax, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    return fig


def _separation_note(vehicles: list[_Vehicle], margin: float,
                     trajs: list[PiecewisePolynomial]) -> str:
    """The exact closest approach of the fleet over the whole mission, for a figure's box."""
    from planning_core.certify import min_separation

    worst = None
    for i, j, req in _pairs(vehicles, margin):
        d, t_min = min_separation(trajs[i], trajs[j])[:2]
        if worst is None or d - req < worst[0] - worst[1]:
            worst = (float(d), req, float(t_min), i, j)
    assert worst is not None
    d, req, t_min, i, j = worst
    verdict = "kept" if d >= req - 1e-9 else "VIOLATED"
    return (f"separation {verdict} over the whole mission (exact):\n"
            f"closest {vehicles[i].id} – {vehicles[j].id}: {d:.2f} m at t = {t_min:.2f} s\n"
            f"required r_i + r_j + margin = {req:.2f} m (margin {d - req:+.2f} m)")


def _fig_snapshot(mission: Mission, vehicles: list[_Vehicle], margin: float, t_s: float,
                  before: bool) -> Any:
    """Figures 5.10 / 5.11: XY positions at `t_s` as circles of radius; violating pairs red.

    The view is zoomed on the vehicles (at least ±15 % of the map around them).
    """
    from matplotlib.patches import Circle

    fig = _new_figure(10, 6.5)
    ax = fig.add_subplot()
    _draw_map(ax, mission)
    trajs = _trajs(vehicles, before)
    t = _times(trajs)
    now = np.array([tr.evaluate(t_s)[0] for tr in trajs])
    red: set[int] = set()
    notes = []
    for i, j, req in _pairs(vehicles, margin):
        d = float(np.linalg.norm(now[i] - now[j]))
        if d < req:
            red |= {i, j}
            ax.plot(now[[i, j], 0], now[[i, j], 1], "-", color="tab:red", linewidth=1.2, zorder=7)
            notes.append(f"{vehicles[i].id} – {vehicles[j].id}: {d:.2f} m < {req:.2f} m")
    n = len(vehicles)
    centre = now[:, :2].mean(axis=0)
    for k, (v, tr) in enumerate(zip(vehicles, trajs, strict=True)):
        p = tr.evaluate(t)
        ax.plot(p[:, 0], p[:, 1], "-", color=_colour(k), alpha=0.35, linewidth=1.5, zorder=4,
                label=f"trajectory {v.id}")
        ax.add_patch(Circle(now[k][:2], max(v.radius, 1e-3), facecolor="tab:red" if k in red
                            else _colour(k), edgecolor="k", alpha=0.85, zorder=6,
                            label=f"{v.id} (r = {v.radius:g} m)" + (", in conflict" if k in red
                                                                   else "")))
        ax.plot(*now[k][:2], "+", color="k", markersize=8, zorder=7)
        theta = np.pi / 2 + 2 * np.pi * k / n  # spreads labels of vehicles on top of each other
        away = _unit(_unit(now[k][:2] - centre) + 0.8 * np.array([np.cos(theta), np.sin(theta)]))
        ax.annotate(v.id, now[k][:2], xytext=tuple(28 * away), textcoords="offset points",
                    fontsize=9, zorder=8, ha="center", va="center",
                    arrowprops={"arrowstyle": "-", "color": "0.4", "linewidth": 0.6})
    lo, hi = np.asarray(mission.map.bounds.min_m[:2]), np.asarray(mission.map.bounds.max_m[:2])
    pad = max(0.15 * float(np.max(hi - lo)), 4 * max(v.radius for v in vehicles))
    lo_v, hi_v = np.maximum(now[:, :2].min(0) - pad, lo), np.minimum(now[:, :2].max(0) + pad, hi)
    ax.set(xlim=(lo_v[0], hi_v[0]), ylim=(lo_v[1], hi_v[1]))
    if notes:
        ax.text(0.01, 0.99, "separation violated:\n" + "\n".join(notes), transform=ax.transAxes,
                va="top", fontsize=9, color="tab:red", zorder=9,
                bbox={"facecolor": "white", "edgecolor": "tab:red", "alpha": 0.9})
    else:  # say what was achieved: the closest pair over the whole mission, exactly
        ax.text(0.01, 0.99, _separation_note(vehicles, margin, trajs), transform=ax.transAxes,
                va="top", fontsize=9, color="tab:green", zorder=9,
                bbox={"facecolor": "white", "edgecolor": "tab:green", "alpha": 0.9})
    ax.set_title(f"Snapshot at t = {t_s:.2f} s {'before' if before else 'after'} conflict "
                 f"resolution ({'conflict' if red else 'no conflict'})")
    _legend(ax, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    return fig


# ----------------------------------------------------------------------------- entry point


def write_report(mission: Mission, plan_doc: Any, out_dir: Path,
                 progress: Callable[[str], None] = lambda _msg: None) -> list[Path]:
    """Draw the report figures for `plan_doc` (a plan document dict) into `out_dir`.

    Returns the written PNG paths in figure order. Raises PlanningError (TrajectoryError) when a
    vehicle's trajectory in the plan document is malformed.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    vehicles = _vehicles(mission, plan_doc, progress)
    margin = mission.planner.safety_margin_m
    progress(f"drawing figures for {mission.name} ({len(vehicles)} vehicle(s)) into {out_dir}")
    jobs: list[tuple[str, Callable[[], Any]]] = [
        ("fig5_1_map_path_corridor", lambda: _fig_xy(mission, vehicles, "map")),
        ("fig5_2_velocity_acceleration", lambda: _fig_profiles(mission, plan_doc, vehicles)),
        ("fig5_3_trajectory_3d", lambda: _fig_3d(mission, vehicles, plan_doc)),
        ("fig5_4_orthogonal_views", lambda: _fig_orthogonal(mission, plan_doc, vehicles)),
    ]
    if len(vehicles) > 1:
        before = any(v.initial is not None for v in vehicles)
        t_crit = _critical_instant(vehicles, margin, before=before)
        for n, what in ((5, "environment"), (6, "initial_paths"), (7, "corridors"),
                        (8, "trajectories")):
            jobs.append((f"fig5_{n}_{what}",
                         lambda what=what: _fig_xy(mission, vehicles, what)))  # type: ignore[misc]
        if before:
            jobs += [
                ("fig5_9_separation_before", lambda: _fig_separation(vehicles, margin, True)),
                ("fig5_10_snapshot_before",
                 lambda: _fig_snapshot(mission, vehicles, margin, t_crit, True)),
            ]
        else:
            progress("  no initial_trajectory in the plan: Figures 5.9 and 5.10 skipped")
        jobs += [
            ("fig5_11_snapshot_after",
             lambda: _fig_snapshot(mission, vehicles, margin, t_crit, False)),
            ("fig5_12_separation_after", lambda: _fig_separation(vehicles, margin, False)),
        ]
    written: list[Path] = []
    for name, draw in jobs:
        path = out_dir / f"{name}.png"
        draw().savefig(path)
        written.append(path)
        progress(f"  wrote {path.name}")
    return written
