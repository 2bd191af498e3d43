"""The one place that strings the stages together: mission → certified plan.

plan_vehicle: occupancy → A* → line-of-sight pruning → corridor → STO → exact certificate →
repair (`planning_core.refine`) until the certificate holds, or an honest `feasible = False`;
then the planner method's step after STO (`planning_core.methods`).
plan_mission: every vehicle, then deconfliction and the fleet's pairwise separation
certificate (`planning_core.deconflict`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace

import numpy as np

from planning_core.allowance import planning_mission, planning_vehicle
from planning_core.astar import astar, prune_path, voxel_walk
from planning_core.bounds import bottleneck_delay_bound
from planning_core.corridor import build_corridor, initial_pieces
from planning_core.deconflict import DeconflictionReport, deconflict, exact_conflicts
from planning_core.errors import InternalPlanningError, NoPathError, PlanningError
from planning_core.methods import planner_method
from planning_core.mission import MapSpec, Mission, PlannerParams, VehicleSpec
from planning_core.occupancy import VoxelGrid, build_occupancy
from planning_core.refine import optimise_and_certify
from planning_core.sto import CRUISE_LIMIT_MARGIN, StoParams, StoProblem
from planning_core.timing import (
    MIN_PIECE_TIME_S,
    initial_durations,
    rest_to_rest_time,
    route_sto_weights,
)
from planning_core.vehicle_plan import StageTimes, VehiclePlan, metrics_of

__all__ = ["MIN_PIECE_TIME_S", "plan_mission", "plan_vehicle"]
# below this many vehicles, forking workers (each loads the JIT caches) costs more than it saves
PARALLEL_MIN_VEHICLES = 6


@dataclass(frozen=True, eq=False)
class Plan:
    """A planned mission."""

    mission: Mission
    vehicles: tuple[VehiclePlan, ...]
    deconfliction: DeconflictionReport = field(default_factory=DeconflictionReport)
    runtime_s: float = 0.0
    initial_vehicles: tuple[VehiclePlan, ...] = ()  # before deconfliction (same order)
    warnings: tuple[str, ...] = ()  # about the input (e.g. a sparse point cloud)

    @property
    def feasible(self) -> bool:
        return all(v.certificate.feasible for v in self.vehicles)




def plan_vehicle(mission_map: MapSpec, vehicle: VehicleSpec,
                 planner: PlannerParams = PlannerParams(), sto_params: StoParams | None = None,
                 grid: VoxelGrid | None = None) -> VehiclePlan:
    """Plan one vehicle rest-to-rest from start to goal; raises PlanningError if impossible.

    Without `sto_params` and with method "sto", STO cruises near v_max (CRUISE_LIMIT_MARGIN)
    with the time weight and piece length of the route's shape (`timing.route_sto_weights`);
    otherwise StoParams' defaults (the seed's) or the given ones. The vehicle is planned with
    its tracking allowance added to its radius (`planning_core.allowance`)."""
    vehicle = planning_vehicle(vehicle)
    params = sto_params or StoParams(penalty=planner.corridor_penalty)
    t0 = time.perf_counter()
    if grid is None:
        grid = build_occupancy(mission_map, vehicle.radius_m)
    t1 = time.perf_counter()
    start = np.asarray(vehicle.start_m, float)
    goal = np.asarray(vehicle.goal_m, float)
    try:
        path_idx = astar(grid, start, goal)
    except NoPathError as exc:
        from planning_core.hints import finer_resolution_hint

        hint = finer_resolution_hint(mission_map, vehicle.radius_m, start, goal)
        raise NoPathError(f"{exc}; {hint}") from None
    pruned = prune_path(grid, path_idx, start, goal)
    if sto_params is None and planner_method(planner).cruise:
        # cruise near v_max; the route's shape sets the time weight (the MIQP keeps the seed's
        # STO: its uniform-time setup is STO's total time)
        w_time, piece_m = route_sto_weights(pruned)
        params = replace(params, weight_time=w_time, piece_length_m=piece_m,
                         limit_margin=CRUISE_LIMIT_MARGIN)
    t2 = time.perf_counter()
    walk = voxel_walk(grid, pruned)
    corridor = build_corridor(grid, walk)
    points, sigma = initial_pieces(corridor, start, goal, params.piece_length_m, pruned)
    t3 = time.perf_counter()
    A, b = corridor.halfspaces()
    problem = StoProblem(start, goal, A, b, sigma, vehicle.v_max, vehicle.a_max)
    durations = initial_durations(points, vehicle.v_max, vehicle.a_max)
    fixed_times = None
    if len(path_idx) == 1:
        # start and goal in one voxel (a hover, or a move shorter than a voxel): one
        # rest-to-rest piece at its shortest duration within the limits, inside that voxel
        durations = rest_to_rest_time(np.array([np.linalg.norm(goal - start)]),
                                      vehicle.v_max, vehicle.a_max)
        fixed_times = np.zeros(1, bool)
    result = optimise_and_certify(problem, corridor, sigma, vehicle, params, points[1:-1],
                                  durations, free_durations=fixed_times,
                                  refine=planner.refine, safe_polyline_m=points)
    t4 = time.perf_counter()
    sto_s = result.sto.runtime_s
    return VehiclePlan(
        vehicle=vehicle,
        trajectory=result.trajectory,
        astar_path_m=grid.centers(path_idx),
        pruned_path_m=pruned,
        corridor=corridor,
        segment_corridor=sigma,
        certificate=result.certificate,
        sto_certificate=result.sto_certificate,
        metrics=metrics_of(result.trajectory, result.certificate, t4 - t0),
        stage_times=StageTimes(t1 - t0, t2 - t1, t3 - t2, sto_s, t4 - t3 - sto_s),
        sto=result.sto,
        repairs=result.repairs,
        problem=problem,
        sto_params=params,
    )




def _plan_one(args: tuple[MapSpec, VehicleSpec, PlannerParams, StoParams | None, VoxelGrid]
              ) -> VehiclePlan | PlanningError:
    """Process-pool entry: plan one vehicle, returning (not raising) planning errors."""
    mission_map, vehicle, planner, sto_params, grid = args
    try:
        vp = plan_vehicle(mission_map, vehicle, planner, sto_params, grid)
        after = planner_method(planner).after
        return vp if after is None else after(vp, planner)
    except PlanningError as exc:
        return exc
    except Exception as exc:  # a defect, never a traceback: the vehicle is named by the caller
        return InternalPlanningError(f"internal error ({type(exc).__name__}: {exc})")


def plan_mission(mission: Mission, sto_params: StoParams | None = None,
                 workers: int = 1) -> Plan:
    """Plan every vehicle of the mission, deconflict, and certify pairwise separation.

    workers > 1 plans the vehicles in that many forked processes (each plan is deterministic
    and independent, so the result is the same as with one). planner.method "miqp" replaces
    each STO trajectory by the MIQP's (`planning_core.methods`). Raises PlanningError naming the
    vehicle when one cannot be planned. Every stage sees each vehicle's radius widened by its
    tracking allowance (`planning_core.allowance`); the plan keeps the mission as given.
    """
    t0 = time.perf_counter()
    given, mission = mission, planning_mission(mission)
    grids: dict[float, VoxelGrid] = {}
    for vehicle in mission.vehicles:
        if vehicle.radius_m not in grids:
            grids[vehicle.radius_m] = build_occupancy(mission.map, vehicle.radius_m)
    jobs = [(mission.map, v, mission.planner, sto_params, grids[v.radius_m])
            for v in mission.vehicles]
    if workers > 1 and len(jobs) >= PARALLEL_MIN_VEHICLES:
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor

        with ProcessPoolExecutor(min(workers, len(jobs)), mp_context=mp.get_context("fork")) as ex:
            results = list(ex.map(_plan_one, jobs))
    else:
        results = [_plan_one(job) for job in jobs]
    plans: list[VehiclePlan] = []
    for k, (vehicle, res) in enumerate(zip(mission.vehicles, results, strict=True)):
        if isinstance(res, PlanningError):
            raise res.located(f"vehicles[{k}]", vehicle.id)
        plans.append(res)
    warnings = _map_warnings(mission)
    if len(plans) < 2:
        return Plan(given, tuple(plans), DeconflictionReport(), time.perf_counter() - t0,
                    warnings=warnings)
    initial_conflicts, initial_min, _ = exact_conflicts(plans, mission.planner.safety_margin_m)
    params = mission.planner
    if planner_method(params).departure_delays and params.delay_rule == "seed":
        # the method's trajectories have their own pieces: delay them by departure, not by
        # STO re-runs
        params = replace(params, delay_rule="clearing")
    def replan(plan: VehiclePlan, grid: VoxelGrid) -> VehiclePlan:
        vp = plan_vehicle(mission.map, plan.vehicle, mission.planner, sto_params, grid)
        after = planner_method(mission.planner).after
        return vp if after is None else after(vp, mission.planner)

    try:
        laned = plans
        if params.delay_rule == "spacetime" and params.max_rounds > 0:
            # opposite directions through a narrow passage in different lanes (`lanes.py`)
            from planning_core.lanes import plan_in_lanes

            laned, _ = plan_in_lanes(plans, grids, params.safety_margin_m, replan)
        final, report, _ = deconflict(laned, params, grids)
    except PlanningError:
        raise
    except Exception as exc:  # broad: a defect is an internal error naming the stage
        raise InternalPlanningError(
            f"deconfliction: internal error ({type(exc).__name__}: {exc})") from exc
    initial = tuple(plans)  # the free-flight plans: delays count from them
    added = float(sum(p.trajectory.end_time_s - b.trajectory.end_time_s
                      for p, b in zip(final, initial, strict=True)))
    report = replace(report, initial_min_separation_m=initial_min,
                     initial_conflicts=tuple(initial_conflicts), total_added_delay_s=added,
                     delay_bound=bottleneck_delay_bound(
                         mission, [p.trajectory for p in initial]))
    return Plan(given, final, report, time.perf_counter() - t0, initial, warnings)


def _map_warnings(mission: Mission) -> tuple[str, ...]:
    """Warnings about the map that the plan document carries (`warnings`)."""
    from planning_core.pointcloud import sampling_warnings

    radius = min(v.radius_m for v in mission.vehicles)
    return sampling_warnings(mission.map.points_m, mission.map.point_spacing_m, radius)
