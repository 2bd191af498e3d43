"""The one place that strings the stages together: mission → certified plan.

plan_vehicle: occupancy → A* → line-of-sight pruning → corridor → STO → exact certificate →
repair (stronger corridor weights and wider margins, then time stretching) until the
certificate holds, or an honest `feasible = False`.
plan_mission: every vehicle, then the fleet's pairwise separation certificate.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace

import numpy as np

from planning_core.astar import astar, path_length_m, prune_path, voxel_walk
from planning_core.bounds import DelayBound, bottleneck_delay_bound
from planning_core.certify import TrajectoryCertificate, certify_trajectory
from planning_core.corridor import Corridor, build_corridor, initial_pieces
from planning_core.errors import InternalPlanningError, NoPathError, PlanningError
from planning_core.mission import MapSpec, Mission, PlannerParams, VehicleSpec
from planning_core.occupancy import VoxelGrid, build_occupancy
from planning_core.sto import (
    CRUISE_LIMIT_MARGIN,
    StoParams,
    StoProblem,
    StoResult,
    optimize_sto,
)
from planning_core.timing import (
    MIN_PIECE_TIME_S,
    initial_durations,
    rest_to_rest_time,
    route_sto_weights,
    stop_and_go,
)
from planning_core.trajectory import PiecewisePolynomial

__all__ = ["MIN_PIECE_TIME_S", "plan_mission", "plan_vehicle"]
# below this many vehicles, forking workers (each loads the JIT caches) costs more than it saves
PARALLEL_MIN_VEHICLES = 6


@dataclass(frozen=True)
class StageTimes:
    """Wall time of each stage of one vehicle's plan, seconds."""

    occupancy_s: float = 0.0
    astar_s: float = 0.0
    corridor_s: float = 0.0
    sto_s: float = 0.0
    certify_s: float = 0.0  # the exact certificate and any repair it asked for

    @property
    def total_s(self) -> float:
        return self.occupancy_s + self.astar_s + self.corridor_s + self.sto_s + self.certify_s


@dataclass(frozen=True)
class VehicleMetrics:
    """The seed's metrics (Tables 5.1-5.4) for one trajectory."""

    runtime_s: float
    jerk_cost: float
    total_time_s: float
    max_speed: float
    max_acceleration: float
    max_velocity_violation: float
    max_acceleration_violation: float
    max_corridor_violation_m: float

    def to_json(self) -> dict:
        return {k: float(getattr(self, k)) for k in self.__dataclass_fields__}


@dataclass(frozen=True, eq=False)
class VehiclePlan:
    """Everything planned for one vehicle; arrays in metres (ENU) and seconds."""

    vehicle: VehicleSpec
    trajectory: PiecewisePolynomial
    astar_path_m: np.ndarray
    pruned_path_m: np.ndarray
    corridor: Corridor
    segment_corridor: np.ndarray
    certificate: TrajectoryCertificate
    sto_certificate: TrajectoryCertificate
    metrics: VehicleMetrics
    stage_times: StageTimes
    sto: StoResult
    repairs: tuple[str, ...] = ()
    problem: StoProblem | None = None
    sto_params: StoParams | None = None


@dataclass(frozen=True)
class Conflict:
    """Two vehicles closer than required: minimum distance and when it happens."""

    vehicle_a: str
    vehicle_b: str
    min_distance_m: float
    required_m: float
    time_s: float


@dataclass(frozen=True)
class DeconflictionReport:
    """Rounds of the deconfliction loop and the exact separation certificate after it."""

    rounds: tuple[dict, ...] = ()
    min_separation_m: float = float("inf")
    conflict_free: bool = True
    conflicts: tuple[Conflict, ...] = ()
    runtime_s: float = 0.0
    initial_min_separation_m: float = float("inf")
    initial_conflicts: tuple[Conflict, ...] = ()
    total_added_delay_s: float = 0.0  # Σ (arrival − free-flight arrival) over the vehicles
    delay_bound: DelayBound | None = None  # for a wall with one gap (bounds.py), else None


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


def _stretch(traj: PiecewisePolynomial, k: float) -> PiecewisePolynomial:
    """Same path, k times slower: speed scales by 1/k, acceleration by 1/k²."""
    powers = np.arange(traj.coefficients.shape[-1])
    return PiecewisePolynomial(traj.durations_s * k, traj.coefficients / k ** powers,
                               traj.t0_s)


def _certify(traj: PiecewisePolynomial, corridor: Corridor, sigma: np.ndarray,
             vehicle: VehicleSpec) -> TrajectoryCertificate:
    return certify_trajectory(traj, corridor.halfspace_list(), sigma, vehicle.v_max,
                              vehicle.a_max)


@dataclass(frozen=True, eq=False)
class CertifiedTrajectory:
    """An STO result after the exact certificate and any repair."""

    sto: StoResult
    trajectory: PiecewisePolynomial
    certificate: TrajectoryCertificate
    sto_certificate: TrajectoryCertificate
    repairs: tuple[str, ...]


def _refine_fixed_assignment(problem: StoProblem, corridor: Corridor, sigma: np.ndarray,
                             vehicle: VehicleSpec, sto: StoResult, start_time: float,
                             free_waypoints: np.ndarray | None):
    """Hard fixed-assignment refinement with STO's times and σ: the SOCP (the seed's exact
    control-point cones), else the QP (inscribed polytopes). None when both fail or a
    waypoint is frozen. Returns (trajectory, certificate, label)."""
    from planning_core.qp import QpResult, solve_fixed_assignment_qp
    from planning_core.socp import solve_fixed_assignment_socp

    if free_waypoints is not None and not np.all(free_waypoints):
        return None  # frozen waypoints (deconfliction) are not the refinement's to move
    polys = corridor.halfspace_list()
    socp = solve_fixed_assignment_socp(problem.start_m, problem.goal_m, polys, sigma,
                                       sto.durations_s, vehicle.v_max, vehicle.a_max)
    found: QpResult = socp
    label = "fixed-assignment SOCP"
    if not socp.success:
        found = solve_fixed_assignment_qp(problem.start_m, problem.goal_m, polys, sigma,
                                          sto.durations_s, vehicle.v_max, vehicle.a_max,
                                          sto.waypoints_m)
        label = "fixed-assignment QP"
    if not found.success:
        return None
    assert found.coefficients is not None  # a successful result always carries them
    traj = PiecewisePolynomial(sto.durations_s, found.coefficients, start_time)
    return traj, _certify(traj, corridor, sigma, vehicle), label


def optimise_and_certify(problem: StoProblem, corridor: Corridor, sigma: np.ndarray,
                         vehicle: VehicleSpec, params: StoParams, waypoints_m: np.ndarray,
                         durations_s: np.ndarray, free_waypoints: np.ndarray | None = None,
                         free_durations: np.ndarray | None = None,
                         t0_s: float | None = None, refine: str = "none",
                         safe_polyline_m: np.ndarray | None = None) -> CertifiedTrajectory:
    """STO from an initial guess, then the exact certificate, then refinement or repair.

    refine = "qp": the hard fixed-assignment refinement (STO's times and σ: the SOCP with the
    seed's exact control-point cones, else the QP) replaces the STO curve whenever it succeeds
    and certifies. With "none", or when it fails, repair: that refinement if the certificate
    fails; then corridor violations → re-optimise with 100× corridor weight
    and a wider margin (up to 3 times; an STO that fails numerically is discarded); if the
    corridor is still left and `safe_polyline_m` (N+1, 3) is given — points whose segment i
    lies in polytope σ_i — the SOCP at the stop-and-go times along it, else the stop-and-go
    curve itself (`timing.stop_and_go`, certified by construction); speed/acceleration
    violations → stretch time by k (v/k, a/k²), which keeps the path and therefore the
    corridor. Frozen masks are honoured.
    """
    start_time = vehicle.t0_s if t0_s is None else t0_s
    sto = optimize_sto(problem, waypoints_m, durations_s, params, free_waypoints, free_durations)
    traj = PiecewisePolynomial(sto.durations_s, sto.coefficients, start_time)
    cert = _certify(traj, corridor, sigma, vehicle)
    raw_cert = cert
    repairs: list[str] = []
    if sto.status == "failed":
        repairs.append(f"STO failed ({sto.message})")
    if refine == "qp" or not cert.feasible:
        refined = _refine_fixed_assignment(problem, corridor, sigma, vehicle, sto, start_time,
                                           free_waypoints)
        if refined is not None and refined[1].feasible:
            traj, cert, label = refined
            repairs.append(label)
    attempt = 0
    while cert.max_corridor_violation_m > 0 and attempt < 3:
        attempt += 1
        params = replace(params,
                         weight_corridor=params.weight_corridor * 100,
                         corridor_margin_m=params.corridor_margin_m + 0.03,
                         max_phases=2)
        label = f"corridor weight x100, margin {params.corridor_margin_m:.2f} m"
        retry = optimize_sto(problem, sto.waypoints_m, sto.durations_s, params, free_waypoints,
                             free_durations)
        if retry.status == "failed":
            repairs.append(f"{label}: STO failed, kept the curve before")
            break
        sto = retry
        traj = PiecewisePolynomial(sto.durations_s, sto.coefficients, start_time)
        cert = _certify(traj, corridor, sigma, vehicle)
        repairs.append(label)
    if cert.max_corridor_violation_m > 0 and safe_polyline_m is not None:
        traj, cert, label = _safe_fallback(problem, corridor, sigma, vehicle, sto, start_time,
                                           safe_polyline_m)
        repairs.append(label)
    if cert.max_velocity_violation > 0 or cert.max_acceleration_violation > 0:
        k = max(cert.max_speed / vehicle.v_max, np.sqrt(cert.max_acceleration / vehicle.a_max))
        k *= 1.0 + 1e-6
        traj = _stretch(traj, k)
        cert = _certify(traj, corridor, sigma, vehicle)
        repairs.append(f"time stretched x{k:.4f}")
    return CertifiedTrajectory(sto, traj, cert, raw_cert, tuple(repairs))


def _safe_fallback(problem: StoProblem, corridor: Corridor, sigma: np.ndarray,
                   vehicle: VehicleSpec, sto: StoResult, start_time: float,
                   polyline_m: np.ndarray) -> tuple[PiecewisePolynomial, TrajectoryCertificate,
                                                    str]:
    """The last corridor repair: the fixed-assignment SOCP/QP at the stop-and-go times along
    `polyline_m` (smooth, lower jerk) if it certifies, else the stop-and-go curve itself."""
    go = stop_and_go(polyline_m, vehicle.v_max, vehicle.a_max, start_time)
    timed = replace(sto, durations_s=np.array(go.durations_s), waypoints_m=polyline_m[1:-1])
    refined = _refine_fixed_assignment(problem, corridor, sigma, vehicle, timed, start_time, None)
    if refined is not None and refined[1].feasible:
        return refined[0], refined[1], f"{refined[2]} at stop-and-go times"
    return go, _certify(go, corridor, sigma, vehicle), "stop-and-go along the initial pieces"


def metrics_of(trajectory: PiecewisePolynomial, cert: TrajectoryCertificate,
               runtime_s: float) -> VehicleMetrics:
    """The seed's metrics of a certified trajectory."""
    return VehicleMetrics(
        runtime_s=runtime_s,
        jerk_cost=trajectory.jerk_cost(),
        total_time_s=trajectory.total_time_s,
        max_speed=cert.max_speed,
        max_acceleration=cert.max_acceleration,
        max_velocity_violation=cert.max_velocity_violation,
        max_acceleration_violation=cert.max_acceleration_violation,
        max_corridor_violation_m=cert.max_corridor_violation_m,
    )


def plan_vehicle(mission_map: MapSpec, vehicle: VehicleSpec,
                 planner: PlannerParams = PlannerParams(), sto_params: StoParams | None = None,
                 grid: VoxelGrid | None = None) -> VehiclePlan:
    """Plan one vehicle rest-to-rest from start to goal; raises PlanningError if impossible.

    Without `sto_params` and with method "sto", STO cruises near v_max (CRUISE_LIMIT_MARGIN)
    with the time weight and piece length of the route's shape (`timing.route_sto_weights`);
    otherwise StoParams' defaults (the seed's) or the given ones."""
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
    if sto_params is None and planner.method == "sto":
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
        if res.success and res.coefficients is not None:
            traj = PiecewisePolynomial(res.durations_s, res.coefficients, v.t0_s)
            sigma = np.asarray(res.sigma, dtype=np.int64)
            cert = _certify(traj, vp.corridor, sigma, v)
            if cert.feasible:
                gap = "" if res.gap is None else f", gap {res.gap:.3g}"
                note = f"miqp ({'; '.join(tried)}{gap})"
                return replace(vp, trajectory=traj, segment_corridor=sigma, certificate=cert,
                               metrics=metrics_of(traj, cert, vp.metrics.runtime_s + spent_s),
                               repairs=(*vp.repairs, note))
    raise PlanningError(f"MIQP found no certified plan ({'; '.join(tried)})")


def _plan_one(args: tuple) -> VehiclePlan | PlanningError:
    """Process-pool entry: plan one vehicle, returning (not raising) planning errors."""
    mission_map, vehicle, planner, sto_params, grid = args
    try:
        vp = plan_vehicle(mission_map, vehicle, planner, sto_params, grid)
        if planner.method == "miqp" and len(vp.astar_path_m) == 1:
            # one voxel: a single rest-to-rest piece, already minimum jerk for its duration
            # (the MIQP's control-point cones would need 1.86x its time to admit it)
            return replace(vp, repairs=(*vp.repairs, "miqp not run: start and goal in one "
                                        "voxel, one rest-to-rest piece"))
        if planner.method == "miqp":
            return miqp_vehicle(vp, solver=planner.miqp_solver, times=planner.miqp_times)
        return vp
    except PlanningError as exc:
        return exc
    except Exception as exc:  # a defect, never a traceback: the vehicle is named by the caller
        return InternalPlanningError(f"internal error ({type(exc).__name__}: {exc})")


def plan_mission(mission: Mission, sto_params: StoParams | None = None,
                 workers: int = 1) -> Plan:
    """Plan every vehicle of the mission, deconflict, and certify pairwise separation.

    workers > 1 plans the vehicles in that many forked processes (each plan is deterministic
    and independent, so the result is the same as with one). planner.method "miqp" replaces
    each STO trajectory by the MIQP's (`miqp_vehicle`). Raises PlanningError naming the
    vehicle when one cannot be planned.
    """
    t0 = time.perf_counter()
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
            raise type(res)(f"vehicles[{k}] ({vehicle.id}): {res}")
        plans.append(res)
    warnings = _map_warnings(mission)
    if len(plans) < 2:
        return Plan(mission, tuple(plans), DeconflictionReport(), time.perf_counter() - t0,
                    warnings=warnings)
    from planning_core.deconflict import deconflict, exact_conflicts

    initial_conflicts, initial_min, _ = exact_conflicts(plans, mission.planner.safety_margin_m)
    params = mission.planner
    if params.method == "miqp" and params.delay_rule == "seed":
        # MIQP trajectories have their own pieces: delay them by departure, not by STO re-runs
        params = replace(params, delay_rule="clearing")
    try:
        final, report, initial = deconflict(plans, params, grids)
    except PlanningError:
        raise
    except Exception as exc:
        raise InternalPlanningError(
            f"deconfliction: internal error ({type(exc).__name__}: {exc})") from exc
    added = float(sum(p.trajectory.end_time_s - b.trajectory.end_time_s
                      for p, b in zip(final, initial, strict=True)))
    report = replace(report, initial_min_separation_m=initial_min,
                     initial_conflicts=tuple(initial_conflicts), total_added_delay_s=added,
                     delay_bound=bottleneck_delay_bound(
                         mission, [p.trajectory for p in initial]))
    return Plan(mission, final, report, time.perf_counter() - t0, initial, warnings)


def _map_warnings(mission: Mission) -> tuple[str, ...]:
    """Warnings about the map that the plan document carries (`warnings`)."""
    from planning_core.pointcloud import sampling_warnings

    radius = min(v.radius_m for v in mission.vehicles)
    return sampling_warnings(mission.map.points_m, mission.map.point_spacing_m, radius)


def path_lengths(plan: VehiclePlan) -> tuple[float, float]:
    """Lengths of the A* path and of the pruned path, metres."""
    return path_length_m(plan.astar_path_m), path_length_m(plan.pruned_path_m)
