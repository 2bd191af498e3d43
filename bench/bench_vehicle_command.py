"""How long a per-vehicle command takes to answer, and the separation the fleet kept.

The two-lane mission of `tests/e2e/test_vehicle_commands.py` (uav_0 leads, uav_1 follows 6 m
behind it in lockstep, uav_2 in the other lane) on the real service (uvicorn, SQLite, one
planner worker) and the simulated fleet (loopback MAVLink, time scale 2). Mid-mission: the
leader's hold (refused: its follower is behind it) and the follower's return alone, each timed
from the POST to its answer (wall s; the return plans and certifies its leg in that time);
then the mission to its end, and the minimum pairwise distance in the simulator's own flight
logs against the required one. One JSON object on stdout, with the machine and the load.

Usage: .venv/bin/python bench/bench_vehicle_command.py
"""

from __future__ import annotations

import itertools
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import httpx

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from _machine import machine  # noqa: E402

from corridor_gcs.harness import (  # noqa: E402
    flight_separation,
    homes_at,
    make_fleet,
    wait_status,
    with_links,
)
from tests.e2e.conftest import simulated_service  # noqa: E402
from tests.e2e.test_vehicle_commands import lanes  # noqa: E402

TIME_SCALE = 2.0


def main() -> None:
    load_before = os.getloadavg()[0]
    scenario = lanes()
    out: dict = {"mission": scenario["name"], "time_scale": TIME_SCALE}
    with tempfile.TemporaryDirectory() as tmp:
        log_dir = Path(tmp) / "logs"
        homes = homes_at(scenario, [tuple(v["start"][:2]) for v in scenario["vehicles"]])
        with simulated_service(Path(tmp) / "data", TIME_SCALE, "bench") as srv, \
                httpx.Client(base_url=srv.url, timeout=60) as c, \
                make_fleet(scenario, TIME_SCALE, log_dir, homes=homes) as fleet:
            mission = with_links(scenario, fleet.ports)
            mid = c.post("/v1/missions", json=mission).json()["id"]
            wait_status(c, mid, ("planned", "failed"), 120)
            c.post(f"/v1/missions/{mid}/execute")
            while True:
                vs = {v["id"]: v for v in c.get("/v1/vehicles").json()["vehicles"]}
                if len(vs) == 3 and all(v["task"] == "mission" for v in vs.values()) and \
                        vs["uav_0"]["position_enu_m"][0] > 11.0:
                    break
                time.sleep(0.1)
            t = time.perf_counter()
            r = c.post(f"/v1/missions/{mid}/abort", json={"vehicles": ["uav_0"]})
            out["refused_hold_s"] = round(time.perf_counter() - t, 3)
            out["refused_hold_status"] = r.status_code
            t = time.perf_counter()
            r = c.post(f"/v1/missions/{mid}/return", json={"vehicles": ["uav_1"]})
            out["return_one_s"] = round(time.perf_counter() - t, 3)
            out["return_one_status"] = r.status_code
            body = wait_status(c, mid, ("completed", "aborted", "landed"), 180)
            out["final_status"] = body["status"]
            out["vehicles"] = body["metrics"]["execution"]["vehicles"]
        sep, _ = flight_separation(log_dir, mission)  # the simulator's logs, before they go
    margin = scenario["planner"]["safety_margin_m"]
    out["min_separation_in_flight_m"] = round(sep, 3)
    out["required_separation_m"] = round(min(a["radius_m"] + b["radius_m"] + margin for a, b in
                                             itertools.combinations(scenario["vehicles"], 2)), 3)
    out["load_1min"] = [round(load_before, 2), round(os.getloadavg()[0], 2)]
    out["machine"] = machine()
    print(json.dumps(out))


if __name__ == "__main__":
    main()
