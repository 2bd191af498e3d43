"""The planner's methods (`PlannerParams.method`), dispatched in one place.

Every vehicle is first planned by STO (`planning_core.pipeline.plan_vehicle`); a method says
how STO is tuned and what runs after it:

- "sto": STO cruising near v_max with the route's weights; nothing after it.
- "miqp": STO with the seed's settings, then the seed's MIQP (§4.3) on its corridor
  (`miqp_vehicle`), its pieces delayed by departure in deconfliction.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from planning_core.errors import PlanningError
from planning_core.mission import PlannerParams
from planning_core.vehicle_plan import VehiclePlan, certify_on_corridor, metrics_of

__all__ = ["PLANNER_METHODS", "PlannerMethod", "miqp_vehicle", "planner_method"]


MIQP_TIME_FACTORS = (1.0, 1.05, 1.1, 1.2, 1.35, 1.5)


def miqp_vehicle(vp: VehiclePlan, time_limit_s: float | None = None, solver: str = "scip",
                 times: str = "uniform") -> VehiclePlan:
    """The seed's MIQP (§4.3) on an STO plan's corridor: with times "uniform", first with
    STO's total time spread uniformly (§4.1); if that gives no certified plan in the limit (or
    with times "sto" straight away), with STO's own allocation (stretched by the first factor
    of MIQP_TIME_FACTORS that gives one). Each attempt ends on deterministic budgets (search
    solves, SCIP nodes); `time_limit_s` is each attempt's outer wall-clock net (default
    `MIQP_WALL_CLOCK_S`), named in `repairs` when it fired; `solver`: "scip" or "gurobi".
    Raises PlanningError if no attempt gives a certified plan."""
    # imported here: the MIQP loads SCIP, which a plan by STO never needs
    from planning_core.miqp import MIQP_WALL_CLOCK_S, miqp_from_sto

    limit_s = MIQP_WALL_CLOCK_S if time_limit_s is None else time_limit_s
    assert vp.problem is not None  # set by plan_vehicle
    v = vp.vehicle
    polys = vp.corridor.halfspace_list()
    if times not in ("uniform", "sto"):
        raise ValueError(f"times: 'uniform' or 'sto', got {times!r}")
    attempts = [(1.0, False)] if times == "uniform" else []
    attempts += [(f, True) for f in MIQP_TIME_FACTORS]
    tried = []
    spent_s = 0.0
    for factor, keep in attempts:
        res, _ = miqp_from_sto(vp.problem.start_m, vp.problem.goal_m, polys,
                               vp.sto.durations_s * factor, vp.segment_corridor,
                               vp.sto.coefficients / factor ** np.arange(6), v.v_max, v.a_max,
                               keep_sto_times=keep, time_limit_s=limit_s, solver=solver)
        spent_s += res.runtime_s
        window = "" if res.window is None else f", window ±{res.window}"
        net = ", search stopped by the wall clock" if res.search_stop == "wall_clock" else ""
        tried.append(f"x{factor:g} {'STO times' if keep else 'uniform'}{window}: {res.status}"
                     f"{net}")
        traj = res.trajectory(v.t0_s)
        if res.success and traj is not None:
            sigma = np.asarray(res.segment_corridor, dtype=np.int64)
            cert = certify_on_corridor(traj, vp.corridor, sigma, v)
            if cert.feasible:
                gap = "" if res.gap is None else f", gap {res.gap:.3g}"
                note = f"miqp ({'; '.join(tried)}{gap})"
                return replace(vp, trajectory=traj, segment_corridor=sigma, certificate=cert,
                               metrics=metrics_of(traj, cert, vp.metrics.runtime_s + spent_s),
                               repairs=(*vp.repairs, note))
    raise PlanningError(f"MIQP found no certified plan ({'; '.join(tried)})")


def _after_miqp(vp: VehiclePlan, planner: PlannerParams) -> VehiclePlan:
    if len(vp.astar_path_m) == 1:
        # one voxel: a single rest-to-rest piece, already minimum jerk for its duration
        # (the MIQP's control-point cones would need 1.86x its time to admit it)
        return replace(vp, repairs=(*vp.repairs, "miqp not run: start and goal in one "
                                    "voxel, one rest-to-rest piece"))
    return miqp_vehicle(vp, solver=planner.miqp_solver, times=planner.miqp_times)


@dataclass(frozen=True)
class PlannerMethod:
    """What a planner method changes: STO cruising near v_max with the route's weights
    (`cruise`), the step after STO (`after`, None for none), and whether deconfliction's
    seed rule must delay by departure instead (`departure_delays`: the method's pieces are
    not STO's, so the seed's STO re-runs over pre-conflict pieces do not apply)."""

    cruise: bool
    after: Callable[[VehiclePlan, PlannerParams], VehiclePlan] | None
    departure_delays: bool


#: the planner's methods by name (`PlannerParams.method`)
PLANNER_METHODS: dict[str, PlannerMethod] = {
    "sto": PlannerMethod(cruise=True, after=None, departure_delays=False),
    "miqp": PlannerMethod(cruise=False, after=_after_miqp, departure_delays=True),
}


def planner_method(planner: PlannerParams) -> PlannerMethod:
    """The `PlannerMethod` of `planner.method` (validated by the mission: always known)."""
    return PLANNER_METHODS[planner.method]
