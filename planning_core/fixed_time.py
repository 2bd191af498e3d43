"""The fixed-time problem and its one result type, shared by every backend.

With the piece durations T fixed, minimising the jerk cost of a rest-to-rest quintic spline
whose pieces stay in convex polytopes and below the speed and acceleration limits is convex
once the piece→polytope assignment σ is fixed (the QP, the SOCP) and a mixed-integer problem
when σ is free (the MIQP). `FixedTimeProblem` states it once; `planning_core.solve.solve`
dispatches it to a backend by name, and every backend answers with a `FixedTimeResult` (or a
subclass adding its own diagnostics), like scipy.optimize's one `OptimizeResult`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from planning_core.certify import TrajectoryCertificate
from planning_core.polytope import Polytopes
from planning_core.trajectory import PiecewisePolynomial

__all__ = ["CERT_TOL", "STATUS_MESSAGES", "FixedTimeProblem", "FixedTimeResult"]

#: the exact certificate's tolerance every fixed-time backend checks its result at
CERT_TOL = 1e-6

#: what each status means, in words (`FixedTimeResult.message` when the backend gives none);
#: whether the exact certificate holds is `FixedTimeResult.success`, not the status
STATUS_MESSAGES = {
    "solved": "the solver found a solution",
    "solved_inaccurate": "the solver found a solution to a loose tolerance",
    "optimal": "solved to optimality (within the gap limit)",
    "node_limit": "the node budget ended the search: the best plan found, with its gap",
    "node_limit_no_solution": "the node budget ended the search before any plan was found",
    "time_limit": "the outer wall-clock net ended the solve (machine-dependent)",
    "time_limit_no_solution": "the outer wall-clock net ended the solve before any plan",
    "infeasible": "no plan satisfies the constraints",
    "unbounded": "the problem is unbounded (a modelling defect)",
    "max_iter": "the solver's iteration budget ran out",
    "non_convex": "the solver found the problem non-convex (a modelling defect)",
    "not_certified": "solved, but the exact certificate fails",
    "licence_limit": "the model is larger than the solver's licence allows",
    "unsolved": "the solver gave no usable answer",
}


@dataclass(frozen=True, eq=False)
class FixedTimeProblem:
    """Rest-to-rest minimum-jerk pieces with fixed durations in a corridor of polytopes.

    start_m, goal_m: (3,) metres. polytopes: P × (A (m, 3), b (m,)) {x : A x ≤ b}, metres.
    durations_s: (N,) seconds. v_max_mps, a_max_mps2: limits.
    segment_corridor: (N,) polytope index σ(i) of each piece — required by the QP and the
    SOCP; the MIQP chooses σ itself and uses it, when given, as the reference of its window.
    margin_m: every polytope shrunk by this much; limit_margin: both limits × (1 − it).
    """

    start_m: np.ndarray
    goal_m: np.ndarray
    polytopes: Polytopes
    durations_s: np.ndarray
    v_max_mps: float
    a_max_mps2: float
    segment_corridor: np.ndarray | None = None
    margin_m: float = 0.0
    limit_margin: float = 0.0

    def __post_init__(self) -> None:
        T = np.asarray(self.durations_s, float)
        for name in ("start_m", "goal_m"):
            if np.shape(getattr(self, name)) != (3,):
                shape = np.shape(getattr(self, name))
                raise ValueError(f"{name}: expected shape (3,), got {shape}")
        if T.ndim != 1 or T.size == 0 or not np.all(np.isfinite(T) & (T > 0)):
            raise ValueError("durations_s: need N ≥ 1 positive finite durations")
        if self.segment_corridor is not None and np.shape(self.segment_corridor) != T.shape:
            raise ValueError(f"segment_corridor: expected shape {T.shape}, "
                             f"got {np.shape(self.segment_corridor)}")
        if not (self.v_max_mps > 0 and self.a_max_mps2 > 0):
            raise ValueError("v_max_mps, a_max_mps2: must be positive")


@dataclass(frozen=True, eq=False)
class FixedTimeResult:
    """Outcome of a fixed-time solve; the arrays are None when there is no solution.

    status: a key of `STATUS_MESSAGES` (or a backend's own status string); success: a
    trajectory came back and passes the exact certificate (tol 1e-6); message: the status in
    words. waypoints_m (N-1, 3), coefficients (N, 3, 6) ascending powers (MINCO layout),
    durations_s (N,), segment_corridor (N,) the σ it lies in; jerk_cost m²/s⁵ (nan without a
    solution); runtime_s wall time including set-up and certificate; iterations the solver's
    (ADMM or interior-point iterations, branch-and-bound nodes); method the backend's name.
    """

    status: str
    success: bool
    waypoints_m: np.ndarray | None
    coefficients: np.ndarray | None
    jerk_cost: float
    runtime_s: float
    iterations: int
    certificate: TrajectoryCertificate | None = None
    durations_s: np.ndarray | None = None
    segment_corridor: np.ndarray | None = None
    method: str = ""
    message: str = ""

    def __post_init__(self) -> None:
        if not self.message:
            object.__setattr__(self, "message", STATUS_MESSAGES.get(self.status, self.status))

    def trajectory(self, t0_s: float = 0.0) -> PiecewisePolynomial | None:
        """The result as a trajectory starting at mission time `t0_s`."""
        if self.coefficients is None or self.durations_s is None:
            return None
        return PiecewisePolynomial(self.durations_s, self.coefficients, t0_s)
