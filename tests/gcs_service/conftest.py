"""Fixtures: a real uvicorn server on 127.0.0.1 (in a thread), Zenoh sessions on loopback, one
simulated vehicle for the link tests (`one_vehicle`, `until`).

Every server gets free ports (never 7447) and a SQLite file under tmp_path. One server is shared
by the module-level tests so that the planner workers are spawned and warmed once.
"""

from __future__ import annotations

import copy
import json
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx
import pytest
import zenoh

from corridor_gcs.harness import free_port
from gcs_service.bus import make_config
from gcs_service.embedded import EmbeddedServer
from gcs_service.settings import Settings
from gcs_service.store import Store
from planning_core.scenarios import load_scenario

TOKEN = "test-token-123"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
FAULTY = "tests.gcs_service.faulty:plan_job"


def narrow_passage(name: str | None = None) -> dict:
    """A fresh copy of the narrow_passage mission, optionally renamed."""
    doc = copy.deepcopy(load_scenario("narrow_passage"))
    if name is not None:
        doc["name"] = name
    return doc


def small_mission(name: str = "small", blocked: bool = False) -> dict:
    """A one-vehicle mission that plans in milliseconds; `blocked` walls the goal off."""
    obstacles = [{"type": "box", "min": [4, 0, 0], "max": [5, 6, 3]}] if blocked else []
    return {
        "schema": "corridor-gcs/mission/v1",
        "name": name,
        "map": {"bounds": {"min": [0, 0, 0], "max": [8, 6, 3]}, "resolution_m": 0.25,
                "obstacles": obstacles},
        "vehicles": [{"id": "solo", "start": [1, 3, 1.5], "goal": [7, 3, 1.5],
                      "radius_m": 0.3, "v_max": 2.0, "a_max": 2.0}],
    }


ServerThread = EmbeddedServer



def make_settings(tmp: Path, **kw: object) -> Settings:
    """Settings for a test server: free ports, a tmp data dir, small limits."""
    base: dict = {
        "port": 0, "data_dir": tmp / "data",  # the server binds a free port itself
        "zenoh_listen": [f"tcp/127.0.0.1:{free_port()}"], "workers": 2,
        "instance": f"test{free_port()}",
    }
    base.update(kw)
    return Settings(**base)


@pytest.fixture
def store(tmp_path: Path) -> Iterator[Store]:
    """A real SQLite store in the test's folder (test_store.py has its own, per back-end)."""
    s = Store.open(tmp_path / "data")
    yield s
    s.close()


@pytest.fixture(scope="session")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ServerThread]:
    """The shared server: token auth on, small limits, the fault-injecting planner."""
    settings = make_settings(
        tmp_path_factory.mktemp("gcs"), api_token=TOKEN, planner_function=FAULTY,
        plan_timeout_s=120.0, max_body_bytes=200_000, max_vehicles=4, max_voxels=2_000_000)
    srv = ServerThread(settings).start()
    yield srv
    srv.stop()


@pytest.fixture
def client(server: ServerThread) -> Iterator[httpx.Client]:
    """An httpx client of the shared server, sending the token."""
    with httpx.Client(base_url=server.url, headers=AUTH, timeout=30) as c:
        yield c


@dataclass
class Collector:
    """Samples received by a Zenoh subscriber: (key, JSON payload), thread-safe."""

    items: list[tuple[str, dict]] = field(default_factory=list)
    lock: threading.Lock = field(default_factory=threading.Lock)

    def __call__(self, sample: zenoh.Sample) -> None:
        with self.lock:
            self.items.append((str(sample.key_expr), json.loads(sample.payload.to_bytes())))

    def wait_for(self, pred: Callable[[str, dict], bool],
                 timeout_s: float = 30.0) -> tuple[str, dict]:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            with self.lock:
                for item in self.items:
                    if pred(*item):
                        return item
            time.sleep(0.02)
        raise AssertionError(f"no matching sample in {timeout_s} s; got {self.items[-5:]}")


@pytest.fixture
def zsession(server: ServerThread) -> Iterator[zenoh.Session]:
    """A Zenoh peer session connected to the shared server."""
    s = zenoh.open(make_config([], server.settings.zenoh_listen))
    time.sleep(0.3)
    yield s
    s.close()


# ---------------------------------------------------------------- one simulated vehicle

#: the simulator's speed-up and its autopilots' options in the link tests
SIM_SCALE = 2.0


async def until(pred: Callable[[], object], timeout_s: float = 15.0) -> bool:
    """Poll `pred` every 50 ms (wall clock) until it holds or `timeout_s` passes; its last
    value as a bool."""
    import asyncio

    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if pred():
            return True
        await asyncio.sleep(0.05)
    return bool(pred())


@contextmanager
def one_vehicle(autopilot: str, *, mavsdk: bool = False) -> Iterator[tuple[Any, str]]:
    """A simulated fleet of one `autopilot` vehicle (`SIM_SCALE` times real time, its EKF
    ready after 0.5 s) and the address a link reaches it on: pymavlink's
    `udpout:127.0.0.1:{vehicle port}`, or with `mavsdk` MAVSDK's `udpin://127.0.0.1:{port}`
    that the vehicle pushes to. Yields (fleet, address)."""
    from sim_bridge import AutopilotOptions, Fleet
    from tests.sim_bridge.conftest import free_udp_port

    options = AutopilotOptions(ekf_init_s=0.5)
    if mavsdk:
        port = free_udp_port()
        with Fleet(1, 0, autopilot=autopilot, time_scale=SIM_SCALE, gcs_ports=[port],
                   options=options) as fleet:
            yield fleet, f"udpin://127.0.0.1:{port}"
    else:
        with Fleet(1, 0, autopilot=autopilot, time_scale=SIM_SCALE,
                   options=options) as fleet:
            yield fleet, f"udpout:127.0.0.1:{fleet.ports[0]}"
