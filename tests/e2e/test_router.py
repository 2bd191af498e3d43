"""Several stations and planner nodes on one Zenoh router (issue 18, item 4).

All separate processes: a Zenoh router (`python -m gcs_service router`, user/password for
stations, planners and clients), two stations (`serve --zenoh-mode client --remote-planners`)
on one real PostgreSQL database, two planner nodes (`worker --zenoh-mode client`). Every
planner (the stations' own workers too) runs the real planner behind a 1 s sleep (missions
named "slow-…", tests/gcs_service/faulty.py), so a kill lands mid-plan.

- N missions sent to both stations over HTTP: each is planned exactly once (its events in the
  store: one claim, one plan; the nodes' logs: one answer, by the planner the store names),
  certified, and its stored plan is the plan computed here, locally.
- kill -9 of a planner node while it plans: what it held is planned by another planner.
- the router restarted: the stations see the surviving node again and hand it missions.
- a Zenoh submission (user `client`) reaches both stations: one mission, by its request id.
- rogue nodes: wrong planner password (a real `worker` process) and no credentials cannot
  join; a peer holding the API token (Zenoh user `client`) cannot pose as a planner. None is
  ever sent a mission.
"""

from __future__ import annotations

import collections
import json
import os
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import httpx
import pytest
import zenoh

from corridor_gcs.harness import free_port, wait_status
from gcs_service.zenoh_auth import CLIENT_USER, PLANNER_USER, ZenohAuth, make_config
from planning_core.document import plan_document
from planning_core.mission import parse_mission
from planning_core.pipeline import plan_mission
from tests.gcs_service.conftest import FAULTY, small_mission
from tests.gcs_service.test_processes import _stop

pytestmark = pytest.mark.slow
ROOT = Path(__file__).resolve().parents[2]
API_TOKEN, PLANNER_TOKEN, STATION_TOKEN = "api-token-r1", "planner-token-r2", "station-token-r3"
AUTH = {"Authorization": f"Bearer {API_TOKEN}"}
SECRETS = ("GCS_API_TOKEN", "GCS_PLANNER_TOKEN", "GCS_STATION_TOKEN")


def _spawn(args: list[str], log: Path, secrets: dict[str, str]) -> subprocess.Popen:
    env = {k: v for k, v in os.environ.items() if k not in SECRETS}
    env.update(secrets)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    env["GCS_PLANNER_FUNCTION"] = FAULTY
    with log.open("ab") as f:
        return subprocess.Popen([sys.executable, "-m", "gcs_service", *args], cwd=ROOT,
                                env=env, stdout=subprocess.DEVNULL, stderr=f)


def _records(log: Path) -> list[dict]:
    out = []
    for line in log.read_text(encoding="utf-8", errors="replace").splitlines():
        try:
            rec = json.loads(line)
        except ValueError:
            continue
        if isinstance(rec, dict):
            out.append(rec)
    return out


def _wait_log(log: Path, msg: str, timeout_s: float, proc: subprocess.Popen) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if any(r.get("msg") == msg for r in _records(log)):
            return
        if proc.poll() is not None:
            raise AssertionError(f"{log.name} exited: {log.read_text()[-2000:]}")
        time.sleep(0.2)
    raise AssertionError(f"no {msg!r} in {log.name}: {log.read_text()[-2000:]}")


def _wait_ready(url: str, proc: subprocess.Popen, log: Path, timeout_s: float = 180) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise AssertionError(f"{log.name} exited: {log.read_text()[-2000:]}")
        try:
            if httpx.get(url + "/readyz", timeout=2).status_code == 200:
                return
        except httpx.HTTPError:
            pass
        time.sleep(0.3)
    raise AssertionError(f"{log.name} not ready: {log.read_text()[-2000:]}")


def _wait_count(log: Path, msg: str, planner: str, count: int, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        n = sum(1 for r in _records(log) if r.get("msg") == msg and r.get("planner") == planner)
        if n >= count:
            return
        time.sleep(0.2)
    raise AssertionError(f"{log.name}: fewer than {count} {msg!r} for {planner}")


def _joined(log: Path) -> set[str]:
    return {r["planner"] for r in _records(log) if r.get("msg") == "remote planner joined"}


def _node_answers(log: Path) -> collections.Counter:
    return collections.Counter(r["mission"] for r in _records(log)
                               if r.get("msg") == "plan query answered" and r.get("ok"))


def _without_clocks(obj: object) -> object:
    """A plan document without its wall-clock measurements (`runtime_s`, `stage_times_s`)."""
    if isinstance(obj, dict):
        return {k: _without_clocks(v) for k, v in obj.items()
                if k not in ("runtime_s", "stage_times_s")}
    if isinstance(obj, list):
        return [_without_clocks(v) for v in obj]
    return obj


def _local_plan(doc: dict) -> object:
    return _without_clocks(json.loads(json.dumps(plan_document(plan_mission(
        parse_mission(doc))))))


def test_two_stations_two_planner_nodes_one_router(pg_url: str, tmp_path: Path) -> None:
    router_ep = f"tcp/127.0.0.1:{free_port()}"
    procs: dict[str, subprocess.Popen] = {}
    logs = {name: tmp_path / f"{name}.log" for name in
            ("router", "st1", "st2", "nodeA", "nodeB", "rogue")}
    client_mode = ["--zenoh-mode", "client", "--zenoh-connect", router_ep]
    urls = {}
    rogue_sessions: list[zenoh.Session] = []
    rogue_queries: list[str] = []
    try:
        procs["router"] = _spawn(["router", "--zenoh-listen", router_ep], logs["router"], {
            "GCS_API_TOKEN": API_TOKEN, "GCS_PLANNER_TOKEN": PLANNER_TOKEN,
            "GCS_STATION_TOKEN": STATION_TOKEN})
        _wait_log(logs["router"], "zenoh router up", 60, procs["router"])
        for name in ("st1", "st2"):
            port = free_port()
            urls[name] = f"http://127.0.0.1:{port}"
            procs[name] = _spawn(
                ["serve", *client_mode, "--remote-planners", "--port", str(port),
                 "--data-dir", str(tmp_path / name), "--database-url", pg_url,
                 "--instance", name, "--workers", "1"], logs[name],
                {"GCS_API_TOKEN": API_TOKEN, "GCS_STATION_TOKEN": STATION_TOKEN})
        for name in ("nodeA", "nodeB"):  # the planner credential only
            procs[name] = _spawn(["worker", *client_mode, "--workers", "1", "--instance", name],
                                 logs[name], {"GCS_PLANNER_TOKEN": PLANNER_TOKEN})
        # a planner node with a wrong password: the router never admits it
        procs["rogue"] = _spawn(["worker", *client_mode, "--workers", "1", "--instance",
                                 "rogue"], logs["rogue"], {"GCS_PLANNER_TOKEN": "wrong-token-9"})
        for name in ("st1", "st2"):
            _wait_ready(urls[name], procs[name], logs[name])
        for name in ("nodeA", "nodeB"):
            _wait_log(logs[name], "planner node ready", 180, procs[name])

        # no credentials: a Zenoh client cannot even open; a peer opens but reaches nobody
        with pytest.raises(zenoh.ZError):
            zenoh.open(make_config([], [router_ep], None, mode="client"))
        # the API token (user `client`) does not make a planner: its token and queryable are
        # refused by the router's access rules
        rogue = zenoh.open(make_config([], [router_ep], ZenohAuth(CLIENT_USER, API_TOKEN),
                                       mode="client"))
        rogue_sessions.append(rogue)

        def on_query(query: zenoh.Query) -> None:
            rogue_queries.append(str(query.key_expr))
            query.reply_err(b"{}")
            query.drop()

        rogue_decls = [rogue.declare_queryable("gcs/planners/rogue-client/plan", on_query),
                       rogue.declare_queryable("gcs/plan", on_query),
                       rogue.liveliness().declare_token("gcs/alive/planner/rogue-client")]
        planner = zenoh.open(make_config([], [router_ep], ZenohAuth(PLANNER_USER,
                                                                     PLANNER_TOKEN),
                                         mode="client"))
        rogue_sessions.append(planner)
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and not all(
                _joined(logs[s]) >= {"nodeA", "nodeB"} for s in ("st1", "st2")):
            time.sleep(0.2)
        for s in ("st1", "st2"):  # each station sees both nodes, and neither the other
            assert _joined(logs[s]) == {"nodeA", "nodeB"}, (s, _joined(logs[s]))
        seen = sorted(str(r.ok.key_expr) for r in
                      planner.liveliness().get("gcs/alive/planner/*", timeout=3) if r.ok)
        assert seen == [f"gcs/alive/planner/{n}" for n in ("nodeA", "nodeB", "st1", "st2")]

        # N missions, sent to both stations at once
        docs = {f"slow-{k}": small_mission(f"slow-{k}") for k in range(12)}
        for k, doc in enumerate(docs.values()):  # different goals: different plans
            doc["vehicles"][0]["goal"] = [7.0, 1.0 + 0.3 * k, 1.0 + 0.05 * k]
        clients = {s: httpx.Client(base_url=u, headers=AUTH, timeout=30) for s, u in
                   urls.items()}
        try:
            def submit(item: tuple[int, str]) -> tuple[str, str]:
                k, name = item
                r = clients["st1" if k % 2 else "st2"].post("/v1/missions", json=docs[name])
                assert r.status_code == 202, r.text
                return name, r.json()["id"]

            with ThreadPoolExecutor(4) as ex:
                ids = dict(ex.map(submit, enumerate(docs)))
            final = {name: wait_status(clients["st1"], mid, timeout_s=120)
                     for name, mid in ids.items()}
            answers = _node_answers(logs["nodeA"]) + _node_answers(logs["nodeB"])
            by = collections.Counter()
            for name, body in final.items():
                assert body["status"] == "planned", body
                m = body["metrics"]
                assert m["feasible"] and m["conflict_free"], m
                planner_name = m["planned_by"]
                by[planner_name.split("/")[0]] += 1
                statuses = [e["data"]["status"] for e in clients["st2"].get(
                    f"/v1/missions/{ids[name]}/events").json()["events"]
                    if e["kind"] == "status"]
                assert statuses == ["queued", "planning", "planned"], (name, statuses)
                # a node's answer is counted where it planned, nowhere else
                expected = 1 if planner_name in ("nodeA", "nodeB") else 0
                assert answers[name] == expected, (name, planner_name, answers[name])
                stored = clients["st2"].get(f"/v1/missions/{ids[name]}/plan")
                assert stored.status_code == 200
                assert _without_clocks(stored.json()) == _local_plan(docs[name]), name
            assert by["nodeA"] >= 1 and by["nodeB"] >= 1, by

            # kill -9 of nodeA while it plans: its mission goes to another planner
            more = {f"slow-k{k}": small_mission(f"slow-k{k}") for k in range(8)}
            with ThreadPoolExecutor(4) as ex:
                docs.update(more)
                ids2 = dict(ex.map(submit, [(k, n) for k, n in enumerate(more)]))
            held: set[str] = set()
            deadline = time.monotonic() + 60
            while not held and time.monotonic() < deadline:
                recs = _records(logs["nodeA"])
                got = {r["mission"] for r in recs if r.get("msg") == "plan query received"}
                done = {r["mission"] for r in recs if r.get("msg") == "plan query answered"}
                held = (got - done) & set(more)
                if not held:
                    time.sleep(0.05)
            assert held, "nodeA was never sent a mission of the second batch"
            procs["nodeA"].kill()
            procs["nodeA"].wait(10)
            held = (held | {r["mission"] for r in _records(logs["nodeA"])
                            if r.get("msg") == "plan query received"}) - {
                r["mission"] for r in _records(logs["nodeA"])
                if r.get("msg") == "plan query answered"}
            final2 = {name: wait_status(clients["st2"], mid, timeout_s=120)
                      for name, mid in ids2.items()}
            for name, body in final2.items():
                assert body["status"] == "planned", body
                assert body["metrics"]["feasible"] and body["metrics"]["conflict_free"]
                if name in held:
                    assert body["metrics"]["planned_by"] != "nodeA", body
                stored = clients["st1"].get(f"/v1/missions/{ids2[name]}/plan").json()
                assert _without_clocks(stored) == _local_plan(docs[name]), name
                statuses = [e["data"]["status"] for e in clients["st1"].get(
                    f"/v1/missions/{ids2[name]}/events").json()["events"]
                    if e["kind"] == "status"]
                assert statuses.count("planned") == 1, (name, statuses)

            # the router restarted (same port): the stations see nodeB again and use it
            _stop(procs["router"])
            for s in ("st1", "st2"):
                _wait_count(logs[s], "remote planner gone", "nodeB", 1, 30)
            procs["router"] = _spawn(["router", "--zenoh-listen", router_ep], logs["router"], {
                "GCS_API_TOKEN": API_TOKEN, "GCS_PLANNER_TOKEN": PLANNER_TOKEN,
                "GCS_STATION_TOKEN": STATION_TOKEN})
            for s in ("st1", "st2"):
                _wait_count(logs[s], "remote planner joined", "nodeB", 2, 60)
            after = {f"slow-r{k}": small_mission(f"slow-r{k}") for k in range(4)}
            docs.update(after)
            with ThreadPoolExecutor(4) as ex:
                ids3 = dict(ex.map(submit, list(enumerate(after))))
            final3 = {name: wait_status(clients["st1"], mid, timeout_s=120)
                      for name, mid in ids3.items()}
            assert all(b["status"] == "planned" for b in final3.values()), final3
            assert "nodeB" in {b["metrics"]["planned_by"] for b in final3.values()}, final3

            # a Zenoh submission reaches both stations through the router: one mission
            acks: list[dict] = []
            sub = rogue.declare_subscriber("gcs/missions/ack/**", lambda sample: acks.append(
                json.loads(sample.payload.to_bytes())))
            for name, att in (("zenoh-once", {"token": API_TOKEN, "request_id": "zr1"}),
                              ("zenoh-no-id", {"token": API_TOKEN})):
                rogue.put("gcs/missions/submit", json.dumps(small_mission(name)).encode(),
                          attachment=json.dumps(att).encode(),
                          congestion_control=zenoh.CongestionControl.BLOCK)
            deadline = time.monotonic() + 30
            while len([a for a in acks if a.get("request_id") == "zr1"]) < 2 and \
                    time.monotonic() < deadline:
                time.sleep(0.1)
            once = [a for a in acks if a.get("request_id") == "zr1"]
            assert len(once) == 2 and len({a["id"] for a in once}) == 1, acks  # both stations
            assert wait_status(clients["st1"], once[0]["id"], timeout_s=60)["status"] == \
                "planned"
            refused = [a for a in acks if a.get("request_id") != "zr1"]
            assert refused and all(a["error"]["field"] == "attachment.request_id"
                                   for a in refused), acks
            listed = clients["st2"].get("/v1/missions").json()["missions"]
            names = collections.Counter(m["name"] for m in listed)
            assert names["zenoh-once"] == 1 and names["zenoh-no-id"] == 0, names
            sub.undeclare()
        finally:
            for c in clients.values():
                c.close()

        # the rogues never joined and were never asked
        for s in ("st1", "st2"):
            assert not _joined(logs[s]) & {"rogue", "rogue-client"}, _joined(logs[s])
        assert rogue_queries == []
        rogue_recs = _records(logs["rogue"])
        assert any(r.get("msg") == "waiting for the Zenoh router" for r in rogue_recs)
        assert not any(r.get("msg") in ("planner node ready", "plan query received")
                       for r in rogue_recs)
        for d in rogue_decls:
            d.undeclare()
    finally:
        for s in rogue_sessions:
            s.close()
        for name in ("rogue", "nodeA", "nodeB", "st1", "st2", "router"):
            if name in procs:
                _stop(procs[name])
