"""Lanes through a narrow passage: opposite directions in different halves of its cross-section.

A passage is found from the routes, not from the map's shapes: along each vehicle's voxel walk
(its pruned free-flight path on its radius' occupancy grid), take the slice of free voxels
perpendicular to the walk's dominant axis at each voxel and the connected free region
(4-connected) holding the walk there. A region whose bounding rectangle is narrower than
NARROW_PAIRS · D on both lateral axes (D = 2 r + safety margin) is narrow; the slices that
share one rectangle form a passage. When vehicles of both directions (along the axis) cross
the same passage, the rectangle is split across its longer lateral axis at its middle c: the
direction whose starts and goals lie lower on that axis keeps the voxels lying wholly below
c − D/2, the other those wholly above c + D/2 (the rest of the passage is blocked in that
direction's grid). Every point a vehicle's centre may take inside the passage in one direction
is then ≥ D from every point of the other's, so two vehicles of opposite directions cannot
come too close there, whenever they pass: the deconfliction has only to order each lane's
followers and the approaches. A passage whose halves would hold no free voxel is left alone.

Each crossing vehicle whose free-flight plan leaves its half (sampled) is planned again (A*,
corridor, STO, the exact certificate) on its grid with the other direction's half blocked,
cropped to CROP_MARGIN_M around its route and passages; if that fails or is not certified, it
keeps its free-flight plan. Passages are found per vehicle radius (D from that radius). The
lanes only shape the plans: the separation of the fleet is still the schedule's and the exact
certificate's. Deterministic: a function of the plans and grids.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass

import numpy as np

from planning_core.astar import voxel_walk
from planning_core.errors import PlanningError
from planning_core.occupancy import VoxelGrid
from planning_core.vehicle_plan import VehiclePlan

NARROW_PAIRS = 3.0  # a region narrower than this many pair distances on both lateral axes


@dataclass(frozen=True)
class Passage:
    """A narrow passage along `axis` (0 x, 1 y, 2 z) for vehicles of radius radius_m: the voxel
    slices `slices` along the axis, each holding the free rectangle lo..hi (voxel indices,
    inclusive, on the two other axes in ascending order); split across `split` (0 or 1: which
    lateral axis) at c_m; `low_direction` (+1 or −1 along the axis) keeps the low side;
    `vehicles` (indices) with their `directions`; pair distance distance_m."""

    axis: int
    radius_m: float
    slices: tuple[int, ...]
    lo: tuple[int, int]
    hi: tuple[int, int]
    split: int
    c_m: float
    low_direction: int
    vehicles: tuple[int, ...]
    directions: tuple[int, ...]
    distance_m: float


def _lateral(axis: int) -> tuple[int, int]:
    a, b = (k for k in range(3) if k != axis)
    return a, b


def _slice_regions(free: np.ndarray, axis: int, index: int
                   ) -> tuple[np.ndarray, list[tuple[int, int, int, int]]]:
    """Labels (2-D) of the free slice at `index` along `axis` and each label's bounding
    rectangle (lo_a, lo_b, hi_a, hi_b), label k at position k − 1."""
    from scipy import ndimage

    plane = np.take(free, index, axis=axis)
    labels, n = ndimage.label(plane)
    boxes = ndimage.find_objects(labels, max_label=n)
    rects = [(s[0].start, s[1].start, s[0].stop - 1, s[1].stop - 1) for s in boxes]
    return labels, rects


def find_passages(plans: Sequence[VehiclePlan], grids: dict[float, VoxelGrid],
                  margin_m: float) -> list[Passage]:
    """The narrow passages that vehicles of both directions cross (module docstring)."""
    found: dict[tuple[float, int, tuple[int, int], tuple[int, int]],
                tuple[set[int], dict[int, int]]] = {}
    cache: dict[tuple[float, int, int], tuple[np.ndarray, list[tuple[int, int, int, int]]]] = {}
    for k, plan in enumerate(plans):
        r = plan.vehicle.radius_m
        grid = grids.get(r)
        if grid is None or len(plan.pruned_path_m) < 2:
            continue
        dist = 2.0 * r + margin_m
        free = ~grid.occupied
        try:
            walk = voxel_walk(grid, np.asarray(plan.pruned_path_m, float))
        except PlanningError:
            continue
        if len(walk) < 2:
            continue
        step = np.diff(walk, axis=0)
        step = np.vstack([step, step[-1:]])
        for v, d in zip(walk, step, strict=True):
            axis = int(np.argmax(np.abs(d)))
            if d[axis] == 0:
                continue
            key = (r, axis, int(v[axis]))
            if key not in cache:
                cache[key] = _slice_regions(free, axis, int(v[axis]))
            labels, rects = cache[key]
            a, b = _lateral(axis)
            lab = int(labels[v[a], v[b]])
            if lab == 0:
                continue
            la, lb, ha, hb = rects[lab - 1]
            wide = NARROW_PAIRS * dist
            if ((ha - la + 1) * grid.resolution_m >= wide
                    or (hb - lb + 1) * grid.resolution_m >= wide):
                continue
            pkey = (r, axis, (la, lb), (ha, hb))
            slices, dirs = found.setdefault(pkey, (set(), {}))
            slices.add(int(v[axis]))
            dirs.setdefault(k, int(np.sign(d[axis])))
    out = []
    for (r, axis, lo, hi), (slices, dirs) in sorted(found.items(), key=lambda kv: kv[0]):
        if len(set(dirs.values())) < 2:
            continue
        grid = grids[r]
        res, origin = grid.resolution_m, grid.origin_m
        lat = _lateral(axis)
        ext = [hi[i] - lo[i] + 1 for i in range(2)]
        split = 0 if ext[0] > ext[1] else 1
        ax = lat[split]
        c = origin[ax] + 0.5 * (lo[split] + hi[split] + 1) * res
        vehicles = tuple(sorted(dirs))
        directions = tuple(dirs[k] for k in vehicles)
        mean = {s: np.mean([0.5 * (plans[k].vehicle.start_m[ax] + plans[k].vehicle.goal_m[ax])
                            for k in vehicles if dirs[k] == s]) for s in (1, -1)}
        low = 1 if mean[1] <= mean[-1] else -1
        dist = 2.0 * r + margin_m
        p = Passage(axis, r, tuple(sorted(slices)), lo, hi, split, float(c), low, vehicles,
                    directions, dist)
        if all(_side_mask(p, grid, s)[1].any() for s in (1, -1)):
            out.append(p)
    return out


def _side_mask(p: Passage, grid: VoxelGrid, direction: int
               ) -> tuple[np.ndarray, np.ndarray]:
    """(blocked, kept) masks over the passage rectangle (ext_a, ext_b) for one direction."""
    ax = _lateral(p.axis)[p.split]
    res, o = grid.resolution_m, grid.origin_m[ax]
    n = p.hi[p.split] - p.lo[p.split] + 1
    u = p.lo[p.split] + np.arange(n)
    half = 0.5 * p.distance_m
    eps = 1e-9
    if direction == p.low_direction:
        keep_1d = o + (u + 1) * res <= p.c_m - half + eps
    else:
        keep_1d = o + u * res >= p.c_m + half - eps
    other = p.hi[1 - p.split] - p.lo[1 - p.split] + 1
    keep = np.repeat(keep_1d[:, None], other, axis=1) if p.split == 0 else \
        np.repeat(keep_1d[None, :], other, axis=0)
    free_rect = _rect_free(p, grid)
    return free_rect & ~keep, free_rect & keep


def _rect_free(p: Passage, grid: VoxelGrid) -> np.ndarray:
    """Free voxels of the rectangle in every slice of the passage (ext_a, ext_b)."""
    a, b = _lateral(p.axis)
    sl: list[slice | np.ndarray] = [slice(None)] * 3
    sl[p.axis] = np.asarray(p.slices)
    sl[a] = slice(p.lo[0], p.hi[0] + 1)
    sl[b] = slice(p.lo[1], p.hi[1] + 1)
    block = ~grid.occupied[tuple(sl)]
    return np.asarray(np.all(block, axis=p.axis)) if block.ndim == 3 else block


def lane_grid(grid: VoxelGrid, passages: Sequence[Passage], direction_of: dict[int, int]
              ) -> VoxelGrid:
    """`grid` with, in each passage, the voxels outside the lane of the direction given by
    direction_of[passage index] blocked."""
    occ = grid.occupied.copy()
    for q, p in enumerate(passages):
        if q not in direction_of:
            continue
        blocked, _ = _side_mask(p, grid, direction_of[q])
        a, b = _lateral(p.axis)
        for s in p.slices:
            sl: list[slice | int] = [slice(None)] * 3
            sl[p.axis] = s
            sl[a] = slice(p.lo[0], p.hi[0] + 1)
            sl[b] = slice(p.lo[1], p.hi[1] + 1)
            occ[tuple(sl)] |= blocked
    return VoxelGrid(grid.origin_m, grid.resolution_m, occ)


def plan_in_lanes(plans: Sequence[VehiclePlan], grids: dict[float, VoxelGrid],
                  margin_m: float, replan: Callable[[VehiclePlan, VoxelGrid], VehiclePlan]
                  ) -> tuple[list[VehiclePlan], list[Passage]]:
    """Each vehicle crossing a passage with vehicles of the other direction, planned again by
    `replan(plan, lane grid)` in its direction's lane (kept when that raises a PlanningError
    or is not certified); the passages found."""
    passages = find_passages(plans, grids, margin_m)
    out = list(plans)
    lanes: dict[int, dict[int, int]] = {}
    for q, p in enumerate(passages):
        for k, s in zip(p.vehicles, p.directions, strict=True):
            lanes.setdefault(k, {})[q] = s
    built: dict[tuple[float, tuple[tuple[int, int], ...]], VoxelGrid] = {}
    for k in sorted(lanes):
        r = plans[k].vehicle.radius_m
        key = (r, tuple(sorted(lanes[k].items())))
        if key not in built:
            built[key] = lane_grid(grids[r], passages, lanes[k])
        if _keeps_lanes(plans[k], [passages[q] for q in lanes[k]], lanes[k].values(),
                        grids[r]):
            continue  # its free-flight plan already flies in its lanes
        try:
            laned = replan(plans[k], _crop(built[key], plans[k], passages, lanes[k]))
        except PlanningError:
            continue
        if laned.certificate.feasible:
            out[k] = laned
    return out, passages


LANE_CHECK_DT_S = 0.01  # sampling of a free-flight plan inside a passage (a voxel is 0.2 m)


def _keeps_lanes(plan: VehiclePlan, passages: Sequence[Passage], directions: Iterable[int],
                 grid: VoxelGrid) -> bool:
    """Whether the plan's trajectory, sampled, stays in its direction's lane in each passage
    (then it needs no new plan; its exact corridor certificate is unchanged)."""
    tr = plan.trajectory
    t = np.arange(tr.t0_s, tr.end_time_s + LANE_CHECK_DT_S, LANE_CHECK_DT_S)
    idx = grid.index_of(tr.evaluate(t))
    for p, s in zip(passages, directions, strict=True):
        a, b = _lateral(p.axis)
        inside = (np.isin(idx[:, p.axis], p.slices) & (idx[:, a] >= p.lo[0])
                  & (idx[:, a] <= p.hi[0]) & (idx[:, b] >= p.lo[1]) & (idx[:, b] <= p.hi[1]))
        _, kept = _side_mask(p, grid, s)
        pts = idx[inside]
        if not kept[pts[:, a] - p.lo[0], pts[:, b] - p.lo[1]].all():
            return False
    return True


CROP_MARGIN_M = 2.0  # room kept around the route and its passages in a lane re-plan's grid


def _crop(grid: VoxelGrid, plan: VehiclePlan, passages: Sequence[Passage],
          crossed: Iterable[int]) -> VoxelGrid:
    """The part of `grid` within CROP_MARGIN_M of the bounding box of the plan's free-flight
    route and of the passages it crosses (a smaller search for A*; the voxels kept are the
    same voxels, so whatever is free in the crop is free in `grid`)."""
    res = grid.resolution_m
    pts = [np.asarray(plan.pruned_path_m, float)]
    for q in crossed:
        p = passages[q]
        a, b = _lateral(p.axis)
        for s, (ia, ib) in ((min(p.slices), p.lo), (max(p.slices) + 1, (p.hi[0] + 1,
                                                                        p.hi[1] + 1))):
            corner = np.zeros(3)
            corner[p.axis], corner[a], corner[b] = s, ia, ib
            pts.append((grid.origin_m + corner * res)[None, :])
    allpts = np.vstack(pts)
    lo = np.maximum(np.floor((allpts.min(axis=0) - CROP_MARGIN_M - grid.origin_m) / res), 0)
    hi = np.minimum(np.ceil((allpts.max(axis=0) + CROP_MARGIN_M - grid.origin_m) / res),
                    np.array(grid.occupied.shape))
    lo_i, hi_i = lo.astype(int), hi.astype(int)
    occ = grid.occupied[lo_i[0]:hi_i[0], lo_i[1]:hi_i[1], lo_i[2]:hi_i[2]]
    return VoxelGrid(grid.origin_m + lo_i * res, res, np.ascontiguousarray(occ))
