"""Real processes on PostgreSQL: kill -9 mid-planning loses nothing (as on SQLite)."""

from __future__ import annotations

import signal
from pathlib import Path

import httpx
import psycopg
import pytest

from gcs_service.embedded import wait_ready
from tests.gcs_service.conftest import free_port, small_mission, wait_status
from tests.gcs_service.test_processes import _spawn, _stop


def _serve_pg(url: str, data: Path, log: Path, instance: str) -> tuple[object, str]:
    port = free_port()
    proc = _spawn(["serve", "--port", str(port), "--data-dir", str(data), "--workers", "1",
                   "--database-url", url, "--instance", instance,
                   "--zenoh-listen", f"tcp/127.0.0.1:{free_port()}"], log)
    return proc, f"http://127.0.0.1:{port}"


@pytest.mark.slow
def test_kill_9_mid_planning_on_postgres_then_restart_finishes_every_mission(
        tmp_path: Path, pg_url: str) -> None:
    data, log = tmp_path / "data", tmp_path / "serve.log"
    proc, url = _serve_pg(pg_url, data, log, "station-a")
    try:
        wait_ready(url, 60)
        with httpx.Client(base_url=url, timeout=10) as c:
            ids = [c.post("/v1/missions", json=small_mission(f"slow-{k}")).json()["id"]
                   for k in range(4)]
            wait_status(c, ids[0], ("planning",), 20)
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
    finally:
        _stop(proc)
    with psycopg.connect(pg_url) as db:
        before = dict(db.execute("SELECT id, status FROM missions").fetchall())
    assert set(before) == set(ids)
    assert "planning" in before.values() and "queued" in before.values(), before
    assert not (data / "gcs.sqlite3").exists()  # nothing went to SQLite
    proc, url = _serve_pg(pg_url, data, log, "station-a")  # the same instance, restarted
    try:
        wait_ready(url, 60)
        with httpx.Client(base_url=url, timeout=10) as c:
            final = [wait_status(c, mid, timeout_s=60) for mid in ids]
            assert [f["status"] for f in final] == ["planned"] * 4, final
            interrupted = [f for f in final if before[f["id"]] == "planning"]
            assert all(f["attempts"] == 2 for f in interrupted)
            events = c.get(f"/v1/missions/{interrupted[0]['id']}/events").json()["events"]
            assert [e["data"]["status"] for e in events] == [
                "queued", "planning", "queued", "planning", "planned"]
            assert all(f["owner"] == "station-a" for f in final)
    finally:
        _stop(proc)
    assert proc.returncode in (0, -signal.SIGTERM), log.read_text()[-2000:]
