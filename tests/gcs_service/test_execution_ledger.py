"""The execution's bookings in the ledger (`gcs_service.execution.ledger.Ledger`) over a real
SQLite store, without any link: a launch reserved; a second mission crossing it refused at
once or delayed to its earliest separated start; a vehicle's hold spot, and its claims ended."""

from __future__ import annotations

import asyncio

import numpy as np
import pytest

from gcs_service.airspace import Airspace, first_conflict
from gcs_service.errors import ServiceError
from gcs_service.execution import ExecutionConfig
from gcs_service.execution.ledger import Ledger
from gcs_service.links import Clock
from gcs_service.store import Store
from tests.gcs_service.test_execution_claims import DOC, make_run, timelines

CROSSING = {**DOC, "name": "crossing",  # one vehicle across the first mission's `a`, at x = 5
            "vehicles": [{"id": "c", "start": [5, -3, 2], "goal": [5, 2.5, 2], "radius_m": 0.3,
                          "v_max": 3.0, "a_max": 3.0,
                          "link": {"url": "memory:c", "system_id": 3, "autopilot": "px4"}}]}


def test_a_crossing_mission_is_refused_or_delayed_until_separated(store: Store) -> None:
    m1 = store.create_mission("claims", DOC, "d1", "test", None)[0].id
    m2 = store.create_mission("crossing", CROSSING, "d2", "test", None)[0].id
    cfg = ExecutionConfig(earliest_step_s=0.5)
    clock = Clock()
    ledger = Ledger(Airspace(store, 1.0), clock, cfg)
    first, second = make_run(m1), make_run(m2, CROSSING)

    async def run() -> None:
        t0 = await ledger.reserve(first, timelines(first), "now", 0.0)
        assert t0 == pytest.approx(clock.now() + cfg.start_lead_s, abs=0.1)
        assert first.launch_delay_s == 0.0
        assert {r["vehicle_id"] for r in store.reservations()} == {"a", "b"}

        with pytest.raises(ServiceError) as refused:
            await ledger.reserve(second, timelines(second), "now", 0.0)
        assert refused.value.status == 409 and refused.value.field == "launch"
        assert m1 in refused.value.message and "\"earliest\"" in refused.value.message
        assert {r["mission_id"] for r in store.reservations()} == {m1}  # nothing written

        t0_2 = await ledger.reserve(second, timelines(second), "earliest", 0.0)
        delay = second.launch_delay_s
        assert 0.0 < delay < 6.0 and delay % 0.5 == pytest.approx(0.0)
        assert t0_2 == pytest.approx(clock.now() + cfg.start_lead_s + delay, abs=0.1)
        mine = [r for r in ledger.airspace.active() if r.mission_id == m2]  # type: ignore[union-attr]
        theirs = [r for r in ledger.airspace.active() if r.mission_id == m1]  # type: ignore[union-attr]
        assert mine and first_conflict(mine, theirs) is None  # separated, exactly

    asyncio.run(run())


def test_a_vehicle_holds_its_spot_then_its_claims_end(store: Store) -> None:
    m1 = store.create_mission("claims", DOC, "d1", "test", None)[0].id
    ledger = Ledger(Airspace(store, 1.0), Clock(), ExecutionConfig())
    run = make_run(m1)
    a, b = run.vehicles
    ledger.hold(run, a, np.array([1.0, 0.0, 2.0]))
    ledger.hold(run, b, np.array([1.0, 4.0, 2.0]))
    held = {r.vehicle_id: r for r in ledger.airspace.active()}  # type: ignore[union-attr]
    assert set(held) == {"a", "b"} and held["a"].t_end_s is None
    assert np.allclose(held["a"].trajectory.end_m, (1.0, 0.0, 2.0))
    ledger.end(run, "a")
    ledger.hold(run, b, None)  # on the ground: no claim
    assert ledger.airspace.active() == []  # type: ignore[union-attr]


def test_without_a_store_every_launch_is_granted_on_its_certificate() -> None:
    cfg = ExecutionConfig()
    clock = Clock()
    ledger = Ledger(None, clock, cfg)
    run = make_run()

    async def go() -> float:
        return await ledger.reserve(run, timelines(run), "now", 10.0)

    t0 = asyncio.run(go())
    assert t0 == pytest.approx(clock.now() + cfg.start_lead_s + 10.0, abs=0.1)
    ledger.hold(run, run.vehicles[0], np.zeros(3))  # no ledger: nothing to write, no error
    assert ledger.others_on_clock(run) == []
