"""3-D A* on a voxel grid (26-connected) and line-of-sight pruning.

Moves cost their Euclidean length in voxels (1, √2, √3). A diagonal move is allowed only when
every voxel of the 2×2(×2) block it crosses is free (no corner cutting), so the bounding box of
any two consecutive path voxels is free. The heuristic is the 3-D octile distance, which is
exact on an empty grid and therefore admissible and consistent.

Line-of-sight pruning keeps a path vertex only where the straight segment from the previous kept
vertex would leave free space; a segment counts as free when every voxel of its supercover (all
cubes the closed segment touches, including those met only at an edge or corner) is free, so
the pruned polyline stays inside free cubes exactly, not only at samples.
"""

from __future__ import annotations

import numpy as np

from planning_core._jit import kernel, njit
from planning_core.errors import NoPathError
from planning_core.occupancy import VoxelGrid


def _moves() -> np.ndarray:
    out = []
    for dx in (-1, 0, 1):
        for dy in (-1, 0, 1):
            for dz in (-1, 0, 1):
                if dx or dy or dz:
                    out.append((dx, dy, dz))
    return np.array(out, dtype=np.int64)


_MOVES = _moves()


def _need(moves: np.ndarray) -> np.ndarray:
    """need[m]: bit mask of the moves whose voxels the block crossed by move m holds (the
    sub-steps of m, m itself included): no corner cutting means all of them must be free."""
    index = {tuple(int(c) for c in mv): k for k, mv in enumerate(moves)}
    out = np.zeros(len(moves), dtype=np.int64)
    for k, (dx, dy, dz) in enumerate(moves):
        for ax in range(2 if dx else 1):
            for ay in range(2 if dy else 1):
                for az in range(2 if dz else 1):
                    if ax or ay or az:
                        out[k] |= 1 << index[(ax * int(dx), ay * int(dy), az * int(dz))]
    return out


_NEED = _need(_MOVES)


@njit(cache=True)
def _octile(dx: float, dy: float, dz: float) -> float:
    a = abs(dx)
    b = abs(dy)
    c = abs(dz)
    hi = max(a, b, c)
    lo = min(a, b, c)
    mid = a + b + c - hi - lo
    return (1.7320508075688772 - 1.4142135623730951) * lo \
        + (1.4142135623730951 - 1.0) * mid + hi


@njit(cache=True)
def _astar(occ: np.ndarray, start: np.ndarray, goal: np.ndarray, moves: np.ndarray,
           need: np.ndarray) -> tuple[np.ndarray, int]:
    """A* from voxel `start` to `goal` (3,) on `occ`; moves (26, 3) and need (26,) the bit
    masks of `_NEED`. Returns (path (M, 3), expanded count); an empty path when unreachable.

    Flat voxel indices; one byte per voxel holds the state (0 unseen, else 1 + the move that
    reached it, 27 for the start, + 128 once expanded), so the parent is the voxel one move
    back and no parent array is needed. The search itself (`_search`) runs on a 4-ary heap of
    fixed capacity and returns when it may overflow; the heap grows here and the search resumes
    (arrays rebound inside the hot loop cost numba a reference count per use: half the time)."""
    nx, ny, nz = occ.shape
    n = nx * ny * nz
    flat = occ.reshape(n)
    syz = ny * nz
    n_moves = moves.shape[0]
    off = np.empty(n_moves, dtype=np.int64)
    cost = np.empty(n_moves)
    for m in range(n_moves):
        off[m] = moves[m, 0] * syz + moves[m, 1] * nz + moves[m, 2]
        nnz = (moves[m, 0] != 0) + (moves[m, 1] != 0) + (moves[m, 2] != 0)
        cost[m] = 1.0 if nnz == 1 else (1.4142135623730951 if nnz == 2
                                        else 1.7320508075688772)
    start_mark = n_moves + 1
    closed = 128
    # g is only read where mark says it was written: no O(n) fill (filling 2 × 12.5 MB took
    # 7 of the 9 ms of a forest search that expands ~500 voxels)
    g = np.empty(n)
    mark = np.zeros(n, dtype=np.uint8)
    s = (start[0] * ny + start[1]) * nz + start[2]
    t = (goal[0] * ny + goal[1]) * nz + goal[2]
    hk = np.empty(4096)
    hv = np.empty(4096, dtype=np.int64)
    g[s] = 0.0
    mark[s] = start_mark
    hk[0] = _octile(start[0] - goal[0], start[1] - goal[1], start[2] - goal[2])
    hv[0] = s
    size = 1
    hk[size:size + 4] = np.inf  # sentinels after the last entry: no bounds tests on children
    expanded = 0
    while True:
        size, expanded, done = _search(flat, nx, ny, nz, t, goal[0], goal[1], goal[2], moves,
                                       need, off, cost, g, mark, hk, hv, size, expanded)
        if done:
            break
        nk = np.empty(2 * hk.shape[0])
        nv = np.empty(2 * hv.shape[0], dtype=np.int64)
        nk[:size + 4] = hk[:size + 4]
        nv[:size] = hv[:size]
        hk = nk
        hv = nv
    if mark[t] < closed:
        return np.zeros((0, 3), dtype=np.int64), expanded
    length = 1
    u = t
    while mark[u] - closed != start_mark:
        u -= off[mark[u] - closed - 1]
        length += 1
    out = np.empty((length, 3), dtype=np.int64)
    u = t
    for k in range(length - 1, -1, -1):
        out[k, 0] = u // syz
        out[k, 1] = (u // nz) % ny
        out[k, 2] = u % nz
        if k:
            u -= off[mark[u] - closed - 1]
    return out, expanded


@njit(cache=True)
def _search(flat: np.ndarray, nx: int, ny: int, nz: int, t: int, gx: int, gy: int, gz: int,
            moves: np.ndarray, need: np.ndarray, off: np.ndarray, cost: np.ndarray,
            g: np.ndarray, mark: np.ndarray, hk: np.ndarray, hv: np.ndarray, size: int,
            expanded: int) -> tuple[int, int, bool]:
    """The A* loop of `_astar` on its state (g, mark, the heap hk/hv of `size` entries).
    Returns (size, expanded, done): done False when the heap may not hold one more
    expansion's pushes (grow it and call again)."""
    syz = ny * nz
    n_moves = moves.shape[0]
    closed = 128
    cap = hk.shape[0]
    while size > 0:
        if size + n_moves + 4 > cap:
            return size, expanded, False
        # pop the smallest key (a 4-ary heap, inline: no call per step, half a binary heap's
        # levels; the smallest child picked without branches, which the sentinels allow)
        u = hv[0]
        size -= 1
        key = hk[size]
        val = hv[size]
        hk[size] = np.inf
        i = 0
        while True:
            c = 4 * i + 1
            if c >= size:
                break
            a = c + (hk[c + 1] < hk[c])
            b = c + 2 + (hk[c + 3] < hk[c + 2])
            c = b if hk[b] < hk[a] else a
            if hk[c] >= key:
                break
            hk[i] = hk[c]
            hv[i] = hv[c]
            i = c
        hk[i] = key
        hv[i] = val
        if mark[u] >= closed:
            continue
        mark[u] += closed
        expanded += 1
        if u == t:
            return size, expanded, True
        ux = u // syz
        uy = (u // nz) % ny
        uz = u % nz
        # which of the 26 neighbours are free voxels of the grid (one look-up each): a move
        # is allowed when every voxel of the block it crosses is, i.e. need[m] ⊆ free;
        # away from the grid's faces no bounds tests
        free = 0
        if 0 < ux < nx - 1 and 0 < uy < ny - 1 and 0 < uz < nz - 1:
            for m in range(n_moves):
                free |= (1 - flat[u + off[m]]) << m  # no branch to mispredict
        else:
            for m in range(n_moves):
                vx = ux + moves[m, 0]
                vy = uy + moves[m, 1]
                vz = uz + moves[m, 2]
                if vx < 0 or vy < 0 or vz < 0 or vx >= nx or vy >= ny or vz >= nz:
                    continue
                if not flat[u + off[m]]:
                    free |= 1 << m
        gu = g[u]
        for m in range(n_moves):
            if (free & need[m]) != need[m]:
                continue
            v = u + off[m]
            mv = mark[v]
            if mv >= closed:
                continue
            ng = gu + cost[m]
            if mv == 0 or ng < g[v] - 1e-12:
                g[v] = ng
                mark[v] = m + 1
                f = ng + _octile(ux + moves[m, 0] - gx, uy + moves[m, 1] - gy,
                                 uz + moves[m, 2] - gz)
                # ties on f go to the deeper node (larger g) through a tiny key offset
                key = f - 1e-9 * ng
                i = size
                size += 1
                hk[size + 3] = np.inf
                while i > 0:
                    p = (i - 1) // 4
                    if hk[p] <= key:
                        break
                    hk[i] = hk[p]
                    hv[i] = hv[p]
                    i = p
                hk[i] = key
                hv[i] = v
    return size, expanded, True


@njit(cache=True, inline="always")
def _blocked(occ: np.ndarray, x: int, y: int, z: int) -> bool:
    """True when voxel (x, y, z) is outside the grid or occupied (inlined by numba: a call per
    voxel of a sight line cost a reference count of `occ` each, 60 % of the pruning)."""
    nx, ny, nz = occ.shape
    return x < 0 or y < 0 or z < 0 or x >= nx or y >= ny or z >= nz or occ[x, y, z]


@njit(cache=True)
def _axis_setup(p: float, q: float) -> tuple[int, int, int, float, float]:
    """Voxel walk set-up on one axis: (cell, end cell, step, t_max, t_delta)."""
    cur = int(np.floor(p))
    end = int(np.floor(q))
    d = q - p
    if d > 0:
        return cur, end, 1, (cur + 1 - p) / d, 1.0 / d
    if d < 0:
        return cur, end, -1, (cur - p) / d, -1.0 / d
    return cur, end, 0, np.inf, np.inf


@njit(cache=True)
def supercover(occ: np.ndarray, p: np.ndarray, q: np.ndarray, out: np.ndarray
               ) -> tuple[int, bool]:
    """Walk the voxels the closed segment p→q touches (grid units); write them into `out`.

    The walk starts in p's voxel and stops in q's voxel (floor): an endpoint lying on a face,
    edge or corner belongs to the closed cube of its own voxel, so the cube across that face is
    not counted (a goal exactly radius_m from an obstacle stays reachable).

    Returns (count, free): count voxels written (capped at out's length), free is False as soon
    as one touched voxel is occupied or outside the grid. Scalars only: no allocation per step.
    """
    c0, e0, s0, m0, d0 = _axis_setup(p[0], q[0])
    c1, e1, s1, m1, d1 = _axis_setup(p[1], q[1])
    c2, e2, s2, m2, d2 = _axis_setup(p[2], q[2])
    count = 0
    cap = out.shape[0]
    while True:
        if _blocked(occ, c0, c1, c2):
            return count, False
        if count < cap:
            out[count, 0] = c0
            out[count, 1] = c1
            out[count, 2] = c2
            count += 1
        # the walk ends in q's own voxel (floor): a q on a face of that closed cube only
        # touches the neighbour at q itself, which the cube already holds
        if c0 == e0 and c1 == e1 and c2 == e2:
            return count, True
        t_min = min(m0, m1, m2)
        if t_min > 1.0:
            return count, True
        if t_min >= 1.0 - 1e-12:
            # the next crossing is at q itself (q on a face, edge or corner): of the cubes
            # meeting there only q's own voxel matters, when it is the neighbour stepped into
            g0 = e0 - c0
            g1 = e1 - c1
            g2 = e2 - c2
            if ((g0 == 0 or g0 == s0) and (g1 == 0 or g1 == s1)
                    and (g2 == 0 or g2 == s2)):
                if _blocked(occ, e0, e1, e2):
                    return count, False
                if count < cap:
                    out[count, 0] = e0
                    out[count, 1] = e1
                    out[count, 2] = e2
                    count += 1
                return count, True
        t0 = m0 - t_min <= 1e-12
        t1 = m1 - t_min <= 1e-12
        t2 = m2 - t_min <= 1e-12
        # a crossing at an edge or corner also touches the voxels of every sub-step
        for mask in range(1, 7):
            b0 = (mask & 1) != 0
            b1 = (mask & 2) != 0
            b2 = (mask & 4) != 0
            if (b0 and not t0) or (b1 and not t1) or (b2 and not t2):
                continue
            if _blocked(occ, c0 + (s0 if b0 else 0), c1 + (s1 if b1 else 0),
                        c2 + (s2 if b2 else 0)):
                return count, False
        if t0:
            c0 += s0
            m0 += d0
        if t1:
            c1 += s1
            m1 += d1
        if t2:
            c2 += s2
            m2 += d2


def astar(grid: VoxelGrid, start_m: np.ndarray, goal_m: np.ndarray) -> np.ndarray:
    """Shortest 26-connected voxel path (M, 3) int from the start voxel to the goal voxel.

    Raises NoPathError when start or goal voxel is occupied or no path exists.
    """
    s = grid.index_of(np.asarray(start_m, float).reshape(1, 3))[0]
    t = grid.index_of(np.asarray(goal_m, float).reshape(1, 3))[0]
    for name, idx in (("start", s), ("goal", t)):
        if not grid.contains_index(idx.reshape(1, 3))[0] or grid.occupied[tuple(idx)]:
            raise NoPathError(
                f"{name} voxel {tuple(int(v) for v in idx)} is not free at this resolution: the "
                f"{name} keeps radius_m of clearance but not a whole free voxel around it"
            )
    path, _ = _astar(_occ(grid), s.astype(np.int64), t.astype(np.int64), _MOVES, _NEED)
    if len(path) == 0:
        raise NoPathError("no collision-free path between start and goal")
    out: np.ndarray = path
    return out


def _occ(grid: VoxelGrid) -> np.ndarray:
    """The occupancy array as the kernels take it: C-contiguous bool (no copy when it is)."""
    return np.ascontiguousarray(grid.occupied, dtype=np.bool_)


def _to_grid_units(grid: VoxelGrid, points_m: np.ndarray) -> np.ndarray:
    units: np.ndarray = (np.asarray(points_m, float) - grid.origin_m) / grid.resolution_m
    return units


def segment_is_free(grid: VoxelGrid, a_m: np.ndarray, b_m: np.ndarray) -> bool:
    """True when the whole closed segment a→b lies in free voxel cubes."""
    buf = np.empty((1, 3), dtype=np.int64)
    _, free = supercover(_occ(grid), _to_grid_units(grid, a_m).reshape(3),
                         _to_grid_units(grid, b_m).reshape(3), buf)
    return bool(free)


def prune_path(grid: VoxelGrid, path_idx: np.ndarray, start_m: np.ndarray,
               goal_m: np.ndarray) -> np.ndarray:
    """Line-of-sight pruning of a voxel path; returns the polyline (K, 3) metres, start → goal.

    From each kept point, the next kept point is the farthest later path point still in line
    of sight (the whole closed segment in free voxel cubes).
    """
    if len(path_idx) == 1:  # start and goal in one voxel: its cube holds the segment
        return np.array([start_m, goal_m], dtype=float)
    pts = grid.centers(path_idx)
    pts[0] = start_m
    pts[-1] = goal_m
    kept = _prune(_occ(grid), np.ascontiguousarray(_to_grid_units(grid, pts)))
    polyline: np.ndarray = pts[kept]
    return polyline


@njit(cache=True)
def _prune(occ: np.ndarray, units: np.ndarray) -> np.ndarray:
    """Indices of the kept points of `units` (M, 3) grid units (numba: the same greedy walk
    in Python cost ~0.2 ms per vehicle per 100 sight tests)."""
    n = units.shape[0]
    kept = np.empty(n, dtype=np.int64)
    kept[0] = 0
    count = 1
    buf = np.empty((1, 3), dtype=np.int64)
    anchor = 0
    i = 1
    while i < n:
        j = i
        while j + 1 < n and supercover(occ, units[anchor], units[j + 1], buf)[1]:
            j += 1
        kept[count] = j
        count += 1
        anchor = j
        i = j + 1
    return kept[:count]


def voxel_walk(grid: VoxelGrid, polyline_m: np.ndarray) -> np.ndarray:
    """Supercover voxels (M, 3) of a free polyline, in order, duplicates removed."""
    units = np.ascontiguousarray(_to_grid_units(grid, polyline_m))
    occ = _occ(grid)
    chunks = []
    for a, b in zip(units[:-1], units[1:], strict=True):
        cap = int(np.sum(np.abs(np.floor(b) - np.floor(a)))) + 4
        buf = np.empty((cap, 3), dtype=np.int64)
        count, free = supercover(occ, a, b, buf)
        if not free:
            raise NoPathError("pruned path leaves free space (internal error)")
        chunks.append(buf[:count])
    walk = np.concatenate(chunks)
    keep = np.ones(len(walk), bool)
    keep[1:] = np.any(walk[1:] != walk[:-1], axis=1)
    return walk[keep]


def path_length_m(polyline_m: np.ndarray) -> float:
    """Length of a polyline (K, 3), metres."""
    return float(np.sum(np.linalg.norm(np.diff(polyline_m, axis=0), axis=1)))


# compiled entry points called from Python: ahead of time when built (planning_core._jit)
_astar = kernel("astar___astar", _astar)
supercover = kernel("astar__supercover", supercover)
_prune = kernel("astar___prune", _prune)
