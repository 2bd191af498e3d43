"""Shared pieces of the end-to-end tests."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import httpx

from corridor_gcs.harness import Server, free_port, wait_status
from gcs_service.settings import Settings


@contextmanager
def simulated_service(data_dir: Path, time_scale: float, name: str) -> Iterator[Server]:
    """The real service (uvicorn, SQLite in `data_dir`, Zenoh on a free port, one planner
    worker) for flights of the simulated fleet at `time_scale`."""
    settings = Settings(port=0, data_dir=data_dir, workers=1,
                        zenoh_listen=[f"tcp/127.0.0.1:{free_port()}"], time_scale=time_scale,
                        instance=f"{name}{free_port()}")
    srv = Server(settings).start()
    try:
        yield srv
    finally:
        srv.stop()


def planned(client: httpx.Client, mission: dict, timeout_s: float = 120.0) -> str:
    """Submit `mission` and wait until it is planned; its id (an assertion error naming the
    answer when it is refused or fails)."""
    r = client.post("/v1/missions", json=mission)
    assert r.status_code == 202, r.text
    mid = r.json()["id"]
    body = wait_status(client, mid, ("planned", "failed"), timeout_s)
    assert body["status"] == "planned", body
    return str(mid)
