"""Flight authority end to end: the service flies only what it has certified and reserved.

Real uvicorn service, real SQLite, real MAVLink over UDP to the simulated fleet (PX4 via
pymavlink and MAVSDK, ArduPilot via pymavlink); every figure below comes from the simulator's
own flight logs, not from the service:

- an undeconflicted plan is refused (409 naming the pair), nothing armed;
- a fleet standing 24 m from its starts, beyond the blocks, flies take-off, the planned
  approach through the passage, the mission and the planned return, then lands: clearance,
  separation and speed hold over the whole flight;
- a fleet 240 km away is refused, nothing armed;
- two missions over the same passage: the second is refused while the first flies, and with
  ``launch: earliest`` it is delayed; the six vehicles never come closer than required.
"""

from __future__ import annotations

import csv
import itertools
import json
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
from planning_core.mission import distance_to_obstacle, parse_mission
from planning_core.scenarios import load_scenario
from planning_core.trajectory import PiecewisePolynomial
from tests.e2e.conftest import planned, simulated_service

TIME_SCALE = 2.0
pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    data = tmp_path_factory.mktemp("authority") / "data"
    with simulated_service(data, TIME_SCALE, "auth") as srv:
        yield srv


def logs(log_dir: Path) -> list[dict[str, np.ndarray]]:
    """Each simulated vehicle's log as columns (floats)."""
    meta = json.loads((log_dir / "fleet.json").read_text())
    out = []
    for vm in meta["vehicles"]:
        with (log_dir / vm["log"]).open() as f:
            rows = list(csv.DictReader(f))
        out.append({k: np.array([float(r[k]) for r in rows]) for k in
                    ("time_s", "vn_m_s", "ve_m_s", "vd_m_s", "armed")})
    return out


def required_separation(mission: dict) -> float:
    margin = mission["planner"]["safety_margin_m"]
    return min(a["radius_m"] + b["radius_m"] + margin
               for a, b in itertools.combinations(mission["vehicles"], 2))


def test_a_plan_with_conflicts_is_refused_and_nothing_is_armed(server: Server,
                                                               tmp_path: Path) -> None:
    scenario = load_scenario("narrow_passage")
    scenario["planner"] = {**scenario.get("planner", {}), "max_rounds": 0}
    with httpx.Client(base_url=server.url, timeout=30) as c, \
            make_fleet(scenario, TIME_SCALE, tmp_path) as fleet:
        mid = planned(c, with_links(scenario, fleet.ports))
        assert c.get(f"/v1/missions/{mid}/plan").json()["deconfliction"]["conflict_free"] is False
        r = c.post(f"/v1/missions/{mid}/execute")
        assert r.status_code == 409, r.text
        err = r.json()["error"]
        assert err["field"] == "plan"
        assert "not certified to fly" in err["message"] and "has conflicts" in err["message"]
        assert "uav_0 and uav_2" in err["message"] or "uav_0 and uav_1" in err["message"]
        time.sleep(1.0 / TIME_SCALE)
        assert all(not v.state.armed and not v.state.in_air for v in fleet.vehicles)
        assert c.get(f"/v1/missions/{mid}").json()["status"] == "planned"


def test_a_fleet_beyond_the_blocks_flies_approach_mission_return_and_lands(
        server: Server, tmp_path: Path) -> None:
    scenario = load_scenario("narrow_passage")
    launch = [(26.0, 4.0), (26.0, 10.0), (26.0, 16.0)]  # 24 m from the starts, past the blocks
    log_dir = tmp_path / "logs"
    with httpx.Client(base_url=server.url, timeout=60) as c, \
            make_fleet(scenario, TIME_SCALE, log_dir, homes=homes_at(scenario, launch)) as fleet:
        mission = with_links(scenario, fleet.ports)
        mid = planned(c, mission)
        r = c.post(f"/v1/missions/{mid}/execute", json={"after": "return"})
        assert r.status_code == 202, r.text
        body = wait_status(c, mid, ("landed", "aborted", "completed"), 300)
        assert body["status"] == "landed", body["error"]
        assert all(not v.state.armed and not v.state.in_air for v in fleet.vehicles)
        flight = c.get(f"/v1/missions/{mid}/plan").json()["flight"]  # the legs, in the plan
    ex = body["metrics"]["execution"]
    assert ex["approach_s"] > 10.0  # a real approach was flown
    assert flight["after"] == "return" and flight["approach_s"] == ex["approach_s"]
    for fv, v in zip(flight["vehicles"], mission["vehicles"], strict=True):
        approach = PiecewisePolynomial.from_json(fv["approach"])
        home = PiecewisePolynomial.from_json(fv["return"])
        top = np.array(fv["takeoff_enu_m"])
        assert np.allclose(fv["launch_enu_m"][:2], top[:2], atol=1e-9)  # a vertical column
        assert np.allclose(approach.evaluate(np.array([approach.t0_s]))[0], top, atol=1e-6)
        assert np.allclose(approach.evaluate(np.array([approach.end_time_s]))[0], v["start"],
                           atol=1e-6)
        assert np.allclose(home.evaluate(np.array([home.end_time_s]))[0], top, atol=1e-6)
    for key in ("approach_rms_tracking_error_m", "rms_tracking_error_m",
                "return_rms_tracking_error_m"):
        assert all(e is not None and e <= 0.3 for e in ex[key].values()), (key, ex[key])
    sep, tracks = flight_separation(log_dir, mission)
    assert sep >= required_separation(mission), sep
    parsed = parse_mission(mission)
    for track, cols, v, (e, n) in zip(tracks, logs(log_dir), mission["vehicles"], launch,
                                      strict=True):
        flying = track[:, 3] > 0
        pts = track[flying, :3]
        clear = min(distance_to_obstacle(ob, p) for ob in parsed.map.obstacles for p in pts)
        assert clear >= v["radius_m"], (v["id"], clear)  # the radius, tracking included
        speed = np.sqrt(cols["vn_m_s"] ** 2 + cols["ve_m_s"] ** 2 + cols["vd_m_s"] ** 2)
        assert speed.max() <= v["v_max"] + 0.3, (v["id"], speed.max())
        for where in (v["start"], v["goal"]):  # it flew the mission
            assert np.min(np.linalg.norm(pts - np.array(where), axis=1)) < 0.3
        assert np.linalg.norm(track[-1, :2] - (e, n)) < 0.3 and track[-1, 2] < 0.1  # home


def test_a_fleet_240_km_away_is_refused_and_nothing_is_armed(server: Server,
                                                              tmp_path: Path) -> None:
    scenario = load_scenario("narrow_passage")
    far = homes_at(scenario, [(2.0, 240_000.0 + 4.0 * i) for i in range(3)])
    with httpx.Client(base_url=server.url, timeout=60) as c, \
            make_fleet(scenario, TIME_SCALE, tmp_path, homes=far) as fleet:
        mid = planned(c, with_links(scenario, fleet.ports))
        r = c.post(f"/v1/missions/{mid}/execute")
        assert r.status_code == 409, r.text
        err = r.json()["error"]
        assert err["field"].startswith("vehicles.uav_")
        assert "m from its start" in err["message"] and "limit 100 m" in err["message"]
        time.sleep(1.0 / TIME_SCALE)
        assert all(not v.state.armed and not v.state.in_air for v in fleet.vehicles)
        assert c.get(f"/v1/missions/{mid}").json()["status"] == "planned"


def _reverse(scenario: dict) -> dict:
    """The narrow_passage crossed the other way, from x = 34 to x = 6."""
    doc = json.loads(json.dumps(scenario))
    doc["name"] = "narrow-passage-reverse"
    for v, (y0, y1) in zip(doc["vehicles"], ((4, 16), (10, 10), (16, 4)), strict=True):
        z = v["start"][2]
        v["start"], v["goal"] = [34.0, float(y0), z], [6.0, float(y1), z]
    return doc


def test_a_second_mission_over_the_same_passage_waits_for_the_first(
        server: Server, tmp_path: Path) -> None:
    first = load_scenario("narrow_passage")
    second = _reverse(first)
    homes = homes_at(first, [(v["start"][0] - 1.0, v["start"][1] + 0.5)
                             for v in first["vehicles"] + second["vehicles"]])
    log_dir = tmp_path / "logs"
    with httpx.Client(base_url=server.url, timeout=60) as c, \
            make_fleet(first, TIME_SCALE, log_dir, homes=homes) as fleet:
        m1 = planned(c, with_links(first, fleet.ports[:3]))
        doc2 = with_links(second, fleet.ports[3:])
        for k, v in enumerate(doc2["vehicles"]):
            v["link"]["system_id"] = 4 + k  # the fleet's vehicles 3-5
        m2 = planned(c, doc2)
        assert c.post(f"/v1/missions/{m1}/execute", json={"after": "land"}).status_code == 202
        r = c.post(f"/v1/missions/{m2}/execute", json={"after": "land"})
        assert r.status_code == 409, r.text
        err = r.json()["error"]
        assert err["field"] == "launch" and f"of mission {m1}" in err["message"]
        assert all(not v.state.armed for v in fleet.vehicles[3:])
        r = c.post(f"/v1/missions/{m2}/execute", json={"after": "land", "launch": "earliest"})
        assert r.status_code == 202, r.text
        delay = c.get(f"/v1/missions/{m2}").json()["metrics"]["execution"]["launch_delay_s"]
        assert delay > 0
        for mid in (m1, m2):
            body = wait_status(c, mid, ("landed", "aborted"), 300)
            assert body["status"] == "landed", body["error"]
    sep, _ = flight_separation(log_dir, {**first, "vehicles": first["vehicles"] * 2})
    assert sep >= required_separation(first), sep
