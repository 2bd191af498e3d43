"""The execution's ledger claims as pure functions (`gcs_service.execution.claims`): fast,
no sockets, no store — real missions, real in-memory links and real reservations, checked
exactly by `first_conflict`. The flights that book them run in `test_vehicle_commands.py` and
`tests/e2e`."""

from __future__ import annotations

import numpy as np
import pytest

from gcs_service.airspace import Reservation, first_conflict, hover
from gcs_service.errors import ServiceError
from gcs_service.execution.claims import (
    check_column,
    claims_besides,
    column,
    earliest,
    hover_claim,
    ledger_claims,
    split_ledger,
)
from gcs_service.execution.run import MissionRun
from gcs_service.links import Clock
from gcs_service.links.memory import MemoryLink
from gcs_service.pilot import VehicleRun
from gcs_service.setpoints import VehicleFrame
from planning_core.mission import parse_mission
from planning_core.trajectory import PiecewisePolynomial
from tests.gcs_service.test_pilot import line


def _vehicle(vid: str, y: float, system_id: int) -> dict:
    return {"id": vid, "start": [0, y, 2], "goal": [10, y, 2], "radius_m": 0.3, "v_max": 3.0,
            "a_max": 3.0, "link": {"url": f"memory:{vid}", "system_id": system_id,
                                   "autopilot": "px4"}}


DOC = {"schema": "corridor-gcs/mission/v1", "name": "claims",
       "map": {"bounds": {"min": [-2, -4, 0], "max": [14, 8, 5]}, "resolution_m": 0.25,
               "obstacles": [{"type": "box", "min": [5.2, 3.5, 0], "max": [6, 4.5, 1.0]}]},
       "vehicles": [_vehicle("a", 0.0, 1), _vehicle("b", 4.0, 2)]}


def make_run(mission_id: str = "m1", doc: dict = DOC) -> MissionRun:
    """A run of `doc`'s vehicles on unopened in-memory links, each in the mission's frame,
    flying (armed, in the air) at its start."""
    mission = parse_mission(doc)
    clock = Clock()
    vehicles = []
    for spec in mission.vehicles:
        link = MemoryLink(spec.id, "px4", clock)
        v = VehicleRun(spec.id, link, spec, frame=VehicleFrame())
        x, y, z = spec.start_m
        set_position(v, (x, y, z), armed=True)
        vehicles.append(v)
    return MissionRun(mission_id, mission, vehicles)


def set_position(v: VehicleRun, enu_m: tuple[float, float, float], armed: bool) -> None:
    """Telemetry as if the vehicle reported it: at `enu_m` (mission ENU), armed or not."""
    tel = v.link.telemetry
    tel.position_ned_m = (float(enu_m[1]), float(enu_m[0]), float(-enu_m[2]))
    tel.armed = armed
    tel.landed_state = None


def timelines(run: MissionRun) -> dict[str, PiecewisePolynomial]:
    """Each vehicle's 6 s line from its start to its goal (t0 = 0)."""
    out = {}
    for spec in run.mission.vehicles:
        doc = line(tuple(spec.start_m), tuple(spec.goal_m), 6.0)  # type: ignore[arg-type]
        out[spec.id] = PiecewisePolynomial.from_json(doc["trajectory"])
    return out


def test_ledger_claims_place_each_timeline_and_the_ground_vehicles_column() -> None:
    run = make_run()
    trajs = timelines(run)
    a, b = run.vehicles
    b.airborne, b.launch_enu_m = False, np.array([0.0, 4.0, 0.0])  # b stands below its start
    out = ledger_claims(run, trajs, t_start_s=20.0, now_s=10.0, delay_s=3.0)
    flights = [c for c in out if c.part == "flight"]
    columns = [c for c in out if c.part != "flight"]
    assert [c.vehicle_id for c in flights] == ["a", "b"]
    assert {c.vehicle_id for c in columns} == {"b"} and columns  # only b climbs
    # a (in the air) claims its first point from now, b from its delayed launch
    assert flights[0].t_start_s == pytest.approx(10.0)
    assert flights[1].t_start_s == pytest.approx(13.0)
    for c in flights:  # the timeline itself from t_start_s, its last point open after
        assert c.t_end_s is None and c.mission_id == "m1"
        assert np.allclose(c.trajectory.evaluate(20.0 + 6.0, 0)[0], trajs[c.vehicle_id].end_m)
    assert all(c.t_end_s == pytest.approx(20.0) for c in columns)  # until the timeline
    # a vehicle commanded on its own has no timeline here: no claim
    assert [c.vehicle_id for c in ledger_claims(run, {"a": trajs["a"]}, 20.0, 10.0, 0.0)] \
        == ["a"]


def test_split_ledger_keeps_the_solo_vehicles_claims_and_checks_against_them() -> None:
    run = make_run()
    run.solo = {"b": "holding"}
    mine_a = Reservation("m1", "a", 0.3, 0.1, None, hover((0, 0, 2), 0.0))
    mine_b = Reservation("m1", "b", 0.3, 0.1, None, hover((0, 4, 2), 0.0))
    theirs = Reservation("m2", "x", 0.3, 0.1, None, hover((5, 5, 2), 0.0))
    others, keep = split_ledger(run, [mine_a, mine_b, theirs], {"a"})
    assert keep == [mine_b]  # b flies on its own: its claim stays; a's is replaced
    assert [r.mission_id for r in others] == ["m2", "m1 (commanded on its own)"]
    # renamed so a new claim of the same mission conflicts with it
    near_b = Reservation("m1", "a", 0.3, 0.1, None, hover((0, 4.2, 2), 0.0))
    assert first_conflict([near_b], others) is not None
    assert first_conflict([near_b], [mine_b]) is None  # (the same mission is not compared)


def test_earliest_is_the_first_separated_step_and_none_beyond_the_horizon() -> None:
    busy = [Reservation("m2", "x", 0.3, 0.1, None, hover((0, 0, 2), 0.0), t_end_s=4.5)]

    def claims(delay_s: float) -> list[Reservation]:
        return [Reservation("m1", "a", 0.3, 0.1, None, hover((0, 0, 2), delay_s))]

    assert earliest(claims, busy, 1.0, 60.0) == pytest.approx(5.0)
    assert earliest(claims, busy, 2.0, 60.0) == pytest.approx(6.0)
    assert earliest(claims, busy, 1.0, 3.0) is None
    assert earliest(claims, [], 1.0, 3.0) == 0.0


def test_claims_besides_skip_the_commanded_and_the_landed() -> None:
    run = make_run()
    a, b = run.vehicles
    trajs = timelines(run)
    run.trajectories, run.t0_s, run.after = trajs, 100.0, "land"
    out = claims_besides(run, {"a"}, now_s=90.0, instance="i1")
    assert {c.vehicle_id for c in out} == {"b"}
    flight = [c for c in out if c.part == "flight"]
    assert len(flight) == 1 and flight[0].t_start_s == pytest.approx(90.0)  # waits from now
    assert flight[0].instance == "i1"
    assert [c for c in out if c.part != "flight"]  # it lands after: its column too
    # b commanded on its own: its own claims, whatever its timeline
    own = hover_claim(run, b, np.array([1.0, 4.0, 2.0]), 90.0, "i1")
    run.solo, run.solo_claims = {"b": "holding"}, {"b": [own]}
    assert claims_besides(run, {"a"}, 90.0, "i1") == [own]
    # b on the ground, disarmed: no claim
    set_position(b, (1.0, 4.0, 0.0), armed=False)
    assert claims_besides(run, {"a"}, 90.0, "i1") == []
    # no timeline yet: where it is, from now
    run.solo, run.t0_s = {}, None
    set_position(b, (1.0, 4.0, 2.0), armed=True)
    (spot,) = claims_besides(run, {"a"}, 90.0, "i1")
    assert np.allclose(spot.trajectory.end_m, (1.0, 4.0, 2.0)) and spot.t_start_s == 90.0


def test_a_landing_column_reaches_the_floor_and_stays_open() -> None:
    run = make_run()
    cols = column(run, run.vehicles[0], np.array([3.0, 0.0, 2.0]), 50.0, "i1")
    assert cols and all(c.t_end_s is None and c.t_start_s == 50.0 for c in cols)
    zs = [c.trajectory.end_m[2] for c in cols]
    assert min(zs) <= 0.5 and max(zs) >= 1.5


def test_check_column_refuses_a_column_next_to_an_obstacle() -> None:
    run = make_run()
    b = run.vehicles[1]
    check_column(run, b, np.array([2.0, 4.0, 2.0]))  # clear below
    with pytest.raises(ServiceError) as refused:
        check_column(run, b, np.array([5.0, 4.0, 2.0]))  # 0.2 m from the box
    assert refused.value.status == 409 and refused.value.field == "vehicles.b"
    assert "cannot land here" in refused.value.message
