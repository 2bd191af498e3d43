"""Spatio-temporal optimisation (seed §4.2): waypoints q and times T jointly, by L-BFGS.

Objective (4.5):  L = λ_jerk J + λ_time ΣT + λ_c J_c + λ_v J_v + λ_a J_a, with the penalties
sampled per piece (`planning_core.sto_penalty`) and exact gradients through the MINCO adjoint;
durations are optimised through GCOPTER's rational time map (`planning_core.time_map`). Speed
and acceleration limits are tightened by a small margin, so that the soft optimum lands strictly
inside the hard limits.

Adaptive weights: λ_c, λ_v, λ_a start small and grow by `weight_growth` per phase until the
sampled violations fall below tolerance or `max_phases` is reached; each phase is one
compiled L-BFGS run (`planning_core.lbfgs.lbfgs_loop` with `_sto_eval` bound). Frozen variables
(for the deconfliction re-optimisation) are masks over waypoints and durations.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from planning_core._jit import kernel, njit
from planning_core.errors import PlanningError
from planning_core.lbfgs import MESSAGES, STATUS, lbfgs_loop
from planning_core.minco import jerk_cost_grad, propagate_grad, solve_coefficients, to_public
from planning_core.sto_penalty import PENALTY_KINDS, penalties
from planning_core.time_map import MIN_DURATION_S, T_to_tau, dT_dtau, tau_to_T

__all__ = ["CRUISE_LIMIT_MARGIN", "MIN_DURATION_S", "PENALTY_KINDS", "StoError", "StoParams",
           "StoProblem", "StoResult", "T_to_tau", "iterate_bounds", "optimise_sto",
           "sto_objective", "tau_to_T"]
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
# L-BFGS line search and update constants (`planning_core.lbfgs.minimize_lbfgs`'s defaults)
_C1 = 1e-4
_C2 = 0.9
_MAX_LINE_SEARCH = 60
_CAUTIOUS = 1e-6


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
def sto_objective(q: np.ndarray, T: np.ndarray, head: np.ndarray, tail: np.ndarray,
                  A: np.ndarray, b: np.ndarray, sigma: np.ndarray, K: int, w_j: float,
                  w_t: float, w_c: float, w_v: float, w_a: float, v_lim: float, a_lim: float,
                  kind: int, margin: float, gq: np.ndarray, gT: np.ndarray, viol: np.ndarray,
                  integral: int = 0) -> tuple[float, float]:
    """Objective L(q, T); fills gq (N-1, 3) and gT (N,) with its exact gradient.

    Returns (L, J) with J the jerk cost.
    """
    c, lu = solve_coefficients(head, tail, q, T)
    gc = np.zeros_like(c)
    gT[:] = 0.0
    gq[:] = 0.0
    jerk = jerk_cost_grad(c, T, gc, gT, w_j)
    pen = penalties(c, T, A, b, sigma, K, w_c, w_v, w_a, v_lim, a_lim, kind, margin, gc, gT,
                    viol, integral)
    total = w_j * jerk + pen
    for i in range(T.shape[0]):
        total += w_t * T[i]
        gT[i] += w_t
    propagate_grad(lu, c, T, gc, gT, gq)
    return total, jerk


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


@njit(cache=True)
def _sto_eval(x: np.ndarray, data: tuple[Any, ...], weights: np.ndarray,
              grad: np.ndarray) -> float:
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
    dT = dT_dtau(tau)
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


_lbfgs_phase = lbfgs_loop(_sto_eval)  # one L-BFGS phase on STO's objective, compiled whole


@njit(cache=True)
def _sto_phases(x: np.ndarray, data: tuple[Any, ...], weights: np.ndarray, growth: float,
                max_phases: int, tolerance: float, memory: int, max_iterations: int,
                ftol: float, gtol: float) -> tuple[np.ndarray, float, np.ndarray, bool]:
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
        xr, _, _, nit, nfev, code = _lbfgs_phase(x, data, weights, memory, max_iterations,
                                                 ftol, gtol, _C1, _C2, _MAX_LINE_SEARCH,
                                                 _CAUTIOUS)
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
def _sto_phases_flat(x: np.ndarray, x_lo: np.ndarray, x_hi: np.ndarray, q: np.ndarray,
                     tau: np.ndarray, q_idx: np.ndarray, T_idx: np.ndarray, tau_scale: float,
                     head: np.ndarray, tail: np.ndarray, A: np.ndarray, b: np.ndarray,
                     sigma: np.ndarray, K: int, w_j: float, w_t: float, v_lim: float,
                     a_lim: float, kind: int, margin: float, gq: np.ndarray, gT: np.ndarray,
                     viol: np.ndarray, integral: int, nfev: np.ndarray, weights: np.ndarray,
                     growth: float, max_phases: int, tolerance: float, memory: int,
                     max_iterations: int, ftol: float, gtol: float
                     ) -> tuple[np.ndarray, float, np.ndarray, bool]:
    """`_sto_phases` with the problem data as separate arguments (one fixed signature for the
    ahead-of-time build); see `optimise_sto` for their meaning."""
    data = (x_lo, x_hi, q, tau, q_idx, T_idx, tau_scale, head, tail, A, b, sigma, K, w_j, w_t,
            v_lim, a_lim, kind, margin, gq, gT, viol, integral, nfev)
    out: tuple[np.ndarray, float, np.ndarray, bool] = _sto_phases(
        x, data, weights, growth, max_phases, tolerance, memory, max_iterations, ftol, gtol)
    return out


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
    phase_log = [(int(nit), int(nfev), STATUS[int(st)]) for nit, nfev, st in phase_log_arr]
    phases = len(phase_log)
    iterations = sum(p[0] for p in phase_log)
    message = MESSAGES[int(phase_log_arr[-1][2])] if phases else ""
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


# compiled entry points called from Python: ahead of time when built (planning_core._jit)
sto_objective = kernel("sto__sto_objective", sto_objective)
_sto_phases_flat = kernel("sto___sto_phases_flat", _sto_phases_flat)
