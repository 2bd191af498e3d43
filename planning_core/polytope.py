"""H-polytopes {x : A x ≤ b}: membership, Chebyshev centre, intersection, vertices.

Vertices come from scipy's half-space intersection around the Chebyshev centre; a polytope
that is empty, flat or unbounded raises instead of returning NaN or far-away points.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from planning_core.errors import CorridorError

#: a list of polytopes {x : A x ≤ b}, each (A (m, 3), b (m,)), metres
Polytopes = Sequence[tuple[np.ndarray, np.ndarray]]


@dataclass(frozen=True, eq=False)
class Polytope:
    """{x : A x ≤ b}; A (m, 3) with unit-norm rows, b (m,) metres."""

    A: np.ndarray
    b: np.ndarray

    def __post_init__(self) -> None:
        A = np.asarray(self.A, dtype=float)
        b = np.asarray(self.b, dtype=float)
        if A.ndim != 2 or A.shape[1] != 3 or b.shape != (A.shape[0],):
            raise ValueError("Polytope needs A (m, 3) and b (m,)")
        if not (np.all(np.isfinite(A)) and np.all(np.isfinite(b))):
            raise ValueError("Polytope A and b must be finite")
        norms = np.linalg.norm(A, axis=1)
        if np.any(norms <= 0):
            raise ValueError("Polytope rows must be non-zero")
        object.__setattr__(self, "A", A / norms[:, None])
        object.__setattr__(self, "b", b / norms)

    @staticmethod
    def from_box(lo_m: np.ndarray, hi_m: np.ndarray) -> Polytope:
        """The axis-aligned box [lo_m, hi_m] as six half-spaces."""
        eye = np.eye(3)
        return Polytope(np.vstack((eye, -eye)), np.concatenate((hi_m, -np.asarray(lo_m))))

    def contains(self, points_m: np.ndarray, tol: float = 1e-9) -> np.ndarray:
        """Membership of points (M, 3) → (M,) bool, with slack `tol` metres."""
        pts = np.atleast_2d(points_m)
        inside: np.ndarray = np.all(pts @ self.A.T <= self.b + tol, axis=1)
        return inside

    def chebyshev(self) -> tuple[np.ndarray, float]:
        """Centre (3,) and radius of the largest inscribed ball; radius ≤ 0 when empty."""
        from scipy.optimize import linprog  # lazy: scipy.optimize costs ~0.3 s to import

        m = self.A.shape[0]
        c = np.zeros(4)
        c[3] = -1.0
        A_ub = np.hstack((self.A, np.ones((m, 1))))
        res = linprog(c, A_ub=A_ub, b_ub=self.b, bounds=[(None, None)] * 3 + [(None, None)],
                      method="highs")
        if res.status == 3:
            raise CorridorError("polytope is unbounded")
        if not res.success:
            return np.full(3, np.nan), -np.inf
        return res.x[:3], float(res.x[3])

    def intersect(self, other: Polytope) -> Polytope:
        """The intersection (half-spaces of both)."""
        return Polytope(np.vstack((self.A, other.A)), np.concatenate((self.b, other.b)))

    def vertices(self) -> np.ndarray:
        """Vertices (V, 3) of a bounded polytope with non-empty interior."""
        centre, radius = self.chebyshev()
        if not radius > 1e-9:
            raise CorridorError("polytope has an empty interior")
        from scipy.spatial import ConvexHull, HalfspaceIntersection

        hs = HalfspaceIntersection(np.hstack((self.A, -self.b[:, None])), centre)
        pts = hs.intersections
        pts = pts[np.all(np.isfinite(pts), axis=1)]
        pts = pts[self.contains(pts, tol=1e-6)]
        hull = ConvexHull(pts)
        vertices: np.ndarray = pts[hull.vertices]
        return vertices

    def to_json(self) -> dict[str, list[Any]]:
        """{"A": m×3 list, "b": m list} as in the plan document."""
        return {"A": self.A.tolist(), "b": self.b.tolist()}


def unit_rows(polytopes: Polytopes) -> list[tuple[np.ndarray, np.ndarray]]:
    """The same polytopes (A, b) with every row of A scaled to unit norm (b with it)."""
    out = []
    for A, b in polytopes:
        A = np.asarray(A, float)
        nrm = np.linalg.norm(A, axis=1)
        out.append((A / nrm[:, None], np.asarray(b, float) / nrm))
    return out


def axis_bounds(poly: tuple[np.ndarray, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Axis bounds (lo (3,), hi (3,)) of one bounded polytope (exact for boxes, else 6 LPs)."""
    A, b = poly
    lo, hi = np.full(3, -np.inf), np.full(3, np.inf)
    axis_rows = np.isclose(np.abs(A).max(axis=1), 1.0) & (np.count_nonzero(A, axis=1) == 1)
    for h in np.flatnonzero(axis_rows):
        a = int(np.argmax(np.abs(A[h])))
        if A[h, a] > 0:
            hi[a] = min(hi[a], b[h])
        else:
            lo[a] = max(lo[a], -b[h])
    for a in range(3):
        for sign in (1.0, -1.0):
            if (hi if sign > 0 else lo)[a] != (np.inf if sign > 0 else -np.inf):
                continue
            from scipy.optimize import linprog

            c = np.zeros(3)
            c[a] = -sign
            res = linprog(c, A_ub=A, b_ub=b, bounds=[(None, None)] * 3, method="highs")
            if res.status != 0:
                raise ValueError("axis_bounds: the polytope must be bounded and non-empty")
            if sign > 0:
                hi[a] = res.x[a]
            else:
                lo[a] = res.x[a]
    return lo, hi
