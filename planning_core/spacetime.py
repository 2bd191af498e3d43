"""Space-time A* for one vehicle among moving obstacles (the search of prioritised planning).

The state is (lattice point, time step): the lattice is anchored at the vehicle's start with
spacing `cell_m` (a multiple of the voxel size), one step lasts `step_s`, and a step either
waits or moves to one of the 18 neighbours that change at most two coordinates (a cube
diagonal would be √(3/2) times faster than a face diagonal). A move is free of the map when
every voxel of the bounding box of its two end voxels is free (the summed-volume table answers
in O(1)), and free of the others when the *spatial* distance between the moved segment and
each other vehicle's chord over the same step is at least required + `buffer_m` — stricter
than the time-synchronised distance, and what lets `separation.py` put a separating plane
between the two per step. The others are sampled at the step times, waiting at their starts
before departure and hovering at their goals after arrival. The goal is entered by one last
move from a lattice point within √2 cells of it, and only from the step after which no other
comes near it again. The first move from rest and the last move into the goal take
RAMP_STEPS steps (the vehicle accelerates from rest and brakes to rest). Cost: arrival time
in steps (a wait costs one step like a move), ties broken towards shorter paths (1e-3 per
cell). Budgets are counts (nodes, horizon), never clocks.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from planning_core.occupancy import VoxelGrid
from planning_core.trajectory import PiecewisePolynomial

MAX_NODES = 100_000  # nodes generated per search (a count budget)
RAMP_STEPS = 2  # steps of the first move from rest and the last into the goal (1 or 2)


@dataclass(frozen=True)
class SpaceTimePath:
    """A timed lattice path: points (K+1, 3) m at steps (K+1,) int (step 0 = `t_base_s`)."""

    points_m: np.ndarray
    steps: np.ndarray
    t_base_s: float
    step_s: float
    expanded: int


def sample_others(trajs: list[PiecewisePolynomial], t_base_s: float, step_s: float,
                  n_steps: int) -> np.ndarray:
    """Positions (n_steps, M, 3) of each trajectory at t_base + k·step_s (waits and hovers
    included)."""
    t = t_base_s + step_s * np.arange(n_steps)
    if not trajs:
        return np.zeros((n_steps, 0, 3))
    return np.stack([tr.evaluate(t) for tr in trajs], axis=1)


@njit(cache=True)
def _box_free(S: np.ndarray, lo0: int, lo1: int, lo2: int, hi0: int, hi1: int,
              hi2: int) -> bool:
    nx, ny, nz = S.shape[0] - 1, S.shape[1] - 1, S.shape[2] - 1
    if lo0 < 0 or lo1 < 0 or lo2 < 0 or hi0 >= nx or hi1 >= ny or hi2 >= nz:
        return False
    b0, b1, b2 = hi0 + 1, hi1 + 1, hi2 + 1
    n = (S[b0, b1, b2] - S[lo0, b1, b2] - S[b0, lo1, b2] - S[b0, b1, lo2]
         + S[lo0, lo1, b2] + S[lo0, b1, lo2] + S[b0, lo1, lo2] - S[lo0, lo1, lo2])
    return bool(n == 0)


@njit(cache=True)
def _voxel(p: np.ndarray, origin: np.ndarray, res: float) -> tuple[int, int, int]:
    return (int(np.floor((p[0] - origin[0]) / res)), int(np.floor((p[1] - origin[1]) / res)),
            int(np.floor((p[2] - origin[2]) / res)))


@njit(cache=True)
def _move_free_static(S: np.ndarray, origin: np.ndarray, res: float, p: np.ndarray,
                      q: np.ndarray) -> bool:
    a0, a1, a2 = _voxel(p, origin, res)
    b0, b1, b2 = _voxel(q, origin, res)
    return _box_free(S, min(a0, b0), min(a1, b1), min(a2, b2), max(a0, b0), max(a1, b1),
                     max(a2, b2))


@njit(cache=True)
def segment_distance(p0: np.ndarray, p1: np.ndarray, q0: np.ndarray, q1: np.ndarray
                     ) -> float:
    """Euclidean distance between segments [p0, p1] and [q0, q1] (Ericson's closest points)."""
    d1 = p1 - p0
    d2 = q1 - q0
    r = p0 - q0
    a = d1 @ d1
    e = d2 @ d2
    f = d2 @ r
    eps = 1e-18
    if a <= eps and e <= eps:
        s = 0.0
        t = 0.0
    elif a <= eps:
        s = 0.0
        t = min(max(f / e, 0.0), 1.0)
    else:
        c = d1 @ r
        if e <= eps:
            t = 0.0
            s = min(max(-c / a, 0.0), 1.0)
        else:
            b = d1 @ d2
            den = a * e - b * b
            s = min(max((b * f - c * e) / den, 0.0), 1.0) if den > eps else 0.0
            t = (b * s + f) / e
            if t < 0.0:
                t = 0.0
                s = min(max(-c / a, 0.0), 1.0)
            elif t > 1.0:
                t = 1.0
                s = min(max((b - c) / a, 0.0), 1.0)
    d = (p0 + d1 * s) - (q0 + d2 * t)
    return float(np.sqrt(d @ d))


@njit(cache=True)
def _dyn_free(P: np.ndarray, req: np.ndarray, k: int, p: np.ndarray, q: np.ndarray,
              reach: float) -> bool:
    """Segment p→q during step k keeps its required distance from every other's chord."""
    K = P.shape[0]
    k0 = min(k, K - 1)
    k1 = min(k + 1, K - 1)
    for j in range(P.shape[1]):
        a = P[k0, j]
        b = P[k1, j]
        dx = p - a
        if np.sqrt(dx @ dx) > req[j] + reach:
            continue
        if segment_distance(p, q, a, b) < req[j]:
            return False
    return True


@njit(cache=True)
def _near(P: np.ndarray, req: np.ndarray, k: int, p: np.ndarray, reach: float,
          out: np.ndarray) -> int:
    """Others (indices into out[:n], n returned) whose position at step k is within
    req + reach of p — the only ones `_dyn_free` can find too close from p."""
    K = P.shape[0]
    k0 = min(k, K - 1)
    n = 0
    for j in range(P.shape[1]):
        dx = p - P[k0, j]
        if np.sqrt(dx @ dx) <= req[j] + reach:
            out[n] = j
            n += 1
    return n


@njit(cache=True)
def _dyn_free_among(P: np.ndarray, req: np.ndarray, k: int, p: np.ndarray, q: np.ndarray,
                    idx: np.ndarray, n: int) -> bool:
    """`_dyn_free` over the others idx[:n] only (those `_near` kept for p at step k)."""
    K = P.shape[0]
    k0 = min(k, K - 1)
    k1 = min(k + 1, K - 1)
    for m in range(n):
        j = idx[m]
        if segment_distance(p, q, P[k0, j], P[k1, j]) < req[j]:
            return False
    return True


@njit(cache=True)
def _heap_push(keys: np.ndarray, vals: np.ndarray, size: int, key: float, val: int
               ) -> int:
    i = size
    keys[i] = key
    vals[i] = val
    while i > 0:
        parent = (i - 1) >> 1
        if keys[parent] < keys[i] or (keys[parent] == keys[i] and vals[parent] <= vals[i]):
            break
        keys[i], keys[parent] = keys[parent], keys[i]
        vals[i], vals[parent] = vals[parent], vals[i]
        i = parent
    return size + 1


@njit(cache=True)
def _heap_pop(keys: np.ndarray, vals: np.ndarray, size: int) -> tuple[int, int]:
    val = vals[0]
    size -= 1
    keys[0] = keys[size]
    vals[0] = vals[size]
    i = 0
    while True:
        left = 2 * i + 1
        if left >= size:
            break
        c = left
        right = left + 1
        if right < size and (keys[right] < keys[left]
                             or (keys[right] == keys[left] and vals[right] < vals[left])):
            c = right
        if keys[i] < keys[c] or (keys[i] == keys[c] and vals[i] <= vals[c]):
            break
        keys[i], keys[c] = keys[c], keys[i]
        vals[i], vals[c] = vals[c], vals[i]
        i = c
    return val, size


@njit(cache=True)
def steps_to(d: np.ndarray, cell: float) -> float:
    """Lower bound on the steps from offset d (3,) m to the goal: 18-neighbour moves (each
    changes at most two coordinates by one cell), then the last move (≥ 1 step)."""
    a = np.sort(np.abs(d) / cell)
    need = max(np.ceil(a[2] - 1e-9), np.ceil(0.5 * (a[0] + a[1] + a[2]) - 1e-9))
    return float(max(1.0, need) + RAMP_STEPS - 1)


@njit(cache=True)
def _search(S: np.ndarray, origin: np.ndarray, res: float, start: np.ndarray,
            goal: np.ndarray, cell: float, lo_i: np.ndarray, n_lat: np.ndarray, P: np.ndarray,
            req: np.ndarray, k_depart: int, k_goal_ok: int, k_max: int, max_nodes: int
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, int, int]:
    """Returns (node cells (n, 3) int, node steps, parents, path lengths, goal node or -1,
    nodes generated)."""
    nx, ny, nz = n_lat[0], n_lat[1], n_lat[2]
    n_cells = nx * ny * nz
    seen = np.zeros((k_max + 2 + RAMP_STEPS) * n_cells, dtype=np.bool_)
    node_c = np.empty((max_nodes, 3), dtype=np.int64)
    node_k = np.empty(max_nodes, dtype=np.int64)
    node_par = np.empty(max_nodes, dtype=np.int64)
    node_len = np.empty(max_nodes, dtype=np.float64)
    node_goal = np.zeros(max_nodes, dtype=np.bool_)
    node_rest = np.zeros(max_nodes, dtype=np.bool_)
    node_rest[0] = True
    near0 = np.empty(P.shape[1], dtype=np.int64)
    near1 = np.empty(P.shape[1], dtype=np.int64)
    keys = np.empty(max_nodes, dtype=np.float64)
    vals = np.empty(max_nodes, dtype=np.int64)
    size = 0
    reach = 2.0 * cell + 1e-9
    # the start node: lattice index of the start itself
    s0, s1, s2 = -lo_i[0], -lo_i[1], -lo_i[2]
    node_c[0, 0] = s0
    node_c[0, 1] = s1
    node_c[0, 2] = s2
    node_k[0] = k_depart
    node_par[0] = -1
    node_len[0] = 0.0
    n_nodes = 1
    seen[k_depart * n_cells + (s0 * ny + s1) * nz + s2] = True
    h0 = steps_to(goal - start, cell)
    size = _heap_push(keys, vals, size, k_depart + h0, 0)
    goal_node = -1
    p = np.empty(3)
    q = np.empty(3)
    while size > 0:
        cur, size = _heap_pop(keys, vals, size)
        if node_goal[cur]:
            goal_node = cur
            break
        c0, c1, c2 = node_c[cur, 0], node_c[cur, 1], node_c[cur, 2]
        k = node_k[cur]
        if k >= k_max:
            continue
        p[0] = start[0] + (c0 + lo_i[0]) * cell
        p[1] = start[1] + (c1 + lo_i[1]) * cell
        p[2] = start[2] + (c2 + lo_i[2]) * cell
        n0 = _near(P, req, k, p, reach, near0)
        n1 = _near(P, req, k + 1, p, reach, near1)
        # the last move into the goal
        gp = goal - p
        if (gp @ gp <= 2.0 * cell * cell + 1e-9 and k + RAMP_STEPS >= k_goal_ok
                and n_nodes < max_nodes):
            free = (_move_free_static(S, origin, res, p, goal)
                    and _dyn_free_among(P, req, k, p, goal, near0, n0)
                    and (RAMP_STEPS < 2 or _dyn_free_among(P, req, k + 1, p, goal, near1, n1)))
            if free:
                d = goal - p
                node_c[n_nodes, 0] = c0
                node_c[n_nodes, 1] = c1
                node_c[n_nodes, 2] = c2
                node_k[n_nodes] = k + RAMP_STEPS
                node_par[n_nodes] = cur
                node_goal[n_nodes] = True
                node_len[n_nodes] = node_len[cur] + np.sqrt(d @ d) / cell
                size = _heap_push(keys, vals, size,
                                  k + RAMP_STEPS + 1e-3 * node_len[n_nodes], n_nodes)
                n_nodes += 1
        for d0 in range(-1, 2):
            for d1 in range(-1, 2):
                for d2 in range(-1, 2):
                    if d0 * d0 + d1 * d1 + d2 * d2 > 2:
                        continue  # no cube diagonals: every move's speed ≤ cell·√2 / step
                    m0, m1, m2 = c0 + d0, c1 + d1, c2 + d2
                    if m0 < 0 or m1 < 0 or m2 < 0 or m0 >= nx or m1 >= ny or m2 >= nz:
                        continue
                    moving = d0 != 0 or d1 != 0 or d2 != 0
                    dur = RAMP_STEPS if (moving and node_rest[cur]) else 1
                    if k + dur > k_max + 1:
                        continue
                    idx = (k + dur) * n_cells + (m0 * ny + m1) * nz + m2
                    if seen[idx]:
                        continue
                    q[0] = p[0] + d0 * cell
                    q[1] = p[1] + d1 * cell
                    q[2] = p[2] + d2 * cell
                    if moving and not _move_free_static(S, origin, res, p, q):
                        continue
                    if not _dyn_free_among(P, req, k, p, q, near0, n0):
                        continue
                    if dur > 1 and not _dyn_free_among(P, req, k + 1, p, q, near1, n1):
                        continue
                    if n_nodes >= max_nodes:
                        return node_c[:n_nodes], node_k[:n_nodes], node_par[:n_nodes], \
                            node_len[:n_nodes], -1, n_nodes
                    seen[idx] = True
                    step_len = np.sqrt(float(d0 * d0 + d1 * d1 + d2 * d2))
                    node_c[n_nodes, 0] = m0
                    node_c[n_nodes, 1] = m1
                    node_c[n_nodes, 2] = m2
                    node_k[n_nodes] = k + dur
                    node_par[n_nodes] = cur
                    node_rest[n_nodes] = node_rest[cur] and not moving
                    node_len[n_nodes] = node_len[cur] + step_len
                    gq = goal - q
                    h = max(steps_to(gq, cell), float(k_goal_ok - (k + dur)))
                    eu = np.sqrt(gq @ gq) / cell
                    key = k + dur + h + 1e-3 * (node_len[n_nodes] + eu)
                    size = _heap_push(keys, vals, size, key, n_nodes)
                    n_nodes += 1
    return node_c[:n_nodes], node_k[:n_nodes], node_par[:n_nodes], node_len[:n_nodes], \
        goal_node, n_nodes


def goal_clear_step(P: np.ndarray, req: np.ndarray, goal_m: np.ndarray) -> int:
    """First step k such that, from step k on, every other's chord keeps req from the goal."""
    if P.shape[1] == 0:
        return 0
    K = P.shape[0]
    bad = np.zeros(K, bool)
    a, b = P[:-1], P[1:]  # (K-1, M, 3)
    ab = b - a
    L2 = np.einsum("kmi,kmi->km", ab, ab)
    t = np.clip(np.einsum("kmi,kmi->km", goal_m - a, ab) / np.maximum(L2, 1e-18), 0.0, 1.0)
    d = np.linalg.norm(a + t[..., None] * ab - goal_m, axis=2)
    bad[:-1] = np.any(d < req[None, :], axis=1)
    bad[-1] = bool(np.any(np.linalg.norm(P[-1] - goal_m, axis=1) < req))
    if bad[-1]:
        return int(K + 1)  # someone ends on the goal: never clear
    hits = np.flatnonzero(bad)
    return int(hits[-1] + 1) if hits.size else 0


def space_time_search(grid: VoxelGrid, summed: np.ndarray, start_m: np.ndarray,
                      goal_m: np.ndarray, others: list[PiecewisePolynomial],
                      required_m: np.ndarray, t_base_s: float, t_depart_s: float,
                      cell_m: float, step_s: float, buffer_m: float, horizon_steps: int,
                      max_nodes: int = MAX_NODES) -> SpaceTimePath | None:
    """Earliest-arrival timed lattice path from start (departing at t_depart_s or later) to
    goal among `others` (each to be kept required_m[j] + buffer_m away); None if none within
    `horizon_steps` after departure or the node budget."""
    start = np.asarray(start_m, float)
    goal = np.asarray(goal_m, float)
    k_depart = int(np.ceil((t_depart_s - t_base_s) / step_s - 1e-9))
    h0 = int(steps_to(goal - start, float(cell_m)))
    k_max = k_depart + h0 + horizon_steps
    t_last = max((o.end_time_s for o in others), default=t_base_s)
    n_samples = max(k_max + 2 + RAMP_STEPS, int(np.ceil((t_last - t_base_s) / step_s)) + 2)
    P = sample_others(others, t_base_s, step_s, n_samples)
    req = np.asarray(required_m, float) + buffer_m
    # waiting at the start before departure must be clear already
    for k in range(k_depart):
        if P.shape[1] and not _dyn_free(P, req, k, start, start, 1e9):
            return None
    k_goal_ok = goal_clear_step(P, req, goal)
    if k_goal_ok > k_max:
        return None
    lo_b, hi_b = grid.origin_m, grid.origin_m + np.asarray(grid.shape) * grid.resolution_m
    lo_i = np.floor((lo_b - start) / cell_m + 1e-9).astype(np.int64)
    hi_i = np.floor((hi_b - start) / cell_m - 1e-9).astype(np.int64)
    n_lat = (hi_i - lo_i + 1).astype(np.int64)
    node_c, node_k, node_par, _, goal_node, n = _search(
        summed, np.asarray(grid.origin_m, float), float(grid.resolution_m), start, goal,
        float(cell_m), lo_i, n_lat, P, req, k_depart, k_goal_ok, k_max, max_nodes)
    if goal_node < 0:
        return None
    pts = [goal]
    steps = [int(node_k[goal_node])]
    cur = int(node_par[goal_node])
    while cur >= 0:
        pts.append(start + (node_c[cur] + lo_i) * cell_m)
        steps.append(int(node_k[cur]))
        cur = int(node_par[cur])
    pts.reverse()
    steps.reverse()
    return SpaceTimePath(np.array(pts), np.array(steps, dtype=np.int64), t_base_s, step_s, n)
