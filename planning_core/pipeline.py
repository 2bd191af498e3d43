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
from planning_core.certify import TrajectoryCertificate, certify_trajectory
from planning_core.corridor import Corridor, build_corridor, initial_pieces
from planning_core.errors import PlanningError
from planning_core.mission import MapSpec, Mission, PlannerParams, VehicleSpec
from planning_core.occupancy import VoxelGrid, build_occupancy
from planning_core.sto import StoParams, StoProblem, StoResult, optimize_sto
from planning_core.trajectory import PiecewisePolynomial

MIN_PIECE_TIME_S = 0.05


@dataclass(frozen=True)
class StageTimes:
    """Wall time of each stage of one vehicle's plan, seconds."""

    occupancy_s: float = 0.0
    astar_s: float = 0.0
    corridor_s: float = 0.0
    sto_s: float = 0.0
    certify_s: float = 0.0
    repair_s: float = 0.0

    @property
    def total_s(self) -> float:
        return (self.occupancy_s + self.astar_s + self.corridor_s + self.sto_s + self.certify_s
                + self.repair_s)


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


@dataclass(frozen=True, eq=False)
class Plan:
    """A planned mission."""

    mission: Mission
    vehicles: tuple[VehiclePlan, ...]
    deconfliction: DeconflictionReport = field(default_factory=DeconflictionReport)
    runtime_s: float = 0.0

    @property
    def feasible(self) -> bool:
        return all(v.certificate.feasible for v in self.vehicles)


def _initial_durations(points_m: np.ndarray, v_max: float) -> np.ndarray:
    """Seed eq. (4.30): piece length / v_max, with a floor against zero-length pieces."""
    lengths = np.linalg.norm(np.diff(points_m, axis=0), axis=1)
    return np.maximum(lengths / v_max, MIN_PIECE_TIME_S)


def _stretch(traj: PiecewisePolynomial, k: float) -> PiecewisePolynomial:
    """Same path, k times slower: speed scales by 1/k, acceleration by 1/k²."""
    powers = np.arange(traj.coefficients.shape[-1])
    return PiecewisePolynomial(traj.durations_s * k, traj.coefficients / k ** powers,
                               traj.t0_s)


def _certify(traj: PiecewisePolynomial, corridor: Corridor, sigma: np.ndarray,
             vehicle: VehicleSpec) -> TrajectoryCertificate:
    A, b = corridor.halfspaces()
    polys = [(A[p], b[p]) for p in range(corridor.num_polytopes)]
    return certify_trajectory(traj, polys, sigma, vehicle.v_max, vehicle.a_max)


def plan_vehicle(mission_map: MapSpec, vehicle: VehicleSpec,
                 planner: PlannerParams = PlannerParams(), sto_params: StoParams | None = None,
                 grid: VoxelGrid | None = None) -> VehiclePlan:
    """Plan one vehicle rest-to-rest from start to goal; raises PlanningError if impossible."""
    params = sto_params or StoParams(penalty=planner.corridor_penalty)
    t0 = time.perf_counter()
    if grid is None:
        grid = build_occupancy(mission_map, vehicle.radius_m)
    t1 = time.perf_counter()
    start = np.asarray(vehicle.start_m, float)
    goal = np.asarray(vehicle.goal_m, float)
    path_idx = astar(grid, start, goal)
    pruned = prune_path(grid, path_idx, start, goal)
    t2 = time.perf_counter()
    walk = voxel_walk(grid, pruned)
    corridor = build_corridor(grid, walk)
    points, sigma = initial_pieces(corridor, start, goal, params.piece_length_m)
    t3 = time.perf_counter()
    A, b = corridor.halfspaces()
    problem = StoProblem(start, goal, A, b, sigma, vehicle.v_max, vehicle.a_max)
    sto = optimize_sto(problem, points[1:-1], _initial_durations(points, vehicle.v_max), params)
    t4 = time.perf_counter()
    traj = PiecewisePolynomial(sto.durations_s, sto.coefficients, vehicle.t0_s)
    cert = _certify(traj, corridor, sigma, vehicle)
    sto_cert = cert
    t5 = time.perf_counter()
    repairs: list[str] = []
    attempt = 0
    while cert.max_corridor_violation_m > 0 and attempt < 3:
        attempt += 1
        params = replace(params,
                         weight_corridor=params.weight_corridor * 100,
                         corridor_margin_m=params.corridor_margin_m + 0.03,
                         max_phases=2)
        sto = optimize_sto(problem, sto.waypoints_m, sto.durations_s, params)
        traj = PiecewisePolynomial(sto.durations_s, sto.coefficients, vehicle.t0_s)
        cert = _certify(traj, corridor, sigma, vehicle)
        repairs.append(f"corridor weight x100, margin {params.corridor_margin_m:.2f} m")
    if cert.max_velocity_violation > 0 or cert.max_acceleration_violation > 0:
        k = max(cert.max_speed / vehicle.v_max, np.sqrt(cert.max_acceleration / vehicle.a_max))
        k *= 1.0 + 1e-6
        traj = _stretch(traj, k)
        cert = _certify(traj, corridor, sigma, vehicle)
        repairs.append(f"time stretched x{k:.4f}")
    t6 = time.perf_counter()
    metrics = VehicleMetrics(
        runtime_s=t6 - t0,
        jerk_cost=traj.jerk_cost(),
        total_time_s=traj.total_time_s,
        max_speed=cert.max_speed,
        max_acceleration=cert.max_acceleration,
        max_velocity_violation=cert.max_velocity_violation,
        max_acceleration_violation=cert.max_acceleration_violation,
        max_corridor_violation_m=cert.max_corridor_violation_m,
    )
    return VehiclePlan(
        vehicle=vehicle,
        trajectory=traj,
        astar_path_m=grid.centers(path_idx),
        pruned_path_m=pruned,
        corridor=corridor,
        segment_corridor=sigma,
        certificate=cert,
        sto_certificate=sto_cert,
        metrics=metrics,
        stage_times=StageTimes(t1 - t0, t2 - t1, t3 - t2, t4 - t3, t5 - t4, t6 - t5),
        sto=sto,
        repairs=tuple(repairs),
    )


def plan_mission(mission: Mission, sto_params: StoParams | None = None) -> Plan:
    """Plan every vehicle of the mission and certify pairwise separation.

    Raises PlanningError naming the vehicle when one cannot be planned.
    """
    from planning_core.certify import min_separation

    if mission.planner.method != "sto":
        raise PlanningError(f"planner.method: {mission.planner.method!r} is not available yet "
                            "(only 'sto')")
    t0 = time.perf_counter()
    grids: dict[float, VoxelGrid] = {}
    plans = []
    for k, vehicle in enumerate(mission.vehicles):
        if vehicle.radius_m not in grids:
            grids[vehicle.radius_m] = build_occupancy(mission.map, vehicle.radius_m)
        try:
            plans.append(plan_vehicle(mission.map, vehicle, mission.planner, sto_params,
                                      grids[vehicle.radius_m]))
        except PlanningError as exc:
            raise type(exc)(f"vehicles[{k}] ({vehicle.id}): {exc}") from None
    conflicts = []
    min_sep = float("inf")
    for i in range(len(plans)):
        for j in range(i + 1, len(plans)):
            d, t = min_separation(plans[i].trajectory, plans[j].trajectory)
            required = (plans[i].vehicle.radius_m + plans[j].vehicle.radius_m
                        + mission.planner.safety_margin_m)
            min_sep = min(min_sep, d)
            if d < required:
                conflicts.append(Conflict(plans[i].vehicle.id, plans[j].vehicle.id, d, required, t))
    report = DeconflictionReport((), min_sep, not conflicts, tuple(conflicts))
    return Plan(mission, tuple(plans), report, time.perf_counter() - t0)


def path_lengths(plan: VehiclePlan) -> tuple[float, float]:
    """Lengths of the A* path and of the pruned path, metres."""
    return path_length_m(plan.astar_path_m), path_length_m(plan.pruned_path_m)
