"""Several stations, one airspace (issue 18): the shared ledger's launch decisions and takeover.

ledger    one and two instance processes on one PostgreSQL database (and one on SQLite for
          reference) decide launches as fast as they can: each decision takes the ledger
          (`Airspace.decision()`: the site's ledger lock), reads the active claims, certifies
          the new mission against them (`first_conflict`, exact) and reserves it. Missions are
          three vehicles flying 20 s legs, each launch in its own 60 m slot (all granted); every
          instance keeps its last `--window` missions active, so each check is against up to
          window × instances missions. Reported: launches granted per second (all instances
          together), decision latency p50/p99 (lock wait + check + commit).
takeover  two real `serve` processes on the database and a simulated fleet of two; a mission
          flies on the first; kill -9; time until the second reports it `interrupted` as its
          owner, and until both vehicles hold (speed < 0.3 m/s), for `--lease` seconds.

Without --database-url a PostgreSQL server is started for the run (tests/postgres.py: Debian's
initdb and pg_ctl, loopback, fsync off). Progress on stderr; one JSON object on the last
stdout line.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import multiprocessing as mp
import signal
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))
from _machine import machine  # noqa: E402


def _claims(mission_id: str, instance: str, slot: int, t0_s: float) -> list:
    from gcs_service.airspace import Reservation
    from planning_core.trajectory import PiecewisePolynomial

    out = []
    for j in range(3):
        c = np.zeros((1, 3, 6))
        c[0, :, 0] = [60.0 * slot, 3.0 * j, 2.0]
        c[0, 0, 1] = 1.0  # 1 m/s east for 20 s
        tr = PiecewisePolynomial(np.array([20.0]), c, t0_s)
        out.append(Reservation(mission_id, f"uav_{j}", 0.3, 0.2, None, tr, None, instance))
    return out


def _hammer(url: str, instance: str, launches: int, window: int, slot0: int,
            start_at: float, q: mp.Queue) -> None:
    from gcs_service.airspace import Airspace, first_conflict
    from gcs_service.store import open_store

    store = open_store(url, Path(tempfile.mkdtemp()))
    mids = [store.create_mission(f"{instance}-{k}", {}, f"d{k}", "bench", None)[0].id
            for k in range(launches)]
    space = Airspace(store, 1.0, instance)
    lat: list[float] = []
    granted = 0

    async def run() -> None:
        nonlocal granted
        while time.time() < start_at:
            await asyncio.sleep(0.01)
        for k, mid in enumerate(mids):
            t = time.perf_counter()
            async with space.decision():
                now = space.now_s()
                claims = _claims(mid, instance, slot0 + k, now)
                if first_conflict(claims, space.active(now)) is None:
                    space.reserve(mid, claims)
                    granted += 1
            lat.append(time.perf_counter() - t)
            if k >= window:
                space.end(mids[k - window])

    asyncio.run(run())
    q.put({"instance": instance, "granted": granted, "latency_s": lat, "end": time.time()})
    store.close()


def ledger(url: str, instances: int, launches: int, window: int) -> dict:
    ctx = mp.get_context("spawn")
    q: mp.Queue = ctx.Queue()
    start_at = time.time() + 6.0  # every process imported and connected by then
    procs = [ctx.Process(target=_hammer, args=(url, f"bench-{i}", launches, window,
                                               10_000 * i, start_at, q))
             for i in range(instances)]
    for p in procs:
        p.start()
    results = [q.get(timeout=600) for _ in procs]
    for p in procs:
        p.join(30)
    lat = sorted(x for r in results for x in r["latency_s"])
    total_s = max(r["end"] for r in results) - start_at  # all started at start_at
    granted = sum(r["granted"] for r in results)
    return {"instances": instances, "launches": launches * instances, "granted": granted,
            "granted_per_s": round(granted / total_s, 2),
            "p50_ms": round(1000 * statistics.median(lat), 2),
            "p99_ms": round(1000 * lat[min(len(lat) - 1, int(0.99 * len(lat)))], 2),
            "max_ms": round(1000 * lat[-1], 2), "window": window}


def takeover(url: str, lease_s: float, tmp: Path) -> dict:
    import httpx

    from corridor_gcs.harness import make_fleet, wait_status
    from tests.e2e.stations import Station, crossing, homes, link

    a = Station(url, "bench-a", tmp, lease_s=lease_s)
    b = Station(url, "bench-b", tmp, lease_s=lease_s)
    try:
        with make_fleet(crossing("x", []), 2.0, tmp / "logs", flavours=("px4",),
                        homes=homes([(2.0, 2.5), (2.0, 8.5)])) as fleet:
            a.wait_ready()
            b.wait_ready()
            doc = crossing("pair", [("uav_1", [2.0, 3.0, 2.0], [22.0, 3.0, 2.0]),
                                    ("uav_2", [2.0, 9.0, 2.0], [22.0, 9.0, 2.0])])
            for k, v in enumerate(doc["vehicles"]):
                v["link"] = link(fleet.ports[k], k + 1)
            with httpx.Client(base_url=a.url, timeout=60) as ca:
                mid = ca.post("/v1/missions", json=doc).json()["id"]
                wait_status(ca, mid, ("planned",), 120)
                r = ca.post(f"/v1/missions/{mid}/execute", json={"after": "hold"})
                if r.status_code != 202:
                    raise RuntimeError(f"execute: {r.status_code} {r.text}")
                deadline = time.monotonic() + 120
                while not all(v.state.position_ned_m[1] > 8.0 for v in fleet.vehicles):
                    status = ca.get(f"/v1/missions/{mid}").json()
                    if status["status"] != "executing" or time.monotonic() > deadline:
                        raise RuntimeError(f"the flight did not get going: {status}")
                    time.sleep(0.1)
            with httpx.Client(base_url=b.url, timeout=60) as cb:
                t_kill = time.monotonic()
                a.proc.send_signal(signal.SIGKILL)
                wait_status(cb, mid, ("interrupted",), 60)
                t_int = time.monotonic() - t_kill
                while not all(np.linalg.norm(v.state.velocity_ned_m_s) < 0.3
                              for v in fleet.vehicles):
                    time.sleep(0.05)
                t_still = time.monotonic() - t_kill
                cb.post(f"/v1/missions/{mid}/land")
                wait_status(cb, mid, ("landed", "aborted"), 120)
    finally:
        a.stop()
        b.stop()
    return {"lease_s": lease_s, "interrupted_after_kill_s": round(t_int, 2),
            "holding_after_kill_s": round(t_still, 2)}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--database-url", help="postgresql://... (default: a server of our own)")
    ap.add_argument("--launches", type=int, default=200, help="per instance")
    ap.add_argument("--window", type=int, default=8, help="active missions per instance")
    ap.add_argument("--lease", type=float, default=3.0)
    ap.add_argument("--skip-takeover", action="store_true")
    args = ap.parse_args()
    server = None
    url = args.database_url
    if url is None:
        from tests.postgres import PostgresServer, find_bin_dir

        bin_dir = find_bin_dir()
        if bin_dir is None:
            print("error: no PostgreSQL binaries (make postgres)", file=sys.stderr)
            return 2
        server = PostgresServer(bin_dir).start()
    try:
        out: dict = {"machine": machine(), "ledger": []}
        tmp = Path(tempfile.mkdtemp(prefix="bench-ledger-"))
        sqlite_url = f"sqlite:///{tmp / 'gcs.sqlite3'}"
        for name, n in (("sqlite", 1), ("postgresql", 1), ("postgresql", 2)):
            db = sqlite_url if name == "sqlite" else (
                server.create_database() if server else url)
            print(f"ledger: {n} instance(s) on {name} ...", file=sys.stderr)
            res = ledger(db, n, args.launches, args.window)
            out["ledger"].append({"backend": name, **res})
            print(json.dumps(out["ledger"][-1]), file=sys.stderr)
        if not args.skip_takeover:
            db = server.create_database() if server else url
            print("takeover ...", file=sys.stderr)
            out["takeover"] = takeover(db, args.lease, tmp)
            print(json.dumps(out["takeover"]), file=sys.stderr)
    finally:
        if server is not None:
            server.stop()
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
