"""STO's time map: the optimiser's variable τ ∈ ℝ ↔ a piece duration T > 0, seconds.

GCOPTER's C² rational map, in place of the seed's T = exp(τ):
    T = τ²/2 + τ + 1 (τ > 0),   T = 2 / (τ² − 2τ + 2) (τ ≤ 0).
It maps ℝ onto (0, ∞) and grows only quadratically, so a long L-BFGS step cannot blow a
duration up by e^Δτ. Arrays are (N,), one entry per piece.
"""

from __future__ import annotations

import numpy as np

from planning_core._jit import kernel, njit

MIN_DURATION_S = 1e-3  # a runaway line-search step must not reach T = 0 (M(T) singular)


@njit(cache=True)
def tau_to_T(tau: np.ndarray) -> np.ndarray:
    """T(τ) (N,) seconds, clamped below at MIN_DURATION_S."""
    out = np.empty_like(tau)
    for i in range(tau.shape[0]):
        t = tau[i]
        out[i] = (0.5 * t + 1.0) * t + 1.0 if t > 0 else 1.0 / ((0.5 * t - 1.0) * t + 1.0)
        out[i] = max(out[i], MIN_DURATION_S)
    return out


@njit(cache=True)
def dT_dtau(tau: np.ndarray) -> np.ndarray:
    """dT/dτ (N,) seconds per unit τ."""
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
    """Inverse of `tau_to_T`: τ (N,) for durations T (N,) > 0 seconds."""
    T = np.asarray(T, dtype=float)
    out = np.empty_like(T)
    big = T > 1.0
    out[big] = np.sqrt(2.0 * T[big] - 1.0) - 1.0
    Ts = T[~big]
    out[~big] = 1.0 - np.sqrt(2.0 / Ts - 1.0)
    return out


# the compiled entry point called from Python: ahead of time when built (planning_core._jit)
tau_to_T = kernel("time_map__tau_to_T", tau_to_T)  # noqa: N816
