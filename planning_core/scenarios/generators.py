"""Deterministic generators of the built-in missions (seeded; same output on every machine)."""

from __future__ import annotations

from typing import Any

import numpy as np

SCHEMA = "corridor-gcs/mission/v1"


def _vehicle(vid: str, start: list[float], goal: list[float], radius_m: float = 0.3,
             v_max: float = 2.0, a_max: float = 2.0, **extra: object) -> dict[str, Any]:
    return {"id": vid, "start": start, "goal": goal, "radius_m": radius_m, "v_max": v_max,
            "a_max": a_max, **extra}


def forest(trees: int = 90, seed: int = 7) -> dict[str, Any]:
    """The seed's §5.1.1 forest: 50 × 50 × 5 m, vertical trees of radius 0.3-0.6 m.

    Start and goal in opposite corners; trees keep 2.5 m from both.
    """
    rng = np.random.default_rng(seed)
    start = np.array([2.0, 2.0, 1.5])
    goal = np.array([48.0, 48.0, 1.5])
    obstacles: list[dict[str, Any]] = []
    while len(obstacles) < trees:
        c = rng.uniform(1.0, 49.0, size=2)
        r = float(np.round(rng.uniform(0.3, 0.6), 3))
        if min(np.linalg.norm(c - start[:2]), np.linalg.norm(c - goal[:2])) < 2.5 + r:
            continue
        if any(np.hypot(*(c - np.array(o["center"]))) < r + o["radius"] + 1.2 for o in obstacles):
            continue
        obstacles.append({"type": "cylinder", "center": [float(np.round(c[0], 3)),
                                                         float(np.round(c[1], 3))],
                          "radius": r, "z_min": 0.0, "z_max": 5.0})
    return {
        "schema": SCHEMA,
        "name": "forest",
        "map": {"bounds": {"min": [0, 0, 0], "max": [50, 50, 5]}, "resolution_m": 0.2,
                "obstacles": obstacles},
        "vehicles": [_vehicle("uav_0", start.tolist(), goal.tolist())],
        "planner": {"method": "sto", "corridor_penalty": "l2"},
    }


def narrow_passage() -> dict[str, Any]:
    """The seed's §5.1.4: three vehicles whose paths meet in one passage between two blocks."""
    return {
        "schema": SCHEMA,
        "name": "narrow-passage-3",
        "origin": {"lat_deg": 48.1351, "lon_deg": 11.5820, "alt_m": 520.0},
        "map": {
            "bounds": {"min": [0, 0, 0], "max": [40, 20, 6]},
            "resolution_m": 0.2,
            "obstacles": [
                {"type": "box", "min": [18, 0, 0], "max": [22, 8.5, 6]},
                {"type": "box", "min": [18, 11.5, 0], "max": [22, 20, 6]},
            ],
        },
        "vehicles": [
            _vehicle("uav_0", [2, 4, 1.5], [38, 16, 1.5]),
            _vehicle("uav_1", [2, 10, 2.5], [38, 10, 2.5]),
            _vehicle("uav_2", [2, 16, 1.5], [38, 4, 1.5]),
        ],
        "planner": {"method": "sto", "corridor_penalty": "l2", "safety_margin_m": 0.2,
                    "max_rounds": 10},
    }


def wall_gap(vehicles: int = 8) -> dict[str, Any]:
    """N vehicles on grids either side of a wall with one gap (2 m wide, 2 m high).

    Even-numbered vehicles start on the near side (y = 3 m), odd ones on the far side
    (y = depth - 3 m); each flies through the gap to the other side's grid, shifted by half a
    column (1.5 m) so that no goal sits on another vehicle's start or on the straight way out
    of it.
    """
    if vehicles < 1:
        raise ValueError("wall_gap needs at least one vehicle")
    cols = int(np.ceil(np.sqrt(vehicles / 2)))
    rows_per_side = int(np.ceil(vehicles / (2 * cols)))
    spacing = 3.0
    depth = 30.0
    width = max(20.0, spacing * cols + 8.0)
    height = max(6.0, 1.5 * rows_per_side + 2.0)
    cx, cz = width / 2, 2.5
    wall_y0, wall_y1 = 14.5, 15.5
    obstacles = [
        {"type": "box", "min": [0, wall_y0, 0], "max": [cx - 1.0, wall_y1, height]},
        {"type": "box", "min": [cx + 1.0, wall_y0, 0], "max": [width, wall_y1, height]},
        {"type": "box", "min": [cx - 1.0, wall_y0, 0], "max": [cx + 1.0, wall_y1, cz - 1.0]},
        {"type": "box", "min": [cx - 1.0, wall_y0, cz + 1.0], "max": [cx + 1.0, wall_y1, height]},
    ]
    out = []
    x_first = cx - spacing * cols / 2
    for k in range(vehicles):
        side = k % 2
        slot = k // 2
        col, row = slot % cols, slot // cols
        x = x_first + col * spacing
        z = 1.0 + row * 1.5
        y_near, y_far = (3.0, depth - 3.0) if side == 0 else (depth - 3.0, 3.0)
        out.append(_vehicle(f"uav_{k}", [x, y_near, z], [x + spacing / 2, y_far, z]))
    return {
        "schema": SCHEMA,
        "name": f"wall-gap-{vehicles}",
        "map": {"bounds": {"min": [0, 0, 0], "max": [width, depth, height]}, "resolution_m": 0.2,
                "obstacles": obstacles},
        "vehicles": out,
        "planner": {"method": "sto", "corridor_penalty": "l2",
                    "ordering": "earliest_arrival", "max_rounds": 20},
    }


def swap(vehicles: int = 8) -> dict[str, Any]:
    """N vehicles on one line (along x, 2 m apart, 2.5 m high) exchanging places head-on:
    vehicle k flies to the start of vehicle N-1-k, so every goal lies on the others' straight
    paths and every path runs through the others' starts. No departure delay separates them
    (the first to arrive would hover on the others' way): they must leave the line. Radii
    alternate 0.3 and 0.35 m.
    """
    if vehicles < 1:
        raise ValueError("swap needs at least one vehicle")
    spacing = 2.0
    length = spacing * (vehicles - 1)
    x0, y, z = 4.0, 5.0, 2.5
    out = []
    for k in range(vehicles):
        start = [x0 + spacing * k, y, z]
        goal = [x0 + spacing * (vehicles - 1 - k), y, z]
        out.append(_vehicle(f"uav_{k}", start, goal, radius_m=0.3 if k % 2 == 0 else 0.35))
    return {
        "schema": SCHEMA,
        "name": f"swap-{vehicles}",
        "map": {"bounds": {"min": [0, 0, 0], "max": [length + 2 * x0, 2 * y, 5.0]},
                "resolution_m": 0.2, "obstacles": []},
        "vehicles": out,
        "planner": {"method": "sto", "corridor_penalty": "l2"},
    }


def crossing(vehicles: int = 8) -> dict[str, Any]:
    """N vehicles evenly spaced on a horizontal circle, each flying to its antipode (the
    classic swarm benchmark): every straight path runs through the centre at the same time.
    The circle's radius keeps neighbours 2.2 m apart along it (at least 6 m)."""
    if vehicles < 1:
        raise ValueError("crossing needs at least one vehicle")
    radius = max(6.0, 2.2 * vehicles / (2 * np.pi))
    side = 2 * radius + 6.0
    c, z = side / 2, 2.5
    out = []
    for k in range(vehicles):
        a = 2 * np.pi * k / vehicles
        start = [round(c + radius * np.cos(a), 4), round(c + radius * np.sin(a), 4), z]
        goal = [round(c - radius * np.cos(a), 4), round(c - radius * np.sin(a), 4), z]
        out.append(_vehicle(f"uav_{k}", start, goal))
    return {
        "schema": SCHEMA,
        "name": f"crossing-{vehicles}",
        "map": {"bounds": {"min": [0, 0, 0], "max": [round(side, 4), round(side, 4), 5.0]},
                "resolution_m": 0.2, "obstacles": []},
        "vehicles": out,
        "planner": {"method": "sto", "corridor_penalty": "l2"},
    }
