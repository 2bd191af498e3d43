"""Bench maps of issue 14, one vehicle each (seeded generators; same output on every machine).

- `forest_sparse`: 80 trees, 50 × 50 × 5 m (a sparser forest than the built-in one, other seed);
- `forest_dense`, `forest_dense2`: 160 and 200 thinner trees in 30 × 30 × 5 m, 1.0 m apart;
- `window`: a wall across a 20 × 20 × 6 m room with one 1.2 × 1.2 m window, start and goal
  diagonally opposite, so the flight must turn through the window;
- `bug_trap`: the vehicle starts inside a U-shaped trap whose opening faces away from the goal.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from planning_core.scenarios.generators import SCHEMA, _vehicle

Doc = dict[str, Any]  # a mission document (JSON object)


def _trees(rng: np.random.Generator, count: int, size_m: float, r_lo: float, r_hi: float,
           gap_m: float, keep_out: list[np.ndarray], keep_out_m: float) -> list[Doc]:
    """`count` vertical trees in [1, size-1]², at least gap_m apart (surface to surface) and
    keep_out_m + radius from each keep-out point; raises ValueError if they do not fit."""
    obstacles: list[Doc] = []
    attempts = 0
    while len(obstacles) < count:
        attempts += 1
        if attempts > 200_000:
            raise ValueError(f"{count} trees do not fit in {size_m} m at {gap_m} m apart")
        c = rng.uniform(1.0, size_m - 1.0, size=2)
        r = float(np.round(rng.uniform(r_lo, r_hi), 3))
        if min(float(np.linalg.norm(c - k)) for k in keep_out) < keep_out_m + r:
            continue
        if any(np.hypot(*(c - np.array(o["center"]))) < r + o["radius"] + gap_m
               for o in obstacles):
            continue
        obstacles.append({"type": "cylinder", "center": [float(np.round(c[0], 3)),
                                                         float(np.round(c[1], 3))],
                          "radius": r, "z_min": 0.0, "z_max": 5.0})
    return obstacles


def _doc(name: str, bounds_max_m: list[float], obstacles: list[Doc], vehicle: Doc) -> Doc:
    """A one-vehicle STO mission on a map from the origin to bounds_max_m at 0.2 m voxels."""
    return {
        "schema": SCHEMA,
        "name": name,
        "map": {"bounds": {"min": [0, 0, 0], "max": bounds_max_m}, "resolution_m": 0.2,
                "obstacles": obstacles},
        "vehicles": [vehicle],
        "planner": {"method": "sto", "corridor_penalty": "l2"},
    }


def forest_map(name: str, size_m: float, trees: int, seed: int, r_lo: float, r_hi: float,
               gap_m: float) -> Doc:
    """`trees` trees of radius r_lo..r_hi m in size_m × size_m × 5 m, at least gap_m apart
    (seeded by `seed`); corner to corner at 1.5 m height."""
    start = np.array([2.0, 2.0, 1.5])
    goal = np.array([size_m - 2.0, size_m - 2.0, 1.5])
    rng = np.random.default_rng(seed)
    obstacles = _trees(rng, trees, size_m, r_lo, r_hi, gap_m, [start[:2], goal[:2]], 2.0)
    return _doc(name, [size_m, size_m, 5], obstacles,
                _vehicle("uav_0", start.tolist(), goal.tolist()))


def forest_sparse(trees: int = 80, seed: int = 11) -> Doc:
    """80 trees of radius 0.3-0.6 m in 50 × 50 × 5 m, at least 1.2 m apart; corner to corner."""
    return forest_map("forest-sparse", 50.0, trees, seed, 0.3, 0.6, 1.2)


def forest_dense(trees: int = 160, seed: int = 24) -> Doc:
    """160 trees of radius 0.15-0.3 m in 30 × 30 × 5 m, at least 1.0 m apart."""
    return forest_map("forest-dense", 30.0, trees, seed, 0.15, 0.3, 1.0)


def forest_dense2(trees: int = 200, seed: int = 22) -> Doc:
    """200 trees of radius 0.15-0.3 m in 30 × 30 × 5 m, at least 1.0 m apart."""
    return forest_map("forest-dense2", 30.0, trees, seed, 0.15, 0.3, 1.0)


def _walls(boxes: list[tuple[list[float], list[float]]]) -> list[Doc]:
    return [{"type": "box", "min": lo, "max": hi} for lo, hi in boxes]


def _fast_vehicle(start_m: list[float], goal_m: list[float]) -> Doc:
    return _vehicle("uav_0", start_m, goal_m, v_max=2.5, a_max=3.0)


def window() -> Doc:
    """A wall at y = 10-10.4 m across a 20 × 20 × 6 m room, one 1.2 × 1.2 m window centred at
    x = 14, z = 3; start (3, 3, 1.5), goal (4, 17, 4.5)."""
    y0, y1 = 10.0, 10.4
    wx0, wx1, wz0, wz1 = 13.4, 14.6, 2.4, 3.6
    walls = _walls([([0, y0, 0], [wx0, y1, 6]), ([wx1, y0, 0], [20, y1, 6]),
                    ([wx0, y0, 0], [wx1, y1, wz0]), ([wx0, y0, wz1], [wx1, y1, 6])])
    return _doc("window", [20, 20, 6], walls, _fast_vehicle([3.0, 3.0, 1.5], [4.0, 17.0, 4.5]))


def bug_trap() -> Doc:
    """A U-shaped trap (walls 0.4 m thick, 5 m high, 8 × 8 m inside) open towards −x in a
    30 × 20 × 5 m map; the vehicle starts inside it and its goal lies beyond the closed side."""
    x0, x1, y0, y1, t = 8.0, 16.4, 6.0, 14.4, 0.4
    walls = _walls([([x1 - t, y0, 0], [x1, y1, 5]),  # closed side, +x
                    ([x0, y0, 0], [x1, y0 + t, 5]),  # south arm
                    ([x0, y1 - t, 0], [x1, y1, 5])])  # north arm
    return _doc("bug-trap", [30, 20, 5], walls,
                _fast_vehicle([13.5, 10.2, 2.0], [26.0, 10.2, 2.0]))
