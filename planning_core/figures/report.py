"""`write_report`: every figure of a plan, in the seed's order, as PNG files."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

from planning_core.figures.fleet import (
    critical_instant,
    fig_separation,
    fig_snapshot,
)
from planning_core.figures.scene import (
    plotted_vehicles,
)
from planning_core.figures.single import (
    fig_3d,
    fig_orthogonal,
    fig_profiles,
    fig_xy,
)
from planning_core.mission import Mission


def write_report(mission: Mission, plan_doc: Any, out_dir: Path,
                 progress: Callable[[str], None] = lambda _msg: None) -> list[Path]:
    """Draw the report figures for `plan_doc` (a plan document dict) into `out_dir`.

    Returns the written PNG paths in figure order. Raises PlanningError (TrajectoryError) when a
    vehicle's trajectory in the plan document is malformed.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    vehicles = plotted_vehicles(mission, plan_doc, progress)
    margin = mission.planner.safety_margin_m
    progress(f"drawing figures for {mission.name} ({len(vehicles)} vehicle(s)) into {out_dir}")
    jobs: list[tuple[str, Callable[[], Any]]] = [
        ("fig5_1_map_path_corridor", lambda: fig_xy(mission, vehicles, "map")),
        ("fig5_2_velocity_acceleration", lambda: fig_profiles(mission, plan_doc, vehicles)),
        ("fig5_3_trajectory_3d", lambda: fig_3d(mission, vehicles, plan_doc)),
        ("fig5_4_orthogonal_views", lambda: fig_orthogonal(mission, plan_doc, vehicles)),
    ]
    if len(vehicles) > 1:
        before = any(v.initial is not None for v in vehicles)
        t_crit = critical_instant(vehicles, margin, before=before)
        for n, what in ((5, "environment"), (6, "initial_paths"), (7, "corridors"),
                        (8, "trajectories")):
            jobs.append((f"fig5_{n}_{what}",
                         lambda what=what: fig_xy(mission, vehicles, what)))  # type: ignore[misc]
        if before:
            jobs += [
                ("fig5_9_separation_before", lambda: fig_separation(vehicles, margin, True)),
                ("fig5_10_snapshot_before",
                 lambda: fig_snapshot(mission, vehicles, margin, t_crit, True)),
            ]
        else:
            progress("  no initial_trajectory in the plan: Figures 5.9 and 5.10 skipped")
        jobs += [
            ("fig5_11_snapshot_after",
             lambda: fig_snapshot(mission, vehicles, margin, t_crit, False)),
            ("fig5_12_separation_after", lambda: fig_separation(vehicles, margin, False)),
        ]
    written: list[Path] = []
    for name, draw in jobs:
        path = out_dir / f"{name}.png"
        draw().savefig(path)
        written.append(path)
        progress(f"  wrote {path.name}")
    return written
