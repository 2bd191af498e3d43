"""What one vehicle's plan holds: the plan itself, its metrics and stage times.

`VehiclePlan` is what the pipeline, the deconfliction, the methods after STO and the plan
document share; `certify_on_corridor` and `metrics_of` are the two ways every stage checks
and measures a trajectory, so they live beside it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from planning_core.certify import TrajectoryCertificate, certify_trajectory
from planning_core.corridor import Corridor
from planning_core.mission import VehicleSpec
from planning_core.sto import StoParams, StoProblem, StoResult
from planning_core.trajectory import PiecewisePolynomial

__all__ = ["StageTimes", "VehicleMetrics", "VehiclePlan", "certify_on_corridor", "metrics_of",
           "stretch_trajectory"]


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

    def to_json(self) -> dict[str, Any]:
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




def stretch_trajectory(traj: PiecewisePolynomial, k: float) -> PiecewisePolynomial:
    """Same path, k times slower: speed scales by 1/k, acceleration by 1/k²."""
    powers = np.arange(traj.coefficients.shape[-1])
    return PiecewisePolynomial(traj.durations_s * k, traj.coefficients / k ** powers,
                               traj.t0_s)


def certify_on_corridor(traj: PiecewisePolynomial, corridor: Corridor, sigma: np.ndarray,
                        vehicle: VehicleSpec) -> TrajectoryCertificate:
    """The exact certificate of `traj` in `corridor` with assignment σ and the vehicle's limits."""
    return certify_trajectory(traj, corridor.halfspace_list(), sigma, vehicle.v_max,
                              vehicle.a_max)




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
