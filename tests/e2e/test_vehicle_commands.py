"""Per-vehicle commands end to end: real uvicorn, real SQLite, real MAVLink over UDP to the
simulated fleet (PX4 through pymavlink and MAVSDK, ArduPilot through pymavlink).

Three vehicles fly two lanes: ``uav_0`` leads in the south lane with ``uav_1`` 6 m behind it,
in lockstep; ``uav_2`` flies the north lane. Mid-mission:

- a vehicle the mission does not have → 422 naming it;
- the leader may neither hold nor land (its follower would run into it) → 409 naming the
  follower, nothing sent;
- the follower returns home alone on its own certified leg and lands while the two others fly
  on: the mission stays ``executing`` until they are done, ``/v1/vehicles`` says what each
  does; then a landed vehicle → 409; the fleet's return brings the other two home.

The separation and the follower's early landing come from the simulator's own flight logs.
"""

from __future__ import annotations

import itertools
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import numpy as np
import pytest

from corridor_gcs.harness import (
    Server,
    flight_separation,
    homes_at,
    make_fleet,
    wait_status,
    with_links,
)
from planning_core.scenarios import load_scenario
from tests.e2e.conftest import planned, simulated_service

TIME_SCALE = 2.0
pytestmark = pytest.mark.slow


def lanes() -> dict:
    """The two-lane mission (narrow_passage's origin and limits, no obstacles)."""
    doc = load_scenario("narrow_passage")
    doc["name"] = "two-lanes"
    doc["map"]["obstacles"] = []
    for v, (start, goal) in zip(doc["vehicles"], (((8, 6, 2), (32, 6, 2)),
                                                  ((2, 6, 2), (26, 6, 2)),
                                                  ((2, 14, 2), (32, 14, 2))), strict=True):
        v["start"], v["goal"] = list(map(float, start)), list(map(float, goal))
    return doc


def required_separation(mission: dict) -> float:
    margin = mission["planner"]["safety_margin_m"]
    return min(a["radius_m"] + b["radius_m"] + margin
               for a, b in itertools.combinations(mission["vehicles"], 2))


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    data = tmp_path_factory.mktemp("commands") / "data"
    with simulated_service(data, TIME_SCALE, "cmd") as srv:
        yield srv


def vehicles(c: httpx.Client) -> dict[str, dict]:
    return {v["id"]: v for v in c.get("/v1/vehicles").json()["vehicles"]}


def wait_vehicles(c: httpx.Client, pred, timeout_s: float) -> dict[str, dict]:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        vs = vehicles(c)
        if pred(vs):
            return vs
        time.sleep(0.1)
    raise AssertionError(f"vehicles never got there: {vehicles(c)}")


def test_the_follower_returns_alone_while_the_others_fly_on(server: Server,
                                                            tmp_path: Path) -> None:
    scenario = lanes()
    log_dir = tmp_path / "logs"
    homes = homes_at(scenario, [tuple(v["start"][:2]) for v in scenario["vehicles"]])
    with httpx.Client(base_url=server.url, timeout=60) as c, \
            make_fleet(scenario, TIME_SCALE, log_dir, homes=homes) as fleet:
        mission = with_links(scenario, fleet.ports)
        mid = planned(c, mission)
        assert c.post(f"/v1/missions/{mid}/execute").status_code == 202
        # in the mission, the leader 3 m along its lane
        wait_vehicles(c, lambda vs: all(vs[k]["task"] == "mission" for k in vs)
                      and vs["uav_0"]["position_enu_m"][0] > 11.0, 120)

        r = c.post(f"/v1/missions/{mid}/abort", json={"vehicles": ["uav_9"]})
        assert r.status_code == 422, r.text
        assert r.json()["error"]["field"] == "vehicles[0]" and "'uav_9'" in r.text
        for what in ("abort", "land"):  # the leader cannot stop: its follower is behind it
            r = c.post(f"/v1/missions/{mid}/{what}", json={"vehicles": ["uav_0"]})
            assert r.status_code == 409, r.text
            err = r.json()["error"]
            assert err["field"] == "vehicles.uav_0" and "vehicle uav_1" in err["message"], err
        assert vehicles(c)["uav_0"]["task"] == "mission"  # nothing was sent: it flies on

        r = c.post(f"/v1/missions/{mid}/return", json={"vehicles": ["uav_1"]})
        assert r.status_code == 202, r.text
        assert r.json()["status"] == "executing"
        assert r.json()["vehicles"] == {"uav_0": "mission", "uav_1": "returning",
                                        "uav_2": "mission"}
        vs = vehicles(c)
        assert vs["uav_1"]["mission_id"] == mid
        assert vs["uav_1"]["task"] == "returning" and vs["uav_0"]["task"] == "mission"
        left_at_x = vs["uav_1"]["position_enu_m"][0]
        # the follower lands at home while the mission goes on
        vs = wait_vehicles(c, lambda vs: vs["uav_1"]["task"] == "landed", 120)
        view = c.get(f"/v1/missions/{mid}").json()
        assert view["status"] == "executing" or view["status"] == "completed"
        body = wait_status(c, mid, ("completed", "aborted", "landed"), 180)
        assert body["status"] == "completed", body["error"]
        assert body["metrics"]["execution"]["vehicles"] == {
            "uav_0": "holding", "uav_1": "landed", "uav_2": "holding"}
        r = c.post(f"/v1/missions/{mid}/land", json={"vehicles": ["uav_1"]})
        assert r.status_code == 409 and "has landed" in r.json()["error"]["message"], r.text
        # the fleet's return brings the two others home
        assert c.post(f"/v1/missions/{mid}/return").status_code == 202
        body = wait_status(c, mid, ("landed", "aborted", "completed"), 240)
        assert body["status"] == "landed", body["error"]
        assert all(not v.state.armed and not v.state.in_air for v in fleet.vehicles)
        flight = c.get(f"/v1/missions/{mid}/plan").json()["flight"]
        assert all(fv["return"] for fv in flight["vehicles"])
    sep, tracks = flight_separation(log_dir, mission)
    assert sep >= required_separation(mission), sep
    follower = tracks[1]
    flying = follower[:, 3] > 0
    assert follower[flying, 0].max() < left_at_x + 4.0 < 26.0 - 5.0  # it never reached its goal
    assert np.linalg.norm(follower[-1, :2] - scenario["vehicles"][1]["start"][:2]) < 0.3
    assert follower[-1, 2] < 0.1  # landed at home
    for k in (0, 2):
        track = tracks[k]
        goal = np.array(scenario["vehicles"][k]["goal"])
        assert np.min(np.linalg.norm(track[:, :3] - goal, axis=1)) < 0.3  # flew its mission
