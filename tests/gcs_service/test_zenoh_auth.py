"""--protect-reads covers Zenoh: only authenticated peers join (issue 13, item 14)."""

from __future__ import annotations

import json
import time
from pathlib import Path

import httpx
import zenoh

from corridor_gcs.harness import wait_status
from gcs_service.bus import make_config
from gcs_service.zenoh_auth import CLIENT_USER, PLANNER_USER, ZenohAuth
from tests.gcs_service.conftest import (
    AUTH,
    TOKEN,
    Collector,
    ServerThread,
    make_settings,
    small_mission,
)


def _peer(endpoint: str, auth: ZenohAuth | None) -> tuple[zenoh.Session, Collector, list]:
    s = zenoh.open(make_config([], [endpoint], auth))
    got = Collector()
    decls = [s.declare_subscriber("gcs/**", got)]
    return s, got, decls


def test_protect_reads_keeps_publications_from_anonymous_peers(tmp_path: Path) -> None:
    srv = ServerThread(make_settings(tmp_path, api_token=TOKEN, protect_reads=True,
                                     workers=1)).start()
    endpoint = srv.settings.zenoh_listen[0]
    peers = {
        "anonymous": _peer(endpoint, None),
        "wrong password": _peer(endpoint, ZenohAuth(CLIENT_USER, "not-the-token")),
        "planner user, no planner token set": _peer(endpoint, ZenohAuth(PLANNER_USER, TOKEN)),
        "client": _peer(endpoint, ZenohAuth(CLIENT_USER, TOKEN)),
    }
    try:
        time.sleep(1.0)
        with httpx.Client(base_url=srv.url, headers=AUTH, timeout=30) as c:
            mid = c.post("/v1/missions", json=small_mission("guarded-z")).json()["id"]
            assert wait_status(c, mid)["status"] == "planned"
        session, got, _ = peers["client"]
        got.wait_for(lambda k, d: k == f"gcs/missions/{mid}/plan")
        # the authenticated client submits over Zenoh as before (token in the attachment too)
        session.put("gcs/missions/submit", json.dumps(small_mission("z-auth")).encode(),
                    attachment=json.dumps({"token": TOKEN, "request_id": "za"}).encode(),
                    congestion_control=zenoh.CongestionControl.BLOCK)
        _, ack = got.wait_for(lambda k, d: k == "gcs/missions/ack/za")
        assert ack["status"] == "queued"
        time.sleep(1.0)
        for name, (s, other, _) in peers.items():
            if name == "client":
                continue
            assert other.items == [], (name, other.items[:3])
            alive = [r for r in s.liveliness().get("gcs/alive/**", timeout=2) if r.ok]
            assert alive == [], name
            replies = list(s.get("gcs/plan", payload=json.dumps(small_mission()).encode(),
                                 attachment=json.dumps({"token": TOKEN}).encode(), timeout=2))
            assert replies == [], name
    finally:
        for s, _, decls in peers.values():
            for d in decls:
                d.undeclare()
            s.close()
        srv.stop()
