"""From a timed lattice path to a certified trajectory that provably keeps clear of the others.

Method (Hönig et al., T-RO 2018, "Trajectory planning for quadrotor swarms"; the linear safe
corridors of MADER are the same idea): the path is cut into pieces of fixed duration; piece i
gets a convex polytope = a free box of voxels around its segment ∩, for every other vehicle
near it during piece i's time window, one half-space that separates the segment from the
convex hull of that vehicle's Bézier control points over the window, shifted by the required
distance towards the segment. A piece whose control points stay in its polytope (the
fixed-assignment SOCP keeps them there, with the seed's exact speed and acceleration cones) is
then at least the required distance from every other vehicle at every instant of its window:
separation holds by construction, and the exact certificate checks it anyway. A piece whose
segment cannot be separated from someone over its window is split in time (down to one
lattice step, which the search made separable with its buffer).

The separating direction is the minimum-norm point of the Minkowski difference of the two
point sets (Frank-Wolfe with exact line search, a fixed number of iterations); the plane is
put as close to the other vehicle as its required distance allows, which leaves the loser all
the room.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from planning_core.certify import (  # exact sub-interval polynomials, maxima
    _local_polys,
    _pad,
    max_on_intervals,
    poly_square_sum,
)
from planning_core.corridor import Corridor, grow_box
from planning_core.occupancy import VoxelGrid
from planning_core.spacetime import SpaceTimePath
from planning_core.trajectory import PiecewisePolynomial, power_to_bernstein

MAX_RUN_STEPS = 6  # lattice steps merged into one piece at most
BOX_GROWTH_M = 0.6  # how far a piece's free box may grow beyond its segment's voxels
PLANE_SLACK_M = 0.02  # the segment must clear the plane by this much
FW_ITERATIONS = 64


def window_control_points(traj: PiecewisePolynomial, t_a_s: float, t_b_s: float
                          ) -> np.ndarray:
    """Bézier control points (m, 3) whose convex hull holds traj over [t_a_s, t_b_s]
    (waiting at its start before t0 and hovering at its goal after the end)."""
    knots = np.concatenate(([t_a_s, t_b_s], traj.breakpoints_s))
    knots = np.unique(knots[(knots >= t_a_s) & (knots <= t_b_s)])
    if knots.size < 2:
        return traj.evaluate(np.array([t_a_s]))
    starts, lengths = knots[:-1], np.diff(knots)
    local = _local_polys(traj, starts, starts + 0.5 * lengths)  # (K, 3, D+1) in u = t − start
    D = local.shape[2] - 1
    scaled = local * lengths[:, None, None] ** np.arange(D + 1)
    ctrl = np.einsum("ij,kaj->kia", power_to_bernstein(D), scaled)  # (K, D+1, 3)
    return np.asarray(ctrl.reshape(-1, 3))


@dataclass(frozen=True, eq=False)
class SweptBoxes:
    """Axis-aligned boxes that hold a trajectory over time intervals: one per piece (its
    Bézier control points' bounds), plus the wait at the start before t0 and the hover at the
    goal after the end (unbounded intervals). t_lo_s, t_hi_s (N+2,), lo_m, hi_m (N+2, 3)."""

    t_lo_s: np.ndarray
    t_hi_s: np.ndarray
    lo_m: np.ndarray
    hi_m: np.ndarray

    @classmethod
    def of(cls, traj: PiecewisePolynomial) -> SweptBoxes:
        ctrl = traj.bezier_control_points()  # (N, D+1, 3)
        br = traj.breakpoints_s
        t_lo = np.concatenate(([-np.inf], br[:-1], [br[-1]]))
        t_hi = np.concatenate(([br[0]], br[1:], [np.inf]))
        lo = np.concatenate((traj.start_m[None], ctrl.min(axis=1), traj.end_m[None]))
        hi = np.concatenate((traj.start_m[None], ctrl.max(axis=1), traj.end_m[None]))
        return cls(t_lo, t_hi, lo, hi)

    def window_box(self, t_a_s: float, t_b_s: float) -> tuple[np.ndarray, np.ndarray]:
        """Bounds (lo (3,), hi (3,)) of the trajectory over [t_a_s, t_b_s]."""
        on = (self.t_lo_s <= t_b_s) & (self.t_hi_s >= t_a_s)
        return self.lo_m[on].min(axis=0), self.hi_m[on].max(axis=0)


SLOT_S = 0.5  # time slots of `pair_lower_bounds`


def slot_boxes(swept: list[SweptBoxes], t_lo_s: float, n_slots: int, slot_s: float
               ) -> tuple[np.ndarray, np.ndarray]:
    """Per trajectory and time slot [t_lo + s·slot_s, t_lo + (s+1)·slot_s] (the first slot
    reaching back to −inf, the last on to +inf), the bounds of its swept boxes over the slot:
    lo, hi (n, n_slots, 3)."""
    n = len(swept)
    lo = np.full((n, n_slots, 3), np.inf)
    hi = np.full((n, n_slots, 3), -np.inf)
    for k, sw in enumerate(swept):
        a = np.floor((np.clip(sw.t_lo_s, t_lo_s - 1.0, None) - t_lo_s) / slot_s)
        b = np.floor((np.clip(sw.t_hi_s, None, t_lo_s + n_slots * slot_s + 1.0) - t_lo_s)
                     / slot_s)
        a = np.clip(a, 0, n_slots - 1).astype(np.int64)
        b = np.clip(b, 0, n_slots - 1).astype(np.int64)
        for m in range(len(a)):
            lo[k, a[m]:b[m] + 1] = np.minimum(lo[k, a[m]:b[m] + 1], sw.lo_m[m])
            hi[k, a[m]:b[m] + 1] = np.maximum(hi[k, a[m]:b[m] + 1], sw.hi_m[m])
    return lo, hi


def pair_lower_bounds(swept: list[SweptBoxes], slot_s: float = SLOT_S) -> np.ndarray:
    """(n, n) lower bounds on each pair's minimum distance over all time (waits and hovers
    included): the smallest gap between their boxes in a common time slot; inf on the
    diagonal."""
    n = len(swept)
    t_lo = min(float(sw.t_hi_s[0]) for sw in swept)  # the earliest departure
    t_hi = max(float(sw.t_lo_s[-1]) for sw in swept)  # the last arrival
    n_slots = max(int(np.ceil((t_hi - t_lo) / slot_s)), 1)
    lo, hi = slot_boxes(swept, t_lo, n_slots, slot_s)
    out = np.full((n, n), np.inf)
    for i in range(n - 1):
        gap = box_gap_m(lo[i][None], hi[i][None], lo[i + 1:], hi[i + 1:])  # (n-i-1, S)
        out[i, i + 1:] = out[i + 1:, i] = gap.min(axis=1)
    return out


def box_gap_m(lo_a: np.ndarray, hi_a: np.ndarray, lo_b: np.ndarray, hi_b: np.ndarray
              ) -> np.ndarray:
    """Euclidean distance between axis-aligned boxes (broadcast over leading axes)."""
    gap = np.maximum(np.maximum(lo_b - hi_a, lo_a - hi_b), 0.0)
    return np.asarray(np.sqrt(np.sum(gap * gap, axis=-1)))


def separation_lower_bound(a: SweptBoxes, b: SweptBoxes) -> float:
    """A lower bound on min_t ‖p_a(t) − p_b(t)‖: the smallest gap between boxes of a and b
    whose time intervals overlap (0 when some overlap in space too)."""
    on = (a.t_lo_s[:, None] <= b.t_hi_s[None, :]) & (b.t_lo_s[None, :] <= a.t_hi_s[:, None])
    ia, ib = np.nonzero(on)
    return float(np.min(box_gap_m(a.lo_m[ia], a.hi_m[ia], b.lo_m[ib], b.hi_m[ib])))


def min_norm_point(points: np.ndarray) -> np.ndarray:
    """Approximate minimum-norm point (3,) of conv(points (n, 3)) (Frank-Wolfe)."""
    x = points[int(np.argmin(np.einsum("ij,ij->i", points, points)))].copy()
    for _ in range(FW_ITERATIONS):
        s = points[int(np.argmin(points @ x))]
        d = x - s
        gap = float(x @ d)
        dd = float(d @ d)
        if gap <= 1e-12 or dd <= 1e-18:
            break
        x -= min(gap / dd, 1.0) * d
    return np.asarray(x)


def separating_plane(seg_a: np.ndarray, seg_b: np.ndarray, ctrl: np.ndarray,
                     required_m: float) -> tuple[np.ndarray, float] | None:
    """(n (3,), β): n·x ≤ β holds on the segment with PLANE_SLACK_M to spare and
    n·c ≥ β + required_m for every control point c; None if no such plane was found."""
    diff = np.concatenate((ctrl - seg_a, ctrl - seg_b))
    w = min_norm_point(diff)
    norm = float(np.linalg.norm(w))
    if norm <= 1e-9:
        return None
    n = w / norm
    beta = float(np.min(ctrl @ n)) - required_m
    if max(float(seg_a @ n), float(seg_b @ n)) > beta - PLANE_SLACK_M:
        return None
    return n, beta


@dataclass(frozen=True, eq=False)
class TimedPieces:
    """Pieces of a timed path: keyframes (N+1, 3) m, durations (N,) s, departure t0_s,
    per-piece free boxes (a Corridor with one box per piece) and extra half-spaces
    (per piece: A (m_i, 3), b (m_i,))."""

    keyframes_m: np.ndarray
    durations_s: np.ndarray
    t0_s: float
    corridor: Corridor
    planes: tuple[tuple[np.ndarray, np.ndarray], ...]

    def polytopes(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """Per piece: its box ∩ its separating half-spaces, (A, b)."""
        boxes = self.corridor.halfspace_list()
        return [(np.vstack((A, pa)), np.concatenate((b, pb)))
                for (A, b), (pa, pb) in zip(boxes, self.planes, strict=True)]


def _voxel_box(grid: VoxelGrid, a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    va, vb = grid.index_of(np.stack((a, b)))
    return np.minimum(va, vb), np.maximum(va, vb)


def _box_is_free(summed: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> bool:
    shape = np.array(summed.shape) - 1
    if np.any(lo < 0) or np.any(hi >= shape):
        return False
    a, b = lo, hi + 1
    n = (summed[b[0], b[1], b[2]] - summed[a[0], b[1], b[2]] - summed[b[0], a[1], b[2]]
         - summed[b[0], b[1], a[2]] + summed[a[0], a[1], b[2]] + summed[a[0], b[1], a[2]]
         + summed[b[0], a[1], a[2]] - summed[a[0], a[1], a[2]])
    return int(n) == 0


def _runs(path: SpaceTimePath, grid: VoxelGrid, summed: np.ndarray) -> list[tuple[int, int]]:
    """Node index ranges [i, j] of merged moves: equal displacement per step, free box,
    at most MAX_RUN_STEPS; leading waits at the start are dropped (the vehicle departs
    later)."""
    pts, steps = path.points_m, path.steps
    i = 0
    while i + 1 < len(pts) - 1 and np.allclose(pts[i + 1], pts[i]):
        i += 1  # waiting at the start: a later departure
    runs = []
    while i < len(pts) - 1:
        j = i + 1
        step = pts[j] - pts[i]
        while (j + 1 < len(pts) and j - i < MAX_RUN_STEPS and steps[j + 1] - steps[j] == 1
               and np.allclose(pts[j + 1] - pts[j], step)):
            lo, hi = _voxel_box(grid, pts[i], pts[j + 1])
            if not _box_is_free(summed, lo, hi):
                break
            j += 1
        runs.append((i, j))
        i = j
    return runs


def build_pieces(path: SpaceTimePath, grid: VoxelGrid, summed: np.ndarray,
                 others: list[PiecewisePolynomial], required_m: np.ndarray,
                 swept: list[SweptBoxes] | None = None) -> TimedPieces | None:
    """Pieces, boxes and separating planes for `path` against `others` (`swept`: their
    SweptBoxes, if already known); None when a single lattice step cannot be separated from
    someone."""
    if swept is None:
        swept = [SweptBoxes.of(o) for o in others]
    pts, steps = path.points_m, path.steps
    dt = path.step_s
    t_of = path.t_base_s + dt * steps
    grow = int(np.ceil(BOX_GROWTH_M / grid.resolution_m))
    limit_hi = np.array(grid.shape) - 1
    todo = list(reversed(_runs(path, grid, summed)))
    # one bounding box of each other trajectory over the whole mission, for a quick skip
    out_runs: list[tuple[int, int]] = []
    boxes_lo, boxes_hi, planes = [], [], []
    while todo:
        i, j = todo.pop()
        lo, hi = _voxel_box(grid, pts[i], pts[j])
        lo = lo.astype(np.int64)
        hi = hi.astype(np.int64)
        grow_box(summed, lo, hi, np.maximum(lo - grow, 0), np.minimum(hi + grow, limit_hi))
        lo_m = grid.origin_m + lo * grid.resolution_m
        hi_m = grid.origin_m + (hi + 1) * grid.resolution_m
        rows_n, rows_b = [], []
        ok = True
        for other, sw, req in zip(others, swept, required_m, strict=True):
            w_lo, w_hi = sw.window_box(float(t_of[i]), float(t_of[j]))
            if float(box_gap_m(lo_m, hi_m, w_lo, w_hi)) >= req:
                continue  # the whole box keeps clear of this vehicle over the window
            ctrl = window_control_points(other, float(t_of[i]), float(t_of[j]))
            c_lo, c_hi = ctrl.min(axis=0), ctrl.max(axis=0)
            if float(box_gap_m(lo_m, hi_m, c_lo, c_hi)) >= req:
                continue
            plane = separating_plane(pts[i], pts[j], ctrl, float(req))
            if plane is None:
                ok = False
                break
            rows_n.append(plane[0])
            rows_b.append(plane[1])
        if not ok:
            if j - i <= 1:
                return None
            mid = (i + j) // 2
            todo.append((mid, j))
            todo.append((i, mid))
            continue
        out_runs.append((i, j))
        boxes_lo.append(lo)
        boxes_hi.append(hi)
        planes.append((np.array(rows_n).reshape(-1, 3), np.array(rows_b, dtype=float)))
    keyframes = np.array([pts[out_runs[0][0]]] + [pts[j] for _, j in out_runs])
    durations = np.array([(steps[j] - steps[i]) * dt for i, j in out_runs], dtype=float)
    lo_idx = np.array(boxes_lo)
    hi_idx = np.array(boxes_hi)
    corridor = Corridor(lo_idx, hi_idx, grid.origin_m + lo_idx * grid.resolution_m,
                        grid.origin_m + (hi_idx + 1) * grid.resolution_m)
    return TimedPieces(keyframes, durations, float(t_of[out_runs[0][0]]), corridor,
                       tuple(planes))


def min_separation_windows(items: list[tuple[PiecewisePolynomial, PiecewisePolynomial, float,
                                             float]]) -> tuple[np.ndarray, np.ndarray]:
    """`certify.min_separation` of many (a, b, t_start_s, t_end_s) at once, the same exact
    computation batched: (distance_m (n,), time_s (n,)). Every window's sub-intervals (both
    breakpoint sets merged) are cut once per trajectory, and all their squared distances go
    through one `max_on_intervals`."""
    n = len(items)
    d_out = np.full(n, np.inf)
    t_out = np.full(n, np.nan)
    if not n:
        return d_out, t_out
    starts_l, lengths_l, owner = [], [], []
    for w, (a, b, lo, hi) in enumerate(items):
        if hi <= lo:
            pa = a.evaluate(np.asarray([hi]))[0] - b.evaluate(np.asarray([hi]))[0]
            d_out[w], t_out[w] = float(np.linalg.norm(pa)), float(hi)
            continue
        knots = np.concatenate(([lo, hi], a.breakpoints_s, b.breakpoints_s))
        knots = np.unique(knots[(knots >= lo) & (knots <= hi)])
        starts_l.append(knots[:-1])
        lengths_l.append(np.diff(knots))
        owner.append(np.full(len(knots) - 1, w))
    if not starts_l:
        return d_out, t_out
    starts = np.concatenate(starts_l)
    lengths = np.concatenate(lengths_l)
    who = np.concatenate(owner)
    mids = starts + 0.5 * lengths
    K = max(max(a.degree, b.degree) for a, b, _, _ in items) + 1
    delta = np.zeros((len(starts), 3, K))
    sides = ([it[0] for it in items], [it[1] for it in items])
    for side_trajs, sign in zip(sides, (1.0, -1.0), strict=True):
        groups: dict[int, list[int]] = {}
        trajs: dict[int, PiecewisePolynomial] = {}
        for w, tr in enumerate(side_trajs):
            groups.setdefault(id(tr), []).append(w)
            trajs[id(tr)] = tr
        for key, members in groups.items():
            rows = np.flatnonzero(np.isin(who, members))
            if rows.size:
                delta[rows] += sign * _pad(_local_polys(trajs[key], starts[rows], mids[rows]), K)
    neg, t_loc = max_on_intervals(-poly_square_sum(delta), lengths)
    order = np.lexsort((-neg, who))  # per window, the largest −d² first
    first = order[np.r_[True, who[order][1:] != who[order][:-1]]]
    t_star = starts[first] + t_loc[first]
    d_poly = np.sqrt(np.maximum(-neg[first], 0.0))
    ws = who[first]
    t_out[ws] = t_star
    d_out[ws] = d_poly
    # the distance evaluated at t* too, as `min_separation` does (the smaller one counts)
    pos = np.zeros((len(ws), 3))
    for side_trajs, sign in zip(sides, (1.0, -1.0), strict=True):
        groups = {}
        for m, w in enumerate(ws.tolist()):
            groups.setdefault(id(side_trajs[w]), []).append(m)
        for ms in groups.values():
            pos[ms] += sign * side_trajs[int(ws[ms[0]])].evaluate(t_star[ms])
    d_out[ws] = np.minimum(d_out[ws], np.linalg.norm(pos, axis=1))
    return d_out, t_out


def pair_windows(a: PiecewisePolynomial, b: PiecewisePolynomial, swept_a: SweptBoxes,
                 swept_b: SweptBoxes, threshold_m: float) -> tuple[list[tuple[float, float]],
                                                                   float]:
    """(windows, bound): the merged time windows in which the swept boxes of a and b come
    within threshold_m of each other, and the boxes' lower bound on the distance elsewhere
    (inf when there is no elsewhere)."""
    on = ((swept_a.t_lo_s[:, None] <= swept_b.t_hi_s[None, :])
          & (swept_b.t_lo_s[None, :] <= swept_a.t_hi_s[:, None]))
    ia, ib = np.nonzero(on)
    gaps = box_gap_m(swept_a.lo_m[ia], swept_a.hi_m[ia], swept_b.lo_m[ib], swept_b.hi_m[ib])
    near = gaps < threshold_m
    bound = float(np.min(gaps[~near])) if np.any(~near) else float("inf")
    if not np.any(near):
        return [], bound
    t_first = min(a.t0_s, b.t0_s)
    t_last = max(a.end_time_s, b.end_time_s)
    lo = np.clip(np.maximum(swept_a.t_lo_s[ia[near]], swept_b.t_lo_s[ib[near]]),
                 t_first, t_last)
    hi = np.clip(np.minimum(swept_a.t_hi_s[ia[near]], swept_b.t_hi_s[ib[near]]),
                 t_first, t_last)
    order = np.argsort(lo, kind="stable")
    windows = []
    w_lo, w_hi = lo[order[0]], hi[order[0]]
    for k in order[1:].tolist():
        if lo[k] <= w_hi:
            w_hi = max(w_hi, hi[k])
            continue
        windows.append((float(w_lo), float(w_hi)))
        w_lo, w_hi = lo[k], hi[k]
    windows.append((float(w_lo), float(w_hi)))
    return windows, bound


def pairs_min_separation(pairs: list[tuple[PiecewisePolynomial, PiecewisePolynomial,
                                           SweptBoxes, SweptBoxes, float]]
                         ) -> list[tuple[float, float, float]]:
    """`deconflict.pair_min_separation` for many (a, b, swept_a, swept_b, threshold_m) at
    once: per pair (d, t, bound), all windows solved in one batch."""
    items, owner, bounds = [], [], []
    for p, (a, b, sa, sb, thr) in enumerate(pairs):
        windows, bound = pair_windows(a, b, sa, sb, thr)
        bounds.append(bound)
        for lo, hi in windows:
            items.append((a, b, lo, hi))
            owner.append(p)
    d, t = min_separation_windows(items)
    out = [(float("inf"), float("nan"), bd) for bd in bounds]
    for w, p in enumerate(owner):
        if d[w] < out[p][0]:
            out[p] = (float(d[w]), float(t[w]), bounds[p])
    return out
