"""Time allocation along a polyline, and the stop-and-go trajectory that always certifies.

`initial_durations`: the initial guess of STO's piece times. The seed's eq. (4.30), length /
v_max, ignores that the vehicle starts and ends at rest: a 0.2 m first piece got 0.05 s, and the
rest-to-rest MINCO curve through it started with accelerations of hundreds of m/s², from which
L-BFGS stopped after a few iterations in a poor local minimum (a 16 m straight flight at
6 m/s came out 0.19 m outside its corridor). Here the times follow a trapezoidal speed profile
(accelerate at a_max from rest up to v_max, cruise, brake to rest) along the whole polyline;
in the cruise phase a piece gets length / v_max exactly, as in the seed.

`stop_and_go`: each piece a rest-to-rest minimum-jerk quintic along its straight segment,
p(t) = a + (b − a)·(10 s³ − 15 s⁴ + 6 s⁵), s = t/T. It never leaves the segment, so when every
segment lies in its polytope the trajectory lies in the corridor exactly, and with
T ≥ max(15 L / (8 v_max), √(10 L / (√3 a_max))) its speed and acceleration are within limits:
the last resort of the repair, and the plan of a move inside one voxel.
"""

from __future__ import annotations

import numpy as np

from planning_core.trajectory import PiecewisePolynomial

MIN_PIECE_TIME_S = 0.05
"""Shortest piece of an initial guess or of a stop-and-go trajectory (a hover), seconds."""

PEAK_SPEED = 15.0 / 8.0  # max |ds/dτ| of 10τ³ − 15τ⁴ + 6τ⁵ on [0, 1]
PEAK_ACCEL = 10.0 / np.sqrt(3.0)  # max |d²s/dτ²|


def trapezoid_times(arc_m: np.ndarray, v_max: float, a_max: float) -> np.ndarray:
    """Times (K,) s at arc lengths arc_m (K,) m (ascending from 0) of a rest-to-rest trapezoidal
    (or triangular) speed profile with limits v_max (m/s) and a_max (m/s²)."""
    total = float(arc_m[-1])
    ramp = min(v_max * v_max / (2.0 * a_max), 0.5 * total)  # length of each ramp
    peak = np.sqrt(2.0 * a_max * ramp)
    t_ramp = peak / a_max if peak > 0 else 0.0
    cruise = total - 2.0 * ramp
    t_total = 2.0 * t_ramp + (cruise / peak if peak > 0 else 0.0)
    s = np.asarray(arc_m, float)
    t = np.where(s <= ramp, np.sqrt(2.0 * np.maximum(s, 0.0) / a_max),
                 t_ramp + (s - ramp) / max(peak, 1e-300))
    braking = s > total - ramp
    t[braking] = t_total - np.sqrt(2.0 * np.maximum(total - s[braking], 0.0) / a_max)
    times: np.ndarray = t
    return times


def initial_durations(points_m: np.ndarray, v_max: float, a_max: float) -> np.ndarray:
    """Piece times (N,) s for the polyline points_m (N+1, 3): the trapezoidal profile's times
    between consecutive points, each at least MIN_PIECE_TIME_S."""
    lengths = np.linalg.norm(np.diff(points_m, axis=0), axis=1)
    arc = np.concatenate(([0.0], np.cumsum(lengths)))
    if arc[-1] <= 0.0:
        return np.full(len(lengths), MIN_PIECE_TIME_S)
    return np.maximum(np.diff(trapezoid_times(arc, v_max, a_max)), MIN_PIECE_TIME_S)


def rest_to_rest_time(length_m: np.ndarray, v_max: float, a_max: float) -> np.ndarray:
    """Shortest duration (s) of the rest-to-rest quintic over length_m that keeps speed ≤ v_max
    and acceleration ≤ a_max (with 1e-6 relative slack inside), at least MIN_PIECE_TIME_S."""
    L = np.asarray(length_m, float)
    T = np.maximum(PEAK_SPEED * L / v_max, np.sqrt(PEAK_ACCEL * L / a_max)) * (1.0 + 1e-6)
    durations: np.ndarray = np.maximum(T, MIN_PIECE_TIME_S)
    return durations


def stop_and_go(points_m: np.ndarray, v_max: float, a_max: float, t0_s: float = 0.0,
                stretch: float = 1.0) -> PiecewisePolynomial:
    """Rest-to-rest quintic along each segment of points_m (N+1, 3), N pieces, each
    `stretch` (≥ 1) times its shortest duration within the limits."""
    pts = np.asarray(points_m, float)
    delta = np.diff(pts, axis=0)  # (N, 3)
    T = rest_to_rest_time(np.linalg.norm(delta, axis=1), v_max, a_max) * stretch
    coeffs = np.zeros((len(delta), 3, 6))
    coeffs[:, :, 0] = pts[:-1]
    coeffs[:, :, 3] = 10.0 * delta / T[:, None] ** 3
    coeffs[:, :, 4] = -15.0 * delta / T[:, None] ** 4
    coeffs[:, :, 5] = 6.0 * delta / T[:, None] ** 5
    return PiecewisePolynomial(T, coeffs, t0_s)


# STO's time weight from the route's shape (see `route_sto_weights`)
TIME_WEIGHT_STRAIGHT = 1.0
TIME_WEIGHT_WINDING = 10.5  # 10 flew forest_dense2 2.1 % slower than GCOPTER (issue 14)
BEND_STRAIGHT_PER_M = 0.02  # Σ(1 − cos θ) per metre of route at or below which it is straight
BEND_WINDING_PER_M = 0.035  # ... at or above which it is winding
PIECE_LENGTH_STRAIGHT_M = 4.0


def route_bend_per_m(polyline_m: np.ndarray) -> float:
    """Σ (1 − cos θ_k) over the turns θ_k of a polyline (K, 3), divided by its length, 1/m
    (a right angle adds 1). Basic IEEE arithmetic only (no BLAS, no libm), so the value —
    and the weights drawn from it — are the same on every machine."""
    d = np.diff(np.asarray(polyline_m, float), axis=0)
    n = np.sqrt(d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1] + d[:, 2] * d[:, 2])
    d, n = d[n > 0], n[n > 0]
    if len(n) < 2:
        return 0.0
    u = d / n[:, None]
    cos = u[:-1, 0] * u[1:, 0] + u[:-1, 1] * u[1:, 1] + u[:-1, 2] * u[1:, 2]
    bend = 0.0
    for c in (1.0 - cos).tolist():  # a fixed-order sum
        bend += c
    length = 0.0
    for x in n.tolist():
        length += x
    return bend / length


def route_sto_weights(polyline_m: np.ndarray) -> tuple[float, float]:
    """STO's time weight and piece length (m) for a route (the pruned path, (K, 3)).

    On a straight route the speed limit binds in the cruise and a larger time weight buys
    little time for much jerk: weight 1, pieces of at most 4 m. On a winding one the time is
    lost in the turns, where a larger weight (10.5) buys speed at moderate jerk, and one piece
    per box (no splitting) gives a smoother curve through them. In between, the weight grows
    linearly with the bend per metre (`route_bend_per_m`).
    """
    bend = route_bend_per_m(polyline_m)
    s = min(max((bend - BEND_STRAIGHT_PER_M) / (BEND_WINDING_PER_M - BEND_STRAIGHT_PER_M),
                0.0), 1.0)
    if s == 0.0:
        return TIME_WEIGHT_STRAIGHT, PIECE_LENGTH_STRAIGHT_M
    return TIME_WEIGHT_STRAIGHT + s * (TIME_WEIGHT_WINDING - TIME_WEIGHT_STRAIGHT), 1e6
