"""Real processes: kill -9 recovery, two planner nodes sharing the load, refused exposure."""

from __future__ import annotations

import collections
import os
import signal
import sqlite3
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import httpx
import pytest

from corridor_gcs.harness import free_port, wait_status
from gcs_service.bus import PlannerClient
from gcs_service.embedded import wait_ready
from tests.gcs_service.conftest import FAULTY, small_mission

ROOT = Path(__file__).resolve().parents[2]


API_TOKEN, PLANNER_TOKEN = "service-api-token-1", "planner-token-2"
SERVE_ENV = {"GCS_API_TOKEN": API_TOKEN, "GCS_PLANNER_TOKEN": PLANNER_TOKEN}
NODE_ENV = {"GCS_PLANNER_TOKEN": PLANNER_TOKEN}
AUTH = {"Authorization": f"Bearer {API_TOKEN}"}


def _env(extra: dict[str, str] | None = None) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in ("GCS_API_TOKEN",
                                                             "GCS_PLANNER_TOKEN")}
    env.update(extra or {})
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    env["GCS_PLANNER_FUNCTION"] = FAULTY
    return env


def _spawn(args: list[str], log: Path, env: dict[str, str] | None = None) -> subprocess.Popen:
    with log.open("ab") as f:
        return subprocess.Popen([sys.executable, "-m", "gcs_service", *args], cwd=ROOT,
                                env=_env(env), stdout=subprocess.DEVNULL, stderr=f)


def _serve(data: Path, log: Path, extra: list[str] | None = None
           ) -> tuple[subprocess.Popen, str]:
    port = free_port()
    proc = _spawn(["serve", "--port", str(port), "--data-dir", str(data), "--workers", "1",
                   "--zenoh-listen", f"tcp/127.0.0.1:{free_port()}", *(extra or [])], log)
    return proc, f"http://127.0.0.1:{port}"


def _stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(20)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)


def _statuses(database_url: str, data: Path) -> dict[str, str]:
    """Mission id → status, read from the database itself (not through the service)."""
    if database_url.startswith("sqlite"):
        db = sqlite3.connect(data / "gcs.sqlite3")
        try:
            return dict(db.execute("SELECT id, status FROM missions").fetchall())
        finally:
            db.close()
    import psycopg

    with psycopg.connect(database_url) as pg:
        return dict(pg.execute("SELECT id, status FROM missions").fetchall())


@pytest.mark.slow
def test_kill_9_mid_planning_then_restart_finishes_every_mission(tmp_path: Path,
                                                                 database_url: str) -> None:
    """On either back-end: kill -9 mid-planning loses nothing, and the restarted instance
    finishes every mission (the interrupted one planned twice, its events in order)."""
    data, log = tmp_path / "data", tmp_path / "serve.log"
    sqlite = database_url.startswith("sqlite")
    extra = [] if sqlite else ["--database-url", database_url, "--instance", "station-a"]
    proc, url = _serve(data, log, extra)
    try:
        wait_ready(url, 180)
        with httpx.Client(base_url=url, timeout=10) as c:
            ids = [c.post("/v1/missions", json=small_mission(f"slow-{k}")).json()["id"]
                   for k in range(4)]
            wait_status(c, ids[0], ("planning",), 20)
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
    finally:
        _stop(proc)
    before = _statuses(database_url, data)
    assert set(before) == set(ids)
    assert "planning" in before.values() and "queued" in before.values(), before
    assert sqlite or not (data / "gcs.sqlite3").exists()  # nothing went to SQLite
    proc, url = _serve(data, log, extra)  # the same instance, restarted
    try:
        wait_ready(url, 180)
        with httpx.Client(base_url=url, timeout=10) as c:
            final = [wait_status(c, mid, timeout_s=60) for mid in ids]
            assert [f["status"] for f in final] == ["planned"] * 4, final
            interrupted = [f for f in final if before[f["id"]] == "planning"]
            assert all(f["attempts"] == 2 for f in interrupted)
            events = c.get(f"/v1/missions/{interrupted[0]['id']}/events").json()["events"]
            assert [e["data"]["status"] for e in events] == [
                "queued", "planning", "queued", "planning", "planned"]
            assert sqlite or all(f["owner"] == "station-a" for f in final)
    finally:
        _stop(proc)
    # uvicorn re-raises SIGTERM after its graceful shutdown: -15 is a clean stop
    assert proc.returncode in (0, -signal.SIGTERM), log.read_text()[-2000:]
    assert '"msg": "service stopped"' in log.read_text()


@pytest.mark.slow
def test_two_planner_nodes_share_the_load(tmp_path: Path) -> None:
    hub_port = free_port()
    client = PlannerClient(listen=[f"tcp/127.0.0.1:{hub_port}"])
    nodes = [_spawn(["worker", "--zenoh-connect", f"tcp/127.0.0.1:{hub_port}", "--workers", "1",
                     "--instance", name], tmp_path / f"{name}.log") for name in ("nodeA", "nodeB")]
    try:
        deadline = time.monotonic() + 60
        while client.planners() != ["nodeA", "nodeB"] and time.monotonic() < deadline:
            time.sleep(0.1)
        assert client.planners() == ["nodeA", "nodeB"]
        with ThreadPoolExecutor(4) as ex:
            replies = list(ex.map(lambda k: client.plan(small_mission(f"m{k}"), timeout_s=60),
                                  range(12)))
        assert all(r.ok and r.body["schema"] == "corridor-gcs/plan/v1" for r in replies)
        counts = collections.Counter(r.instance for r in replies)
        assert set(counts) == {"nodeA", "nodeB"} and min(counts.values()) >= 3, counts
        bad = client.plan({"schema": "corridor-gcs/mission/v1"}, timeout_s=30)
        assert not bad.ok and bad.body["error"]["field"] == "map"
    finally:
        for p in nodes:
            _stop(p)
        client.close()
    assert [p.returncode for p in nodes] == [0, 0]


@pytest.mark.parametrize("args", [
    ["--host", "0.0.0.0"],
    ["--zenoh-listen", "tcp/0.0.0.0:17999"],
])
def test_refuses_to_listen_beyond_loopback_without_token(tmp_path: Path, args: list[str]) -> None:
    r = subprocess.run([sys.executable, "-m", "gcs_service", "serve", "--data-dir",
                        str(tmp_path), *args], cwd=ROOT, env=_env(), capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 2
    assert "refusing to start" in r.stderr and "--allow-remote-without-token" in r.stderr


def _serve_with_node(tmp_path: Path, node: str, serve_args: list[str], node_args: list[str],
                     node_env: dict[str, str] | None = None
                     ) -> tuple[subprocess.Popen, subprocess.Popen, str, Path]:
    """`serve --remote-planners` (instance svc, 1 worker, API and planner tokens) and one
    `worker` node connected to it (with the planner token unless `node_env` says otherwise);
    returns (serve, node, url, serve log) once the service has seen the node."""
    zport, port = free_port(), free_port()
    log = tmp_path / "serve.log"
    serve = _spawn(["serve", "--port", str(port), "--data-dir", str(tmp_path / "data"),
                    "--workers", "1", "--zenoh-listen", f"tcp/127.0.0.1:{zport}",
                    "--instance", "svc", "--remote-planners", *serve_args], log, SERVE_ENV)
    worker = _spawn(["worker", "--zenoh-connect", f"tcp/127.0.0.1:{zport}", "--workers", "1",
                     "--instance", node, *node_args], tmp_path / "node.log",
                    NODE_ENV if node_env is None else node_env)
    url = f"http://127.0.0.1:{port}"
    try:
        wait_ready(url, 60)
        deadline = time.monotonic() + 60
        while '"remote planner joined"' not in log.read_text() and time.monotonic() < deadline:
            time.sleep(0.1)
    except BaseException:
        _stop(worker)
        _stop(serve)
        raise
    return serve, worker, url, log


@pytest.mark.slow
def test_serve_hands_stored_missions_to_remote_planners(tmp_path: Path) -> None:
    serve, node, url, log = _serve_with_node(tmp_path, "nodeR", ["--plan-timeout", "20"], [])
    try:
        assert '"planner": "nodeR"' in log.read_text()
        with httpx.Client(base_url=url, timeout=10, headers=AUTH) as c:
            ids = [c.post("/v1/missions", json=small_mission(f"slow-r{k}")).json()["id"]
                   for k in range(6)]
            final = [wait_status(c, mid, timeout_s=60) for mid in ids]
            assert [f["status"] for f in final] == ["planned"] * 6, final
            by = collections.Counter(f["metrics"]["planned_by"] for f in final)
            local = sum(n for k, n in by.items() if k.startswith("svc/worker-"))
            assert by["nodeR"] >= 1 and local >= 1, by
            plan = c.get(f"/v1/missions/{ids[0]}/plan").json()
            assert plan["schema"] == "corridor-gcs/plan/v1"

            # the node dies mid-plan: its mission goes back to the queue, is planned here
            more = [c.post("/v1/missions", json=small_mission(f"slow-k{k}")).json()["id"]
                    for k in range(3)]
            time.sleep(0.5)
            node.send_signal(signal.SIGKILL)
            node.wait(10)
            final = [wait_status(c, mid, timeout_s=90) for mid in more]
            assert [f["status"] for f in final] == ["planned"] * 3, final
            handed_back = [f for f in final if [e["data"]["status"] for e in c.get(
                f"/v1/missions/{f['id']}/events").json()["events"]].count("planning") == 2]
            assert handed_back, "no mission was in flight on the killed node"
            assert all(f["metrics"]["planned_by"].startswith("svc/") for f in handed_back)
            assert all(f["attempts"] == 1 for f in handed_back)  # a remote loss is no attempt
    finally:
        _stop(node)
        _stop(serve)
    assert '"remote planner gone"' in log.read_text()


@pytest.mark.slow
def test_a_remote_planner_that_wants_an_api_token_gets_none_and_no_more_missions(
        tmp_path: Path) -> None:
    # the node asks for an API token (even the right one): the service never sends it one
    serve, node, url, log = _serve_with_node(tmp_path, "strict", [], [],
                                             {**NODE_ENV, "GCS_API_TOKEN": API_TOKEN})
    try:
        with httpx.Client(base_url=url, timeout=10, headers=AUTH) as c:
            ids = [c.post("/v1/missions", json=small_mission(f"tok-{k}")).json()["id"]
                   for k in range(4)]
            final = [wait_status(c, mid, timeout_s=60) for mid in ids]
        assert [f["status"] for f in final] == ["planned"] * 4, final
        assert all(f["metrics"]["planned_by"].startswith("svc/") for f in final)
        refusals = [line for line in log.read_text().splitlines()
                    if '"remote planner did not plan' in line]
        assert len(refusals) == 1, refusals  # one refusal, then no more missions for it
        assert "wrong API token" in refusals[0] and '"planner": "strict"' in refusals[0]
    finally:
        _stop(node)
        _stop(serve)


def _wait_for(path: Path, text: str, timeout_s: float = 60) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if path.exists() and text in path.read_text():
            return
        time.sleep(0.1)
    raise AssertionError(f"{text!r} not in {path} after {timeout_s} s")


@pytest.mark.slow
def test_rogue_planner_nodes_get_no_mission_and_no_token(tmp_path: Path) -> None:
    import json

    import zenoh

    from gcs_service.bus import make_config
    from gcs_service.zenoh_auth import CLIENT_USER, ZenohAuth

    serve, good, url, log = _serve_with_node(tmp_path, "good", [], [])
    endpoint = serve.args[serve.args.index("--zenoh-listen") + 1]
    rogues = {"rogue-anon": {}, "rogue-wrong": {"GCS_PLANNER_TOKEN": "not-the-planner-token"},
              "rogue-api": {"GCS_PLANNER_TOKEN": API_TOKEN}}  # the API token is no planner's
    procs = [_spawn(["worker", "--zenoh-connect", endpoint, "--workers", "1", "--instance",
                     name], tmp_path / f"{name}.log", {**env, "GCS_WARMUP": "false"})
             for name, env in rogues.items()]
    asked: list[str] = []
    # a client that knows the API token and poses as a planner: access control stops it
    client = zenoh.open(make_config([], [endpoint], ZenohAuth(CLIENT_USER, API_TOKEN)))
    decls = [client.liveliness().declare_token("gcs/alive/planner/rogue-client"),
             client.declare_queryable("gcs/planners/rogue-client/plan",
                                      lambda q: (asked.append(q.attachment.to_string()
                                                              if q.attachment else ""),
                                                 q.drop()))]
    seen_by_client: list[str] = []
    decls.append(client.declare_subscriber("gcs/missions/**",
                                           lambda s: seen_by_client.append(str(s.key_expr))))
    try:
        for name in rogues:
            _wait_for(tmp_path / f"{name}.log", '"planner node ready"')
        time.sleep(2.0)  # liveliness would have reached the service by now
        with httpx.Client(base_url=url, timeout=10, headers=AUTH) as c:
            ids = [c.post("/v1/missions", json=small_mission(f"slow-g{k}")).json()["id"]
                   for k in range(6)]
            final = [wait_status(c, mid, timeout_s=90) for mid in ids]
        assert [f["status"] for f in final] == ["planned"] * 6, final
        by = collections.Counter(f["metrics"]["planned_by"] for f in final)
        assert set(by) <= {"good", "svc/worker-1"} and by["good"] >= 1, by
        text = log.read_text()
        joined = [json.loads(line)["planner"] for line in text.splitlines()
                  if '"remote planner joined"' in line]
        assert joined == ["good"], joined
        assert asked == [], asked  # the posing client got no mission, hence no token
        assert seen_by_client, "an authenticated client reads the publications"
        assert API_TOKEN not in (tmp_path / "node.log").read_text()
    finally:
        for d in decls:
            d.undeclare()
        client.close()
        for p in procs:
            _stop(p)
        _stop(good)
        _stop(serve)
