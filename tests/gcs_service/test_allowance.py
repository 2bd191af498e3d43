"""The execution's tracking-allowance check (`gcs_service.allowance`): a plan carrying less
than its autopilot's flavour expects is flown, with a warning in the execution record naming
the vehicle and the figures; one carrying enough has none."""

from __future__ import annotations

import asyncio
import copy
import logging

import pytest

from gcs_service.authority import flight_clearance
from gcs_service.links import flavour_for
from tests.gcs_service.test_pilot import MISSION, PLAN, Factory, _execution


def test_each_flavour_states_its_allowance() -> None:
    assert flavour_for("px4").tracking_allowance_m == pytest.approx(0.2)
    assert flavour_for("ardupilot").tracking_allowance_m == pytest.approx(0.1)


def _fly(mission: dict) -> dict:
    async def run() -> dict:
        ex = _execution(Factory())
        try:
            await ex.execute(await flight_clearance("m1", mission, PLAN))
            done = await asyncio.wait_for(ex.wait("m1"), 60)
            assert done.abort is None, done.abort and done.abort.message
            return done.summary()["tracking_allowance"]
        finally:
            await ex.close()

    return asyncio.run(run())


def test_too_small_an_allowance_is_flown_with_a_warning(caplog: pytest.LogCaptureFixture
                                                        ) -> None:
    mission = copy.deepcopy(MISSION)
    mission["vehicles"][1]["tracking_allowance_m"] = 0.05  # "a", ArduPilot: 0.1 expected
    with caplog.at_level(logging.WARNING, logger="gcs_service.allowance"):
        record = _fly(mission)
    p, a = record["p"], record["a"]
    assert (p["planned_m"], p["expected_m"]) == (0.0, 0.2)
    assert "p: the plan's tracking_allowance_m 0 m is below the 0.2 m its px4" in p["warning"]
    assert (a["planned_m"], a["expected_m"]) == (0.05, 0.1)
    assert "a: " in a["warning"] and "ardupilot" in a["warning"]
    assert "set vehicles[k].tracking_allowance_m to 0.1" in a["warning"]
    logged = [r.getMessage() for r in caplog.records]
    assert any("m1: p: " in m for m in logged) and any("m1: a: " in m for m in logged)


def test_enough_allowance_no_warning() -> None:
    mission = copy.deepcopy(MISSION)
    for v in mission["vehicles"]:
        v["tracking_allowance_m"] = flavour_for(v["link"]["autopilot"]).tracking_allowance_m
    record = _fly(mission)
    assert all(r["warning"] is None for r in record.values()), record
    assert record["p"]["planned_m"] == 0.2 and record["a"]["planned_m"] == 0.1
