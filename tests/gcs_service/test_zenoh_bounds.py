"""Zenoh intake under load: payload limit, bounded in-flight work, off-loop parsing, and plan
queries with a deadline that cannot starve stored missions (issue 13, items 10 and 11)."""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest
import zenoh

from corridor_gcs.harness import wait_status
from gcs_service.bus import make_config
from tests.gcs_service.conftest import FAULTY, Collector, ServerThread, make_settings, small_mission

BIG = 10_600_000  # bytes: the size of the puts in the issue


def _rss_mb() -> float:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return 0.0


def _big_mission(k: int) -> bytes:
    """A valid mission of about BIG bytes (a long name; planning fails fast: walled goal)."""
    doc = small_mission("", blocked=True)
    doc["name"] = f"big{k}-" + "x" * BIG
    return json.dumps(doc).encode()


class HealthWatch:
    """Polls /healthz in a thread; remembers the slowest answer (each must come within 5 s)."""

    def __init__(self, url: str) -> None:
        self.url, self.slowest_s, self.failures = url, 0.0, []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        with httpx.Client(timeout=5.0) as c:
            while not self._stop.is_set():
                t0 = time.monotonic()
                try:
                    c.get(f"{self.url}/healthz").raise_for_status()
                except httpx.HTTPError as exc:
                    self.failures.append(repr(exc))
                self.slowest_s = max(self.slowest_s, time.monotonic() - t0)
                time.sleep(0.05)

    def __enter__(self) -> HealthWatch:
        self._thread.start()
        return self

    def __exit__(self, *_exc: object) -> None:
        self._stop.set()
        self._thread.join(10)


def _put_all(session: zenoh.Session, payloads: list[bytes]) -> None:
    for k, payload in enumerate(payloads):
        session.put("gcs/missions/submit", payload,
                    attachment=json.dumps({"request_id": f"big{k}"}).encode(),
                    congestion_control=zenoh.CongestionControl.BLOCK)


@pytest.fixture
def bounded(tmp_path: Path) -> Iterator[ServerThread]:
    """A server taking 12 MB bodies, 2 Zenoh submissions in flight, 1 worker, no token."""
    srv = ServerThread(make_settings(tmp_path, workers=1, max_body_bytes=12_000_000,
                                     zenoh_max_inflight=2, planner_function=FAULTY)).start()
    yield srv
    srv.stop()


def _session(srv: ServerThread) -> zenoh.Session:
    s = zenoh.open(make_config([], srv.settings.zenoh_listen))
    time.sleep(0.3)
    return s


def test_oversized_zenoh_puts_are_refused_unread(server: ServerThread,
                                                 zsession: zenoh.Session) -> None:
    got = Collector()
    sub = zsession.declare_subscriber("gcs/missions/ack/*", got)
    payloads = [_big_mission(k) for k in range(10)]
    rss0 = _rss_mb()
    try:
        with HealthWatch(server.url) as health:
            _put_all(zsession, payloads)
            for k in range(10):
                _, ack = got.wait_for(lambda key, d, k=k: key == f"gcs/missions/ack/big{k}", 60)
                assert ack["status"] == "rejected" and ack["error"]["field"] == "payload"
                assert "exceeds the limit of 200000 bytes" in ack["error"]["message"]
    finally:
        sub.undeclare()
    grown = _rss_mb() - rss0
    print(f"oversized: slowest /healthz {health.slowest_s:.2f} s, RSS +{grown:.0f} MB")
    assert not health.failures, health.failures  # every /healthz answered within 5 s
    assert grown < 400, f"RSS grew by {grown:.0f} MB"


def test_large_valid_zenoh_puts_are_bounded_and_keep_the_service_responsive(
        bounded: ServerThread) -> None:
    session = _session(bounded)
    got = Collector()
    sub = session.declare_subscriber("gcs/missions/ack/*", got)
    payloads = [_big_mission(k) for k in range(10)]
    rss0 = _rss_mb()
    try:
        with HealthWatch(bounded.url) as health:
            _put_all(session, payloads)
            acks = [got.wait_for(lambda key, d, k=k: key == f"gcs/missions/ack/big{k}", 120)[1]
                    for k in range(10)]
    finally:
        sub.undeclare()
        session.close()
    grown = _rss_mb() - rss0
    queued = [a for a in acks if a["status"] == "queued"]
    busy = [a for a in acks if a["status"] == "rejected"]
    print(f"large valid: {len(queued)} queued, {len(busy)} busy, slowest /healthz "
          f"{health.slowest_s:.2f} s, RSS +{grown:.0f} MB")
    assert queued and len(queued) + len(busy) == 10
    assert all("busy" in a["error"]["message"] for a in busy), busy
    assert not health.failures, health.failures  # every /healthz answered within 5 s
    assert grown < 1000, f"RSS grew by {grown:.0f} MB"
    with httpx.Client(base_url=bounded.url, timeout=30) as c:
        for a in queued:
            assert wait_status(c, a["id"], timeout_s=90)["status"] == "failed"  # walled goal


def test_submissions_beyond_max_queued_missions_get_503(tmp_path: Path) -> None:
    srv = ServerThread(make_settings(tmp_path, workers=1, max_queued_missions=1,
                                     planner_function=FAULTY, zenoh_enabled=False)).start()
    try:
        with httpx.Client(base_url=srv.url, timeout=30) as c:
            codes = [c.post("/v1/missions", json=small_mission(f"slow-{k}")).status_code
                     for k in range(4)]
            assert 503 in codes and codes[0] == 202, codes
            r = c.post("/v1/missions", json=small_mission("slow-x"))
            if r.status_code == 503:
                assert r.json()["error"]["message"].endswith("try again later")
    finally:
        srv.stop()


def test_abandoned_plan_queries_are_dropped_and_do_not_starve_stored_missions(
        tmp_path: Path) -> None:
    srv = ServerThread(make_settings(tmp_path, workers=2, planner_function=FAULTY,
                                     plan_query_timeout_s=3.0, max_plan_queries=5)).start()
    session = _session(srv)
    try:
        # six queries that would plan forever; their clients give up after 1 s, three of
        # them saying so in the attachment (timeout_s), three not (the service's deadline)
        handlers = []
        for k in range(6):
            att = json.dumps({"timeout_s": 1.0}).encode() if k % 2 else None
            handlers.append(session.get("gcs/plan", payload=json.dumps(
                small_mission(f"hang-q{k}")).encode(), attachment=att, timeout=1.0))
        answers = [[r for r in h] for h in handlers]
        busy = [a for a in answers if a and a[0].err is not None
                and "busy" in a[0].err.payload.to_string()]
        assert len(busy) == 1, answers  # max_plan_queries = 5: the sixth is refused at once
        t0 = time.monotonic()
        with httpx.Client(base_url=srv.url, timeout=30) as c:
            mid = c.post("/v1/missions", json=small_mission("after-queries")).json()["id"]
            # generous: the old service made this wait for six 120 s plans
            done = wait_status(c, mid, timeout_s=30)
            assert done["status"] == "planned"
        waited = time.monotonic() - t0
        deadline = time.monotonic() + 60
        while srv.app.state.service.pool.stats.timed_out < 1 and time.monotonic() < deadline:
            time.sleep(0.2)
        stats = srv.app.state.service.pool.stats
        print(f"stored mission planned {waited:.1f} s after six abandoned queries; "
              f"queries stopped at their deadline: {stats.timed_out}")
        assert stats.timed_out >= 1  # a hanging plan was stopped at its deadline
        [reply] = list(session.get("gcs/plan", payload=json.dumps(
            small_mission("q-after")).encode(), timeout=60,
            attachment=json.dumps({"timeout_s": 60}).encode()))
        assert reply.ok is not None  # the queryable still plans
    finally:
        session.close()
        srv.stop()
