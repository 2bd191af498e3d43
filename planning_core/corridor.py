"""Safe flight corridor: overlapping axis-aligned boxes grown on the free voxels along a path.

Method — box growing on the inflated grid (as in the cube-inflation corridors of Gao et al. and
Liu et al.), chosen over ellipsoid decomposition (DecompUtil) or FIRI because it is *exactly*
verifiable and cannot degenerate:
- a box is a union of whole voxels, and it is free exactly when a summed-volume table says it
  covers zero occupied voxels (an O(1) query), so "every polytope is free of occupied voxels"
  holds by construction, not up to sampling;
- because the grid is inflated by the vehicle radius over whole cubes (see occupancy.py), every
  point of a free box keeps radius_m from every obstacle and from the map bounds;
- a box always has a non-empty interior and six finite faces, so there is no vertex enumeration
  to produce NaN or far-away vertices at the map's bounding planes.

Along the supercover voxel walk of the pruned path, box k is seeded with the first walk voxel
that box k−1 does not contain together with its predecessor (their bounding box is free, since
the walk never cuts corners), then grown one voxel layer at a time in all six directions until
blocked or at `max_box_size_m`. The predecessor voxel lies in both boxes, so consecutive boxes
overlap in at least one whole voxel: a non-empty interior. A box swallowed by its successor is
dropped, and so is any box whose neighbours overlap each other in a whole voxel and
together hold its part of the walk.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from planning_core._jit import kernel, njit
from planning_core.errors import CorridorError
from planning_core.occupancy import VoxelGrid
from planning_core.polytope import Polytope


@dataclass(frozen=True, eq=False)
class Corridor:
    """P boxes: voxel index ranges lo_idx..hi_idx (P, 3) inclusive, and metric bounds (P, 3)."""

    lo_idx: np.ndarray
    hi_idx: np.ndarray
    lo_m: np.ndarray
    hi_m: np.ndarray

    @property
    def num_polytopes(self) -> int:
        return int(self.lo_idx.shape[0])

    @property
    def polytopes(self) -> tuple[Polytope, ...]:
        return tuple(Polytope.from_box(lo, hi) for lo, hi in zip(self.lo_m, self.hi_m,
                                                                 strict=True))

    def overlap_m(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        """Metric box (lo (3,), hi (3,)) shared by boxes k and k+1."""
        return (np.maximum(self.lo_m[k], self.lo_m[k + 1]),
                np.minimum(self.hi_m[k], self.hi_m[k + 1]))

    def halfspaces(self) -> tuple[np.ndarray, np.ndarray]:
        """Stacked unit-row half-spaces A (P, 6, 3) and b (P, 6) of every box."""
        eye = np.eye(3)
        A = np.broadcast_to(np.vstack((eye, -eye)), (self.num_polytopes, 6, 3)).copy()
        b = np.hstack((self.hi_m, -self.lo_m))
        return A, b

    def halfspace_list(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """The same boxes one by one: P × (A (6, 3), b (6,)), the form the solvers and the
        certificate take."""
        A, b = self.halfspaces()
        return [(A[p], b[p]) for p in range(self.num_polytopes)]


def summed_volume(occupied: np.ndarray) -> np.ndarray:
    """Summed-volume table S (nx+1, ny+1, nz+1) of occupied counts:
    S[i, j, k] = occupied voxels with indices < (i, j, k)."""
    S = np.zeros(tuple(n + 1 for n in occupied.shape), dtype=np.int32)
    _prefix_sum_3d(np.ascontiguousarray(occupied, dtype=np.bool_), S)
    return S


@njit(cache=True)
def _prefix_sum_3d(occ: np.ndarray, S: np.ndarray) -> None:
    """One pass of inclusion-exclusion over the grid (numba; numpy's three cumsums over the
    forest's 1.6 M voxels took 21 ms, this takes a few)."""
    nx, ny, nz = occ.shape
    for i in range(nx):
        for j in range(ny):
            row = 0
            for k in range(nz):
                row += 1 if occ[i, j, k] else 0
                S[i + 1, j + 1, k + 1] = row + S[i, j + 1, k + 1] + S[i + 1, j, k + 1] \
                    - S[i, j, k + 1]


@njit(cache=True)
def _box_count(S: np.ndarray, lo0: int, lo1: int, lo2: int, hi0: int, hi1: int, hi2: int
               ) -> int:
    """Occupied voxels in the inclusive index box."""
    a0, a1, a2 = lo0, lo1, lo2
    b0, b1, b2 = hi0 + 1, hi1 + 1, hi2 + 1
    count: int = (S[b0, b1, b2] - S[a0, b1, b2] - S[b0, a1, b2] - S[b0, b1, a2]
                  + S[a0, a1, b2] + S[a0, b1, a2] + S[b0, a1, a2] - S[a0, a1, a2])
    return count


@njit(cache=True)
def grow_box(S: np.ndarray, lo: np.ndarray, hi: np.ndarray, limit_lo: np.ndarray,
             limit_hi: np.ndarray) -> None:
    """Grow the free index box [lo, hi] (in place) layer by layer within [limit_lo, limit_hi]:
    each pass tries −x, +x, −y, +y, −z, +z in turn, a one-voxel layer at a time."""
    grown = True
    while grown:
        grown = False
        for d in range(6):
            ax = d // 2
            l0, l1, l2 = lo[0], lo[1], lo[2]
            h0, h1, h2 = hi[0], hi[1], hi[2]
            if d % 2 == 0:
                if lo[ax] <= limit_lo[ax]:
                    continue
                layer = lo[ax] - 1
            else:
                if hi[ax] >= limit_hi[ax]:
                    continue
                layer = hi[ax] + 1
            if ax == 0:
                l0 = layer
                h0 = layer
            elif ax == 1:
                l1 = layer
                h1 = layer
            else:
                l2 = layer
                h2 = layer
            if _box_count(S, l0, l1, l2, h0, h1, h2) == 0:
                if d % 2 == 0:
                    lo[ax] -= 1
                else:
                    hi[ax] += 1
                grown = True


def build_corridor(grid: VoxelGrid, walk_idx: np.ndarray, max_box_size_m: float = 8.0,
                   summed: np.ndarray | None = None) -> Corridor:
    """Boxes along a voxel walk (M, 3) int of free voxels whose consecutive bounding boxes are free.

    Raises CorridorError if a walk voxel is occupied.
    """
    walk = np.asarray(walk_idx, dtype=np.int64)
    if len(walk) == 0:
        raise CorridorError("empty path")
    occ = grid.occupied
    if np.any(occ[walk[:, 0], walk[:, 1], walk[:, 2]]):
        raise CorridorError("path crosses an occupied voxel")
    S = summed_volume(occ) if summed is None else summed
    shape = np.array(occ.shape, dtype=np.int64)
    reach = max(1, round(0.5 * max_box_size_m / grid.resolution_m))
    los: list[np.ndarray] = []
    his: list[np.ndarray] = []
    starts: list[int] = []  # walk index from which each box is responsible
    i = 0
    seed_lo = walk[0].copy()
    seed_hi = walk[0].copy()
    while True:
        centre = (seed_lo + seed_hi) // 2
        limit_lo = np.maximum(np.minimum(centre - reach, seed_lo), 0)
        limit_hi = np.minimum(np.maximum(centre + reach, seed_hi), shape - 1)
        lo, hi = seed_lo.copy(), seed_hi.copy()
        if _box_count(S, *lo, *hi) != 0:
            raise CorridorError("corridor seed is not free (path cuts a corner)")
        grow_box(S, lo, hi, limit_lo, limit_hi)
        # drop predecessors that the new box swallows
        while los and np.all(lo <= los[-1]) and np.all(hi >= his[-1]):
            los.pop()
            his.pop()
            i = starts.pop()
        los.append(lo)
        his.append(hi)
        starts.append(i)
        rest = walk[i:]
        inside = np.all((rest >= lo) & (rest <= hi), axis=1)
        outside = np.flatnonzero(~inside)
        if outside.size == 0:
            break
        j = i + int(outside[0])
        seed_lo = np.minimum(walk[j - 1], walk[j])
        seed_hi = np.maximum(walk[j - 1], walk[j])
        i = j
    lo_idx, hi_idx = _shortcut(np.array(los), np.array(his), walk, starts)
    lo_m = grid.origin_m + lo_idx * grid.resolution_m
    hi_m = grid.origin_m + (hi_idx + 1) * grid.resolution_m
    return Corridor(lo_idx, hi_idx, lo_m, hi_m)


def _shortcut(lo: np.ndarray, hi: np.ndarray, walk: np.ndarray,
              starts: list[int]) -> tuple[np.ndarray, np.ndarray]:
    """Drop boxes that are not needed: from box i jump to the farthest later box j that
    overlaps box i in at least one whole voxel while boxes i and j together still hold every
    walk voxel of the boxes between. Consecutive boxes keep an overlap with a non-empty
    interior and the path stays inside the corridor."""
    n = len(lo)
    bounds = np.array([*starts, len(walk)], dtype=np.int64)
    # member[k, w]: walk voxel w lies in box k; overlap[i, j]: boxes i and j share a voxel
    member = np.all((walk[None, :, :] >= lo[:, None, :]) & (walk[None, :, :] <= hi[:, None, :]),
                    axis=2)
    overlap = np.all(np.minimum(hi[:, None, :], hi[None, :, :])
                     >= np.maximum(lo[:, None, :], lo[None, :, :]), axis=2)
    keep = [0]
    i = 0
    while i < n - 1:
        # box j may follow box i when they overlap and together hold walk[bounds[i]:bounds[j]]:
        # the first walk voxel from bounds[i] on that neither holds comes at or after bounds[j]
        first = int(bounds[i])
        missed = ~(member[i, first:][None, :] | member[:, first:])
        first_missed = np.where(missed.any(axis=1), missed.argmax(axis=1), missed.shape[1])
        ok = overlap[i] & (first + first_missed >= bounds[:n])
        ok[: i + 2] = False
        later = np.flatnonzero(ok)
        j = int(later[-1]) if later.size else i + 1
        keep.append(j)
        i = j
    return lo[keep], hi[keep]


def _densify(polyline_m: np.ndarray, step_m: float) -> np.ndarray:
    """Points along a polyline (K, 3) at most step_m apart."""
    out = [polyline_m[:1]]
    for a, b in zip(polyline_m[:-1], polyline_m[1:], strict=True):
        n = max(1, int(np.ceil(np.linalg.norm(b - a) / step_m)))
        out.append(a + (b - a) * (np.arange(1, n + 1) / n)[:, None])
    return np.concatenate(out)


def _anchors_in_boxes(lo: np.ndarray, hi: np.ndarray, guide: np.ndarray | None) -> np.ndarray:
    """A point well inside each box [lo[k], hi[k]] (K, 3): the guide point (G, 3) nearest to
    the box, clamped into the box shrunk by a quarter of its size (at most 0.1 m) per side;
    without a guide, the box centre. Returns (K, 3)."""
    if guide is None:
        centres: np.ndarray = 0.5 * (lo + hi)
        return centres
    pad = np.minimum(0.25 * (hi - lo), 0.1)
    lo_in, hi_in = lo + pad, hi - pad
    out = np.maximum(np.maximum(lo_in[:, None, :] - guide[None, :, :],
                                guide[None, :, :] - hi_in[:, None, :]), 0.0)
    gap = np.linalg.norm(out, axis=2)  # (K, G)
    best = guide[np.argmin(gap, axis=1)]
    anchors: np.ndarray = np.clip(best, lo_in, hi_in)
    return anchors


def initial_pieces(corridor: Corridor, start_m: np.ndarray, goal_m: np.ndarray,
                   piece_length_m: float = 4.0,
                   guide_path_m: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Initial waypoints and piece→box assignment through the corridor.

    The waypoint between box k and k+1 lies in their overlap — where the guide path (the
    pruned A* path) passes through it, or as close to the guide as the overlap allows; without
    a guide, the overlap's centre. Every straight piece then lies in its box (both ends do, and
    a box is convex). Pieces longer than `piece_length_m` are split evenly.
    Returns waypoints (N+1, 3) including start and goal, and sigma (N,) int.
    """
    guide = None if guide_path_m is None else _densify(np.asarray(guide_path_m, float), 0.05)
    lo = np.maximum(corridor.lo_m[:-1], corridor.lo_m[1:])  # the overlaps (P-1, 3)
    hi = np.minimum(corridor.hi_m[:-1], corridor.hi_m[1:])
    anchors = [np.asarray(start_m, float), *_anchors_in_boxes(lo, hi, guide),
               np.asarray(goal_m, float)]
    points = [anchors[0]]
    sigma: list[int] = []
    for k in range(len(anchors) - 1):
        a, b = anchors[k], anchors[k + 1]
        n_split = max(1, int(np.ceil(np.linalg.norm(b - a) / piece_length_m)))
        for s in range(1, n_split + 1):
            points.append(a + (b - a) * s / n_split)
            sigma.append(k)
    return np.array(points), np.array(sigma, dtype=np.int64)


# compiled entry points called from Python: ahead of time when built (planning_core._jit)
_prefix_sum_3d = kernel("corridor___prefix_sum_3d", _prefix_sum_3d)
_box_count = kernel("corridor___box_count", _box_count)
grow_box = kernel("corridor__grow_box", grow_box)
