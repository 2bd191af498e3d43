"""The Zenoh router shape (issue 18, item 4): settings, and who the router admits and allows.

A real router session (gcs_service.router.open_router, eclipse-zenoh in router mode) and real
Zenoh client sessions on 127.0.0.1; the end-to-end shape (stations, planner nodes, PostgreSQL)
is tests/e2e/test_router.py.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh

from corridor_gcs.harness import free_port
from gcs_service.router import open_router
from gcs_service.settings import Settings
from gcs_service.zenoh_auth import (
    CLIENT_USER,
    PLANNER_USER,
    STATION_USER,
    ZenohAuth,
    make_config,
    router_auth,
    service_auth,
)

ROOT = Path(__file__).resolve().parents[2]
API, PLANNER, STATION = "api-token-123", "planner-token-456", "station-token-789"
TOKENS = {"api_token": API, "planner_token": PLANNER, "station_token": STATION}


# ---------------------------------------------------------------- settings


def test_client_mode_needs_a_router_and_listens_nowhere() -> None:
    with pytest.raises(ValueError, match="zenoh_connect"):
        Settings(zenoh_mode="client")
    s = Settings(zenoh_mode="client", zenoh_connect=["tcp/10.0.0.5:7447"])
    assert s.zenoh_listen == []
    with pytest.raises(ValueError, match="does not listen"):
        Settings(zenoh_mode="client", zenoh_connect=["tcp/10.0.0.5:7447"],
                 zenoh_listen=["tcp/127.0.0.1:7447"])
    with pytest.raises(ValueError, match="zenoh_mode"):
        Settings(zenoh_mode="router")


def test_the_station_shape_on_a_router_is_allowed_and_the_unsafe_ones_refused() -> None:
    router = ["tcp/10.0.0.5:7447"]
    # peer mode: the station would vouch for peers behind the router it cannot check
    peer = Settings(remote_planners=True, zenoh_connect=router, api_token=API,
                    planner_token=PLANNER)
    assert "--zenoh-mode client" in (peer.exposure_problem() or "")
    # client mode without the station token: the router cannot know the station
    no_station = Settings(zenoh_mode="client", zenoh_connect=router, remote_planners=True,
                          api_token=API)
    assert "GCS_STATION_TOKEN" in (no_station.exposure_problem() or "")
    no_api = Settings(zenoh_mode="client", zenoh_connect=router, remote_planners=True,
                      station_token=STATION)
    assert "API token" in (no_api.exposure_problem() or "")
    ok = Settings(zenoh_mode="client", zenoh_connect=router, remote_planners=True,
                  protect_reads=True, api_token=API, station_token=STATION, host="0.0.0.0")
    assert ok.exposure_problem() is None  # the station needs no planner token
    assert service_auth(ok) == ZenohAuth(user=STATION_USER, password=STATION)
    for other in (API, PLANNER):
        with pytest.raises(ValueError, match="station_token must differ"):
            Settings(api_token=API, planner_token=PLANNER, station_token=other)


def test_the_router_refuses_to_listen_beyond_loopback_without_tokens() -> None:
    wide = ["tcp/0.0.0.0:7447"]
    problem = Settings(zenoh_listen=wide).exposure_problem(role="router")
    assert problem is not None and "GCS_STATION_TOKEN" in problem
    assert Settings().exposure_problem(role="router") is None  # loopback: a developer's
    assert Settings(zenoh_listen=wide, station_token=STATION).exposure_problem(
        role="router") is None
    auth = router_auth(Settings(**TOKENS))
    assert auth is not None and auth.accepted == {
        STATION_USER: STATION, PLANNER_USER: PLANNER, CLIENT_USER: API}
    assert router_auth(Settings()) is None


def test_router_command_refuses_an_open_wide_listener(tmp_path: Path) -> None:
    env = {"PATH": "/usr/bin:/bin", "PYTHONPATH": str(ROOT), "HOME": str(tmp_path)}
    r = subprocess.run([sys.executable, "-m", "gcs_service", "router", "--zenoh-listen",
                        f"tcp/0.0.0.0:{free_port()}"], cwd=ROOT, capture_output=True,
                       text=True, timeout=60, env=env)
    assert r.returncode == 2 and "refusing to start" in r.stderr, r.stderr


# ---------------------------------------------------------------- a real router


@pytest.fixture
def router() -> Iterator[str]:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    session = open_router(Settings(zenoh_listen=[endpoint], **TOKENS))
    try:
        yield endpoint
    finally:
        session.close()


def _client(endpoint: str, user: str | None, password: str | None) -> zenoh.Session:
    auth = ZenohAuth(user, password) if user else None
    return zenoh.open(make_config([], [endpoint], auth, mode="client"))


def _alive(session: zenoh.Session, kind: str) -> list[str]:
    return sorted({str(r.ok.key_expr).rsplit("/", 1)[-1] for r in
                   session.liveliness().get(f"gcs/alive/{kind}/*", timeout=2) if r.ok})


@pytest.mark.parametrize("user,password", [
    (None, None), (PLANNER_USER, "wrong-password-1"), (STATION_USER, API), ("admin", API)])
def test_the_router_admits_nobody_without_the_right_password(router: str, user, password):
    with pytest.raises(zenoh.ZError):
        _client(router, user, password)


def test_each_user_may_do_its_part_and_no_more(router: str) -> None:
    station = _client(router, STATION_USER, STATION)
    planner = _client(router, PLANNER_USER, PLANNER)
    client = _client(router, CLIENT_USER, API)
    sessions = [station, planner, client]
    asked: list[str] = []

    def answer(name: str):
        def on_query(query: zenoh.Query) -> None:
            asked.append(name)
            query.reply(query.key_expr, json.dumps({"by": name}).encode())
            query.drop()
        return on_query

    got: dict[str, list[str]] = {"planner": [], "client": []}
    try:
        decls = [
            station.liveliness().declare_token("gcs/alive/service/st1"),
            planner.liveliness().declare_token("gcs/alive/planner/node1"),
            planner.declare_queryable("gcs/planners/node1/plan", answer("node1")),
            # refused by the access rules: a planner posing as a station, a client as a planner
            planner.liveliness().declare_token("gcs/alive/service/fake-station"),
            client.liveliness().declare_token("gcs/alive/planner/fake-node"),
            client.declare_queryable("gcs/planners/fake-node/plan", answer("fake-node")),
            planner.declare_subscriber("gcs/missions/**",
                                       lambda s: got["planner"].append(str(s.key_expr))),
            client.declare_subscriber("gcs/missions/**",
                                      lambda s: got["client"].append(str(s.key_expr))),
        ]
        time.sleep(1.0)
        assert _alive(station, "planner") == ["node1"]
        assert _alive(station, "service") == ["st1"]
        replies = [r.ok.payload.to_bytes() for r in
                   station.get("gcs/planners/node1/plan", timeout=5) if r.ok]
        assert [json.loads(b) for b in replies] == [{"by": "node1"}]
        assert [r for r in station.get("gcs/planners/fake-node/plan", timeout=2) if r.ok] == []
        station.put("gcs/missions/m1/status", b'{"status": "planned"}',
                    congestion_control=zenoh.CongestionControl.BLOCK)
        deadline = time.monotonic() + 5
        while not got["client"] and time.monotonic() < deadline:
            time.sleep(0.05)
        time.sleep(0.5)
        assert got == {"planner": [], "client": ["gcs/missions/m1/status"]}
        assert asked == ["node1"]
        for d in decls:
            d.undeclare()
    finally:
        for s in sessions:
            s.close()


# ---------------------------------------------------------------- a station on the router


def _doctored_plan(document: dict) -> dict:
    """The real plan of `document` with its vehicle flying twice as fast (over v_max)."""
    import numpy as np

    from planning_core.document import plan_document
    from planning_core.mission import parse_mission
    from planning_core.pipeline import plan_mission

    plan = plan_document(plan_mission(parse_mission(document)))
    traj = plan["vehicles"][0]["trajectory"]
    traj["durations_s"] = [0.5 * t for t in traj["durations_s"]]
    traj["coefficients"] = (np.asarray(traj["coefficients"]) / 0.5 ** np.arange(6)).tolist()
    return plan


def test_a_forged_plan_through_the_router_is_refused_by_the_station(router: str,
                                                                     tmp_path: Path) -> None:
    import httpx

    from corridor_gcs.harness import wait_status
    from tests.gcs_service.conftest import FAULTY, ServerThread, make_settings, small_mission

    settings = make_settings(tmp_path, zenoh_mode="client", zenoh_connect=[router],
                             zenoh_listen=[], remote_planners=True, workers=1,
                             api_token=API, station_token=STATION, planner_function=FAULTY)
    srv = ServerThread(settings).start()
    forger = _client(router, PLANNER_USER, PLANNER)  # holds the planner credential
    served: list[str] = []

    def on_query(query: zenoh.Query) -> None:
        doc = json.loads(query.payload.to_bytes()) if query.payload else {}
        served.append(str(doc.get("name")))
        query.reply(query.key_expr, json.dumps(_doctored_plan(doc)).encode(),
                    attachment=json.dumps({"instance": "forger"}).encode())
        query.drop()

    decls = [forger.declare_queryable("gcs/planners/forger/plan", on_query),
             forger.liveliness().declare_token("gcs/alive/planner/forger")]
    try:
        with httpx.Client(base_url=srv.url, headers={"Authorization": f"Bearer {API}"},
                          timeout=30) as c:
            ids = {f"slow-{k}": c.post("/v1/missions", json=small_mission(f"slow-{k}")).json()[
                "id"] for k in range(5)}  # the local worker sleeps 1 s: the forger gets some
            bodies = {n: wait_status(c, mid, timeout_s=90) for n, mid in ids.items()}
        assert served, "the forging planner received no mission"
        for name, body in bodies.items():
            if name in served:
                assert body["status"] == "failed", body
                assert "failed re-certification" in body["error"]["message"], body
            else:
                assert body["status"] == "planned", body
    finally:
        for d in decls:
            d.undeclare()
        forger.close()
        srv.stop()


# ---------------------------------------------------------------- TLS on the router


def _certificates(tmp: Path) -> dict[str, Path]:
    """A CA, certificates it signed for the router and a station, and a self-signed one."""
    import shutil

    if shutil.which("openssl") is None:
        pytest.skip("openssl is not installed")

    def run(*args: str) -> None:
        subprocess.run(["openssl", *args], cwd=tmp, check=True, capture_output=True, timeout=60)

    run("req", "-x509", "-newkey", "rsa:2048", "-nodes", "-keyout", "ca.key", "-out", "ca.pem",
        "-days", "2", "-subj", "/CN=gcs-test-ca")
    (tmp / "san.ext").write_text("subjectAltName=DNS:localhost,IP:127.0.0.1\n")
    for name in ("router", "station"):
        run("req", "-newkey", "rsa:2048", "-nodes", "-keyout", f"{name}.key", "-out",
            f"{name}.csr", "-subj", f"/CN={name}")
        run("x509", "-req", "-in", f"{name}.csr", "-CA", "ca.pem", "-CAkey", "ca.key",
            "-CAcreateserial", "-out", f"{name}.pem", "-days", "2", "-extfile", "san.ext")
    run("req", "-x509", "-newkey", "rsa:2048", "-nodes", "-keyout", "rogue.key", "-out",
        "rogue.pem", "-days", "2", "-subj", "/CN=rogue")
    return {p.stem + p.suffix: p for p in tmp.iterdir()}


def test_mutual_tls_on_the_router_with_user_passwords(tmp_path: Path) -> None:
    certs = _certificates(tmp_path)
    endpoint = f"tls/127.0.0.1:{free_port()}"
    ca = certs["ca.pem"]

    def settings(name: str | None, **kw: object) -> Settings:
        files = {} if name is None else {"zenoh_tls_certificate": certs[f"{name}.pem"],
                                         "zenoh_tls_private_key": certs[f"{name}.key"]}
        return Settings(zenoh_tls_root_ca=ca, **files, **kw)

    router = open_router(settings("router", zenoh_listen=[endpoint], **TOKENS))
    sessions: list[zenoh.Session] = []

    def station(name: str | None, password: str = STATION) -> zenoh.Session:
        s = settings(name, zenoh_mode="client", zenoh_connect=[endpoint],
                     station_token=password)
        auth = service_auth(s)
        assert auth is not None and auth.tls is not None and auth.user == STATION_USER
        session = zenoh.open(make_config([], [endpoint], auth, mode="client"))
        sessions.append(session)
        return session

    try:
        good = station("station")
        node = good.declare_queryable("gcs/planners/n1/plan", lambda q: (
            q.reply(q.key_expr, b"plan"), q.drop()))
        other = station("station")
        time.sleep(0.5)
        got = [r.ok.payload.to_bytes() for r in other.get("gcs/planners/n1/plan", timeout=5)
               if r.ok]
        assert got == [b"plan"]
        node.undeclare()
        for name, password in ((None, STATION), ("rogue", STATION),
                               ("station", "wrong-password-1")):
            with pytest.raises(zenoh.ZError):  # no certificate, another CA's, a wrong password
                station(name, password)
    finally:
        for s in sessions:
            s.close()
        router.close()


def test_tls_files_are_checked(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="go together"):
        Settings(zenoh_tls_certificate=tmp_path / "x.pem")
    with pytest.raises(ValueError, match="zenoh_tls_root_ca"):
        Settings(zenoh_tls_root_ca=tmp_path / "missing.pem")


# ---------------------------------------------------------------- which planners a station uses


def test_a_station_follows_the_planner_nodes_not_the_other_stations(router: str) -> None:
    import asyncio

    from gcs_service.bus import ZenohBus

    async def run() -> list[tuple[str, bool]]:
        seen: list[tuple[str, bool]] = []
        early = ZenohBus("gcs", "st-early", [], [router], mode="client",
                         auth=ZenohAuth(STATION_USER, STATION))

        async def no_plan(payload: bytes, attachment: dict) -> tuple[bool, dict]:
            return False, {}

        await early.open(on_plan=no_plan, role="service")
        me = ZenohBus("gcs", "st-me", [], [router], mode="client",
                      auth=ZenohAuth(STATION_USER, STATION))
        await me.open(on_plan=no_plan, role="service")
        await me.watch_planners(lambda name, alive: seen.append((name, alive)))
        late = ZenohBus("gcs", "st-late", [], [router], mode="client",
                        auth=ZenohAuth(STATION_USER, STATION))
        await late.open(on_plan=no_plan, role="service")  # a station that comes up later
        node = ZenohBus("gcs", "node-1", [], [router], mode="client",
                        auth=ZenohAuth(PLANNER_USER, PLANNER))
        await node.open(on_plan=no_plan, role="planner")
        await asyncio.sleep(1.5)
        await node.close()
        await asyncio.sleep(1.0)
        for bus in (late, me, early):
            await bus.close()
        return seen

    seen = asyncio.run(run())
    # a station is never left as a planner (one seen as a planner first is taken back)
    assert [x for x in seen if x[0] == "node-1"] == [("node-1", True), ("node-1", False)], seen
    alive: dict[str, bool] = {}
    for name, up in seen:
        alive[name] = up
    assert not any(alive.get(st, False) for st in ("st-early", "st-me", "st-late")), seen
    assert ("st-early", True) not in seen, seen  # up before: known from the start
