"""The airspace ledger on a real SQLite file: conflicts named, earliest launch, frames, holds."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from gcs_service.airspace import Airspace, Reservation, earliest_delay, first_conflict, hover
from gcs_service.setpoints import GeoPoint
from gcs_service.store import Store
from planning_core.trajectory import PiecewisePolynomial

MUNICH = GeoPoint(48.1351, 11.582, 520.0)


def line(a, b, t0: float, duration: float = 10.0) -> PiecewisePolynomial:
    """Rest-to-rest quintic from a to b starting at t0."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    d, T = b - a, duration
    c = np.zeros((1, 3, 6))
    c[0, :, 0], c[0, :, 3], c[0, :, 4], c[0, :, 5] = a, 10 * d / T**3, -15 * d / T**4, \
        6 * d / T**5
    return PiecewisePolynomial(np.array([T]), c, t0)


def claim(mission: str, vehicle: str, traj: PiecewisePolynomial, origin=MUNICH,
          t_end=None) -> Reservation:
    return Reservation(mission, vehicle, 0.3, 0.2, origin, traj, t_end)


def test_crossing_routes_conflict_and_the_message_names_the_other_vehicle():
    a = claim("A", "a0", line((0, 10, 2), (20, 10, 2), 100.0), t_end=110.0)
    b = claim("B", "b0", line((10, 0, 2), (10, 20, 2), 100.0), t_end=110.0)
    msg = first_conflict([b], [a])
    assert msg is not None and msg.startswith("b0 would come 0.00 m from vehicle a0 of "
                                              "mission A (required 0.80 m)")
    assert first_conflict([b.shifted(30.0)], [a]) is None  # after a has landed


def test_earliest_delay_is_the_first_separated_grid_point():
    a = claim("A", "a0", line((0, 10, 2), (20, 10, 2), 100.0))  # then holds (20, 10, 2)
    a = Reservation(a.mission_id, a.vehicle_id, 0.3, 0.2, MUNICH, a.trajectory, 120.0)
    b = claim("B", "b0", line((10, 0, 2), (10, 20, 2), 100.0), t_end=112.0)
    dt = earliest_delay([b], [a], step_s=0.5)
    assert dt is not None and dt > 0
    assert first_conflict([b.shifted(dt)], [a]) is None
    assert first_conflict([b.shifted(dt - 0.5)], [a]) is not None
    # dense check of the granted delay
    t = np.linspace(100.0 + dt, 110.0 + dt, 5001)
    d = np.linalg.norm(a.trajectory.evaluate(t) - b.shifted(dt).trajectory.evaluate(t), axis=1)
    assert d.min() >= 0.8 - 1e-6


def test_missions_are_placed_by_their_geodetic_origins():
    east_100m = GeoPoint(MUNICH.lat_deg, MUNICH.lon_deg + 100.0 / (6_371_000.0 * np.pi / 180
                                                                  * np.cos(np.radians(48.1351))),
                         MUNICH.alt_m)
    a = claim("A", "a0", hover((100.0, 5.0, 2.0), 0.0), t_end=50.0)
    b_same_spot = claim("B", "b0", hover((0.0, 5.0, 2.0), 10.0), origin=east_100m, t_end=20.0)
    b_own_frame = claim("B", "b0", hover((0.0, 5.0, 2.0), 10.0), origin=MUNICH, t_end=20.0)
    assert first_conflict([b_same_spot], [a]) is not None
    assert first_conflict([b_own_frame], [a]) is None


def test_an_open_hold_blocks_until_it_is_ended(tmp_path: Path):
    store = Store.open(tmp_path / "data")
    try:
        mid_a = store.create_mission("A", {}, "digest-a", "test", None)[0].id
        space = Airspace(store, time_scale=1.0, instance="i1")
        now = space.now_s()
        space.reserve(mid_a, [claim(mid_a, "a0", line((0, 10, 2), (20, 10, 2), now - 20.0))])
        space.hold(mid_a, "a0", (20.0, 10.0, 2.0), 0.3, 0.2, MUNICH)
        through = claim("B", "b0", line((20, 0, 2), (20, 20, 2), now + 100.0), t_end=now + 110)
        assert first_conflict([through], space.active()) is not None
        store.close()
        store = Store.open(tmp_path / "data")  # the ledger survives a restart
        space = Airspace(store, time_scale=1.0, instance="i1")
        assert [r.vehicle_id for r in space.active()] == ["a0"]
        space.end(mid_a, "a0")
        assert space.active(space.now_s() + 1e-3) == []
        assert first_conflict([through], space.active(space.now_s() + 1e-3)) is None
    finally:
        store.close()


def test_a_take_off_column_is_claimed_whole_while_the_vehicle_climbs(tmp_path: Path):
    """The spheres cover every point of the column with the vehicle's radius; a vehicle of
    another mission crossing the column below the take-off point during the climb conflicts,
    after the climb it does not; the column is stored beside the flight claim and ended with
    it."""
    from gcs_service.airspace import column_claims

    cols = column_claims("A", "a0", 0.3, 0.2, MUNICH, (5, 5, 0), (5, 5, 2.3), 100.0, 130.0)
    assert [c.part for c in cols] == [f"column-{k}" for k in range(5)]
    for z in np.linspace(0, 2.3, 231):
        p = np.array([5.0, 5.0, z])
        assert any(np.linalg.norm(p - c.trajectory.start_m) + 0.3 <= c.radius_m + 1e-12
                   for c in cols)
    assert max(c.radius_m for c in cols) <= 0.3 + 0.25 + 1e-12
    top = claim("A", "a0", hover((5, 5, 2.3), 100.0))  # the old claim: the take-off point only
    low = claim("B", "b0", line((0, 5, 0.8), (10, 5, 0.8), 110.0))  # 1.5 m below the top
    assert first_conflict([low], [top]) is None
    assert first_conflict([low], [top, *cols]) is not None
    assert first_conflict([low.shifted(25.0)], [top, *cols]) is None  # climbed by then
    store = Store.open(tmp_path / "data")
    mid = store.create_mission("A", {}, "digest-a", "test", None)[0].id
    sky = Airspace(store)
    sky.reserve(mid, [claim(mid, "a0", hover((5, 5, 2.3), 100.0)),
                      *column_claims(mid, "a0", 0.3, 0.2, MUNICH, (5, 5, 0), (5, 5, 2.3),
                                     100.0, 130.0)])
    parts = sorted(r.part for r in sky.active(110.0))
    assert parts == ["column-0", "column-1", "column-2", "column-3", "column-4", "flight"]
    assert [r.part for r in sky.active(131.0)] == ["flight"]  # the columns ended at 130 s
    sky.end(mid, "a0", 140.0)
    assert sky.active(141.0) == []
    store.close()
