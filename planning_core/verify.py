"""Re-certifying a plan document against its mission, trusting nothing the document claims.

A plan that arrives from elsewhere (a remote planner node, a file, a database row) is checked
from its trajectories alone, exactly, with the same certificate the planner uses:

1. every vehicle of the mission has one trajectory and nothing else is there;
2. it starts at the vehicle's start, at rest, no earlier than the vehicle's ``t0_s``, and ends at
   rest at its goal (1e-6 m, 1e-6 m/s, 1e-6 m/s²);
3. speed, acceleration and corridor containment hold at every instant (`certify_trajectory`,
   exact polynomial maxima) in the plan's own corridor;
4. that corridor is safe: every polytope's bounding box (exact for our boxes, conservative for
   any other polytope) covers only voxels that are FREE in the mission's occupancy grid inflated
   by the vehicle's radius — whose free cubes keep `radius_m` from every obstacle at every point
   (`planning_core.occupancy`);
5. every pair keeps r_i + r_j + safety_margin_m at every instant, waiting at the start before
   departure and hovering at the goal after arrival included (`min_separation`, exact).

`verify_plan` returns a `PlanVerdict` whose `reasons` name the vehicle and what fails; it
raises nothing on a malformed document (that is a reason too).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.optimize import linprog

from planning_core.certify import certify_trajectory, min_separation
from planning_core.errors import PlanningError
from planning_core.mission import Mission, VehicleSpec
from planning_core.occupancy import VoxelGrid, build_occupancy
from planning_core.trajectory import PiecewisePolynomial

__all__ = ["PlanVerdict", "verify_plan"]

BOUNDARY_TOL = 1e-6  # m, m/s, m/s² at the start and the goal
CERT_TOL = 1e-6  # the certificate's tolerance (as the planner's)


@dataclass(frozen=True)
class PlanVerdict:
    """feasible: every trajectory certified (items 1-4); conflict_free: separation (item 5)
    certified; reasons: one line per failure, naming the vehicle (or pair); min_separation_m
    the fleet's exact minimum (inf for one vehicle, nan when not computed); trajectories: each
    readable vehicle's trajectory, by vehicle id (the ones the verdict is about)."""

    feasible: bool
    conflict_free: bool
    reasons: tuple[str, ...]
    min_separation_m: float
    trajectories: Mapping[str, PiecewisePolynomial] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        """Safe to fly: feasible and conflict-free."""
        return self.feasible and self.conflict_free


def _polytopes(raw: Any, where: str) -> list[tuple[np.ndarray, np.ndarray]]:
    if not isinstance(raw, Sequence) or not raw:
        raise ValueError(f"{where}: expected a non-empty list of polytopes")
    out = []
    for k, p in enumerate(raw):
        if not isinstance(p, Mapping) or set(p) != {"A", "b"}:
            raise ValueError(f"{where}[{k}]: expected {{'A', 'b'}}")
        A = np.asarray(p["A"], dtype=np.float64)
        b = np.asarray(p["b"], dtype=np.float64)
        if A.ndim != 2 or A.shape[1] != 3 or b.shape != (A.shape[0],) or A.shape[0] < 4 \
                or not (np.all(np.isfinite(A)) and np.all(np.isfinite(b))):
            raise ValueError(f"{where}[{k}]: A must be (m, 3) and b (m,), finite, m ≥ 4")
        out.append((A, b))
    return out


def _bounding_box(A: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """(lo (3,), hi (3,)) of {x : A x ≤ b}; exact for axis-aligned boxes. None if empty or
    unbounded."""
    nrm = np.linalg.norm(A, axis=1)
    U = A / nrm[:, None]
    c = b / nrm
    axis_rows = np.isclose(np.abs(U), 1.0, atol=1e-12)
    if np.all(axis_rows.sum(axis=1) == 1):  # a box: read the bounds off the rows
        lo = np.full(3, -math.inf)
        hi = np.full(3, math.inf)
        for row, off in zip(U, c, strict=True):
            ax = int(np.argmax(np.abs(row)))
            if row[ax] > 0:
                hi[ax] = min(hi[ax], off)
            else:
                lo[ax] = max(lo[ax], -off)
        if np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) and np.all(lo <= hi):
            return lo, hi
        return None
    lo, hi = np.empty(3), np.empty(3)
    for ax in range(3):
        for sign, out in ((1.0, lo), (-1.0, hi)):
            cost = np.zeros(3)
            cost[ax] = sign
            res = linprog(cost, A_ub=U, b_ub=c, bounds=[(None, None)] * 3, method="highs")
            if res.status != 0:
                return None
            out[ax] = sign * float(res.fun)
    return lo, hi


def _box_is_free(grid: VoxelGrid, lo: np.ndarray, hi: np.ndarray) -> bool:
    """Every voxel overlapping the box [lo, hi] (by more than the certificate's tolerance) is
    free and inside the grid."""
    eps = CERT_TOL / grid.resolution_m
    a = (lo - grid.origin_m) / grid.resolution_m
    z = (hi - grid.origin_m) / grid.resolution_m
    i_lo = np.floor(a + eps).astype(np.int64)
    i_hi = np.maximum(i_lo, np.ceil(z - eps).astype(np.int64) - 1)
    if np.any(i_lo < 0) or np.any(i_hi >= np.asarray(grid.shape)):
        return False
    block = grid.occupied[i_lo[0]:i_hi[0] + 1, i_lo[1]:i_hi[1] + 1, i_lo[2]:i_hi[2] + 1]
    return not bool(block.any())


def _check_vehicle(v: VehicleSpec, doc: Mapping[str, Any], grid: VoxelGrid
                   ) -> tuple[PiecewisePolynomial | None, list[str]]:
    """The vehicle's trajectory (None if unusable) and its failures, items 2-4."""
    why: list[str] = []
    try:
        traj = PiecewisePolynomial.from_json(doc["trajectory"])
        polys = _polytopes(doc.get("corridor"), f"{v.id}: corridor")
        sigma = np.asarray(doc.get("segment_corridor"), dtype=np.int64)
    except (PlanningError, ValueError, TypeError, KeyError) as exc:
        return None, [f"{v.id}: unreadable trajectory or corridor ({exc})"]
    if sigma.shape != (traj.num_pieces,) or np.any(sigma < 0) or np.any(sigma >= len(polys)):
        return None, [f"{v.id}: segment_corridor must give one polytope index per piece"]
    t0, t1 = np.array([traj.t0_s]), np.array([traj.end_time_s])
    if traj.t0_s < v.t0_s - 1e-9:
        why.append(f"{v.id}: departs at {traj.t0_s:g} s, before its t0_s {v.t0_s:g} s")
    for name, t, want in (("start", t0, v.start_m), ("goal", t1, v.goal_m)):
        gap = float(np.linalg.norm(traj.evaluate(t)[0] - np.asarray(want)))
        if gap > BOUNDARY_TOL:
            why.append(f"{v.id}: trajectory {name} is {gap:.3g} m from the mission's {name}")
        for order, unit in ((1, "m/s"), (2, "m/s²")):
            mag = float(np.linalg.norm(traj.evaluate(t, order)[0]))
            if mag > BOUNDARY_TOL:
                why.append(f"{v.id}: not at rest at its {name} ({mag:.3g} {unit})")
    cert = certify_trajectory(traj, polys, sigma, v.v_max, v.a_max, tol=CERT_TOL)
    if cert.max_velocity_violation > CERT_TOL:
        why.append(f"{v.id}: speed {cert.max_speed:.4f} m/s exceeds v_max {v.v_max:g}")
    if cert.max_acceleration_violation > CERT_TOL:
        why.append(f"{v.id}: acceleration {cert.max_acceleration:.4f} m/s² exceeds a_max "
                   f"{v.a_max:g}")
    if cert.max_corridor_violation_m > CERT_TOL:
        why.append(f"{v.id}: leaves its corridor by {cert.max_corridor_violation_m:.3g} m")
    for k in sorted(set(sigma.tolist())):
        box = _bounding_box(*polys[k])
        if box is None or not _box_is_free(grid, *box):
            why.append(f"{v.id}: corridor polytope {k} is not free of obstacles (radius "
                       f"{v.radius_m:g} m at resolution {grid.resolution_m:g} m)")
    return traj, why


def verify_plan(mission: Mission, plan_doc: Mapping[str, Any]) -> PlanVerdict:
    """Re-certify `plan_doc` (CONTRACTS.md §2) against `mission`; see the module docstring."""
    raw = plan_doc.get("vehicles") if isinstance(plan_doc, Mapping) else None
    if not isinstance(raw, Sequence) or isinstance(raw, str | bytes):
        return PlanVerdict(False, False, ("plan: 'vehicles' must be a list",), math.nan)
    by_id: dict[str, Mapping[str, Any]] = {}
    reasons: list[str] = []
    for k, entry in enumerate(raw):
        vid = entry.get("id") if isinstance(entry, Mapping) else None
        if not isinstance(vid, str) or vid in by_id:
            reasons.append(f"plan: vehicles[{k}] has no id or a duplicate one")
            continue
        by_id[vid] = entry
    wanted = {v.id for v in mission.vehicles}
    reasons += [f"plan: {vid} is not a vehicle of the mission" for vid in sorted(set(by_id) -
                                                                                  wanted)]
    grids: dict[float, VoxelGrid] = {}
    trajs: list[tuple[VehicleSpec, PiecewisePolynomial]] = []
    for v in mission.vehicles:
        if v.id not in by_id:
            reasons.append(f"{v.id}: no trajectory in the plan")
            continue
        if v.radius_m not in grids:
            grids[v.radius_m] = build_occupancy(mission.map, v.radius_m)
        traj, why = _check_vehicle(v, by_id[v.id], grids[v.radius_m])
        reasons += why
        if traj is not None:
            trajs.append((v, traj))
    feasible = not reasons
    sep_reasons: list[str] = []
    min_sep = math.inf
    if len(trajs) < len(mission.vehicles):
        min_sep = math.nan
        sep_reasons.append("separation not certified: a trajectory is missing or unreadable")
    margin = mission.planner.safety_margin_m
    for i in range(len(trajs)):
        for j in range(i + 1, len(trajs)):
            (a, ta), (b, tb) = trajs[i], trajs[j]
            d, t = min_separation(ta, tb)
            min_sep = min(min_sep, d)
            need = a.radius_m + b.radius_m + margin
            if d < need - CERT_TOL:
                sep_reasons.append(f"{a.id} and {b.id}: {d:.3f} m apart at t = {t:.2f} s "
                                   f"(required {need:.3f} m)")
    return PlanVerdict(feasible, not sep_reasons, tuple(reasons + sep_reasons), min_sep,
                       {v.id: traj for v, traj in trajs})
