"""End to end on the real firmware: the service over real HTTP (uvicorn on 127.0.0.1) flies
narrow_passage on three real SITL vehicles — ArduCopter V4.8 (ArduPilot's physics) and PX4 (SIH)
— over pymavlink and MAVSDK links on loopback UDP, in real time.

Each vehicle powers up on the ground under its start (`homes_from_mission`). A second MAVLink
link per vehicle (`sim_bridge.observer`) records the firmware's own positions, so tracking,
separation and holds are measured from the firmware and not only from the service's figures.
The binaries come from ``../shared/sitl/`` (or ``$CORRIDOR_ARDUPILOT_SITL`` /
``$CORRIDOR_PX4_SITL``); without them these tests are skipped, saying so.
"""

from __future__ import annotations

import copy
import os
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import numpy as np
import pytest

from gcs_service.demo import Server, free_port, wait_status
from gcs_service.settings import Settings
from planning_core.scenarios import load_scenario
from sim_bridge.firmware import FirmwareFleet, find_firmware, homes_from_mission, missing_reason
from sim_bridge.observer import IN_AIR, ON_GROUND, FirmwareObserver
from sim_bridge.tracks import (
    SetpointClock,
    along_track_lag_s,
    enu_track,
    min_separation,
    required_separation,
    rms,
    tracking_errors,
    window,
)
from tests.e2e.test_flight import in_plan_phase, wait_until

pytestmark = [pytest.mark.slow, pytest.mark.sitl]
MISSION = load_scenario("narrow_passage")
MAX_RMS_M = 0.3
HOLD_S = 10.0
GOAL_TOL_M = 0.5  # where the vehicle stands when the mission completes (the hold tolerance)
#: from the abort point to where the vehicle settles: PX4 Hold brakes jerk-limited to a stopping
#: point 1.4-1.6 m ahead; ArduCopter overshoots ~1.4 m and flies back to its GUIDED hold target,
#: the abort point itself.
MAX_BRAKING_M = 2.5
ABORT_AT_S = 6.0  # mission time of the abort: every vehicle at cruise speed, before the passage


@pytest.fixture(params=["px4", "ardupilot"])
def fleet(request: pytest.FixtureRequest) -> Iterator[FirmwareFleet]:
    """Three fresh real SITL vehicles of one firmware, ready to arm, on the ground under the
    mission's starts (a fleet per test: a landed vehicle is at its goal, and the way back to a
    start is not the planned one);
    their working directories (console logs, observed tracks) are kept under
    ``$CORRIDOR_SITL_LOGS`` (default ``<tmp>/corridor-sitl-logs``), out of pytest's rotation.

    The vehicles boot with their firmware's default parameters: the service sets
    `gcs_service.tuning`'s tracking gains itself before take-off."""
    fw = request.param
    if find_firmware(fw) is None:
        pytest.skip(missing_reason(fw))
    if os.environ.get("CORRIDOR_SITL_TESTS") != "1":
        pytest.skip("real-firmware flights are opt-in until they pass on every firmware and "
                    "link (issue 17: PX4 separation margin, ArduCopter over MAVSDK): set "
                    "CORRIDOR_SITL_TESTS=1 to run them")
    logs = Path(os.environ.get("CORRIDOR_SITL_LOGS", Path(tempfile.gettempdir())
                               / "corridor-sitl-logs"))
    logs.mkdir(parents=True, exist_ok=True)
    root = Path(tempfile.mkdtemp(prefix=f"{time.strftime('%Y%m%d-%H%M%S')}-{fw}-", dir=logs))
    with FirmwareFleet(fw, homes_from_mission(MISSION), root=root) as f:
        f.wait_ready(240)
        yield f


def land_all(fleet: FirmwareFleet, timeout_s: float = 90.0) -> None:
    """LAND every vehicle that is armed, then wait until all are on the ground and disarmed."""
    for obs in fleet.observers:
        if obs.armed:
            obs.land()
    wait_until(lambda: all(not o.armed and o.landed_state == ON_GROUND
                           for o in fleet.observers), timeout_s)


@pytest.fixture
def server(tmp_path: Path) -> Iterator[Server]:
    """The real service for one test (its links are released when it stops)."""
    settings = Settings(port=free_port(), data_dir=tmp_path / "data", workers=1,
                        zenoh_listen=[f"tcp/127.0.0.1:{free_port()}"], time_scale=1.0,
                        instance=f"sitl{free_port()}")
    with Server(settings).start() as srv:
        yield srv


def mission_for(fleet: FirmwareFleet, client: str) -> dict:
    """narrow_passage with each vehicle linked to its SITL process."""
    doc = copy.deepcopy(MISSION)
    for v, link in zip(doc["vehicles"], fleet.links(client), strict=True):
        v["link"] = link
    return doc


def plan_and_execute(c: httpx.Client, mission: dict) -> tuple[str, dict]:
    """Submit, wait for the plan, start the execution; returns (mission id, plan)."""
    r = c.post("/v1/missions", json=mission)
    assert r.status_code == 202, r.text
    mid = r.json()["id"]
    assert wait_status(c, mid, ("planned", "failed"), 180)["status"] == "planned"
    plan = c.get(f"/v1/missions/{mid}/plan").json()
    assert plan["deconfliction"]["conflict_free"] and plan["certificate"]["feasible"]
    r = c.post(f"/v1/missions/{mid}/execute")
    assert r.status_code == 202, r.text
    return mid, plan


def max_drift(fleet: FirmwareFleet, since: float, axis: slice = slice(0, 3)) -> list[float]:
    """Per vehicle, the largest distance (m) from its first position received after ``since``
    (only the components in ``axis``: ``slice(2, 3)`` = altitude)."""
    out = []
    for obs in fleet.observers:
        p = window(obs, since)[:, axis]
        assert len(p) > 10 * HOLD_S, f"vehicle {obs.sysid}: {len(p)} positions in the hold"
        out.append(float(np.linalg.norm(p - p[0], axis=1).max()))
    return out


def in_plan(clock: SetpointClock, t_s: float) -> bool:
    """True once the plan has run for ``t_s`` seconds (mission time, from its setpoints)."""
    with clock.lock:
        started = bool(clock.offsets)
    return started and time.monotonic() - clock.t0_monotonic() >= t_s


def settled(obs: FirmwareObserver, over_s: float = 1.0, max_speed_m_s: float = 0.3) -> bool:
    """True when the vehicle's own speed stayed below ``max_speed_m_s`` for the last ``over_s``
    (a vehicle turning round after braking is momentarily still, not settled)."""
    a = obs.track_array(time.monotonic() - over_s)
    return len(a) > 5 and bool((np.linalg.norm(a[:, 5:8], axis=1) < max_speed_m_s).all())


def after_abort(fleet: FirmwareFleet, t_abort: float) -> list[list[tuple]]:
    """Per vehicle, every 0.5 s after the abort: (s, north, east, down, custom mode)."""
    out = []
    for obs in fleet.observers:
        a = obs.track_array(t_abort)[::12]
        out.append([(round(r[0] - t_abort, 1), *np.round(r[2:5], 2), int(r[8])) for r in a])
    return out


@pytest.mark.parametrize("client", ["pymavlink", "mavsdk"])
def test_fleet_flies_narrow_passage(fleet: FirmwareFleet, server: Server, client: str) -> None:
    mission = mission_for(fleet, client)
    with httpx.Client(base_url=server.url, timeout=30) as c, \
            SetpointClock(server.settings.zenoh_listen) as clock:
        mid, plan = plan_and_execute(c, mission)
        body = wait_status(c, mid, ("completed", "aborted"), 300)
        assert body["status"] == "completed", body["error"]
        t_done = time.monotonic()
        time.sleep(HOLD_S)
        # the stream's t = 0 is the approach's start; the mission plan starts approach_s later
        t0 = clock.t0_monotonic() + body["metrics"]["execution"]["approach_s"]

    # the service's own figure, the firmware's own positions against the plan, the separation
    rms_service = body["metrics"]["execution"]["rms_tracking_error_m"]
    plans = {v["id"]: v for v in plan["vehicles"]}
    tracks = [enu_track(mission, obs, t0) for obs in fleet.observers]
    firmware = {}
    for mv, tr in zip(mission["vehicles"], tracks, strict=True):
        _, err = tracking_errors(tr, plans[mv["id"]])
        assert len(err) > 100, (mv["id"], len(err))
        firmware[mv["id"]] = {"rms_m": round(rms(err), 3),
                              "lag_s": round(along_track_lag_s(tr, plans[mv["id"]]), 3)}
    figures = {"service_rms_m": rms_service, "firmware": firmware}
    assert all(0 < e <= MAX_RMS_M for e in rms_service.values()), figures
    assert all(f["rms_m"] <= MAX_RMS_M for f in firmware.values()), figures
    sep = min_separation(tracks, 0.0, t_done - t0)
    assert sep >= required_separation(mission), (sep, required_separation(mission))
    for tr, mv in zip(tracks, mission["vehicles"], strict=True):  # everyone reached its goal
        last = tr[tr[:, 0] <= t_done - t0][-1]
        assert np.linalg.norm(last[1:4] - np.array(mv["goal"])) < GOAL_TOL_M, (mv["id"], last)

    # after the end every vehicle holds its altitude until told to land
    drift = max_drift(fleet, t_done, slice(2, 3))
    assert all(d <= 0.3 for d in drift), ("altitude drift over the hold (m)", drift)
    states = [(o.sysid, o.custom_mode, o.armed, o.landed_state) for o in fleet.observers]
    assert all(o.armed and o.landed_state == IN_AIR for o in fleet.observers), states
    land_all(fleet)  # lands and disarms


def test_abort_in_the_air_all_hold(fleet: FirmwareFleet, server: Server) -> None:
    mission = mission_for(fleet, "pymavlink")
    with httpx.Client(base_url=server.url, timeout=30) as c, \
            SetpointClock(server.settings.zenoh_listen) as clock:
        mid, _ = plan_and_execute(c, mission)
        # the stream's t = 0 is the approach's start: the mission plan begins approach_s later
        approach_s = c.get(f"/v1/missions/{mid}").json()["metrics"]["execution"]["approach_s"]
        wait_until(lambda: c.get(f"/v1/missions/{mid}").json()["status"] != "executing"
                   or in_plan(clock, ABORT_AT_S + approach_s), 180)
        assert c.get(f"/v1/missions/{mid}").json()["status"] == "executing"
        assert in_plan_phase(c)  # past x = 7 m, flying at speed
        t_abort = time.monotonic()
        at_abort = [np.array(o.position()) for o in fleet.observers]
        r = c.post(f"/v1/missions/{mid}/abort")
        assert r.status_code == 202, r.text
        body = c.get(f"/v1/missions/{mid}").json()
        assert body["status"] == "aborted"
        assert body["error"]["message"] == "aborted by request"
        wait_until(lambda: all(settled(o) for o in fleet.observers), 20)  # braking, return
        t_stopped = time.monotonic()
        time.sleep(HOLD_S)
    stopped_at = [window(o, t_stopped)[0] for o in fleet.observers]
    braking = [round(float(np.linalg.norm(s - a)), 2)
               for s, a in zip(stopped_at, at_abort, strict=True)]
    assert all(b <= MAX_BRAKING_M for b in braking), (
        "distance from the abort point to the hold (m)", braking, after_abort(fleet, t_abort))
    drift = max_drift(fleet, t_stopped)
    assert all(d <= 0.5 for d in drift), ("3-D drift over the hold (m)", drift)
    states = [(o.sysid, o.custom_mode, o.armed, o.landed_state) for o in fleet.observers]
    assert all(o.armed and o.landed_state == IN_AIR for o in fleet.observers), states
    land_all(fleet)  # lands and disarms
