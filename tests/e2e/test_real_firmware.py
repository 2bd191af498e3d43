"""End to end on the real firmware: the service over real HTTP (uvicorn on 127.0.0.1) flies
narrow_passage on three real SITL vehicles — ArduCopter V4.8 (ArduPilot's physics) and PX4 (SIH)
— over pymavlink and MAVSDK links on loopback UDP, in real time.

A second MAVLink link per vehicle (`sim_bridge.observer`) records the firmware's own positions,
so tracking, separation and holds are measured from the firmware and not only from the
service's figures. The vehicles boot with their firmware's default parameters: the service asks
for its telemetry and sets PX4's tracking gains itself.

ArduCopter's fleet serves its four tests (it takes ~40 s to boot): the vehicles power up on
the ground under the mission's starts; a flight lands them at the goals, and the next flight is
narrow_passage the other way (starts and goals swapped), from where they stand. Whenever the
vehicles are not all on the ground at one end (an abort, a failed test), the next test gets a
fresh fleet. PX4 boots a fresh fleet for every test (`flight` says why).

Run in ``make test`` when the binaries are there (``../shared/sitl/`` or
``$CORRIDOR_ARDUPILOT_SITL`` / ``$CORRIDOR_PX4_SITL``), skipped naming the path otherwise — the
PX4 ones only with ``CORRIDOR_SITL_TESTS=1`` (`skip_reason` says why); ``CORRIDOR_SITL_TESTS=0``
turns them off. Each mission is planned with its firmware's tracking
allowance (`Flavour.tracking_allowance_m`) and judged by the required separation without it.
Consoles and observed tracks are kept under
``$CORRIDOR_SITL_LOGS`` (default ``<tmp>/corridor-sitl-logs``).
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

from corridor_gcs.harness import Server, free_port, wait_status
from gcs_service.links import flavour_for
from gcs_service.settings import Settings
from planning_core.scenarios import load_scenario
from sim_bridge.firmware import FirmwareFleet, find_firmware, homes_from_mission, missing_reason
from sim_bridge.observer import IN_AIR, ON_GROUND, FirmwareObserver
from sim_bridge.tracks import (
    SetpointClock,
    along_track_lag_s,
    enu_track,
    min_separation,
    offset_ned,
    required_separation,
    rms,
    tracking_errors,
    window,
)
from tests.e2e.test_flight import wait_until

pytestmark = [pytest.mark.slow, pytest.mark.sitl]
MISSION = load_scenario("narrow_passage")
MAX_RMS_M = 0.3
HOLD_S = 10.0
GOAL_TOL_M = 0.5  # where the vehicle stands when the mission completes (the hold tolerance)
AT_END_M = 1.5  # a landed vehicle this close (horizontally) to every start or goal: reusable
#: from the abort point to where the vehicle settles: the hold is where braking at 2 m/s²
#: stops it (1 m ahead at 2 m/s), reached without overshoot on PX4 (OFFBOARD), with some on
#: ArduCopter (GUIDED).
MAX_BRAKING_M = 2.5
ABORT_AT_S = 6.0  # mission time of the abort: every vehicle at cruise speed, before the passage


def reversed_mission(doc: dict) -> dict:
    """narrow_passage the other way: each vehicle's start and goal swapped."""
    out = copy.deepcopy(doc)
    out["name"] = f"{doc.get('name', 'mission')}-back"
    for v in out["vehicles"]:
        v["start"], v["goal"] = v["goal"], v["start"]
    return out


def skip_reason(fw: str) -> str | None:
    """Why the real-firmware tests of ``fw`` do not run (None: they do)."""
    switch = os.environ.get("CORRIDOR_SITL_TESTS", "")
    if switch == "0":
        return "real-firmware tests turned off (CORRIDOR_SITL_TESTS=0)"
    if fw == "px4" and switch != "1":
        return ("PX4 SITL flights are opt-in (CORRIDOR_SITL_TESTS=1): with the tracking "
                "allowance and a fresh fleet per test 15 of 16 passed over four group runs; the "
                "16th, on a quiet machine, held its altitude ±0.332 m against ±0.3 after the end "
                "(PX4 SIH's vertical estimate; issue 17, fourth round)")
    if find_firmware(fw) is None:
        return missing_reason(fw)
    return None


class Fleets:
    """The shared fleet of one firmware, replaced by a fresh one when it cannot be reused."""

    def __init__(self, fw: str) -> None:
        self.fw = fw
        self.fleet: FirmwareFleet | None = None
        self.logs = Path(os.environ.get("CORRIDOR_SITL_LOGS", Path(tempfile.gettempdir())
                                        / "corridor-sitl-logs"))

    def fresh(self) -> FirmwareFleet:
        self.close()
        self.logs.mkdir(parents=True, exist_ok=True)
        root = Path(tempfile.mkdtemp(prefix=f"{time.strftime('%Y%m%d-%H%M%S')}-{self.fw}-",
                                     dir=self.logs))
        self.fleet = FirmwareFleet(self.fw, homes_from_mission(MISSION),  # type: ignore[arg-type]
                                   root=root)
        self.fleet.start()
        self.fleet.wait_ready(240)
        return self.fleet

    def close(self) -> None:
        if self.fleet is not None:
            self.fleet.stop()
            self.fleet = None


def at_ends(fleet: FirmwareFleet, ends: list[list[float]]) -> bool:
    """Every vehicle on the ground, disarmed, within `AT_END_M` of its point of ``ends``."""
    for obs, end in zip(fleet.observers, ends, strict=True):
        p = obs.position()
        if p is None or obs.armed or obs.landed_state != ON_GROUND:
            return False
        east, north = mission_enu(obs, p)
        if np.hypot(east - end[0], north - end[1]) > AT_END_M:
            return False
    return True


def mission_enu(obs: FirmwareObserver, ned: tuple[float, float, float]) -> tuple[float, float]:
    """A vehicle's local NED position → mission east, north (m), through its EKF origin."""
    off = offset_ned(MISSION, obs)
    return float(ned[1] - off[1]), float(ned[0] - off[0])


def away_from_starts(c: httpx.Client, mission: dict, min_m: float = 5.0) -> bool:
    """Every vehicle (the service's view) at least ``min_m`` along x from its start."""
    vs = {v["id"]: v for v in c.get("/v1/vehicles").json()["vehicles"]}
    return all(vs.get(m["id"], {}).get("position_enu_m")
               and abs(vs[m["id"]]["position_enu_m"][0] - m["start"][0]) > min_m
               for m in mission["vehicles"])


@pytest.fixture(scope="module", params=["px4", "ardupilot"])
def fleets(request: pytest.FixtureRequest) -> Iterator[Fleets]:
    """One firmware's shared fleet for this module's tests (stopped at the end, even after a
    failure)."""
    why = skip_reason(request.param)
    if why:
        pytest.skip(why)
    f = Fleets(request.param)
    try:
        yield f
    finally:
        f.close()


@pytest.fixture
def flight(fleets: Fleets) -> tuple[FirmwareFleet, dict]:
    """A fleet ready to arm and the mission to fly from where it stands: narrow_passage when
    the vehicles are on the ground at its starts, the reversed one when at its goals, and a
    fresh fleet (at the starts) otherwise.

    PX4 always gets a fresh fleet (it boots in 10-20 s): after a landing, PX4 SIH's estimated
    altitude on the ground sat 0.15-0.48 m off its true one (0.00 before every first flight)
    and strayed by up to 2.1 m on the next flight, against 1.0 m on first flights; in three
    group runs of three that reused their fleet, a vehicle on its second flight sank into the
    ground while it believed itself at 1.5 m (SIH's ground truth in the ULogs; the service
    aborted at 3 m from the setpoint)."""
    back = reversed_mission(MISSION)
    fleet = fleets.fleet
    if fleet is not None and fleet.firmware == "ardupilot":
        for doc in (MISSION, back):
            if at_ends(fleet, [v["start"] for v in doc["vehicles"]]):
                try:
                    fleet.wait_pending_checks(time.monotonic() + 30)
                except RuntimeError:
                    break
                return fleet, doc
    return fleets.fresh(), MISSION


@pytest.fixture
def server(tmp_path: Path) -> Iterator[Server]:
    """The real service for one test (its links are released when it stops)."""
    settings = Settings(port=free_port(), data_dir=tmp_path / "data", workers=1,
                        zenoh_listen=[f"tcp/127.0.0.1:{free_port()}"], time_scale=1.0,
                        instance=f"sitl{free_port()}")
    with Server(settings).start() as srv:
        yield srv


def linked(fleet: FirmwareFleet, doc: dict, client: str) -> dict:
    """The mission with each vehicle linked to its SITL process, planned with its firmware's
    tracking allowance (`Flavour.tracking_allowance_m`); the flight is judged by the required
    separation without it."""
    out = copy.deepcopy(doc)
    allowance = flavour_for(fleet.firmware).tracking_allowance_m
    for v, link in zip(out["vehicles"], fleet.links(client), strict=True):
        v["link"] = link
        v["tracking_allowance_m"] = allowance
    return out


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


def land_through_the_service(c: httpx.Client, mid: str, fleet: FirmwareFleet) -> None:
    """POST land; the mission ends "landed" and the firmware says: on the ground, disarmed."""
    r = c.post(f"/v1/missions/{mid}/land")
    assert r.status_code == 202, r.text
    body = wait_status(c, mid, ("landed", "aborted"), 150)
    assert body["status"] == "landed", body.get("error")
    wait_until(lambda: all(not o.armed and o.landed_state == ON_GROUND
                           for o in fleet.observers), 30)


def hold_window(fleet: FirmwareFleet, since: float) -> list[np.ndarray]:
    """Per vehicle, its local NED positions (M, 3) over the `HOLD_S` from ``since``."""
    out = []
    for obs in fleet.observers:
        a = obs.track_array(since)
        p = a[a[:, 0] <= since + HOLD_S, 2:5]
        assert len(p) > 10 * HOLD_S, f"vehicle {obs.sysid}: {len(p)} positions in the hold"
        out.append(p)
    return out


def hold_figures(windows: list[np.ndarray], axis: slice = slice(0, 3)) -> dict[str, list]:
    """How well each vehicle held over its window (m; ``slice(2, 3)``: altitude only):
    ``about_m`` — the largest distance from where it held (the window's mean position), which
    the acceptance bounds ("holds ±x m"); ``from_first_m`` — from the window's first sample,
    for the record (it counts one noisy sample's offset twice)."""
    about, first = [], []
    for p in windows:
        q = p[:, axis]
        about.append(round(float(np.linalg.norm(q - q.mean(axis=0), axis=1).max()), 3))
        first.append(round(float(np.linalg.norm(q - q[0], axis=1).max()), 3))
    return {"about_m": about, "from_first_m": first}


def in_plan(clock: SetpointClock, t_s: float) -> bool:
    """True once the stream's timeline has run for ``t_s`` seconds."""
    with clock.lock:
        started = bool(clock.offsets)
    return started and float(clock.timeline_s(time.monotonic())) >= t_s


def settled(obs: FirmwareObserver, over_s: float = 1.5, within_m: float = 0.3) -> bool:
    """True when the vehicle stayed within ``within_m`` of where it was ``over_s`` ago (its
    position: the estimated velocity of a hovering vehicle is noisy; a vehicle turning round
    after braking is momentarily still, but not for 1.5 s)."""
    p = window(obs, time.monotonic() - over_s)
    return len(p) > 10 and float(np.linalg.norm(p - p[0], axis=1).max()) < within_m


def after_abort(fleet: FirmwareFleet, t_abort: float) -> list[list[tuple]]:
    """Per vehicle, every 0.5 s after the abort: (s, north, east, down, custom mode)."""
    out = []
    for obs in fleet.observers:
        a = obs.track_array(t_abort)[::12]
        out.append([(round(r[0] - t_abort, 1), *np.round(r[2:5], 2), int(r[8])) for r in a])
    return out


@pytest.mark.parametrize("client", ["pymavlink", "mavsdk"])
def test_fleet_flies_narrow_passage(flight: tuple[FirmwareFleet, dict], server: Server,
                                    client: str) -> None:
    fleet, doc = flight
    mission = linked(fleet, doc, client)
    with httpx.Client(base_url=server.url, timeout=30) as c, \
            SetpointClock(server.settings.zenoh_listen) as clock:
        mid, plan = plan_and_execute(c, mission)
        body = wait_status(c, mid, ("completed", "aborted"), 300)
        assert body["status"] == "completed", body["error"]
        t_done = time.monotonic()
        time.sleep(HOLD_S)
        # after the end every vehicle holds its altitude until told to land
        held = hold_window(fleet, t_done)
        states = [(o.sysid, o.custom_mode, o.armed, o.landed_state) for o in fleet.observers]
        assert all(o.armed and o.landed_state == IN_AIR for o in fleet.observers), states
        land_through_the_service(c, mid, fleet)  # lands and disarms

    # the plan's t = 0 is approach_s after the stream's; the stream's pauses are followed
    execution = body["metrics"]["execution"]
    approach_s = execution["approach_s"]
    rms_service = execution["rms_tracking_error_m"]
    plans = {v["id"]: v for v in plan["vehicles"]}
    tracks = [enu_track(mission, obs, clock, approach_s) for obs in fleet.observers]
    t_done_m = float(clock.timeline_s(t_done)) - approach_s
    firmware = {}
    for mv, tr in zip(mission["vehicles"], tracks, strict=True):
        _, err = tracking_errors(tr, plans[mv["id"]])
        assert len(err) > 100, (mv["id"], len(err))
        firmware[mv["id"]] = {"rms_m": round(rms(err), 3),
                              "lag_s": round(along_track_lag_s(tr, plans[mv["id"]]), 3)}
    altitude = hold_figures(held, slice(2, 3))
    # separation in flight: the approach, the mission and the hold after it (firmware positions)
    sep = min_separation(tracks, -approach_s, t_done_m + HOLD_S)
    figures = {"service_rms_m": rms_service, "firmware": firmware,
               "planned_min_separation_m": execution.get("planned_min_separation_m"),
               "stream_paused_s": execution.get("stream_paused_s"), "hold_altitude_m": altitude,
               "min_separation_m": round(sep, 3)}
    print(figures)
    allowance = execution["tracking_allowance"]  # the plan carries what the firmware needs
    assert all(a["warning"] is None and a["planned_m"] > 0 for a in allowance.values()), allowance
    assert all(0 < e <= MAX_RMS_M for e in rms_service.values()), figures
    assert all(f["rms_m"] <= MAX_RMS_M for f in firmware.values()), figures
    assert sep >= required_separation(mission), (sep, required_separation(mission), figures)
    for tr, mv in zip(tracks, mission["vehicles"], strict=True):  # everyone holds at its goal
        hold = tr[(tr[:, 0] >= t_done_m) & (tr[:, 0] <= t_done_m + HOLD_S), 1:4].mean(axis=0)
        assert np.linalg.norm(hold - np.array(mv["goal"])) < GOAL_TOL_M, (mv["id"], hold)
    assert all(d <= 0.3 for d in altitude["about_m"]), ("altitude over the hold", altitude)


@pytest.mark.parametrize("client", ["pymavlink", "mavsdk"])
def test_abort_in_the_air_all_hold(flight: tuple[FirmwareFleet, dict], server: Server,
                                   client: str) -> None:
    fleet, doc = flight
    mission = linked(fleet, doc, client)
    with httpx.Client(base_url=server.url, timeout=30) as c, \
            SetpointClock(server.settings.zenoh_listen) as clock:
        mid, _ = plan_and_execute(c, mission)
        # the stream's t = 0 is the approach's start: the mission plan begins approach_s later
        approach_s = c.get(f"/v1/missions/{mid}").json()["metrics"]["execution"]["approach_s"]
        wait_until(lambda: c.get(f"/v1/missions/{mid}").json()["status"] != "executing"
                   or in_plan(clock, ABORT_AT_S + approach_s), 180)
        assert c.get(f"/v1/missions/{mid}").json()["status"] == "executing"
        assert away_from_starts(c, mission)  # flying at speed, before the passage
        t_abort = time.monotonic()
        at_abort = [np.array(o.position()) for o in fleet.observers]
        r = c.post(f"/v1/missions/{mid}/abort")
        assert r.status_code == 202, r.text
        body = c.get(f"/v1/missions/{mid}").json()
        assert body["status"] == "aborted"
        assert body["error"]["message"] == "aborted by request"
        wait_until(lambda: all(settled(o) for o in fleet.observers), 20)  # braking
        t_stopped = time.monotonic()
        time.sleep(HOLD_S)
        held = hold_window(fleet, t_stopped)
        states = [(o.sysid, o.custom_mode, o.armed, o.landed_state) for o in fleet.observers]
        assert all(o.armed and o.landed_state == IN_AIR for o in fleet.observers), states
        land_through_the_service(c, mid, fleet)  # lands and disarms
    braking = [round(float(np.linalg.norm(p.mean(axis=0) - a)), 2)
               for p, a in zip(held, at_abort, strict=True)]
    hold = hold_figures(held)
    print({"braking_m": braking, "hold_m": hold})
    assert all(b <= MAX_BRAKING_M for b in braking), (
        "distance from the abort point to the hold (m)", braking, after_abort(fleet, t_abort))
    assert all(d <= 0.5 for d in hold["about_m"]), ("3-D, over the hold", hold)
