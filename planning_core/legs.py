"""The legs around a mission: take-off columns, the approach to the starts, the way back.

Everything a vehicle does besides the mission is planned and certified here too, so the
service commands nothing it has not certified:

- **Take-off and landing columns.** A vehicle on the ground climbs (its autopilot's own
  take-off) vertically to its *take-off point*: its ground position at the altitude of its
  mission start. The column is checked exactly against every obstacle solid and point
  (`column_clearance_m` ≥ radius_m), and the launch points of a fleet must be at least
  r_i + r_j + safety_margin_m apart horizontally (the columns are flown at the same time).
- **Approach.** From the take-off points (or, for a vehicle already in the air, from where it
  is) to the mission's starts: a fleet planning problem solved by the same planner
  (`plan_mission`: A*, corridor, STO, exact certificate, deconfliction). A vehicle already
  within `AT_POINT_M` of its target holds there instead.
- **Return.** From where the vehicles are (their goals, or where they held) back to their
  take-off points, the same way; then each lands down its column.
- **Tracking margin.** The approach and return are planned for a vehicle of radius
  ``radius_m + margin_m`` (`LEG_MARGIN_M` by default), so that the autopilot's tracking error
  does not eat into the radius the mission asks for; where the map leaves no room for the
  margin (a start or target closer than that to an obstacle, a passage too narrow) the leg is
  planned at the radius itself (`Transfer.margin_m` says which).
- **Timeline.** `plan_flight` chains approach → hover → mission into one trajectory per
  vehicle on a common clock (t = 0 when the approach starts) and certifies the separation of
  every pair over the whole of it, exactly (`min_separation`, hovering included).

Errors are `LegError`s naming the vehicle and the reason; the mission document is untouched.
Frames: mission ENU, metres, z up; the ground is the map's lowest z.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace

import numpy as np

from planning_core.certify import min_separation
from planning_core.errors import PlanningError
from planning_core.mission import (
    BoxObstacle,
    CylinderObstacle,
    MapSpec,
    Mission,
    VehicleSpec,
    distance_to_obstacle,
)
from planning_core.pipeline import Plan, plan_mission
from planning_core.trajectory import PiecewisePolynomial

__all__ = [
    "AT_POINT_M",
    "MAX_APPROACH_M",
    "FlightTimeline",
    "LegError",
    "Transfer",
    "certify_separation",
    "chain",
    "check_launch",
    "column_clearance_m",
    "plan_flight",
    "plan_transfer",
    "takeoff_points",
]

PointMap = Mapping[str, "np.ndarray | Sequence[float]"]  # vehicle id → (3,) ENU point, metres
MAX_APPROACH_M = 100.0  # default refusal distance from a vehicle to its start, metres
AT_POINT_M = 0.3  # a vehicle this close to a leg's target holds instead of flying the leg
AIRBORNE_M = 0.5  # above the ground by more than this, a vehicle counts as in the air
LEG_MARGIN_M = 0.1  # extra clearance of the approach and return for tracking error, metres
CERT_TOL = 1e-6


class LegError(PlanningError):
    """A leg cannot be planned or certified; `vehicle` names it (None: the whole fleet)."""

    def __init__(self, vehicle: str | None, message: str) -> None:
        super().__init__(message, vehicle=vehicle)


@dataclass(frozen=True, eq=False)
class FlightTimeline:
    """One certified trajectory per vehicle on a common clock (s, t = 0: the approach starts).

    trajectories: vehicle id → approach, hover, mission; mission_offset_s: the timeline time of
    the mission plan's t = 0; end_s: when the last vehicle reaches its goal; takeoff_m: vehicle
    id → (3,) take-off point (the approach's start); approach: the approach's fleet plan (None
    when every vehicle was already at its start); min_separation_m: exact fleet minimum over
    the whole timeline.
    """

    trajectories: dict[str, PiecewisePolynomial]
    mission_offset_s: float
    end_s: float
    takeoff_m: dict[str, np.ndarray]
    approach: Plan | None
    min_separation_m: float


def _segment_gap(lo: float, hi: float, a: float, b: float) -> float:
    """Distance between the intervals [lo, hi] and [a, b] (0 when they overlap)."""
    return max(a - hi, lo - b, 0.0)


def column_clearance_m(mission_map: MapSpec, xy_m: np.ndarray | Sequence[float], z_lo_m: float,
                       z_hi_m: float) -> float:
    """Exact distance from the vertical segment (x, y, [z_lo, z_hi]) to the nearest obstacle
    solid or point of `mission_map` (inf when there is none), metres."""
    x, y = float(xy_m[0]), float(xy_m[1])
    lo, hi = min(z_lo_m, z_hi_m), max(z_lo_m, z_hi_m)
    best = math.inf
    for ob in mission_map.obstacles:
        if isinstance(ob, BoxObstacle):
            dx = max(ob.min_m[0] - x, x - ob.max_m[0], 0.0)
            dy = max(ob.min_m[1] - y, y - ob.max_m[1], 0.0)
            d = math.hypot(dx, dy, _segment_gap(lo, hi, ob.min_m[2], ob.max_m[2]))
        elif isinstance(ob, CylinderObstacle):
            dxy = max(math.hypot(x - ob.center_xy_m[0], y - ob.center_xy_m[1]) - ob.radius_m,
                      0.0)
            d = math.hypot(dxy, _segment_gap(lo, hi, ob.z_min_m, ob.z_max_m))
        else:
            cz = min(max(ob.center_m[2], lo), hi)
            d = max(math.dist((x, y, cz), ob.center_m) - ob.radius_m, 0.0)
        best = min(best, d)
    pts = mission_map.points_m
    if len(pts):
        dz = np.maximum(np.maximum(lo - pts[:, 2], pts[:, 2] - hi), 0.0)
        best = min(best, float(np.min(np.hypot(np.hypot(pts[:, 0] - x, pts[:, 1] - y), dz))))
    return best


def _ground_z(mission: Mission) -> float:
    return float(mission.map.bounds.min_m[2])


def _airborne(mission: Mission, p: np.ndarray) -> bool:
    return float(p[2]) > _ground_z(mission) + AIRBORNE_M


def takeoff_points(mission: Mission, positions_m: PointMap
                   ) -> dict[str, np.ndarray]:
    """Vehicle id → (3,) take-off point: its position if airborne, else its ground position
    at its mission start's altitude."""
    out = {}
    for v in mission.vehicles:
        p = np.asarray(positions_m[v.id], dtype=float)
        out[v.id] = p.copy() if _airborne(mission, p) else np.array([p[0], p[1], v.start_m[2]])
    return out


def check_launch(mission: Mission, positions_m: PointMap,
                 max_distance_m: float = MAX_APPROACH_M) -> None:
    """Refuse (LegError naming the vehicle) a fleet that cannot start the mission from where
    it is: missing or non-finite position, outside the map, farther than `max_distance_m`
    from its start, an obstacle within radius_m of its take-off column, or launch points
    closer than r_i + r_j + safety_margin_m."""
    lo = np.asarray(mission.map.bounds.min_m)
    hi = np.asarray(mission.map.bounds.max_m)
    ground: list[tuple[VehicleSpec, np.ndarray]] = []
    for v in mission.vehicles:
        if v.id not in positions_m:
            raise LegError(v.id, "no position known (no telemetry from the vehicle)")
        p = np.asarray(positions_m[v.id], dtype=float)
        if p.shape != (3,) or not np.all(np.isfinite(p)):
            raise LegError(v.id, f"position {p.tolist()} is not a finite ENU point")
        far = float(np.linalg.norm(p - np.asarray(v.start_m)))
        if far > max_distance_m:
            raise LegError(v.id, f"is {far:.0f} m from its start {list(v.start_m)} (limit "
                           f"{max_distance_m:g} m): is the fleet at this mission's site "
                           "(map origin, vehicle homes)?")
        if np.any(p[:2] < lo[:2] + v.radius_m) or np.any(p[:2] > hi[:2] - v.radius_m) \
                or p[2] > hi[2] - v.radius_m or p[2] < lo[2] - 1.0:
            raise LegError(v.id, f"position ({p[0]:.2f}, {p[1]:.2f}, {p[2]:.2f}) m is outside "
                           "the map (keeping radius_m from its bounds)")
        top = p[2] if _airborne(mission, p) else v.start_m[2]
        clear = column_clearance_m(mission.map, p[:2], min(p[2], top), max(p[2], top))
        if clear < v.radius_m:
            what = "where it is" if _airborne(mission, p) else "its take-off column"
            raise LegError(v.id, f"an obstacle is {clear:.2f} m from {what} at "
                           f"({p[0]:.2f}, {p[1]:.2f}) (radius_m {v.radius_m:g})")
        if not _airborne(mission, p):
            ground.append((v, p))
    margin = mission.planner.safety_margin_m
    for i, (a, pa) in enumerate(ground):
        for b, pb in ground[i + 1:]:
            d = float(np.hypot(*(pa[:2] - pb[:2])))
            if d < a.radius_m + b.radius_m + margin:
                raise LegError(a.id, f"launch point {d:.2f} m from {b.id}'s (take-off columns "
                               f"need {a.radius_m + b.radius_m + margin:.2f} m)")


@dataclass(frozen=True, eq=False)
class Transfer:
    """A fleet's move between two sets of points: legs (vehicle id → its leg, only for the
    vehicles that move), the fleet plan of the longer moves (None if there is none) and the
    clearance margin it was planned with beyond each radius (m)."""

    legs: dict[str, PiecewisePolynomial]
    plan: Plan | None
    margin_m: float = 0.0


def _vec3(p: np.ndarray) -> tuple[float, float, float]:
    return float(p[0]), float(p[1]), float(p[2])


def _short_move(mission: Mission, v: VehicleSpec, a: np.ndarray, b: np.ndarray,
                name: str) -> PiecewisePolynomial:
    """A rest-to-rest quintic straight from a to b (shorter than AT_POINT_M), slow enough for
    90 % of both limits; its clearance is certified by sampling every 1 mm with the distance's
    Lipschitz bound (the true minimum is within 0.5 mm of the sampled one)."""
    d = b - a
    length = float(np.linalg.norm(d))
    T = max(1.875 * length / (0.9 * v.v_max), math.sqrt(5.7735 * length / (0.9 * v.a_max)), 0.2)
    c = np.zeros((1, 3, 6))
    c[0, :, 0] = a
    c[0, :, 3], c[0, :, 4], c[0, :, 5] = 10 * d / T ** 3, -15 * d / T ** 4, 6 * d / T ** 5
    step = 1e-3
    pts = a + np.linspace(0.0, 1.0, max(2, math.ceil(length / step) + 1))[:, None] * d
    clear = min((distance_to_obstacle(ob, x) for ob in mission.map.obstacles for x in pts),
                default=math.inf)
    cloud = mission.map.points_m
    if len(cloud):
        clear = min(clear, float(np.min(np.linalg.norm(cloud[None] - pts[:, None], axis=2))))
    if clear - 0.5 * step < v.radius_m:
        raise LegError(v.id, f"{name} leg of {length:.2f} m passes {clear:.2f} m from an "
                       f"obstacle (radius_m {v.radius_m:g})")
    return PiecewisePolynomial(np.array([T]), c, 0.0)


def plan_transfer(mission: Mission, from_m: PointMap,
                  to_m: PointMap, name: str, margin_m: float = LEG_MARGIN_M) -> Transfer:
    """Take every vehicle from `from_m` to `to_m` (id → (3,) ENU), all legs starting at t = 0:
    moves of AT_POINT_M or more as one fleet plan with the mission's planner settings
    (certified and deconflicted) for radius + `margin_m` where the map allows it, else at the
    radius; shorter ones as a slow straight quintic, none for a vehicle already there. The
    separation between the two kinds is left to the caller's timeline check. Raises LegError
    if a leg is not certified."""
    if margin_m > 0.0:
        try:
            return _transfer(mission, from_m, to_m, name, margin_m)
        except LegError:
            pass  # no room for the margin here: plan at the radius itself
    return _transfer(mission, from_m, to_m, name, 0.0)


def _transfer(mission: Mission, from_m: PointMap, to_m: PointMap, name: str,
              margin_m: float) -> Transfer:
    movers, legs = [], {}
    for v in mission.vehicles:
        a, b = np.asarray(from_m[v.id], float), np.asarray(to_m[v.id], float)
        gap = float(np.linalg.norm(a - b))
        if gap >= AT_POINT_M:
            movers.append(replace(v, start_m=_vec3(a), goal_m=_vec3(b), t0_s=0.0, link=None,
                                  radius_m=v.radius_m + margin_m))
        elif gap > 1e-6:
            legs[v.id] = _short_move(mission, v, a, b, name)
    if not movers:
        return Transfer(legs, None, 0.0)
    leg = replace(mission, name=f"{mission.name} ({name})", vehicles=tuple(movers))
    try:
        plan = plan_mission(leg)
    except PlanningError as exc:
        text = str(exc)
        vid = next((v.id for k, v in enumerate(movers) if text.startswith(f"vehicles[{k}]")),
                   None)
        raise LegError(vid, f"{name} leg cannot be planned: {text}") from None
    bad = [v.vehicle.id for v in plan.vehicles if not v.certificate.feasible]
    if bad:
        raise LegError(bad[0], f"{name} leg is not certified (limits or corridor)")
    if not plan.deconfliction.conflict_free:
        c = plan.deconfliction.conflicts[0]
        raise LegError(c.vehicle_a, f"{name} leg keeps a conflict with {c.vehicle_b} "
                       f"({c.min_distance_m:.2f} m < {c.required_m:.2f} m)")
    legs.update({vp.vehicle.id: vp.trajectory for vp in plan.vehicles})
    return Transfer(legs, plan, margin_m)


def _hover(point: np.ndarray, duration_s: float, degree: int) -> tuple[np.ndarray, np.ndarray]:
    c = np.zeros((1, 3, degree + 1))
    c[0, :, 0] = point
    return np.array([duration_s]), c


def chain(legs: Sequence[PiecewisePolynomial], t_start_s: float, t_end_s: float | None = None
          ) -> PiecewisePolynomial:
    """One trajectory from `t_start_s`: hover at the first leg's start until it begins, each
    leg in turn with hovers filling the gaps, then (if `t_end_s`) a hover until `t_end_s`.
    Consecutive legs must meet (end of one = start of the next, 1e-6 m) and must not overlap
    in time. Raises LegError otherwise."""
    if not legs:
        raise LegError(None, "chain: no legs")
    degree = max(leg.degree for leg in legs)
    durations: list[np.ndarray] = []
    coeffs: list[np.ndarray] = []
    t, here = t_start_s, legs[0].start_m
    for k, leg in enumerate(legs):
        if float(np.linalg.norm(leg.start_m - here)) > 1e-6:
            raise LegError(None, f"chain: leg {k} starts {leg.start_m.tolist()}, not at "
                           f"{here.tolist()} where the previous one ended")
        if leg.t0_s < t - 1e-9:
            raise LegError(None, f"chain: leg {k} starts at {leg.t0_s:g} s, before {t:g} s")
        if leg.t0_s > t + 1e-9:
            d, c = _hover(here, leg.t0_s - t, degree)
            durations.append(d)
            coeffs.append(c)
        c = leg.coefficients
        if leg.degree < degree:
            c = np.concatenate([c, np.zeros((*c.shape[:2], degree - leg.degree))], axis=2)
        durations.append(leg.durations_s)
        coeffs.append(c)
        t, here = leg.end_time_s, leg.end_m
    if t_end_s is not None and t_end_s > t + 1e-9:
        d, c = _hover(here, t_end_s - t, degree)
        durations.append(d)
        coeffs.append(c)
    return PiecewisePolynomial(np.concatenate(durations), np.concatenate(coeffs), t_start_s)


def _shifted(traj: PiecewisePolynomial, dt_s: float) -> PiecewisePolynomial:
    return PiecewisePolynomial(traj.durations_s, traj.coefficients, traj.t0_s + dt_s)


def plan_flight(mission: Mission, mission_trajectories: Mapping[str, PiecewisePolynomial],
                positions_m: PointMap, *,
                max_distance_m: float = MAX_APPROACH_M, settle_s: float = 1.0,
                margin_m: float = LEG_MARGIN_M) -> FlightTimeline:
    """Approach + mission for the whole fleet from where it is (see the module docstring).

    mission_trajectories: vehicle id → its certified mission trajectory (mission time);
    positions_m: vehicle id → (3,) ENU position now. Raises LegError naming the vehicle.
    """
    check_launch(mission, positions_m, max_distance_m)
    takeoff = takeoff_points(mission, positions_m)
    starts = {v.id: np.asarray(v.start_m, float) for v in mission.vehicles}
    approach = plan_transfer(mission, takeoff, starts, "approach", margin_m)
    offset = max((leg.end_time_s for leg in approach.legs.values()), default=-settle_s) \
        + settle_s
    trajs: dict[str, PiecewisePolynomial] = {}
    for v in mission.vehicles:
        legs = [approach.legs[v.id]] if v.id in approach.legs else []
        legs.append(_shifted(mission_trajectories[v.id], offset))
        trajs[v.id] = chain(legs, 0.0)
    end = max(t.end_time_s for t in trajs.values())
    sep = certify_separation(mission, trajs)
    return FlightTimeline(trajs, offset, end, takeoff, approach.plan, sep)


def certify_separation(mission: Mission, trajs: Mapping[str, PiecewisePolynomial]) -> float:
    """Exact pairwise separation of `trajs` (id → trajectory, one clock, hovering before and
    after included); the fleet minimum, or LegError on the first shortfall."""
    margin = mission.planner.safety_margin_m
    vs = [v for v in mission.vehicles if v.id in trajs]
    best = math.inf
    for i, a in enumerate(vs):
        for b in vs[i + 1:]:
            d, t = min_separation(trajs[a.id], trajs[b.id])
            best = min(best, d)
            need = a.radius_m + b.radius_m + margin
            if d < need - CERT_TOL:
                raise LegError(a.id, f"comes {d:.2f} m from {b.id} at t = {t:.1f} s of the "
                               f"flight (required {need:.2f} m)")
    return best
