"""Occupancy: a voxel grid over `map.bounds`, inflated by the vehicle radius conservatively.

Voxel (i, j, k) is the closed cube origin + [i, i+1] × [j, j+1] × [k, k+1] · resolution, with
origin = bounds.min and n = ceil((max - min) / resolution) voxels per axis (the last layer may
stick out of the bounds; such voxels are then occupied by the bounds rule below).

A voxel is FREE iff its whole cube keeps `radius_m` of clearance: the exact Euclidean distance
between the cube and every obstacle solid (box, vertical cylinder, sphere, point) is at least
`radius_m`, and the cube lies inside [min + radius_m, max - radius_m] on every axis. This is
stricter than testing the voxel centre, on purpose: *every* point of a free cube, not only its
centre, is a valid position for the vehicle's centre. A corridor built as a union of convex
pieces of free cubes is therefore safe by construction, without any further margin. Comparisons
allow `EPS_M` (1e-9 m) of floating-point slack, so that a gap of exactly one voxel plus twice the
radius, aligned with the grid, stays open. With `radius_m = 0` a cube that merely touches a
solid is occupied.

Each primitive is evaluated only on the sub-block of voxels within its bounding box grown by
`radius_m` plus one voxel, as separable per-axis gaps combined by broadcasting (vertical
cylinders, the trees of a forest, all in one compiled loop with the same arithmetic); point
clouds are de-duplicated and processed in chunks, each point against the small window of voxels
that can lie within `radius_m` of it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from planning_core._jit import kernel, njit
from planning_core.errors import PlanningError
from planning_core.mission import (
    BoxObstacle,
    CylinderObstacle,
    MapSpec,
    Obstacle,
    SphereObstacle,
)

EPS_M = 1e-9
"""Floating-point slack, metres, allowed in every clearance comparison."""

MAX_VOXELS = 200_000_000
"""Refuse grids larger than this (memory guard: one byte per voxel)."""

_POINT_CHUNK_ELEMS = 1 << 21  # candidate voxel tests per point-cloud chunk


class OccupancyError(PlanningError):
    """The occupancy grid cannot be built (bad radius or resolution, grid too large)."""


@dataclass(frozen=True, eq=False)
class VoxelGrid:
    """Occupancy grid. `origin_m` (3,) metres = bounds.min; `occupied` (nx, ny, nz) bool.

    Voxel (i, j, k) is the closed cube origin_m + [i, i+1] × [j, j+1] × [k, k+1] · resolution_m.
    """

    origin_m: np.ndarray
    resolution_m: float
    occupied: np.ndarray

    @property
    def shape(self) -> tuple[int, int, int]:
        """(nx, ny, nz), voxels per axis."""
        nx, ny, nz = self.occupied.shape
        return int(nx), int(ny), int(nz)

    @property
    def free(self) -> np.ndarray:
        """(nx, ny, nz) bool, the complement of `occupied`."""
        return ~self.occupied

    @property
    def free_fraction(self) -> float:
        """Fraction of voxels that are free, in [0, 1]."""
        return float(1.0 - self.occupied.mean()) if self.occupied.size else 0.0

    def centers(self, idx: np.ndarray) -> np.ndarray:
        """(M, 3) int voxel indices → (M, 3) float64 cube centres, metres."""
        return self.origin_m + (np.asarray(idx, dtype=np.float64) + 0.5) * self.resolution_m

    def index_of(self, points: np.ndarray) -> np.ndarray:
        """(M, 3) points, metres → (M, 3) int64 indices of the voxel holding each (floor).

        Indices may lie outside the grid; check them with `contains_index`.
        """
        rel = (np.asarray(points, dtype=np.float64) - self.origin_m) / self.resolution_m
        idx: np.ndarray = np.floor(rel).astype(np.int64)
        return idx

    def contains_index(self, idx: np.ndarray) -> np.ndarray:
        """(M, 3) int indices → (M,) bool, True where the index names a voxel of the grid."""
        idx = np.asarray(idx)
        inside: np.ndarray = np.all((idx >= 0) & (idx < np.asarray(self.shape)), axis=-1)
        return inside

    def is_free_point(self, points: np.ndarray) -> np.ndarray:
        """(M, 3) points, metres → (M,) bool: the voxel holding the point is free.

        False for points outside the grid. A point on a face shared by two voxels is judged by
        the voxel `index_of` picks (floor).
        """
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        idx = self.index_of(pts)
        inside = self.contains_index(idx)
        out = np.zeros(len(pts), dtype=bool)
        i = idx[inside]
        out[inside] = ~self.occupied[i[:, 0], i[:, 1], i[:, 2]]
        return out


def grid_shape(map_spec: MapSpec) -> tuple[int, int, int]:
    """(nx, ny, nz) = ceil((max - min) / resolution - 1e-9) per axis, at least 1."""
    lo = np.asarray(map_spec.bounds.min_m, dtype=np.float64)
    hi = np.asarray(map_spec.bounds.max_m, dtype=np.float64)
    n = np.maximum(np.ceil((hi - lo) / map_spec.resolution_m - 1e-9), 1).astype(np.int64)
    return int(n[0]), int(n[1]), int(n[2])


def build_occupancy(map_spec: MapSpec, radius_m: float) -> VoxelGrid:
    """Voxelise `map_spec` inflated by `radius_m` (metres, ≥ 0); see the module docstring.

    Returns a `VoxelGrid` whose free voxels are cubes every point of which is at least
    `radius_m` (less EPS_M) from every obstacle solid and from the bounds.
    """
    res = float(map_spec.resolution_m)
    r = float(radius_m)
    if not (math.isfinite(res) and res > 0):
        raise OccupancyError(f"resolution_m must be positive and finite, got {res!r}")
    if not (math.isfinite(r) and r >= 0):
        raise OccupancyError(f"radius_m must be non-negative and finite, got {r!r}")
    shape = grid_shape(map_spec)
    if math.prod(shape) > MAX_VOXELS:
        raise OccupancyError(
            f"grid {shape[0]}x{shape[1]}x{shape[2]} exceeds {MAX_VOXELS} voxels; "
            "use a coarser resolution_m"
        )
    lo = np.asarray(map_spec.bounds.min_m, dtype=np.float64)
    hi = np.asarray(map_spec.bounds.max_m, dtype=np.float64)
    ctx = _Grid(lo, res, shape, r)

    # Bounds: cube ⊂ [min + r, max - r] per axis (separable).
    inside = [
        (ctx.cube_lo[a] >= lo[a] + r - EPS_M) & (ctx.cube_hi[a] <= hi[a] - r + EPS_M)
        for a in range(3)
    ]
    occupied = ~(inside[0][:, None, None] & inside[1][None, :, None] & inside[2][None, None, :])

    cylinders = [ob for ob in map_spec.obstacles if isinstance(ob, CylinderObstacle)]
    _mark_cylinders(ctx, occupied, cylinders)
    for ob in map_spec.obstacles:
        if not isinstance(ob, CylinderObstacle):
            _mark_obstacle(ctx, occupied, ob)
    pts = np.asarray(map_spec.points_m, dtype=np.float64).reshape(-1, 3)
    if len(pts):
        # a sample stands for the surface within point_spacing_m of it: keep r + spacing
        spacing = float(map_spec.point_spacing_m)
        _mark_points(_Grid(lo, res, shape, r + spacing) if spacing > 0 else ctx, occupied, pts)
    return VoxelGrid(origin_m=lo.copy(), resolution_m=res, occupied=occupied)


class _Grid:
    """Per-axis cube extents and the squared clearance threshold."""

    def __init__(self, origin: np.ndarray, res: float, shape: tuple[int, int, int], r: float):
        self.origin = origin
        self.res = res
        self.shape = shape
        self.cube_lo = [origin[a] + np.arange(shape[a]) * res for a in range(3)]
        self.cube_hi = [origin[a] + np.arange(1, shape[a] + 1) * res for a in range(3)]
        self.r = r
        thr = max(r - EPS_M, 0.0)
        self.thr2 = thr * thr

    def too_close(self, d2: np.ndarray) -> np.ndarray:
        """Squared cube-to-solid distance → occupied mask (touching counts when r = 0)."""
        return d2 < self.thr2 if self.thr2 > 0 else d2 <= 0.0

    def window(self, a: int, lo: float, hi: float) -> slice:
        """Voxel index range on axis `a` that can lie within r of the interval [lo, hi]."""
        i0 = math.floor((lo - self.r - self.origin[a]) / self.res) - 1
        i1 = math.ceil((hi + self.r - self.origin[a]) / self.res) + 1
        return slice(max(i0, 0), min(max(i1, 0), self.shape[a]))

    def gaps(self, a: int, sl: slice, lo: float, hi: float) -> np.ndarray:
        """Gap between each cube's extent on axis `a` (over `sl`) and the interval [lo, hi]."""
        gap: np.ndarray = np.maximum(np.maximum(lo - self.cube_hi[a][sl],
                                                self.cube_lo[a][sl] - hi), 0.0)
        return gap


def _mark_obstacle(ctx: _Grid, occupied: np.ndarray, ob: Obstacle) -> None:
    """OR the voxels within r of one primitive into `occupied`, on its sub-block only."""
    if isinstance(ob, BoxObstacle):
        ext = list(zip(ob.min_m, ob.max_m, strict=True))
    elif isinstance(ob, CylinderObstacle):
        (cx, cy), R = ob.center_xy_m, ob.radius_m
        ext = [(cx - R, cx + R), (cy - R, cy + R), (ob.z_min_m, ob.z_max_m)]
    elif isinstance(ob, SphereObstacle):
        ext = [(c - ob.radius_m, c + ob.radius_m) for c in ob.center_m]
    else:  # pragma: no cover - the mission parser admits only the three kinds
        raise OccupancyError(f"unknown obstacle type {type(ob).__name__}")
    sls = [ctx.window(a, float(lo), float(hi)) for a, (lo, hi) in enumerate(ext)]
    if any(s.stop <= s.start for s in sls):
        return
    sx, sy, sz = sls
    if isinstance(ob, BoxObstacle):
        gx, gy, gz = (ctx.gaps(a, sls[a], *ext[a]) for a in range(3))
        d2 = (gx * gx)[:, None, None] + (gy * gy)[None, :, None] + (gz * gz)[None, None, :]
    elif isinstance(ob, CylinderObstacle):
        # Disc × [z0, z1] against rectangle × [zlo, zhi]: the distance between product sets
        # is hypot(dist(disc, rectangle), gap of the z intervals).
        (cx, cy), R = ob.center_xy_m, ob.radius_m
        gx, gy = ctx.gaps(0, sx, cx, cx), ctx.gaps(1, sy, cy, cy)
        dxy = np.maximum(np.hypot(gx[:, None], gy[None, :]) - R, 0.0)
        gz = ctx.gaps(2, sz, ob.z_min_m, ob.z_max_m)
        d2 = (dxy * dxy)[:, :, None] + (gz * gz)[None, None, :]
    else:
        c = ob.center_m
        gx, gy, gz = (ctx.gaps(a, sls[a], c[a], c[a]) for a in range(3))
        dc2 = (gx * gx)[:, None, None] + (gy * gy)[None, :, None] + (gz * gz)[None, None, :]
        d = np.maximum(np.sqrt(dc2) - ob.radius_m, 0.0)
        d2 = d * d
    occupied[sx, sy, sz] |= ctx.too_close(d2)


def _mark_cylinders(ctx: _Grid, occupied: np.ndarray, cylinders: list[CylinderObstacle]) -> None:
    """`_mark_obstacle` for every cylinder in one compiled call (a forest of 80 trees: 6 ms
    of numpy calls before): the same sub-blocks (`_Grid.window`'s arithmetic, on arrays) and
    the same per-voxel arithmetic."""
    if not cylinders:
        return
    params = np.array([(ob.center_xy_m[0], ob.center_xy_m[1], ob.radius_m, ob.z_min_m,
                        ob.z_max_m) for ob in cylinders], dtype=np.float64)
    lo = (params[:, 0] - params[:, 2], params[:, 1] - params[:, 2], params[:, 3])
    hi = (params[:, 0] + params[:, 2], params[:, 1] + params[:, 2], params[:, 4])
    wins = np.empty((len(cylinders), 6), dtype=np.int64)
    for a in range(3):
        i0 = np.floor((lo[a] - ctx.r - ctx.origin[a]) / ctx.res).astype(np.int64) - 1
        i1 = np.ceil((hi[a] + ctx.r - ctx.origin[a]) / ctx.res).astype(np.int64) + 1
        wins[:, 2 * a] = np.maximum(i0, 0)
        wins[:, 2 * a + 1] = np.minimum(np.maximum(i1, 0), ctx.shape[a])
    _cylinder_blocks(occupied, ctx.cube_lo[0], ctx.cube_hi[0], ctx.cube_lo[1], ctx.cube_hi[1],
                     ctx.cube_lo[2], ctx.cube_hi[2], params, wins, float(ctx.thr2))


@njit(cache=True)
def _cylinder_blocks(occupied: np.ndarray, lo_x: np.ndarray, hi_x: np.ndarray,
                     lo_y: np.ndarray, hi_y: np.ndarray, lo_z: np.ndarray, hi_z: np.ndarray,
                     params: np.ndarray, wins: np.ndarray, thr2: float) -> None:
    """Mark the voxels of each cylinder's window wins[k] (x0, x1, y0, y1, z0, z1; stops
    exclusive) whose cube lies within the clearance of cylinder params[k] (cx, cy, R, z0, z1):
    the distance between disc × [z0, z1] and the cube is hypot(dist(disc, rectangle), z gap);
    occupied when its square is < thr2 (≤ 0 when thr2 is 0: touching counts)."""
    for k in range(params.shape[0]):
        cx = params[k, 0]
        cy = params[k, 1]
        rad = params[k, 2]
        za = params[k, 3]
        zb = params[k, 4]
        for i in range(wins[k, 0], wins[k, 1]):
            gx = max(max(cx - hi_x[i], lo_x[i] - cx), 0.0)
            for j in range(wins[k, 2], wins[k, 3]):
                gy = max(max(cy - hi_y[j], lo_y[j] - cy), 0.0)
                dxy = max(math.hypot(gx, gy) - rad, 0.0)
                dxy2 = dxy * dxy
                for m in range(wins[k, 4], wins[k, 5]):
                    gz = max(max(za - hi_z[m], lo_z[m] - zb), 0.0)
                    d2 = dxy2 + gz * gz
                    if (d2 < thr2) if thr2 > 0 else (d2 <= 0.0):
                        occupied[i, j, m] = True


def _mark_points(ctx: _Grid, occupied: np.ndarray, pts: np.ndarray) -> None:
    """OR the voxels whose cube lies within r of any point of `pts` (M, 3) into `occupied`."""
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    shape = np.asarray(ctx.shape)
    # Keep only points whose r-neighbourhood meets the grid, then drop exact duplicates.
    glo = ctx.origin - ctx.r - ctx.res
    ghi = ctx.origin + shape * ctx.res + ctx.r + ctx.res
    pts = pts[np.all((pts >= glo) & (pts <= ghi), axis=1)]
    if not len(pts):
        return
    pts = np.unique(pts, axis=0)
    # Per point, the voxels i with floor((p - r - o)/res) - 1 <= i <= floor((p + r - o)/res) + 1.
    w = math.ceil(2 * ctx.r / ctx.res) + 3
    offs = np.arange(w)
    chunk = max(1, _POINT_CHUNK_ELEMS // (w**3))
    for s in range(0, len(pts), chunk):
        p = pts[s : s + chunk]
        base = np.floor((p - ctx.r - ctx.origin) / ctx.res).astype(np.int64) - 1  # (C, 3)
        idx = base[:, :, None] + offs  # (C, 3, w): candidate index per axis
        cube_lo = ctx.origin[None, :, None] + idx * ctx.res
        cube_hi = ctx.origin[None, :, None] + (idx + 1) * ctx.res
        q = p[:, :, None]
        g = np.maximum(np.maximum(cube_lo - q, q - cube_hi), 0.0)
        g2 = g * g
        d2 = g2[:, 0, :, None, None] + g2[:, 1, None, :, None] + g2[:, 2, None, None, :]
        valid = (idx >= 0) & (idx < shape[None, :, None])
        hit = (
            ctx.too_close(d2)
            & valid[:, 0, :, None, None]
            & valid[:, 1, None, :, None]
            & valid[:, 2, None, None, :]
        )
        c, a, b, e = np.nonzero(hit)
        occupied[idx[c, 0, a], idx[c, 1, b], idx[c, 2, e]] = True


# compiled entry point called from Python: ahead of time when built (planning_core._jit)
_cylinder_blocks = kernel("occupancy___cylinder_blocks", _cylinder_blocks)
