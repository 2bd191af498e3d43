"""Piecewise-polynomial trajectories in mission time (CONTRACTS.md §2).

A `PiecewisePolynomial` holds N pieces of degree D (quintic, D = 5, for MINCO) in three axes.
Piece i is p_i(t) = Σ_j c[i, axis, j] t^j in *local* time t ∈ [0, durations_s[i]] and starts at
mission time `t0_s + sum(durations_s[:i])`. Before `t0_s` the vehicle waits at its start; after
the last piece it hovers at its goal (zero velocity and higher derivatives outside the pieces).
Units: metres, seconds.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from math import comb
from typing import Any

import numpy as np

from planning_core.errors import PlanningError

__all__ = ["PiecewisePolynomial", "TrajectoryError", "falling_factorial", "power_to_bernstein"]


class TrajectoryError(PlanningError, ValueError):
    """A trajectory's durations or coefficients are malformed (shape, sign, NaN/inf)."""


def falling_factorial(degree: int, k: int) -> np.ndarray:
    """j!/(j-k)! for j = k..degree, shape (degree+1-k,): the factors of the k-th derivative."""
    j = np.arange(k, degree + 1, dtype=float)
    out = np.ones_like(j)
    for i in range(k):
        out *= j - i
    return out


def power_to_bernstein(degree: int) -> np.ndarray:
    """Matrix M (degree+1, degree+1) with Bernstein control points b = M @ a on s ∈ [0, 1].

    a holds ascending power coefficients in s; b_i = Σ_{j≤i} C(i, j) / C(n, j) a_j.
    """
    n = degree
    M = np.zeros((n + 1, n + 1))
    for i in range(n + 1):
        for j in range(i + 1):
            M[i, j] = comb(i, j) / comb(n, j)
    return M


def _horner(coeffs: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Evaluate ascending-power polynomials: coeffs (..., K), t broadcastable to (...,)."""
    val = np.zeros(np.broadcast_shapes(coeffs.shape[:-1], np.shape(t)))
    for j in range(coeffs.shape[-1] - 1, -1, -1):
        val = val * t + coeffs[..., j]
    return val


@dataclass(frozen=True, eq=False)
class PiecewisePolynomial:
    """N polynomial pieces of degree D in x, y, z, positioned in mission time.

    Attributes:
        durations_s: (N,) positive finite piece durations, seconds.
        coefficients: (N, 3, D+1) ascending-power coefficients in local time, metres / s^j.
        t0_s: mission time at which the first piece starts, seconds.
    """

    durations_s: np.ndarray
    coefficients: np.ndarray
    t0_s: float = 0.0
    _breaks: np.ndarray = field(init=False, repr=False)  # (N+1,) mission-time breakpoints

    def __post_init__(self) -> None:
        try:
            durations = np.array(self.durations_s, dtype=float)
            coefficients = np.array(self.coefficients, dtype=float)
            t0 = float(self.t0_s)
        except (TypeError, ValueError) as exc:
            raise TrajectoryError(f"trajectory: not numeric ({exc})") from exc
        if durations.ndim != 1 or durations.size == 0:
            raise TrajectoryError(f"durations_s: expected shape (N,), N ≥ 1, got {durations.shape}")
        n = durations.size
        if coefficients.ndim != 3 or coefficients.shape[:2] != (n, 3) or coefficients.shape[2] < 1:
            raise TrajectoryError(
                f"coefficients: expected shape ({n}, 3, D+1), got {coefficients.shape}"
            )
        if not np.all(np.isfinite(durations)) or not np.all(durations > 0.0):
            bad = int(np.flatnonzero(~(np.isfinite(durations) & (durations > 0.0)))[0])
            raise TrajectoryError(f"durations_s[{bad}]: must be positive and finite")
        if not np.all(np.isfinite(coefficients)):
            bad = int(np.argwhere(~np.isfinite(coefficients))[0][0])
            raise TrajectoryError(f"coefficients[{bad}]: must be finite")
        if not np.isfinite(t0):
            raise TrajectoryError("t0_s: must be finite")
        durations.setflags(write=False)
        coefficients.setflags(write=False)
        breaks = t0 + np.concatenate(([0.0], np.cumsum(durations)))
        breaks.setflags(write=False)
        object.__setattr__(self, "durations_s", durations)
        object.__setattr__(self, "coefficients", coefficients)
        object.__setattr__(self, "t0_s", t0)
        object.__setattr__(self, "_breaks", breaks)

    # ----------------------------------------------------------------------------- properties
    @property
    def num_pieces(self) -> int:
        """Number of pieces N."""
        return int(self.durations_s.size)

    @property
    def degree(self) -> int:
        """Polynomial degree D of every piece."""
        return int(self.coefficients.shape[2] - 1)

    @property
    def total_time_s(self) -> float:
        """Sum of the piece durations, seconds."""
        return float(self._breaks[-1] - self._breaks[0])

    @property
    def end_time_s(self) -> float:
        """Mission time at which the last piece ends, seconds."""
        return float(self._breaks[-1])

    @property
    def breakpoints_s(self) -> np.ndarray:
        """(N+1,) mission times of the piece boundaries, t0_s first, end_time_s last."""
        return self._breaks

    @property
    def start_m(self) -> np.ndarray:
        """(3,) start position, metres."""
        return self.coefficients[0, :, 0].copy()

    @property
    def end_m(self) -> np.ndarray:
        """(3,) goal position (last piece at its end), metres."""
        return _horner(self.coefficients[-1], self.durations_s[-1])

    # ----------------------------------------------------------------------------- evaluation
    def evaluate(self, t_s: np.ndarray | float, derivative: int = 0) -> np.ndarray:
        """Position or its `derivative`-th time derivative at mission times `t_s`.

        Args:
            t_s: (M,) mission times, seconds (a scalar gives shape (1, 3)).
            derivative: order k ≥ 0 (0 position m, 1 velocity m/s, 2 acceleration m/s², …).

        Returns:
            (M, 3). Before t0_s: the start position and zero derivatives; after end_time_s: the
            goal position and zero derivatives; at a breakpoint the later piece is used.
        """
        if derivative < 0:
            raise TrajectoryError(f"derivative: must be ≥ 0, got {derivative}")
        t = np.atleast_1d(np.asarray(t_s, dtype=float))
        if t.ndim != 1:
            raise TrajectoryError(f"t_s: expected shape (M,), got {t.shape}")
        breaks = self._breaks
        n = self.num_pieces
        idx = np.clip(np.searchsorted(breaks, t, side="right") - 1, 0, n - 1)
        local = np.clip(t - breaks[idx], 0.0, self.durations_s[idx])
        coeffs = self.derivative_coefficients(derivative)
        out = _horner(coeffs[idx], local[:, None])
        before = t < breaks[0]
        after = t > breaks[-1]
        if derivative == 0:
            out[before] = self.start_m
            out[after] = self.end_m
        else:
            out[before | after] = 0.0
        return out

    def derivative_coefficients(self, k: int) -> np.ndarray:
        """Coefficients of the k-th derivative, (N, 3, D+1-k) ascending powers of local time.

        For k > D the derivative vanishes and (N, 3, 1) zeros are returned.
        """
        if k < 0:
            raise TrajectoryError(f"derivative: must be ≥ 0, got {k}")
        d = self.degree
        if k == 0:
            return self.coefficients
        if k > d:
            return np.zeros((self.num_pieces, 3, 1))
        out: np.ndarray = self.coefficients[:, :, k:] * falling_factorial(d, k)
        return out

    def bezier_control_points(self, derivative: int = 0) -> np.ndarray:
        """Bernstein control points of each piece's k-th derivative on its own interval.

        Returns:
            (N, D+1-k, 3): control points of p_i^(k)(s·T_i), s ∈ [0, 1]; the curve lies in
            their convex hull, the first/last equal its values at the piece ends. For k > D,
            (N, 1, 3) zeros.
        """
        c = self.derivative_coefficients(derivative)
        n = c.shape[2] - 1
        scaled = c * self.durations_s[:, None, None] ** np.arange(n + 1)
        points: np.ndarray = np.einsum("ij,naj->nia", power_to_bernstein(n), scaled)
        return points

    def jerk_cost(self) -> float:
        """Exact ∫ ‖p'''(t)‖² dt over all pieces, m²/s⁵ (closed form, no quadrature)."""
        jc = self.derivative_coefficients(3)
        k = jc.shape[2]
        e = np.arange(k)[:, None] + np.arange(k)[None, :] + 1  # (K, K) exponents p+q+1
        H = self.durations_s[:, None, None] ** e / e  # (N, K, K)
        return float(np.einsum("nap,naq,npq->", jc, jc, H))

    # ----------------------------------------------------------------------------- variants / io
    def with_t0(self, t0_s: float) -> PiecewisePolynomial:
        """The same trajectory started at mission time `t0_s` (seconds)."""
        return PiecewisePolynomial(self.durations_s, self.coefficients, float(t0_s))

    def to_json(self) -> dict[str, Any]:
        """{"t0_s", "durations_s", "coefficients"} as plain lists (CONTRACTS.md §2)."""
        return {
            "t0_s": float(self.t0_s),
            "durations_s": self.durations_s.tolist(),
            "coefficients": self.coefficients.tolist(),
        }

    @classmethod
    def from_json(cls, d: Mapping[str, Any]) -> PiecewisePolynomial:
        """Inverse of `to_json`; `t0_s` defaults to 0. Raises TrajectoryError on bad input."""
        if not isinstance(d, Mapping):
            raise TrajectoryError("trajectory: expected an object")
        extra = set(d) - {"t0_s", "durations_s", "coefficients"}
        if extra:
            raise TrajectoryError(f"trajectory.{sorted(extra)[0]}: unexpected field")
        for key in ("durations_s", "coefficients"):
            if key not in d:
                raise TrajectoryError(f"trajectory.{key}: missing")
        t0 = d.get("t0_s", 0.0)
        if isinstance(t0, bool) or not isinstance(t0, int | float):
            raise TrajectoryError("trajectory.t0_s: expected a number")
        return cls(d["durations_s"], d["coefficients"], float(t0))
