"""STO, then the exact certificate, then refinement or repair until it holds.

`optimise_and_certify` is the step every planner of one trajectory runs (the pipeline's first
plan, the deconfliction's re-plans with frozen pieces): STO from an initial guess, the exact
certificate, the hard fixed-assignment refinement (`planning_core.solve`: the SOCP, else the
QP), stronger corridor weights, the stop-and-go fallback, and time stretching.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from planning_core.certify import TrajectoryCertificate
from planning_core.corridor import Corridor
from planning_core.fixed_time import FixedTimeProblem, FixedTimeResult
from planning_core.mission import VehicleSpec
from planning_core.solve import solve
from planning_core.sto import StoParams, StoProblem, StoResult, optimise_sto
from planning_core.timing import stop_and_go
from planning_core.trajectory import PiecewisePolynomial
from planning_core.vehicle_plan import certify_on_corridor, stretch_trajectory

__all__ = ["CertifiedTrajectory", "optimise_and_certify"]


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
                             free_waypoints: np.ndarray | None
                             ) -> tuple[PiecewisePolynomial, TrajectoryCertificate, str] | None:
    """Hard fixed-assignment refinement with STO's times and σ: the SOCP (the seed's exact
    control-point cones), else the QP (inscribed polytopes). None when both fail or a
    waypoint is frozen. Returns (trajectory, certificate, label)."""
    if free_waypoints is not None and not np.all(free_waypoints):
        return None  # frozen waypoints (deconfliction) are not the refinement's to move
    fixed = FixedTimeProblem(problem.start_m, problem.goal_m, corridor.halfspace_list(),
                             sto.durations_s, vehicle.v_max, vehicle.a_max, sigma)
    found: FixedTimeResult = solve(fixed, "socp")
    label = "fixed-assignment SOCP"
    if not found.success:
        found = solve(fixed, "qp", warm_waypoints=sto.waypoints_m)
        label = "fixed-assignment QP"
    if not found.success:
        return None
    assert found.coefficients is not None  # a successful result always carries them
    traj = PiecewisePolynomial(sto.durations_s, found.coefficients, start_time)
    return traj, certify_on_corridor(traj, corridor, sigma, vehicle), label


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
    sto = optimise_sto(problem, waypoints_m, durations_s, params, free_waypoints, free_durations)
    traj = PiecewisePolynomial(sto.durations_s, sto.coefficients, start_time)
    cert = certify_on_corridor(traj, corridor, sigma, vehicle)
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
        retry = optimise_sto(problem, sto.waypoints_m, sto.durations_s, params, free_waypoints,
                             free_durations)
        if retry.status == "failed":
            repairs.append(f"{label}: STO failed, kept the curve before")
            break
        sto = retry
        traj = PiecewisePolynomial(sto.durations_s, sto.coefficients, start_time)
        cert = certify_on_corridor(traj, corridor, sigma, vehicle)
        repairs.append(label)
    if cert.max_corridor_violation_m > 0 and safe_polyline_m is not None:
        traj, cert, label = _safe_fallback(problem, corridor, sigma, vehicle, sto, start_time,
                                           safe_polyline_m)
        repairs.append(label)
    if cert.max_velocity_violation > 0 or cert.max_acceleration_violation > 0:
        k = max(cert.max_speed / vehicle.v_max, np.sqrt(cert.max_acceleration / vehicle.a_max))
        k *= 1.0 + 1e-6
        traj = stretch_trajectory(traj, k)
        cert = certify_on_corridor(traj, corridor, sigma, vehicle)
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
    return (go, certify_on_corridor(go, corridor, sigma, vehicle),
            "stop-and-go along the initial pieces")
