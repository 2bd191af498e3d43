"""Real processes on PostgreSQL: two stations on one database plan each mission exactly once, a
dead one's included (kill -9 mid-planning on either back-end: test_processes.py)."""

from __future__ import annotations

import signal
import subprocess
from pathlib import Path

import httpx
import psycopg
import pytest

from corridor_gcs.harness import free_port, wait_status
from gcs_service.embedded import wait_ready
from tests.gcs_service.conftest import small_mission
from tests.gcs_service.test_processes import _spawn, _stop


def _serve_pg(url: str, data: Path, log: Path, instance: str,
              lease_s: float = 5.0) -> tuple[subprocess.Popen, str]:
    port = free_port()
    proc = _spawn(["serve", "--port", str(port), "--data-dir", str(data), "--workers", "1",
                   "--database-url", url, "--instance", instance, "--lease", str(lease_s),
                   "--zenoh-listen", f"tcp/127.0.0.1:{free_port()}"], log)
    return proc, f"http://127.0.0.1:{port}"


@pytest.mark.slow
def test_two_stations_plan_each_mission_once_and_finish_a_dead_ones(tmp_path: Path,
                                                                    pg_url: str) -> None:
    log_a, log_b = tmp_path / "a.log", tmp_path / "b.log"
    a, url_a = _serve_pg(pg_url, tmp_path / "a", log_a, "station-a", lease_s=2.0)
    b, url_b = _serve_pg(pg_url, tmp_path / "b", log_b, "station-b", lease_s=2.0)
    try:
        wait_ready(url_a, 180)
        wait_ready(url_b, 180)
        with httpx.Client(base_url=url_a, timeout=10) as ca:
            ids = [ca.post("/v1/missions", json=small_mission(f"slow-{k}")).json()["id"]
                   for k in range(8)]
            wait_status(ca, ids[0], ("planning", "planned"), 20)
        a.send_signal(signal.SIGKILL)  # mid-planning, with missions still queued
        a.wait(10)
        with psycopg.connect(pg_url) as db:
            left = dict(db.execute("SELECT id, owner FROM missions WHERE status = "
                                   "'planning'").fetchall())
        with httpx.Client(base_url=url_b, timeout=10) as cb:
            final = [wait_status(cb, mid, timeout_s=90) for mid in ids]
            assert [f["status"] for f in final] == ["planned"] * 8, final
            for f in final:
                events = cb.get(f"/v1/missions/{f['id']}/events").json()["events"]
                statuses = [e["data"]["status"] for e in events]
                assert statuses.count("planned") == 1, statuses  # planned exactly once
                if left.get(f["id"]) == "station-a":  # A died planning it: B finished it
                    assert statuses == ["queued", "planning", "queued", "planning", "planned"]
                    assert f["metrics"]["planned_by"].startswith("station-b/")
        by = {f["metrics"]["planned_by"].split("/")[0] for f in final}
        assert "station-b" in by, by  # B took A's queue over
    finally:
        _stop(a)
        _stop(b)
    assert '"queued missions another instance left"' in log_b.read_text()
