"""kill -9 of the service mid-flight, then a restart: the flight is taken back, not lost.

A real `python -m gcs_service serve` process (SQLite in a tmp folder) flies narrow_passage on
the simulated fleet, which lives in this test process and so outlives the service. SIGKILL in
the mission phase; a new process on the same data: within seconds every vehicle holds where it
is (commanded by the new process), the mission is ``interrupted`` with the reason, and
``return`` brings every vehicle back to its launch point on a planned leg and lands it.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import httpx
import numpy as np
import pytest

from corridor_gcs.harness import free_port, make_fleet, wait_status, with_links
from planning_core.scenarios import load_scenario
from tests.e2e.conftest import planned

TIME_SCALE = 2.0
ROOT = Path(__file__).resolve().parents[2]
pytestmark = pytest.mark.slow


def serve(data: Path, log: Path) -> tuple[subprocess.Popen, str]:
    port = free_port()
    env = {**os.environ, "PYTHONPATH": str(ROOT), "GCS_TIME_SCALE": str(TIME_SCALE)}
    with log.open("ab") as f:
        proc = subprocess.Popen([sys.executable, "-m", "gcs_service", "serve", "--port",
                                 str(port), "--data-dir", str(data), "--workers", "1",
                                 "--zenoh-listen", f"tcp/127.0.0.1:{free_port()}"],
                                cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=f)
    url = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        try:
            if httpx.get(url + "/healthz", timeout=2).status_code == 200:
                return proc, url
        except httpx.HTTPError:
            pass
        if proc.poll() is not None:
            raise AssertionError(f"serve exited: {log.read_text()[-2000:]}")
        time.sleep(0.2)
    raise AssertionError("serve did not come up")


def still(fleet, indices) -> bool:
    return all(fleet.vehicles[i].state.armed and fleet.vehicles[i].state.in_air
               and np.linalg.norm(fleet.vehicles[i].state.velocity_ned_m_s) < 0.3
               for i in indices)


def test_kill_9_mid_flight_restart_holds_and_return_lands(tmp_path: Path) -> None:
    scenario = load_scenario("narrow_passage")
    data = tmp_path / "data"
    procs: list[subprocess.Popen] = []
    try:
        with make_fleet(scenario, TIME_SCALE, tmp_path / "logs") as fleet:
            homes = [np.array(v.state.position_ned_m) for v in fleet.vehicles]
            proc, url = serve(data, tmp_path / "serve1.log")
            procs.append(proc)
            with httpx.Client(base_url=url, timeout=60) as c:
                mid = planned(c, with_links(scenario, fleet.ports))
                assert c.post(f"/v1/missions/{mid}/execute").status_code == 202
                deadline = time.monotonic() + 120
                while not all(v.state.position_ned_m[1] > 8.0 for v in fleet.vehicles):
                    assert time.monotonic() < deadline, "the fleet never reached x = 8 m"
                    time.sleep(0.1)
            proc.send_signal(signal.SIGKILL)
            proc.wait(10)
            proc, url = serve(data, tmp_path / "serve2.log")
            procs.append(proc)
            with httpx.Client(base_url=url, timeout=120) as c:
                body = wait_status(c, mid, ("interrupted",), 30)
                assert "restarted during the flight" in body["error"]["message"]
                deadline = time.monotonic() + 10
                while not still(fleet, range(3)):
                    assert time.monotonic() < deadline, "the fleet does not hold"
                    time.sleep(0.1)
                held = [np.array(v.state.position_ned_m) for v in fleet.vehicles]
                time.sleep(2.0)
                for v, p in zip(fleet.vehicles, held, strict=True):
                    assert np.linalg.norm(np.array(v.state.position_ned_m) - p) < 0.5
                    assert v.state.position_ned_m[1] > 7.0  # held mid-mission, not re-flown
                r = c.post(f"/v1/missions/{mid}/return")
                assert r.status_code == 202, r.text
                body = wait_status(c, mid, ("landed", "aborted", "interrupted"), 300)
                assert body["status"] == "landed", body["error"]
            for v, home in zip(fleet.vehicles, homes, strict=True):
                assert not v.state.armed and not v.state.in_air
                assert np.linalg.norm(np.array(v.state.position_ned_m)[:2] - home[:2]) < 0.3
    finally:
        for p in procs:
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
                try:
                    p.wait(20)
                except subprocess.TimeoutExpired:
                    p.kill()
