"""Spatio-temporal optimisation (seed §4.2): waypoints q and times T jointly, by L-BFGS.

Objective (4.5):  L = λ_jerk J + λ_time ΣT + λ_c J_c + λ_v J_v + λ_a J_a.
Penalties are sampled K+1 times per piece (s = j/K, trapezoidal weights, mean per piece, summed
over pieces) with exact gradients through the MINCO adjoint. Corridor penalty d = A p − (b − m)
with unit-norm rows, in one of the seed's three forms: L2 Σ[d]₊², L1 Σ[d]₊, log Σlog(1+[d]₊).
Speed and acceleration penalties are [‖v‖ − v_lim]₊² and [‖a‖ − a_lim]₊² with limits tightened
by a small margin, so that the soft optimum lands strictly inside the hard limits.

Time map: instead of the seed's T = exp(τ) we use GCOPTER's rational map
    T = τ²/2 + τ + 1 (τ > 0),   T = 2 / (τ² − 2τ + 2) (τ ≤ 0),
which is C² at τ = 0, maps ℝ onto (0, ∞) and grows only quadratically: a long L-BFGS step
cannot blow a duration up by e^Δτ, which keeps the line search well conditioned.

Adaptive weights: λ_c, λ_v, λ_a start small and grow by `weight_growth` per phase until the
sampled violations fall below tolerance or `max_phases` is reached. Frozen variables (for the
deconfliction re-optimisation) are masks over waypoints and durations.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace

import numpy as np

from planning_core._jit import kernel, njit
from planning_core.errors import PlanningError
from planning_core.lbfgs import _axpy, _direction, _dot, _max_abs, _sub
from planning_core.minco import jerk_cost_grad, propagate_grad, solve_coefficients, to_public

PENALTY_KINDS = {"l2": 0, "l1": 1, "log": 2}
MIN_DURATION_S = 1e-3
# Iterate guards: a piece lasts at most this many times the initial guess's total time (plus
# MAX_DURATION_PAD_S), and waypoints stay within WAYPOINT_PAD_M of the corridor's (or the
# initial points') bounding box. Beyond them the objective is evaluated at the projected point
# plus WALL_WEIGHT · (distance to the box)², so a runaway line-search step sees a finite,
# growing objective instead of T = 1e17 s and an exactly singular MINCO matrix.
_HUGE = 1e300  # the objective reported for a non-finite evaluation
MAX_DURATION_FACTOR = 10.0
MAX_DURATION_PAD_S = 10.0
WAYPOINT_PAD_M = 1.0
WALL_WEIGHT = 1e3


CRUISE_LIMIT_MARGIN = 0.005
"""The pipeline's limit margin (`plan_vehicle` without explicit StoParams): small, so that STO
cruises near v_max; the exact certificate catches what the samples miss (a time stretch of a
fraction of a percent). StoParams' default (0.03) is the seed's, kept for `compare`."""


class StoError(PlanningError):
    """STO cannot produce a trajectory (the MINCO system is singular at the final iterate)."""


@dataclass(frozen=True)
class StoParams:
    """Weights and settings of STO; weights are dimensionless multipliers of each term."""

    samples_per_piece: int = 10
    weight_jerk: float = 1.0
    weight_time: float = 1.0
    weight_corridor: float = 1e4
    weight_velocity: float = 1e4
    weight_acceleration: float = 1e4
    weight_growth: float = 10.0
    max_phases: int = 3
    max_iterations_per_phase: int = 200
    corridor_margin_m: float = 0.03
    limit_margin: float = 0.03  # v_lim = (1 - margin) v_max, same for a
    tolerance: float = 1e-4  # sampled violation below which phases stop (m, m/s, m/s²)
    penalty: str = "l2"
    ftol: float = 1e-6  # L-BFGS relative decrease that ends a phase
    gtol: float = 1e-5  # L-BFGS gradient ∞-norm that ends a phase
    memory: int = 10  # L-BFGS correction pairs
    time_integral: bool = False  # penalties as time integrals instead of per-piece means
    tau_scale: float = 1.0  # optimiser variable = tau_scale · τ (preconditioning)
    piece_length_m: float = 4.0  # pieces longer than this are split (initial guess)


@dataclass(frozen=True, eq=False)
class StoProblem:
    """A corridor-constrained rest-to-rest problem.

    start_m, goal_m: (3,); polytope_A: (P, m_max, 3) unit rows (padding rows zero);
    polytope_b: (P, m_max) (padding +inf-like large); segment_corridor: (N,) polytope per piece.
    """

    start_m: np.ndarray
    goal_m: np.ndarray
    polytope_A: np.ndarray
    polytope_b: np.ndarray
    segment_corridor: np.ndarray
    v_max: float
    a_max: float


@dataclass(frozen=True, eq=False)
class StoResult:
    """Optimised waypoints (N-1, 3), durations (N,), coefficients (N, 3, 6) and diagnostics."""

    waypoints_m: np.ndarray
    durations_s: np.ndarray
    coefficients: np.ndarray
    jerk_cost: float
    objective: float
    phases: int
    iterations: int
    evaluations: int
    sampled_violation: tuple[float, float, float]  # velocity, acceleration, corridor
    success: bool
    message: str
    runtime_s: float
    phase_log: tuple[tuple[int, int, str], ...] = ()
    # "converged" (sampled violations within tolerance), "violations" (phases used up with
    # violations left) or "failed" (a non-finite objective: the last finite iterate is kept)
    status: str = "converged"


@njit(cache=True)
def _penalties(c, T, A, b, sigma, K, w_c, w_v, w_a, v_lim, a_lim, kind, margin, gc, gT, viol,
               integral):
    """Add sampled penalty gradients to gc (6N, 3), gT (N,); return the penalty sum.

    viol (3,) receives the max sampled violation of velocity, acceleration, corridor.
    integral = 1 weights each piece's sample mean by its duration (a time integral, as in
    GCOPTER); 0 keeps the seed's plain mean per piece.
    """
    total = 0.0
    n_pieces = T.shape[0]
    m_faces = A.shape[1]
    b0 = np.empty(6)
    b1 = np.empty(6)
    b2 = np.empty(6)
    b3 = np.empty(6)
    p = np.empty(3)
    v = np.empty(3)
    a = np.empty(3)
    jk = np.empty(3)
    gp = np.empty(3)
    gv = np.empty(3)
    ga = np.empty(3)
    for i in range(n_pieces):
        Ti = T[i]
        poly = sigma[i]
        base = 6 * i
        piece_start = total
        scale = Ti if integral == 1 else 1.0
        for j in range(K + 1):
            s = j / K
            t = s * Ti
            w = (0.5 if (j == 0 or j == K) else 1.0) / K * scale
            b0[0] = 1.0
            for m in range(1, 6):
                b0[m] = b0[m - 1] * t
            b1[0] = 0.0
            b2[0] = 0.0
            b2[1] = 0.0
            b3[0] = 0.0
            b3[1] = 0.0
            b3[2] = 0.0
            for m in range(1, 6):
                b1[m] = m * b0[m - 1]
            for m in range(2, 6):
                b2[m] = m * (m - 1) * b0[m - 2]
            for m in range(3, 6):
                b3[m] = m * (m - 1) * (m - 2) * b0[m - 3]
            for ax in range(3):
                p[ax] = 0.0
                v[ax] = 0.0
                a[ax] = 0.0
                jk[ax] = 0.0
                gp[ax] = 0.0
                gv[ax] = 0.0
                ga[ax] = 0.0
            for m in range(6):
                for ax in range(3):
                    cm = c[base + m, ax]
                    p[ax] += b0[m] * cm
                    v[ax] += b1[m] * cm
                    a[ax] += b2[m] * cm
                    jk[ax] += b3[m] * cm
            # corridor
            for h in range(m_faces):
                nx = A[poly, h, 0]
                ny = A[poly, h, 1]
                nz = A[poly, h, 2]
                if nx == 0.0 and ny == 0.0 and nz == 0.0:
                    continue
                d = nx * p[0] + ny * p[1] + nz * p[2] - (b[poly, h] - margin)
                if d > 0.0:
                    if d > viol[2]:
                        viol[2] = d
                    if kind == 0:
                        total += w_c * w * d * d
                        f = w_c * w * 2.0 * d
                    elif kind == 1:
                        total += w_c * w * d
                        f = w_c * w
                    else:
                        total += w_c * w * np.log1p(d)
                        f = w_c * w / (1.0 + d)
                    gp[0] += f * nx
                    gp[1] += f * ny
                    gp[2] += f * nz
            # velocity
            vn = np.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
            dv = vn - v_lim
            if dv > 0.0:
                if dv > viol[0]:
                    viol[0] = dv
                total += w_v * w * dv * dv
                f = w_v * w * 2.0 * dv / vn
                for ax in range(3):
                    gv[ax] += f * v[ax]
            an = np.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2])
            da = an - a_lim
            if da > 0.0:
                if da > viol[1]:
                    viol[1] = da
                total += w_a * w * da * da
                f = w_a * w * 2.0 * da / an
                for ax in range(3):
                    ga[ax] += f * a[ax]
            dT = 0.0
            for ax in range(3):
                dT += gp[ax] * v[ax] + gv[ax] * a[ax] + ga[ax] * jk[ax]
            gT[i] += s * dT
            for m in range(6):
                for ax in range(3):
                    gc[base + m, ax] += b0[m] * gp[ax] + b1[m] * gv[ax] + b2[m] * ga[ax]
        if integral == 1:
            gT[i] += (total - piece_start) / Ti
    return total


@njit(cache=True)
def sto_objective(q, T, head, tail, A, b, sigma, K, w_j, w_t, w_c, w_v, w_a, v_lim, a_lim,
                  kind, margin, gq, gT, viol, integral=0):
    """Objective L(q, T); fills gq (N-1, 3) and gT (N,) with its exact gradient.

    Returns (L, J) with J the jerk cost.
    """
    c, lu = solve_coefficients(head, tail, q, T)
    gc = np.zeros_like(c)
    gT[:] = 0.0
    gq[:] = 0.0
    jerk = jerk_cost_grad(c, T, gc, gT, w_j)
    pen = _penalties(c, T, A, b, sigma, K, w_c, w_v, w_a, v_lim, a_lim, kind, margin, gc, gT,
                     viol, integral)
    total = w_j * jerk + pen
    for i in range(T.shape[0]):
        total += w_t * T[i]
        gT[i] += w_t
    propagate_grad(lu, c, T, gc, gT, gq)
    return total, jerk


@njit(cache=True)
def tau_to_T(tau: np.ndarray) -> np.ndarray:
    """GCOPTER's C² rational map ℝ → (0, ∞)."""
    out = np.empty_like(tau)
    for i in range(tau.shape[0]):
        t = tau[i]
        out[i] = (0.5 * t + 1.0) * t + 1.0 if t > 0 else 1.0 / ((0.5 * t - 1.0) * t + 1.0)
        # a runaway line-search step must not reach T = 0, where M(T) is singular
        out[i] = max(out[i], MIN_DURATION_S)
    return out


@njit(cache=True)
def _dT_dtau(tau: np.ndarray) -> np.ndarray:
    out = np.empty_like(tau)
    for i in range(tau.shape[0]):
        t = tau[i]
        if t > 0:
            out[i] = t + 1.0
        else:
            den = (0.5 * t - 1.0) * t + 1.0
            out[i] = (1.0 - t) / (den * den)
    return out


def T_to_tau(T: np.ndarray) -> np.ndarray:
    """Inverse of `tau_to_T`."""
    T = np.asarray(T, dtype=float)
    out = np.empty_like(T)
    big = T > 1.0
    out[big] = np.sqrt(2.0 * T[big] - 1.0) - 1.0
    Ts = T[~big]
    out[~big] = 1.0 - np.sqrt(2.0 / Ts - 1.0)
    return out


def _axis_box(A: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Bounding box (lo (3,), hi (3,)) of the union of polytopes from their axis-aligned rows;
    ±inf on a side some polytope does not bound by an axis row."""
    lo = np.full(3, -np.inf)
    hi = np.full(3, np.inf)
    if A.shape[0] == 0:
        return lo, hi
    for ax in range(3):
        e = np.zeros(3)
        e[ax] = 1.0
        up = np.all(np.equal(A, e), axis=2)  # (P, m) rows equal to +e_ax
        down = np.all(np.equal(A, -e), axis=2)
        if np.all(up.any(axis=1)):
            hi[ax] = float(np.max(np.where(up, b, -np.inf)))
        if np.all(down.any(axis=1)):
            lo[ax] = float(-np.max(np.where(down, b, -np.inf)))
    return lo, hi


def iterate_bounds(problem: StoProblem, q0: np.ndarray, T0: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray, float]:
    """Guard box of the iterates: waypoint bounds lo, hi (3,) metres and the longest piece
    duration, seconds (see MAX_DURATION_FACTOR, WAYPOINT_PAD_M)."""
    pts = np.vstack((q0.reshape(-1, 3), problem.start_m, problem.goal_m))
    p_lo, p_hi = pts.min(axis=0), pts.max(axis=0)
    c_lo, c_hi = _axis_box(np.asarray(problem.polytope_A, float),
                           np.asarray(problem.polytope_b, float))
    span = float(np.max(p_hi - p_lo)) + WAYPOINT_PAD_M
    lo = np.minimum(np.where(np.isfinite(c_lo), c_lo, p_lo - span), p_lo) - WAYPOINT_PAD_M
    hi = np.maximum(np.where(np.isfinite(c_hi), c_hi, p_hi + span), p_hi) + WAYPOINT_PAD_M
    t_hi = MAX_DURATION_FACTOR * float(np.sum(T0)) + MAX_DURATION_PAD_S
    return lo, hi, t_hi


# L-BFGS stop codes of `_lbfgs_phase` → LbfgsResult-style status and message
_STATUS = ("converged", "converged", "max_iterations", "line_search_failed", "non_finite")
_MESSAGES = ("gradient below gtol", "relative decrease below ftol", "iteration limit reached",
             "no step met the weak Wolfe conditions",
             "non-finite objective or gradient at the initial point")


@njit(cache=True)
def _sto_eval(x, data, weights, grad):
    """STO's objective in the optimiser's variables x (n,) (free waypoint coordinates, then
    tau_scale · τ of the free pieces); fills grad (n,), returns f. Outside the guard box
    [x_lo, x_hi] it is the value at the projection plus WALL_WEIGHT · distance²; a non-finite
    evaluation (or a singular MINCO system) returns _HUGE with a zero gradient. Leaves q, tau
    and viol (in `data`) at the projected point and counts the evaluation."""
    (x_lo, x_hi, q, tau, q_idx, T_idx, tau_scale, head, tail, A, b, sigma, K, w_j, w_t, v_lim,
     a_lim, kind, margin, gq, gT, viol, integral, nfev) = data
    n = x.shape[0]
    n_q = q_idx.shape[0]
    xc = np.empty(n)
    for i in range(n):
        xi = x[i]
        if xi < x_lo[i]:
            xi = x_lo[i]
        elif xi > x_hi[i]:
            xi = x_hi[i]
        xc[i] = xi
    qf = q.reshape(-1)
    for k in range(n_q):
        qf[q_idx[k]] = xc[k]
    for k in range(T_idx.shape[0]):
        tau[T_idx[k]] = xc[n_q + k] / tau_scale
    T = tau_to_T(tau)
    viol[:] = 0.0
    nfev[0] += 1
    f = np.inf
    try:
        f, _ = sto_objective(q, T, head, tail, A, b, sigma, K, w_j, w_t, weights[0],
                             weights[1], weights[2], v_lim, a_lim, kind, margin, gq, gT, viol,
                             integral)
    except Exception:  # ZeroDivisionError: a singular MINCO system
        f = np.inf
    dT = _dT_dtau(tau)
    gqf = gq.reshape(-1)
    finite = math.isfinite(f)
    for k in range(n_q):
        grad[k] = gqf[q_idx[k]]
        finite = finite and math.isfinite(grad[k])
    for k in range(T_idx.shape[0]):
        j = T_idx[k]
        grad[n_q + k] = gT[j] * dT[j] / tau_scale
        finite = finite and math.isfinite(grad[n_q + k])
    if not finite:
        grad[:] = 0.0
        return _HUGE
    wall = 0.0
    for i in range(n):
        out = x[i] - xc[i]
        if out != 0.0:
            wall += out * out
            grad[i] = 2.0 * WALL_WEIGHT * out
    if wall != 0.0:
        f += WALL_WEIGHT * wall
    return f


@njit(cache=True)
def _lbfgs_phase(x0, data, weights, memory, max_iterations, ftol, gtol):
    """`planning_core.lbfgs.minimize_lbfgs` on `_sto_eval`, compiled whole (an iteration
    never returns to Python); the same weak-Wolfe (Lewis–Overton) line search, cautious
    update and stopping rules, in the same fixed-order arithmetic.
    Returns (x, f, nit, nfev, code) with code an index of _STATUS / _MESSAGES."""
    c1 = 1e-4
    c2 = 0.9
    max_line_search = 60
    cautious = 1e-6
    n = x0.shape[0]
    x = x0.copy()
    g = np.empty(n)
    f = _sto_eval(x, data, weights, g)
    nfev = 1
    if not (math.isfinite(f) and math.isfinite(_max_abs(g))):
        return x, f, 0, nfev, 4
    S = np.zeros((memory, n))
    Y = np.zeros((memory, n))
    rho = np.zeros(memory)
    head = 0
    count = 0
    code = 2
    nit = 0
    if _max_abs(g) <= gtol:
        return x, f, 0, nfev, 0
    g_new = np.empty(n)
    while nit < max_iterations:
        d = _direction(g, S, Y, rho, head, count)
        dg0 = _dot(d, g)
        if not dg0 < 0.0:
            d = -g
            dg0 = _dot(d, g)
            count = 0
        step = 1.0 / math.sqrt(-dg0) if count == 0 else 1.0
        lo = 0.0
        hi = math.inf
        accepted = False
        x_new = x
        f_new = f
        for _ in range(max_line_search):
            x_new = _axpy(x, step, d)
            f_new = _sto_eval(x_new, data, weights, g_new)
            nfev += 1
            if not (math.isfinite(f_new) and math.isfinite(_max_abs(g_new))) \
                    or f_new > f + c1 * step * dg0:
                hi = step
            elif _dot(g_new, d) < c2 * dg0:
                lo = step
            else:
                accepted = True
                break
            step = 0.5 * (lo + hi) if math.isfinite(hi) else 2.0 * lo
        if not accepted:
            code = 3
            break
        nit += 1
        s = _sub(x_new, x)
        y = _sub(g_new, g)
        sy = _dot(s, y)
        if sy > cautious * _max_abs(g) * _dot(s, s):
            S[head] = s
            Y[head] = y
            rho[head] = 1.0 / sy
            head = (head + 1) % memory
            count = min(count + 1, memory)
        decrease = (f - f_new) / max(abs(f), abs(f_new), 1.0)
        x = x_new
        f = f_new
        g[:] = g_new
        if _max_abs(g) <= gtol:
            code = 0
            break
        if decrease <= ftol:
            code = 1
            break
    return x, f, nit, nfev, code


@njit(cache=True)
def _sto_phases(x, data, weights, growth, max_phases, tolerance, memory, max_iterations,
                ftol, gtol):
    """STO's phases: L-BFGS, then grow the penalty weights while sampled violations exceed
    `tolerance`. Returns (x, f at x, phase log (phases, 3) [nit, nfev, code], failed)."""
    x_lo = data[0]
    x_hi = data[1]
    viol = data[21]
    log = np.zeros((max_phases, 3), dtype=np.int64)
    phases = 0
    failed = False
    grad = np.empty(x.shape[0])
    for phase in range(max_phases):
        phases = phase + 1
        xr, _, nit, nfev, code = _lbfgs_phase(x, data, weights, memory, max_iterations, ftol,
                                              gtol)
        log[phase, 0] = nit
        log[phase, 1] = nfev
        log[phase, 2] = code
        finite = True
        for i in range(xr.shape[0]):
            finite = finite and math.isfinite(xr[i])
        if not (finite and _sto_eval(xr, data, weights, grad) < _HUGE):
            failed = True  # keep the phase's starting point, the last finite iterate
            break
        for i in range(x.shape[0]):
            x[i] = min(max(xr[i], x_lo[i]), x_hi[i])
        _sto_eval(x, data, weights, grad)  # leaves q, tau and viol at the accepted point
        if max(viol[0], viol[1], viol[2]) <= tolerance:
            break
        for k in range(3):
            weights[k] *= growth
    f = _sto_eval(x, data, weights, grad)
    return x, f, log[:phases], failed


@njit(cache=True)
def _sto_phases_flat(x, x_lo, x_hi, q, tau, q_idx, T_idx, tau_scale, head, tail, A, b, sigma, K,
                     w_j, w_t, v_lim, a_lim, kind, margin, gq, gT, viol, integral, nfev,
                     weights, growth, max_phases, tolerance, memory, max_iterations, ftol,
                     gtol):
    """`_sto_phases` with the problem data as separate arguments (one fixed signature for the
    ahead-of-time build); see `optimise_sto` for their meaning."""
    data = (x_lo, x_hi, q, tau, q_idx, T_idx, tau_scale, head, tail, A, b, sigma, K, w_j, w_t,
            v_lim, a_lim, kind, margin, gq, gT, viol, integral, nfev)
    return _sto_phases(x, data, weights, growth, max_phases, tolerance, memory,
                       max_iterations, ftol, gtol)


def optimise_sto(problem: StoProblem, waypoints_m: np.ndarray, durations_s: np.ndarray,
                 params: StoParams = StoParams(), free_waypoints: np.ndarray | None = None,
                 free_durations: np.ndarray | None = None) -> StoResult:
    """Run STO from an initial guess (waypoints (N-1, 3), durations (N,)).

    free_waypoints (N-1,) and free_durations (N,) are boolean masks; frozen entries keep their
    initial values (frozen-segment re-optimisation, seed §3.6.4). Iterates are guarded
    (`iterate_bounds`); a non-finite objective ends the solve with status "failed" and the
    last finite iterate, never an exception.
    """
    t_start = time.perf_counter()
    q0 = np.ascontiguousarray(np.asarray(waypoints_m, float).reshape(-1, 3))
    T0 = np.ascontiguousarray(np.asarray(durations_s, float))
    n_pieces = T0.shape[0]
    fq = np.ones(n_pieces - 1, bool) if free_waypoints is None else np.asarray(free_waypoints)
    fT = np.ones(n_pieces, bool) if free_durations is None else np.asarray(free_durations)
    head = np.zeros((3, 3))
    head[0] = problem.start_m
    tail = np.zeros((3, 3))
    tail[0] = problem.goal_m
    A = np.ascontiguousarray(problem.polytope_A, dtype=float)
    b = np.ascontiguousarray(problem.polytope_b, dtype=float)
    sigma = np.ascontiguousarray(problem.segment_corridor, dtype=np.int64)
    kind = PENALTY_KINDS[params.penalty]
    v_lim = problem.v_max * (1.0 - params.limit_margin)
    a_lim = problem.a_max * (1.0 - params.limit_margin)
    q_idx = np.flatnonzero(np.repeat(fq, 3))
    T_idx = np.flatnonzero(fT)
    n_q = q_idx.size
    q = q0.copy()
    tau = T_to_tau(T0)
    gq = np.zeros_like(q)
    gT = np.zeros(n_pieces)
    viol = np.zeros(3)
    weights = [params.weight_corridor, params.weight_velocity, params.weight_acceleration]
    q_lo, q_hi, t_hi = iterate_bounds(problem, q0, T0)
    x_lo = np.concatenate((np.tile(q_lo, n_pieces - 1)[q_idx],
                           np.full(T_idx.size, T_to_tau(np.array([MIN_DURATION_S]))[0])))
    x_hi = np.concatenate((np.tile(q_hi, n_pieces - 1)[q_idx],
                           np.full(T_idx.size, T_to_tau(np.array([t_hi]))[0])))
    x_lo[n_q:] *= params.tau_scale
    x_hi[n_q:] *= params.tau_scale

    x = np.concatenate((q.reshape(-1)[q_idx], tau[T_idx] * params.tau_scale))
    nfev = np.zeros(1, np.int64)
    max_phases = params.max_phases if x.size else 0
    x, f_final, phase_log_arr, failed = _sto_phases_flat(
        x, x_lo, x_hi, q, tau, q_idx.astype(np.int64), T_idx.astype(np.int64),
        float(params.tau_scale), head, tail, A, b, sigma, int(params.samples_per_piece),
        float(params.weight_jerk), float(params.weight_time), float(v_lim), float(a_lim),
        int(kind), float(params.corridor_margin_m), gq, gT, viol,
        1 if params.time_integral else 0, nfev, np.array(weights, float),
        float(params.weight_growth), int(max_phases), float(params.tolerance),
        int(params.memory), int(params.max_iterations_per_phase), float(params.ftol),
        float(params.gtol))
    phase_log = [(int(nit), int(nfev), _STATUS[int(st)]) for nit, nfev, st in phase_log_arr]
    phases = len(phase_log)
    iterations = sum(p[0] for p in phase_log)
    message = _MESSAGES[int(phase_log_arr[-1][2])] if phases else ""
    status = "converged"
    if failed:
        status = "failed"
        message = f"non-finite objective; kept the last finite iterate ({message})"
    counters = {"nfev": int(nfev[0])}
    T = tau_to_T(tau)
    try:
        c, _ = solve_coefficients(head, tail, q, T)
    except ZeroDivisionError:
        raise StoError("the MINCO system is singular at the final iterate") from None
    if not np.all(np.isfinite(c)):
        raise StoError("the MINCO coefficients are not finite at the final iterate")
    gc = np.zeros_like(c)
    jerk = jerk_cost_grad(c, T, gc, np.zeros_like(T), 0.0)
    if status != "failed" and max(viol) > params.tolerance:
        status = "violations"
    return StoResult(
        waypoints_m=q.copy(),
        durations_s=T.copy(),
        coefficients=to_public(c),
        jerk_cost=float(jerk),
        objective=float(f_final),
        phases=phases,
        iterations=iterations,
        evaluations=counters["nfev"],
        sampled_violation=(float(viol[0]), float(viol[1]), float(viol[2])),
        success=bool(max(viol) <= params.tolerance and status != "failed"),
        phase_log=tuple(phase_log),
        message=message,
        runtime_s=time.perf_counter() - t_start,
        status=status,
    )


def with_penalty(params: StoParams, penalty: str) -> StoParams:
    """Copy of `params` with another corridor penalty kind."""
    if penalty not in PENALTY_KINDS:
        raise ValueError(f"unknown corridor penalty {penalty!r}")
    return replace(params, penalty=penalty)


# compiled entry points called from Python: ahead of time when built (planning_core._jit)
sto_objective = kernel("sto__sto_objective", sto_objective)
tau_to_T = kernel("sto__tau_to_T", tau_to_T)  # noqa: N816
_sto_phases_flat = kernel("sto___sto_phases_flat", _sto_phases_flat)
