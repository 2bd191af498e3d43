"""End to end: the service over real HTTP (uvicorn on 127.0.0.1), real MAVLink over UDP to three
simulated vehicles — PX4 via pymavlink, PX4 via MAVSDK, ArduPilot via pymavlink — flying the
deconflicted narrow_passage plan. Every clock runs at TIME_SCALE (simulator and ground station).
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
    free_port,
    make_fleet,
    wait_status,
    with_links,
)
from gcs_service.settings import Settings
from planning_core.scenarios import load_scenario
from sim_bridge import PX4_HOLD, PX4_OFFBOARD, Fleet
from tests.e2e.conftest import planned as submit_planned
from tests.e2e.conftest import simulated_service

TIME_SCALE = 2.0
pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    with simulated_service(tmp_path_factory.mktemp("e2e") / "data", TIME_SCALE, "e2e") as srv:
        yield srv


def planned(client: httpx.Client, fleet: Fleet) -> tuple[str, dict, dict]:
    mission = with_links(load_scenario("narrow_passage"), fleet.ports)
    mid = submit_planned(client, mission)
    return mid, mission, client.get(f"/v1/missions/{mid}/plan").json()


def in_plan_phase(client: httpx.Client, x_min: float = 7.0) -> bool:
    vs = client.get("/v1/vehicles").json()["vehicles"]
    return len(vs) >= 3 and all(v["position_enu_m"] and v["position_enu_m"][0] > x_min
                                for v in vs)


def wait_until(pred, timeout_s: float, fleet: Fleet | None = None) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if pred():
            return
        time.sleep(0.1)
    states = [(v.state.mode, v.state.armed, v.state.in_air, v.state.velocity_ned_m_s)
              for v in fleet.vehicles] if fleet else None
    raise AssertionError(f"condition not met in time; vehicles {states}")


def holding(fleet: Fleet, indices: list[int]) -> bool:
    """Pilotless holds (PX4 OFFBOARD on a target the link keeps sending, or HOLD; ArduPilot
    GUIDED on a position target — never LOITER, which descends without RC), armed, airborne,
    nearly still."""
    for i in indices:
        s = fleet.vehicles[i].state
        mode_ok = s.custom_mode in (PX4_HOLD, PX4_OFFBOARD) if s.autopilot == "px4" \
            else s.mode == "GUIDED"
        if not (mode_ok and s.armed and s.in_air and np.linalg.norm(s.velocity_ned_m_s) < 0.3):
            return False
    return True


def test_fleet_flies_the_deconflicted_plan(server: Server, tmp_path: Path) -> None:
    with httpx.Client(base_url=server.url, timeout=30) as c:
        fleet = make_fleet(load_scenario("narrow_passage"), TIME_SCALE, tmp_path / "logs")
        with fleet:
            mid, mission, plan = planned(c, fleet)
            assert plan["deconfliction"]["conflict_free"] and plan["certificate"]["feasible"]
            r = c.post(f"/v1/missions/{mid}/execute")
            assert r.status_code == 202, r.text
            assert c.post(f"/v1/missions/{mid}/execute").status_code == 409  # already flying
            body = wait_status(c, mid, ("completed", "aborted"), 120)
            assert body["status"] == "completed", body["error"]
            vehicles = c.get("/v1/vehicles").json()["vehicles"]
            assert {v["id"] for v in vehicles} == {"uav_0", "uav_1", "uav_2"}
            assert all(v["link_state"] == "connected" for v in vehicles)
            assert holding(fleet, [0, 1, 2])
            # told to land, they land where they hold and their airspace is released
            assert c.post(f"/v1/missions/{mid}/land").status_code == 202
            assert wait_status(c, mid, ("landed", "aborted"), 60)["status"] == "landed"
            assert all(not v.state.armed and not v.state.in_air for v in fleet.vehicles)
        events = [e["data"]["status"] for e in c.get(f"/v1/missions/{mid}/events").json()
                  ["events"]]
        assert events[-4:] == ["executing", "completed", "landing", "landed"]
    rms = body["metrics"]["execution"]["rms_tracking_error_m"]
    assert set(rms) == {"uav_0", "uav_1", "uav_2"}
    assert all(0 < e <= 0.3 for e in rms.values()), rms
    sep, tracks = flight_separation(tmp_path / "logs", mission)
    margin = mission["planner"]["safety_margin_m"]
    required = min(a["radius_m"] + b["radius_m"] + margin
                   for a, b in itertools.combinations(mission["vehicles"], 2))
    assert sep >= required, (sep, required)
    for track, v in zip(tracks, mission["vehicles"], strict=True):  # everyone reached its goal
        goal = np.array(v["goal"])
        assert np.min(np.linalg.norm(track[:, :3] - goal, axis=1)) < 0.3
        assert np.linalg.norm(track[-1, :2] - goal[:2]) < 0.3 and track[-1, 2] < 0.1  # landed


def test_abort_mid_flight_all_hold(server: Server, tmp_path: Path) -> None:
    with httpx.Client(base_url=server.url, timeout=30) as c, \
            make_fleet(load_scenario("narrow_passage"), TIME_SCALE, tmp_path) as fleet:
            mid, _, _ = planned(c, fleet)
            assert c.post(f"/v1/missions/{mid}/execute").status_code == 202
            wait_until(lambda: in_plan_phase(c), 60)
            r = c.post(f"/v1/missions/{mid}/abort")
            assert r.status_code == 202, r.text
            body = c.get(f"/v1/missions/{mid}").json()
            assert body["status"] == "aborted"
            assert body["error"]["message"] == "aborted by request"
            wait_until(lambda: holding(fleet, [0, 1, 2]), 10, fleet)
            xs = [fleet.vehicles[i].state.position_ned_m for i in range(3)]
            time.sleep(1.0 / TIME_SCALE)
            for i in range(3):  # still where they stopped
                assert np.linalg.norm(np.subtract(fleet.vehicles[i].state.position_ned_m,
                                                  xs[i])) < 0.5
            assert c.post(f"/v1/missions/{mid}/abort").status_code == 409
            assert c.post(f"/v1/missions/{mid}/land").status_code == 202
            end = wait_status(c, mid, ("landed", "aborted"), 60)
            assert end["status"] == "landed", end.get("error")


def test_heartbeat_loss_aborts_and_the_others_hold(server: Server, tmp_path: Path) -> None:
    with httpx.Client(base_url=server.url, timeout=30) as c, \
            make_fleet(load_scenario("narrow_passage"), TIME_SCALE, tmp_path) as fleet:
            mid, _, _ = planned(c, fleet)
            assert c.post(f"/v1/missions/{mid}/execute").status_code == 202
            wait_until(lambda: in_plan_phase(c, 5.0), 60)
            with fleet.lock:
                fleet.vehicles[2].autopilot._send = lambda _b: None  # its radio goes silent
            body = wait_status(c, mid, ("aborted", "completed"), 30)
            assert body["status"] == "aborted"
            assert body["error"]["field"] == "vehicles.uav_2"
            assert "heartbeat" in body["error"]["message"]
            wait_until(lambda: holding(fleet, [0, 1]), 10, fleet)
            lost = {v["id"]: v for v in c.get("/v1/vehicles").json()["vehicles"]}["uav_2"]
            wait_until(lambda: {v["id"]: v for v in c.get("/v1/vehicles").json()["vehicles"]}
                       ["uav_2"]["link_state"] == "lost", 5)
            assert lost["heartbeat_age_s"] is not None


def test_fleet_flies_on_global_int_setpoints(tmp_path: Path) -> None:
    """The same flight with SET_POSITION_TARGET_GLOBAL_INT (lat/lon from the mission's origin,
    AMSL altitude): every vehicle on pymavlink, PX4, PX4 and ArduPilot."""
    settings = Settings(port=0, data_dir=tmp_path / "data", workers=1,
                        zenoh_enabled=False, time_scale=TIME_SCALE, global_setpoints=True,
                        instance=f"glob{free_port()}")
    pymavlink_only = ("pymavlink", "pymavlink", "pymavlink")
    with Server(settings).start() as srv, httpx.Client(base_url=srv.url, timeout=30) as c, \
            make_fleet(load_scenario("narrow_passage"), TIME_SCALE, tmp_path / "logs") as fleet:
        mission = with_links(load_scenario("narrow_passage"), fleet.ports, pymavlink_only)
        assert mission["origin"]  # GLOBAL_INT needs the mission's geodetic origin
        mid = submit_planned(c, mission)
        assert c.post(f"/v1/missions/{mid}/execute").status_code == 202
        body = wait_status(c, mid, ("completed", "aborted"), 120)
        assert body["status"] == "completed", body["error"]
        stats = [v.autopilot.stats for v in fleet.vehicles]
    assert all(s["global_setpoints"] > 200 and s["ignored_setpoints"] == 0 for s in stats), stats
    rms = body["metrics"]["execution"]["rms_tracking_error_m"]
    assert all(0 < e <= 0.3 for e in rms.values()), rms
    sep, tracks = flight_separation(tmp_path / "logs", mission)
    assert sep >= 0.8, sep
    for track, v in zip(tracks, mission["vehicles"], strict=True):
        assert np.linalg.norm(track[-1, :3] - np.array(v["goal"])) < 0.3
