"""Which map resolution would help a refused search (no path, or a start/goal voxel not free).

The occupancy grid counts a voxel free only if its whole cube keeps radius_m from every solid,
so a gap wide enough for the vehicle can still be closed at a coarse resolution. When A* fails,
the search is repeated at half and a quarter of `map.resolution_m` (while the grid stays within
HINT_MAX_VOXELS) and the message says at which one it succeeds, or that it fails there too.

The finer search is a connected-component labelling of the free voxels with 6-connectivity
(scipy.ndimage, in C): A* moves diagonally only through a wholly free 2×2(×2) block, so a voxel
is A*-reachable exactly when it is face-connected — the same answer as A*, without exploring
millions of voxels one heap pop at a time.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from planning_core.mission import MapSpec
from planning_core.occupancy import VoxelGrid, build_occupancy, grid_shape

HINT_MAX_VOXELS = 20_000_000
"""Finer grids than this are not tried (memory and time of the failure path)."""

HINT_DIVISORS = (2, 4)


def _connected(grid: VoxelGrid, start_m: np.ndarray, goal_m: np.ndarray) -> bool:
    """True when the start and goal voxels are free and face-connected through free voxels."""
    from scipy import ndimage

    idx = grid.index_of(np.vstack((start_m, goal_m)))
    if not np.all(grid.contains_index(idx)):
        return False
    s, g = (tuple(int(v) for v in i) for i in idx)
    if grid.occupied[s] or grid.occupied[g]:
        return False
    labels, _ = ndimage.label(~grid.occupied)  # 6-connectivity (the default structure)
    return bool(labels[s] == labels[g])


def finer_resolution_hint(mission_map: MapSpec, radius_m: float, start_m: np.ndarray,
                          goal_m: np.ndarray) -> str:
    """A clause for the refusal message: the coarsest tried resolution (m) at which the start
    and goal voxels are free and A* finds a path, or which resolutions fail too."""
    tried: list[str] = []
    for div in HINT_DIVISORS:
        res = mission_map.resolution_m / div
        finer = replace(mission_map, resolution_m=res)
        if math.prod(grid_shape(finer)) > HINT_MAX_VOXELS:
            break
        if not _connected(build_occupancy(finer, radius_m), start_m, goal_m):
            tried.append(f"{res:g}")
            continue
        return (f"this is a limit of the resolution: with map.resolution_m {res:g} (now "
                f"{mission_map.resolution_m:g}) the start and goal voxels are free and a path "
                f"exists")
    if not tried:
        return (f"no finer map.resolution_m than {mission_map.resolution_m:g} was tried (grid "
                f"beyond {HINT_MAX_VOXELS} voxels)")
    return (f"none at map.resolution_m {' or '.join(tried)} either (radius_m {radius_m:g}): "
            f"a finer resolution alone does not help")
