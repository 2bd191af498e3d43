"""L-BFGS with a weak-Wolfe (Lewis–Overton) line search, in fixed-order arithmetic.

Why our own: scipy's L-BFGS-B does its vector algebra in BLAS, whose kernels (and so the
rounding of every dot product) differ between processors. STO is a non-convex problem whose
iterates amplify those last-bit differences, so the same mission gave different plans on an
Intel and an AMD machine (forest: jerk 1.348 vs 1.519). Here every reduction is a plain
sequential loop compiled by numba without fast-math: the iterates are a function of the
input alone, on every x86-64 (and any IEEE-754) machine. The method is the classic one
(Nocedal & Wright, Alg. 7.4/7.5), with the bracketing weak-Wolfe line search of Lewis &
Overton (2013) and a cautious update (Li & Fukushima, 2001), as in GCOPTER's `lbfgs.hpp`.

Stopping (checked after every accepted step): ‖g‖∞ ≤ gtol (``"converged"``); a relative
decrease (f_k − f_{k+1}) / max(|f_k|, |f_{k+1}|, 1) ≤ ftol (``"converged"``, as scipy's
``ftol``); ``max_iterations`` (``"max_iterations"``); no step along the direction satisfies
the line search (``"line_search_failed"``, the best point is kept); a non-finite value at the
start (``"non_finite"``). Non-finite trial values inside the line search shrink the step.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from planning_core._jit import njit

Objective = Callable[[np.ndarray], tuple[float, np.ndarray]]


@dataclass(frozen=True, eq=False)
class LbfgsResult:
    """x (n,) the best point found, f its value, g (n,) its gradient; nit accepted steps,
    nfev evaluations; status one of converged / max_iterations / line_search_failed /
    non_finite; success = converged or max_iterations with a finite f."""

    x: np.ndarray
    f: float
    g: np.ndarray
    nit: int
    nfev: int
    status: str
    success: bool
    message: str


@njit(cache=True)
def _dot(a: np.ndarray, b: np.ndarray) -> float:
    s = 0.0
    for i in range(a.shape[0]):
        s += a[i] * b[i]
    return s


@njit(cache=True)
def _max_abs(a: np.ndarray) -> float:
    m = 0.0
    for i in range(a.shape[0]):
        v = abs(a[i])
        if v > m or v != v:  # NaN propagates
            m = v
    return m


@njit(cache=True)
def _direction(g: np.ndarray, S: np.ndarray, Y: np.ndarray, rho: np.ndarray, head: int,
               count: int) -> np.ndarray:
    """Two-loop recursion: −H g from the `count` newest pairs (rows of S, Y; ring buffer
    whose newest row is head − 1)."""
    m = S.shape[0]
    d = -g.copy()
    alpha = np.empty(m)
    for k in range(count):
        j = (head - 1 - k) % m
        alpha[j] = rho[j] * _dot(S[j], d)
        for i in range(d.shape[0]):
            d[i] -= alpha[j] * Y[j, i]
    if count > 0:
        j = (head - 1) % m
        gamma = _dot(S[j], Y[j]) / _dot(Y[j], Y[j])
        for i in range(d.shape[0]):
            d[i] *= gamma
    for k in range(count - 1, -1, -1):
        j = (head - 1 - k) % m
        beta = rho[j] * _dot(Y[j], d)
        for i in range(d.shape[0]):
            d[i] += (alpha[j] - beta) * S[j, i]
    return d


@njit(cache=True)
def _axpy(x: np.ndarray, step: float, d: np.ndarray) -> np.ndarray:
    out = np.empty_like(x)
    for i in range(x.shape[0]):
        out[i] = x[i] + step * d[i]
    return out


@njit(cache=True)
def _sub(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    out = np.empty_like(a)
    for i in range(a.shape[0]):
        out[i] = a[i] - b[i]
    return out


def minimize_lbfgs(fun: Objective, x0: np.ndarray, *, memory: int = 10,
                   max_iterations: int = 200, ftol: float = 1e-6, gtol: float = 1e-5,
                   c1: float = 1e-4, c2: float = 0.9, max_line_search: int = 60,
                   cautious: float = 1e-6) -> LbfgsResult:
    """Minimise `fun` (x (n,) → (f, g (n,))) from `x0` (n,); see the module docstring.

    memory: correction pairs kept; c1, c2: the Armijo and weak curvature constants;
    max_line_search: trial steps per line search; cautious: a pair (s, y) is stored only
    when sᵀy > cautious · ‖g‖ · sᵀs (keeps H positive definite on non-convex problems).
    """
    x = np.ascontiguousarray(np.asarray(x0, dtype=np.float64)).copy()
    n = x.shape[0]
    f, g = fun(x)
    g = np.ascontiguousarray(np.asarray(g, dtype=np.float64)).copy()
    nfev = 1
    if not (math.isfinite(f) and math.isfinite(_max_abs(g))):
        return LbfgsResult(x, float(f), g, 0, nfev, "non_finite", False,
                           "non-finite objective or gradient at the initial point")
    S = np.zeros((memory, n))
    Y = np.zeros((memory, n))
    rho = np.zeros(memory)
    head = count = 0
    status, message = "max_iterations", "iteration limit reached"
    nit = 0
    if _max_abs(g) <= gtol:
        return LbfgsResult(x, float(f), g, 0, nfev, "converged", True, "gradient below gtol")
    while nit < max_iterations:
        d = _direction(g, S, Y, rho, head, count)
        dg0 = _dot(d, g)
        if not dg0 < 0.0:  # not a descent direction (numerical trouble): restart on −g
            d = -g
            dg0 = _dot(d, g)
            count = 0
        step = 1.0 / math.sqrt(-dg0) if count == 0 else 1.0  # first step: unit length
        lo, hi = 0.0, math.inf
        accepted = False
        for _ in range(max_line_search):
            x_new = _axpy(x, step, d)
            f_new, g_new = fun(x_new)
            nfev += 1
            g_new = np.ascontiguousarray(np.asarray(g_new, dtype=np.float64))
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
            status, message = "line_search_failed", "no step met the weak Wolfe conditions"
            break
        nit += 1
        s, y = _sub(x_new, x), _sub(g_new, g)
        sy = _dot(s, y)
        if sy > cautious * _max_abs(g) * _dot(s, s):
            S[head], Y[head], rho[head] = s, y, 1.0 / sy
            head = (head + 1) % memory
            count = min(count + 1, memory)
        decrease = (f - f_new) / max(abs(f), abs(f_new), 1.0)
        x, f, g = x_new, f_new, g_new.copy()
        if _max_abs(g) <= gtol:
            status, message = "converged", "gradient below gtol"
            break
        if decrease <= ftol:
            status, message = "converged", "relative decrease below ftol"
            break
    return LbfgsResult(x, float(f), g, nit, nfev, status,
                       status in ("converged", "max_iterations"), message)
