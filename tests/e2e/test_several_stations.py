"""Several ground stations, one airspace on PostgreSQL (real server, real uvicorn processes,
real MAVLink over UDP to the simulated fleet).

- Two stations on one database, 40 launches of pairwise-conflicting missions sent to both at
  once: every answer is 202 or a 409 naming what is in the way; no two granted reservations
  intersect (read back from the database, certified exactly); each granted mission is owned by
  the station that granted it; in flight (the simulator's logs) the vehicles keep their
  separation.
- kill -9 of the station flying a mission: the other one takes it over once the lease expires
  (interrupted, itself the owner, every vehicle holding) and its `return` lands them.
- A SIGSTOPped owner that resumes after the takeover sends no further setpoint (a MAVLink tap
  in front of each vehicle records who sent every setpoint).
"""

from __future__ import annotations

import itertools
import multiprocessing
import signal
import time
from concurrent.futures import ProcessPoolExecutor, ThreadPoolExecutor
from pathlib import Path

import httpx
import numpy as np
import pytest

from corridor_gcs.harness import flight_separation, make_fleet, wait_status
from gcs_service.airspace import Reservation, first_conflict
from gcs_service.store_postgres import PostgresStore
from tests.e2e.stations import (
    MARGIN_M,
    RADIUS_M,
    MavlinkTap,
    Station,
    crossing,
    homes,
    link,
    with_signal,
)

pytestmark = pytest.mark.slow
REQUIRED_M = 2 * RADIUS_M + MARGIN_M


def _planned(c: httpx.Client, doc: dict) -> str:
    r = c.post("/v1/missions", json=doc)
    assert r.status_code == 202, r.text
    return r.json()["id"]


def _claims_by_mission(db_url: str) -> dict[str, list[Reservation]]:
    store = PostgresStore.open(db_url)
    try:
        rows = store.reservations()
    finally:
        store.close()
    out: dict[str, list[Reservation]] = {}
    for r in rows:
        out.setdefault(r["mission_id"], []).append(Reservation.from_row(r))
    return out


def _intersecting(db_url: str) -> tuple[list[str], dict[str, set[str]]]:
    """Pairs of missions whose reservations in the database intersect (exact certificate),
    and each mission's reserving instances. Run in a process of its own: the certification
    holds the GIL for a while, which would starve the simulated fleet in this process."""
    claims = _claims_by_mission(db_url)
    bad = [f"{m1} / {m2}: {why}" for m1, m2 in itertools.combinations(claims, 2)
           if (why := first_conflict(claims[m1], claims[m2])) is not None]
    return bad, {m: {c.instance for c in cs} for m, cs in claims.items()}


def _check_in_process(db_url: str) -> tuple[list[str], dict[str, set[str]]]:
    ctx = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(1, mp_context=ctx) as ex:
        return ex.submit(_intersecting, db_url).result(timeout=300)


def test_two_stations_40_conflicting_launches_grant_only_separated_flights(
        tmp_path: Path, pg_url: str) -> None:
    a_legs = [("uav_a1", [2.0, 2.0, 2.0], [22.0, 8.0, 2.0]),
              ("uav_a2", [2.0, 5.0, 2.0], [22.0, 11.0, 2.0])]
    b_legs = [("uav_b1", [22.0, 2.0, 2.0], [2.0, 8.0, 2.0]),  # crossing A's at the centre
              ("uav_b2", [22.0, 5.0, 2.0], [2.0, 11.0, 2.0])]
    legs = a_legs + b_legs
    log_dir = tmp_path / "logs"
    stations = [Station(pg_url, "gcs-a", tmp_path), Station(pg_url, "gcs-b", tmp_path)]
    clients: list[httpx.Client] = []
    try:
        with make_fleet(crossing("x", []), 2.0, log_dir, flavours=("px4",),
                        homes=homes([(s[0], s[1] - 0.5) for _, s, _ in legs])) as fleet:
            for s in stations:
                s.wait_ready()
            clients = [httpx.Client(base_url=s.url, timeout=120) for s in stations]
            docs = []
            for k in range(40):  # A-k fly vehicles 1-2 west → east, B-k vehicles 3-4 back
                who = "A" if k % 4 < 2 else "B"
                first = 0 if who == "A" else 2
                doc = crossing(f"{who}-{k}", legs[first:first + 2])
                for j, v in enumerate(doc["vehicles"]):
                    v["link"] = link(fleet.ports[first + j], first + j + 1)
                docs.append(doc)
            # missions to stations alternately: both stations hold A and B missions
            ids = [_planned(clients[k % 2], d) for k, d in enumerate(docs)]
            for k, mid in enumerate(ids):
                assert wait_status(clients[k % 2], mid, ("planned", "failed"),
                                   180)["status"] == "planned"

            def launch(k: int) -> httpx.Response:
                body = {"after": "land",
                        "launch": "now" if docs[k]["name"].startswith("A") else "earliest"}
                return clients[k % 2].post(f"/v1/missions/{ids[k]}/execute", json=body)

            with ThreadPoolExecutor(40) as ex:
                answers = list(ex.map(launch, range(40)))
            codes = [r.status_code for r in answers]
            assert set(codes) <= {202, 409}, [(c, r.text) for c, r in zip(codes, answers,
                                                                            strict=True)]
            granted = [k for k, code in enumerate(codes) if code == 202]
            assert granted, "no launch was granted"
            for r in answers:
                if r.status_code == 409:
                    msg = r.json()["error"]["message"]
                    assert any(ids[k] in msg for k in granted) or "another mission" in msg \
                        or "flown by instance" in msg or "where this launch was planned" in msg \
                        or "stays reserved" in msg, msg
            # the missions of one vehicle all conflict while one holds it: a vehicle is granted
            # again only after its flight ended (a launch that waited long for the ledger)
            vehicles = {v["id"] for k in granted for v in docs[k]["vehicles"]}

            # from the database: only granted missions hold claims, pairwise separated
            bad, instances = _check_in_process(pg_url)
            assert bad == []
            assert set(instances) == {ids[k] for k in granted}
            for k in granted:
                owner = f"gcs-{'ab'[k % 2]}"
                assert instances[ids[k]] == {owner}
                view = clients[k % 2].get(f"/v1/missions/{ids[k]}").json()
                assert view["owner"] == owner
                assert clients[1 - k % 2].get(f"/v1/missions/{ids[k]}").json()["owner"] == owner

            finals = [wait_status(clients[k % 2], ids[k], ("landed", "aborted"), 300)
                      for k in granted]
            assert [f["status"] for f in finals] == ["landed"] * len(granted), finals
            assert _check_in_process(pg_url)[0] == []  # re-booked at take-off: still apart
        sep, tracks = flight_separation(log_dir, crossing("x", legs))
        assert sep >= REQUIRED_M, sep
        flew = [float(np.max(t[:, 3])) > 0 for t in tracks]
        assert sum(flew) == len(vehicles), (flew, vehicles)  # only the granted vehicles flew
    finally:
        for c in clients:
            c.close()
        for s in stations:
            s.stop()


def _two_vehicle_mission(ports: list[int]) -> dict:
    doc = crossing("pair", [("uav_1", [2.0, 3.0, 2.0], [22.0, 3.0, 2.0]),
                            ("uav_2", [2.0, 9.0, 2.0], [22.0, 9.0, 2.0])])
    for k, v in enumerate(doc["vehicles"]):
        v["link"] = link(ports[k], k + 1)
    return doc


def _still(fleet) -> bool:
    return all(v.state.armed and v.state.in_air
               and np.linalg.norm(v.state.velocity_ned_m_s) < 0.3 for v in fleet.vehicles)


@pytest.mark.parametrize("how", ["kill", "stop"])
def test_the_surviving_station_takes_over_a_dead_or_paused_owner(
        tmp_path: Path, pg_url: str, how: str) -> None:
    lease_s = 3.0
    log_dir = tmp_path / "logs"
    a = Station(pg_url, "gcs-a", tmp_path, lease_s=lease_s)
    b = Station(pg_url, "gcs-b", tmp_path, lease_s=lease_s)
    taps: list[MavlinkTap] = []
    try:
        with make_fleet(crossing("x", []), 2.0, log_dir, flavours=("px4",),
                        homes=homes([(2.0, 2.5), (2.0, 8.5)])) as fleet:
            taps = [MavlinkTap(p) for p in fleet.ports]
            homes_ned = [np.array(v.state.position_ned_m) for v in fleet.vehicles]
            a.wait_ready()
            b.wait_ready()
            doc = _two_vehicle_mission([t.port for t in taps])
            with httpx.Client(base_url=a.url, timeout=60) as ca:
                mid = _planned(ca, doc)
                assert wait_status(ca, mid, ("planned", "failed"), 120)["status"] == "planned"
                r = ca.post(f"/v1/missions/{mid}/execute", json={"after": "hold"})
                assert r.status_code == 202, r.text
                deadline = time.monotonic() + 120
                while not all(v.state.position_ned_m[1] > 8.0 for v in fleet.vehicles):
                    assert time.monotonic() < deadline, "the fleet never reached x = 8 m"
                    time.sleep(0.1)
                assert ca.get(f"/v1/missions/{mid}").json()["owner"] == "gcs-a"
            owner_a = [t.senders()[0] for t in taps]  # A's link sockets, one per vehicle
            with httpx.Client(base_url=b.url, timeout=120) as cb:
                r = cb.post(f"/v1/missions/{mid}/abort")
                assert r.status_code == 409, r.text  # A flies it: B does not answer for it
                t_lost = time.time()
                with_signal(a.proc, signal.SIGKILL if how == "kill" else signal.SIGSTOP)
                # within lease + 2 s: B owns it, reports it interrupted, the fleet holds
                body = wait_status(cb, mid, ("interrupted",), lease_s + 2.0 + 3.0)
                t_taken = time.time()
                assert body["owner"] == "gcs-b", body
                assert "instance gcs-a stopped renewing its lease" in body["error"]["message"]
                assert "gcs-b took the mission over" in body["error"]["message"]
                deadline = time.monotonic() + 10
                while not _still(fleet):
                    assert time.monotonic() < deadline, "the fleet does not hold"
                    time.sleep(0.1)
                held = [np.array(v.state.position_ned_m) for v in fleet.vehicles]
                if how == "stop":
                    with_signal(a.proc, signal.SIGCONT)  # A wakes up, fenced
                time.sleep(3.0)
                for v, p in zip(fleet.vehicles, held, strict=True):
                    assert np.linalg.norm(np.array(v.state.position_ned_m) - p) < 0.5
                    assert v.state.position_ned_m[1] > 7.0  # held mid-mission
                for tap, sender in zip(taps, owner_a, strict=True):
                    last = tap.last_from(sender)
                    assert last is not None and last < t_taken, (last, t_lost, t_taken)
                if how == "stop":
                    assert a.proc.poll() is None  # A is alive again, and silent
                    text = a.log.read_text()
                    assert "lease lost" in text or "handed off" in text, text[-3000:]
                r = cb.post(f"/v1/missions/{mid}/return")
                assert r.status_code == 202, r.text
                body = wait_status(cb, mid, ("landed", "aborted", "interrupted"), 300)
                assert body["status"] == "landed", body["error"]
                assert body["owner"] == "gcs-b"
            for v, home in zip(fleet.vehicles, homes_ned, strict=True):
                assert not v.state.armed and not v.state.in_air
                assert np.linalg.norm(np.array(v.state.position_ned_m)[:2] - home[:2]) < 0.3
            for tap, sender in zip(taps, owner_a, strict=True):  # A never spoke again
                assert tap.last_from(sender) < t_taken
            assert any(s not in owner_a for tap in taps for s in tap.senders())  # B streamed
    finally:
        for t in taps:
            t.close()
        a.stop()
        b.stop()
