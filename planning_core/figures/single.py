"""Figures 5.1-5.8 (top views), 5.2 (speed and acceleration profiles), 5.3 (isometric 3-D)
and 5.4 (XY/XZ/YZ views)."""

from __future__ import annotations

from collections.abc import Sequence
from itertools import product
from typing import Any

import numpy as np

from planning_core.errors import PlanningError
from planning_core.figures.scene import (
    AXES,
    MAX_CLOUD_POINTS,
    PLANES,
    SAMPLES,
    PlottedVehicle,
    draw_corridors,
    draw_endpoints,
    draw_legend,
    draw_map,
    method_name,
    new_figure,
    polytope_edges,
    same_trajectory,
    sample_times,
    vehicle_colour,
)
from planning_core.mission import BoxObstacle, CylinderObstacle, Mission, SphereObstacle
from planning_core.trajectory import PiecewisePolynomial

XY_TITLES = {
    "map": "map, A* path, pruned path and safe flight corridors (top view)",
    "environment": "workspace, obstacles, start and goal of every vehicle",
    "initial_paths": "initial A* paths per vehicle",
    "corridors": "safe flight corridors per vehicle",
    "trajectories": "independently optimised trajectories with corridors and paths",
}
XY_LAYERS = {"map": "cap", "environment": "", "initial_paths": "a", "corridors": "c",
              "trajectories": "cpt"}  # c corridors, a A* path, p pruned path, t trajectory


def fig_xy(mission: Mission, vehicles: list[PlottedVehicle], what: str) -> Any:
    """Figures 5.1 and 5.5-5.8: top view of the map with the layers that `what` names."""
    fig = new_figure(10, 6.5)
    ax = fig.add_subplot()
    draw_map(ax, mission)
    layers, multi = XY_LAYERS[what], len(vehicles) > 1
    t = sample_times([v.traj for v in vehicles])
    for k, v in enumerate(vehicles):
        c = vehicle_colour(k)
        c_cor, c_astar, c_path = (c, c, c) if multi else ("tab:blue", "tab:orange", "tab:red")
        tag = f" {v.id}" if multi else ""
        if "c" in layers:
            draw_corridors(ax, v, c_cor, (0, 1), f"corridor{tag}")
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
        draw_endpoints(ax, v, c if multi else "tab:green", labelled=k == 0,
                        annotate=what == "environment")
    ax.set_title(f"{mission.name}: {XY_TITLES[what]}")
    draw_legend(ax, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    return fig


# ----------------------------------------------------------------------------- profiles, 3-D


def comparison_trajectories(plan_doc: dict[str, Any], vehicles: Sequence[PlottedVehicle] = ()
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
        if not any(same_trajectory(tr, v.traj) for v in vehicles):
            out.append((name, tr))
    return out


def plan_label(mission: Mission, plan_doc: dict[str, Any], v: PlottedVehicle, compare: bool) -> str:
    """A vehicle's trajectory in a legend: with the method that made it in a comparison."""
    if not compare:
        return v.id
    same = [method_name(str(e.get("method"))) for e in plan_doc.get("comparison") or []
            if isinstance(e, dict) and isinstance(e.get("trajectory"), dict)
            and same_json(e["trajectory"], v.traj)]
    what = same[0] if same else method_name(mission.planner.method)
    return f"{what}: the plan ({v.id})"


def same_json(raw: dict[str, Any], traj: PiecewisePolynomial) -> bool:
    try:
        return same_trajectory(PiecewisePolynomial.from_json(raw), traj)
    except (PlanningError, KeyError, TypeError, ValueError):
        return False


STYLES = ("-.", "--", ":", (0, (5, 1, 1, 1)), (0, (3, 1, 1, 1, 1, 1)))


def fig_profiles(mission: Mission, plan_doc: dict[str, Any], vehicles: list[PlottedVehicle]) -> Any:
    """Figure 5.2: ‖v‖ and ‖a‖ against time with v_max, a_max; comparison trajectories overlaid
    (each method once, by its name; the limits alone in red)."""
    extra = comparison_trajectories(plan_doc, vehicles)
    compare = bool(plan_doc.get("comparison"))
    series: list[tuple[str, PiecewisePolynomial, Any, Any]] = [
        (plan_label(mission, plan_doc, v, compare), v.traj, vehicle_colour(k), "-")
        for k, v in enumerate(vehicles)]
    series += [(name, tr, vehicle_colour(len(vehicles) + k), STYLES[k % len(STYLES)])
               for k, (name, tr) in enumerate(extra)]
    t = sample_times([tr for _, tr, _, _ in series])
    fig = new_figure(10, 6.5)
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
        draw_legend(ax, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    axes[0].set(ylabel="speed ‖v‖ [m/s]", title="Velocity and acceleration magnitude profiles"
                + (" of every method (the plan solid)" if extra else ""))
    axes[1].set(ylabel="acceleration ‖a‖ [m/s²]", xlabel="mission time t [s]", xlim=(t[0], t[-1]))
    return fig


def fig_3d(mission: Mission, vehicles: list[PlottedVehicle],
           plan_doc: dict[str, Any] | None = None) -> Any:
    """Figure 5.3: isometric 3-D view, trajectories coloured by speed; in compare mode the other
    methods' trajectories overlaid."""
    from matplotlib.colors import Normalize
    from mpl_toolkits.mplot3d.art3d import Line3DCollection

    fig = new_figure(10, 7.5)
    ax = fig.add_subplot(projection="3d")
    extra = comparison_trajectories(plan_doc or {}, vehicles)
    obstacle_edges = []
    for ob in mission.map.obstacles:
        if isinstance(ob, BoxObstacle):
            obstacle_edges += polytope_edges(np.array(list(product(*zip(ob.min_m, ob.max_m,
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
    t = sample_times([v.traj for v in vehicles])
    samples = [(v.traj.evaluate(t), np.linalg.norm(v.traj.evaluate(t, 1), axis=1))
               for v in vehicles]
    norm = Normalize(0.0, max(max(s.max() for _, s in samples), 1e-6))
    for k, (v, (p, speed)) in enumerate(zip(vehicles, samples, strict=True)):
        colour = vehicle_colour(k) if multi else "tab:blue"
        edges = [e for verts in v.corridor for e in polytope_edges(verts)]
        if edges:
            ax.add_collection3d(Line3DCollection(edges, colors=[colour], linewidths=0.6, alpha=0.45,
                                                 label=f"corridor ({v.id})" if multi else
                                                 "corridor"))
        segs = np.stack((p[:-1], p[1:]), axis=1)
        line = Line3DCollection(segs, cmap="viridis", norm=norm, linewidths=2.5,
                                label=plan_label(mission, plan_doc or {}, v, bool(extra))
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
        ax.plot(q[:, 0], q[:, 1], q[:, 2], linestyle=STYLES[k % len(STYLES)],
                color=vehicle_colour(len(vehicles) + k), linewidth=1.3, label=name)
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
    draw_legend(ax, loc="upper left")
    return fig


def fig_orthogonal(mission: Mission, plan_doc: dict[str, Any],
                   vehicles: list[PlottedVehicle]) -> Any:
    """Figure 5.4: XY, XZ and YZ projections of trajectories, corridors and obstacles.

    The XZ and YZ strips get at least a third of the XY view's height (z stretched, said in
    their titles) so that they can be read on a flat map; in them only the obstacles near a
    trajectory are solid."""
    lo, hi = np.asarray(mission.map.bounds.min_m), np.asarray(mission.map.bounds.max_m)
    ext = hi - lo
    strip = max(float(ext[2]), float(ext[1]) / 3.0)
    height = 2.2 + 7.5 * (float(ext[1]) + 2 * strip) / max(float(ext[0]), 1e-9)
    fig = new_figure(10, min(max(height, 7.0), 16.0))
    axes = fig.subplots(3, 1, height_ratios=[float(ext[1]), strip, strip])
    extra = comparison_trajectories(plan_doc, vehicles)
    compare = bool(plan_doc.get("comparison"))
    t = sample_times([v.traj for v in vehicles])
    near = np.concatenate([v.traj.evaluate(t)[:, :2] for v in vehicles]
                          + [tr.evaluate(t)[:, :2] for _, tr in extra])
    for ax, plane in zip(axes, PLANES, strict=True):
        side = plane != (0, 1)
        draw_map(ax, mission, plane, near_xy=near if side else None,
                  aspect="auto" if side and strip > ext[2] * 1.05 else "equal")
        i, j = plane
        for k, v in enumerate(vehicles):
            c = vehicle_colour(k)
            draw_corridors(ax, v, c, plane, "corridor" if k == 0 else None)
            p = v.traj.evaluate(t)
            ax.plot(p[:, i], p[:, j], color=c, linewidth=2, zorder=5,
                    label=plan_label(mission, plan_doc, v, compare) if compare
                    else f"trajectory {v.id}")
            draw_endpoints(ax, v, c, plane, labelled=k == 0)
        for k, (name, tr) in enumerate(extra):
            p = tr.evaluate(t)
            ax.plot(p[:, i], p[:, j], linestyle=STYLES[k % len(STYLES)],
                    color=vehicle_colour(len(vehicles) + k), linewidth=1.5, zorder=5, label=name)
        title = f"{AXES[i].upper()}{AXES[j].upper()} projection"
        if side and strip > ext[2] * 1.05:
            k_z = strip / float(ext[2]) * float(ext[i]) / float(ext[0])
            title += (f" (z exaggerated ≈×{k_z:.1f}; obstacles within 1.5 m of a trajectory "
                      "solid, others faint)")
        ax.set_title(title, fontsize=10)
    draw_legend(axes[0], loc="upper left", bbox_to_anchor=(1.01, 1.0))
    fig.suptitle("Orthogonal views of the trajectory and the safe flight corridors")
    return fig


# ----------------------------------------------------------------------------- multi-vehicle
