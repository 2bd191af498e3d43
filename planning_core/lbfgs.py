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

One loop (`lbfgs_loop`) serves both uses: compiled by numba with a compiled objective bound as
a constant (STO's phases, which never return to Python), or interpreted on a Python objective
(`minimize_lbfgs`), with the same arithmetic.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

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


Evaluate = Callable[[np.ndarray, Any, np.ndarray, np.ndarray], float]
"""An objective in the kernel's form: fun(x (n,), data, weights, grad (n,) filled) → f."""

LbfgsLoop = Callable[..., tuple[np.ndarray, float, np.ndarray, int, int, int]]
"""What `lbfgs_loop` returns (its arguments are listed there)."""

# stop codes of `lbfgs_loop`'s loop (indices into these)
STATUS = ("converged", "converged", "max_iterations", "line_search_failed", "non_finite")
MESSAGES = ("gradient below gtol", "relative decrease below ftol", "iteration limit reached",
            "no step met the weak Wolfe conditions",
            "non-finite objective or gradient at the initial point")


def lbfgs_loop(fun: Evaluate, compiled: bool = True) -> LbfgsLoop:
    """The one L-BFGS loop, on the objective `fun` (see `Evaluate`), as a function
    loop(x0, data, weights, memory, max_iterations, ftol, gtol, c1, c2, max_line_search,
    cautious) → (x, f, g, nit, nfev, code), code an index of STATUS / MESSAGES.

    compiled: numba-compiled with `fun` (a compiled function) bound as a constant, so that an
    iteration never returns to Python (STO); otherwise the plain function, interpreted, for a
    Python `fun` (`minimize_lbfgs`). The arithmetic is the same either way.
    """

    def loop(x0: np.ndarray, data: Any, weights: np.ndarray, memory: int, max_iterations: int,
             ftol: float, gtol: float, c1: float, c2: float, max_line_search: int,
             cautious: float) -> tuple[np.ndarray, float, np.ndarray, int, int, int]:
        n = x0.shape[0]
        x = x0.copy()
        g = np.empty(n)
        f = fun(x, data, weights, g)
        nfev = 1
        if not (math.isfinite(f) and math.isfinite(_max_abs(g))):
            return x, f, g, 0, nfev, 4
        S = np.zeros((memory, n))
        Y = np.zeros((memory, n))
        rho = np.zeros(memory)
        head = 0
        count = 0
        code = 2
        nit = 0
        if _max_abs(g) <= gtol:
            return x, f, g, 0, nfev, 0
        g_new = np.empty(n)
        while nit < max_iterations:
            d = _direction(g, S, Y, rho, head, count)
            dg0 = _dot(d, g)
            if not dg0 < 0.0:  # not a descent direction (numerical trouble): restart on −g
                d = -g
                dg0 = _dot(d, g)
                count = 0
            step = 1.0 / math.sqrt(-dg0) if count == 0 else 1.0  # first step: unit length
            lo = 0.0
            hi = math.inf
            accepted = False
            x_new = x
            f_new = f
            for _ in range(max_line_search):
                x_new = _axpy(x, step, d)
                f_new = fun(x_new, data, weights, g_new)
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
        return x, f, g, nit, nfev, code

    return njit(cache=True)(loop) if compiled else loop


def _python_objective(x: np.ndarray, fun: Objective, weights: np.ndarray,
                      grad: np.ndarray) -> float:
    """Adapts a Python objective x → (f, g) to the `Evaluate` form (data = the objective)."""
    f, g = fun(x)
    grad[:] = np.asarray(g, dtype=np.float64)
    return float(f)


def minimize_lbfgs(fun: Objective, x0: np.ndarray, *, memory: int = 10,
                   max_iterations: int = 200, ftol: float = 1e-6, gtol: float = 1e-5,
                   c1: float = 1e-4, c2: float = 0.9, max_line_search: int = 60,
                   cautious: float = 1e-6) -> LbfgsResult:
    """Minimise `fun` (x (n,) → (f, g (n,))) from `x0` (n,); see the module docstring.

    memory: correction pairs kept; c1, c2: the Armijo and weak curvature constants;
    max_line_search: trial steps per line search; cautious: a pair (s, y) is stored only
    when sᵀy > cautious · ‖g‖ · sᵀs (keeps H positive definite on non-convex problems).
    """
    x = np.ascontiguousarray(np.asarray(x0, dtype=np.float64))
    loop = lbfgs_loop(_python_objective, compiled=False)
    x, f, g, nit, nfev, code = loop(x, fun, np.zeros(0), memory, max_iterations, ftol, gtol, c1,
                                    c2, max_line_search, cautious)
    status = STATUS[code]
    return LbfgsResult(x, float(f), g.copy(), nit, nfev, status,
                       status in ("converged", "max_iterations"), MESSAGES[code])
