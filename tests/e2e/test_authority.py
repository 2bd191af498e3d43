"""Flight authority, end to end: a plan the service cannot certify never flies.

Real uvicorn service, real SQLite, real MAVLink over UDP to the simulated fleet: an
undeconflicted narrow_passage plan (``max_rounds: 0``) is stored as planned with
``conflict_free: false``, and `execute` answers 409 naming the conflicting pair; no vehicle is
armed, none leaves the ground, and the mission stays ``planned``.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest

from gcs_service.demo import Server, free_port, make_fleet, wait_status, with_links
from gcs_service.settings import Settings
from planning_core.scenarios import load_scenario

TIME_SCALE = 2.0
pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    tmp = tmp_path_factory.mktemp("authority")
    settings = Settings(port=free_port(), data_dir=tmp / "data", workers=1,
                        zenoh_listen=[f"tcp/127.0.0.1:{free_port()}"], time_scale=TIME_SCALE,
                        instance=f"auth{free_port()}")
    srv = Server(settings).start()
    yield srv
    srv.stop()


def test_a_plan_with_conflicts_is_refused_and_nothing_is_armed(server: Server,
                                                               tmp_path: Path) -> None:
    scenario = load_scenario("narrow_passage")
    scenario["planner"] = {**scenario.get("planner", {}), "max_rounds": 0}
    with httpx.Client(base_url=server.url, timeout=30) as c, \
            make_fleet(scenario, TIME_SCALE, tmp_path) as fleet:
        r = c.post("/v1/missions", json=with_links(scenario, fleet.ports))
        assert r.status_code == 202, r.text
        mid = r.json()["id"]
        body = wait_status(c, mid, ("planned", "failed"), 120)
        assert body["status"] == "planned"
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
        assert c.get("/v1/vehicles").json()["vehicles"] == []  # no link was even opened
