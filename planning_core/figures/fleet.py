"""The fleet's figures: 5.9 and 5.12 (pairwise separation over time), 5.10 and 5.11 (the
fleet at the instant of minimum separation, before and after deconfliction)."""

from __future__ import annotations

from typing import Any

import numpy as np

from planning_core.figures.scene import (
    PlottedVehicle,
    draw_legend,
    draw_map,
    new_figure,
    sample_times,
    unit,
    vehicle_colour,
)
from planning_core.mission import Mission
from planning_core.trajectory import PiecewisePolynomial


def close_pairs(vehicles: list[PlottedVehicle], margin: float) -> list[tuple[int, int, float]]:
    """Every pair (i, j, r_i + r_j + margin)."""
    return [(i, j, vehicles[i].radius + vehicles[j].radius + margin)
            for i in range(len(vehicles)) for j in range(i + 1, len(vehicles))]


def trajectories_of(vehicles: list[PlottedVehicle], before: bool) -> list[PiecewisePolynomial]:
    return [(v.initial or v.traj) if before else v.traj for v in vehicles]


def critical_instant(vehicles: list[PlottedVehicle], margin: float, before: bool) -> float:
    """Exact mission time of the worst pair separation relative to its threshold."""
    from planning_core.certify import min_separation

    trajs = trajectories_of(vehicles, before)
    worst = min(((*min_separation(trajs[i], trajs[j]), req)
                 for i, j, req in close_pairs(vehicles, margin)), key=lambda x: x[0] - x[2])
    return float(worst[1])


def fig_separation(vehicles: list[PlottedVehicle], margin: float, before: bool) -> Any:
    """Figures 5.9 / 5.12: pairwise distance against time with each pair's threshold."""
    fig = new_figure(10, 5.5)
    ax = fig.add_subplot()
    t = sample_times([v.traj for v in vehicles] + [v.initial for v in vehicles if v.initial])
    pos = [tr.evaluate(t) for tr in trajectories_of(vehicles, before)]
    pairs = close_pairs(vehicles, margin)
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
        ax.plot(t, d, color=vehicle_colour(k), linewidth=width, linestyle=styles[k % len(styles)],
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
        ax.axhline(req, color=vehicle_colour(ks[0]) if len(ks) == 1 else "k", linestyle="--",
                   linewidth=1.3, label=f"threshold {req:.2f} m ({who})")
    ax.set(ylim=(0, top * 1.08), xlim=(t[0], t[-1]), xlabel="mission time t [s]",
           ylabel="separation ‖p_i − p_j‖ [m]", title="Pairwise separation "
           f"{'before' if before else 'after'} conflict resolution (dashed: r_i + r_j + margin)")
    ax.grid(True, alpha=0.3)
    draw_legend(ax, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    return fig


def separation_note(vehicles: list[PlottedVehicle], margin: float,
                     trajs: list[PiecewisePolynomial]) -> str:
    """The exact closest approach of the fleet over the whole mission, for a figure's box."""
    from planning_core.certify import min_separation

    worst = None
    for i, j, req in close_pairs(vehicles, margin):
        d, t_min = min_separation(trajs[i], trajs[j])[:2]
        if worst is None or d - req < worst[0] - worst[1]:
            worst = (float(d), req, float(t_min), i, j)
    assert worst is not None
    d, req, t_min, i, j = worst
    verdict = "kept" if d >= req - 1e-9 else "VIOLATED"
    return (f"separation {verdict} over the whole mission (exact):\n"
            f"closest {vehicles[i].id} – {vehicles[j].id}: {d:.2f} m at t = {t_min:.2f} s\n"
            f"required r_i + r_j + margin = {req:.2f} m (margin {d - req:+.2f} m)")


def fig_snapshot(mission: Mission, vehicles: list[PlottedVehicle], margin: float, t_s: float,
                  before: bool) -> Any:
    """Figures 5.10 / 5.11: XY positions at `t_s` as circles of radius; violating pairs red.

    The view is zoomed on the vehicles (at least ±15 % of the map around them).
    """
    from matplotlib.patches import Circle

    fig = new_figure(10, 6.5)
    ax = fig.add_subplot()
    draw_map(ax, mission)
    trajs = trajectories_of(vehicles, before)
    t = sample_times(trajs)
    now = np.array([tr.evaluate(t_s)[0] for tr in trajs])
    red: set[int] = set()
    notes = []
    for i, j, req in close_pairs(vehicles, margin):
        d = float(np.linalg.norm(now[i] - now[j]))
        if d < req:
            red |= {i, j}
            ax.plot(now[[i, j], 0], now[[i, j], 1], "-", color="tab:red", linewidth=1.2, zorder=7)
            notes.append(f"{vehicles[i].id} – {vehicles[j].id}: {d:.2f} m < {req:.2f} m")
    n = len(vehicles)
    centre = now[:, :2].mean(axis=0)
    for k, (v, tr) in enumerate(zip(vehicles, trajs, strict=True)):
        p = tr.evaluate(t)
        ax.plot(p[:, 0], p[:, 1], "-", color=vehicle_colour(k), alpha=0.35, linewidth=1.5, zorder=4,
                label=f"trajectory {v.id}")
        ax.add_patch(Circle(now[k][:2], max(v.radius, 1e-3), facecolor="tab:red" if k in red
                            else vehicle_colour(k), edgecolor="k", alpha=0.85, zorder=6,
                            label=f"{v.id} (r = {v.radius:g} m)" + (", in conflict" if k in red
                                                                   else "")))
        ax.plot(*now[k][:2], "+", color="k", markersize=8, zorder=7)
        theta = np.pi / 2 + 2 * np.pi * k / n  # spreads labels of vehicles on top of each other
        away = unit(unit(now[k][:2] - centre) + 0.8 * np.array([np.cos(theta), np.sin(theta)]))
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
        ax.text(0.01, 0.99, separation_note(vehicles, margin, trajs), transform=ax.transAxes,
                va="top", fontsize=9, color="tab:green", zorder=9,
                bbox={"facecolor": "white", "edgecolor": "tab:green", "alpha": 0.9})
    ax.set_title(f"Snapshot at t = {t_s:.2f} s {'before' if before else 'after'} conflict "
                 f"resolution ({'conflict' if red else 'no conflict'})")
    draw_legend(ax, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    return fig
