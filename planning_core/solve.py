"""One entry point for the fixed-time problem: `solve(problem, method=...)`.

Like `scipy.optimize.minimize(method=...)`, one dispatcher over the backends, one result type
(`planning_core.fixed_time.FixedTimeResult`; the SOCP and the MIQP add their diagnostics in a
subclass). Methods:

- "socp": the seed's exact control-point cones, Clarabel (`planning_core.socp`); σ given.
- "qp": the cones replaced by inscribed polytopes, OSQP (`planning_core.qp`); σ given.
- "miqp": σ free, SCIP or Gurobi (`options["solver"]`; `planning_core.miqp`); the problem's σ,
  when given, is the reference of the search window.

Backend options pass through as keyword arguments (see each backend's function).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace
from typing import Any

from planning_core.fixed_time import FixedTimeProblem, FixedTimeResult

__all__ = ["METHODS", "solve"]


# Each backend is imported when first used: its solver library (OSQP, Clarabel, SCIP) costs
# start-up time that a plan by STO alone never needs.
def _qp(p: FixedTimeProblem, **options: Any) -> FixedTimeResult:
    from planning_core.qp import solve_fixed_assignment_qp

    return solve_fixed_assignment_qp(p.start_m, p.goal_m, p.polytopes, _sigma(p, "qp"),
                                     p.durations_s, p.v_max_mps, p.a_max_mps2,
                                     options.pop("warm_waypoints", None), margin_m=p.margin_m,
                                     limit_margin=p.limit_margin, **options)


def _socp(p: FixedTimeProblem, **options: Any) -> FixedTimeResult:
    from planning_core.socp import solve_fixed_assignment_socp

    return solve_fixed_assignment_socp(p.start_m, p.goal_m, p.polytopes, _sigma(p, "socp"),
                                       p.durations_s, p.v_max_mps, p.a_max_mps2,
                                       margin_m=p.margin_m, limit_margin=p.limit_margin,
                                       **options)


def _miqp(p: FixedTimeProblem, **options: Any) -> FixedTimeResult:
    from planning_core.miqp import solve_miqp

    if p.margin_m or p.limit_margin:
        raise ValueError("method 'miqp': margin_m and limit_margin are not supported (its "
                         "constraints carry their own tightening)")
    return solve_miqp(p.start_m, p.goal_m, p.polytopes, p.durations_s, p.v_max_mps,
                      p.a_max_mps2, reference_sigma=p.segment_corridor, **options)


def _sigma(p: FixedTimeProblem, method: str) -> Any:
    if p.segment_corridor is None:
        raise ValueError(f"segment_corridor: method {method!r} needs the piece→polytope "
                         "assignment (only 'miqp' chooses it)")
    return p.segment_corridor


#: the fixed-time methods by name
METHODS: dict[str, Callable[..., FixedTimeResult]] = {"socp": _socp, "qp": _qp, "miqp": _miqp}


def solve(problem: FixedTimeProblem, method: str = "socp", **options: Any) -> FixedTimeResult:
    """Solve `problem` with `method` ("socp", "qp" or "miqp"); `options` go to the backend.

    The result's `method` names the backend that answered ("socp", "qp", "miqp-scip",
    "miqp-gurobi"); ValueError for an unknown method or a missing σ.
    """
    try:
        backend = METHODS[method]
    except KeyError:
        names = ", ".join(map(repr, METHODS))
        raise ValueError(f"method: one of {names}, got {method!r}") from None
    result = backend(problem, **options)
    return result if result.method else replace(result, method=method)
