"""The HTTP API against a real uvicorn server: submit, status, plan, idempotency, auth, stream."""

from __future__ import annotations

import json
import logging
import threading
import uuid

import httpx

from corridor_gcs.harness import wait_status
from tests.gcs_service.conftest import AUTH, ServerThread, narrow_passage, small_mission


def test_health_ready_and_docs(client: httpx.Client) -> None:
    assert client.get("/healthz").json()["status"] == "ok"
    ready = client.get("/readyz")
    assert ready.status_code == 200
    assert ready.json()["checks"] == {"database": True, "workers": True, "zenoh": True}
    assert client.get("/docs").status_code == 200
    spec = client.get("/openapi.json").json()
    assert "/v1/missions" in spec["paths"] and "/v1/stream" in spec["paths"]


def test_submit_narrow_passage_to_planned(client: httpx.Client) -> None:
    r = client.post("/v1/missions", json=narrow_passage())
    assert r.status_code == 202, r.text
    body = r.json()
    assert set(body) == {"id", "status"} and body["status"] == "queued"
    done = wait_status(client, body["id"])
    assert done["status"] == "planned", done
    assert done["name"] == "narrow-passage-3" and done["error"] is None
    assert done["metrics"]["vehicles"] == 3 and "feasible" in done["metrics"]
    plan = client.get(f"/v1/missions/{body['id']}/plan")
    assert plan.status_code == 200
    doc = plan.json()
    assert doc["schema"] == "corridor-gcs/plan/v1"
    assert [v["id"] for v in doc["vehicles"]] == ["uav_0", "uav_1", "uav_2"]
    listed = client.get("/v1/missions", params={"status": "planned"}).json()["missions"]
    assert body["id"] in [m["id"] for m in listed]
    events = client.get(f"/v1/missions/{body['id']}/events").json()["events"]
    assert [e["data"]["status"] for e in events] == ["queued", "planning", "planned"]


def test_plan_is_409_until_planned_and_404_for_unknown(client: httpx.Client) -> None:
    mid = client.post("/v1/missions", json=small_mission("slow-409")).json()["id"]
    early = client.get(f"/v1/missions/{mid}/plan")
    assert early.status_code == 409
    assert early.json()["error"]["field"] == "status"
    assert wait_status(client, mid)["status"] == "planned"
    assert client.get(f"/v1/missions/{mid}/plan").status_code == 200
    missing = client.get("/v1/missions/nope")
    assert missing.status_code == 404
    assert missing.json() == {"error": {"field": "id", "message": "no mission with id 'nope'"}}
    assert client.get("/v1/missions/nope/plan").status_code == 404
    assert client.get("/v1/no-such-route").json()["error"]["message"] == "Not Found"


def test_idempotency_key(client: httpx.Client) -> None:
    key = uuid.uuid4().hex
    doc = small_mission("idem")
    first = client.post("/v1/missions", json=doc, headers={"Idempotency-Key": key})
    again = client.post("/v1/missions", json=doc, headers={"Idempotency-Key": key})
    assert first.status_code == again.status_code == 202
    assert first.json()["id"] == again.json()["id"]
    assert again.headers["Idempotent-Replayed"] == "true"
    other = client.post("/v1/missions", json=small_mission("different"),
                        headers={"Idempotency-Key": key})
    assert other.status_code == 422
    assert other.json()["error"]["field"] == "Idempotency-Key"
    fresh = client.post("/v1/missions", json=doc)
    assert fresh.json()["id"] != first.json()["id"]
    ids = [m["id"] for m in client.get("/v1/missions", params={"limit": 1000}).json()["missions"]]
    assert ids.count(first.json()["id"]) == 1


def test_auth_required_for_mutations_only(server: ServerThread) -> None:
    with httpx.Client(base_url=server.url, timeout=10) as anon:
        r = anon.post("/v1/missions", json=small_mission())
        assert r.status_code == 401
        assert r.headers["WWW-Authenticate"] == "Bearer"
        assert r.json()["error"]["field"] == "Authorization"
        wrong = anon.post("/v1/missions", json=small_mission(),
                          headers={"Authorization": "Bearer nope"})
        assert wrong.status_code == 401
        assert anon.post("/v1/missions/x/execute").status_code == 401
        assert anon.post("/v1/missions/x/abort").status_code == 401
        assert anon.get("/v1/missions").status_code == 200
        assert anon.get("/v1/vehicles").json() == {"vehicles": []}


def test_execute_and_abort_without_links_are_409(client: httpx.Client) -> None:
    mid = client.post("/v1/missions", json=small_mission("exec")).json()["id"]
    wait_status(client, mid)
    for action in ("execute", "abort"):
        r = client.post(f"/v1/missions/{mid}/{action}")
        assert r.status_code == 409, r.text  # the small mission has no vehicle link
        msg = r.json()["error"]["message"]
        assert "no vehicle links configured" in msg or "no link" in msg or "not" in msg
    assert client.post("/v1/missions/unknown/execute").status_code == 404


def test_stream_carries_status_changes(server: ServerThread, client: httpx.Client) -> None:
    seen: list[dict] = []
    connected = threading.Event()
    done = threading.Event()
    box: dict = {"name": f"streamed-{uuid.uuid4().hex}"}

    def listen() -> None:
        with httpx.Client(base_url=server.url, timeout=30) as c, \
                c.stream("GET", "/v1/stream") as resp:
            assert resp.headers["content-type"].startswith("text/event-stream")
            event = None
            for line in resp.iter_lines():
                if line.startswith(": connected"):
                    connected.set()
                elif line.startswith("event: "):
                    event = line[7:]
                elif line.startswith("data: ") and event == "mission":
                    data = json.loads(line[6:])
                    if data["name"] == box["name"]:
                        seen.append(data)
                        if data["status"] in ("planned", "failed"):
                            break
            done.set()

    t = threading.Thread(target=listen, daemon=True)
    t.start()
    assert connected.wait(10)
    box["id"] = client.post("/v1/missions", json=small_mission(box["name"])).json()["id"]
    assert done.wait(30)
    t.join(5)
    assert [d["status"] for d in seen] == ["queued", "planning", "planned"]
    assert {d["id"] for d in seen} == {box["id"]}


def test_headers_are_validated(client: httpx.Client) -> None:
    r = client.post("/v1/missions", json=small_mission(), headers={"Idempotency-Key": "k" * 300})
    assert r.status_code == 422
    assert r.json()["error"]["field"] == "idempotency-key"
    assert client.get("/v1/missions", params={"limit": 0}).json()["error"]["field"] == "limit"
    assert AUTH["Authorization"].startswith("Bearer ")


def _read_events(url: str, until: int, headers: dict | None = None,
                 params: dict | None = None) -> list[dict]:
    """The first `until` events of a stream: [{"id", "event", "data"}]."""
    out: list[dict] = []
    current: dict = {}
    with httpx.Client(base_url=url, timeout=30) as c, \
            c.stream("GET", "/v1/stream", headers=headers, params=params) as resp:
        for line in resp.iter_lines():
            if line.startswith("id: "):
                current["id"] = line[4:]
            elif line.startswith("event: "):
                current["event"] = line[7:]
            elif line.startswith("data: "):
                current["data"] = json.loads(line[6:])
            elif line == "" and "event" in current:
                out.append(current)
                current = {}
                if len(out) >= until:
                    break
    return out


def test_stream_replays_what_a_reconnecting_client_missed(server: ServerThread,
                                                          client: httpx.Client) -> None:
    name = f"replayed-{uuid.uuid4().hex}"
    mid = client.post("/v1/missions", json=small_mission(name)).json()["id"]
    assert wait_status(client, mid)["status"] == "planned"
    # everything since the start of the hub is kept: replay from the first event of the mission
    events = client.get(f"/v1/missions/{mid}/events").json()["events"]
    assert [e["data"]["status"] for e in events] == ["queued", "planning", "planned"]
    first = _read_events(server.url, 1, params={"mission_id": mid,
                                                 "last_event_id": _epoch(server) + "-0"})
    assert first[0]["event"] == "mission" and first[0]["data"]["status"] == "queued"
    rest = _read_events(server.url, 2, headers={"Last-Event-ID": first[0]["id"]},
                        params={"mission_id": mid})
    assert [e["data"]["status"] for e in rest] == ["planning", "planned"]
    assert all(e["id"].startswith(_epoch(server) + "-") for e in rest)
    seqs = [int(e["id"].rpartition("-")[2]) for e in first + rest]
    assert seqs == sorted(seqs) and len(set(seqs)) == 3


def test_stream_says_reset_when_it_cannot_replay(server: ServerThread) -> None:
    for bad in ("another-epoch-12", "garbage", _epoch(server) + "-999999999"):
        got = _read_events(server.url, 1, headers={"Last-Event-ID": bad})
        assert got[0]["event"] == "reset", (bad, got)
        assert "refetch" in got[0]["data"]["reason"]


def _epoch(server: ServerThread) -> str:
    """The hub epoch of the running server, from the stream's opening comment."""
    with httpx.Client(base_url=server.url, timeout=30) as c, \
            c.stream("GET", "/v1/stream") as resp:
        for line in resp.iter_lines():
            if line.startswith(": connected "):
                return line.split()[-1].rpartition("-")[0]
    raise AssertionError("no ': connected' line")


def test_miqp_mission_plans_through_the_service(client: httpx.Client) -> None:
    doc = small_mission(f"miqp-{uuid.uuid4().hex}")
    doc["planner"] = {"method": "miqp"}
    mid = client.post("/v1/missions", json=doc).json()["id"]
    done = wait_status(client, mid)
    assert done["status"] == "planned", done
    plan = client.get(f"/v1/missions/{mid}/plan").json()
    vehicle = plan["vehicles"][0]
    assert any(r.startswith("miqp (") for r in vehicle["repairs"]), vehicle["repairs"]
    assert vehicle["certificate"]["feasible"] is True
    bad = dict(doc, planner={"method": "miqp", "miqp_times": "sometimes"})
    r = client.post("/v1/missions", json=bad)
    assert r.status_code == 422
    assert r.json()["error"]["field"] == "planner.miqp_times"


def test_protect_reads_guards_every_read_but_health(tmp_path) -> None:
    from tests.gcs_service.conftest import TOKEN, make_settings

    settings = make_settings(tmp_path, api_token=TOKEN, protect_reads=True, workers=1,
                             warmup=False, zenoh_enabled=False)
    srv = ServerThread(settings).start()
    try:
        with httpx.Client(base_url=srv.url, timeout=30) as anon, \
                httpx.Client(base_url=srv.url, timeout=30, headers=AUTH) as authed:
            mid = authed.post("/v1/missions", json=small_mission("guarded")).json()["id"]
            assert wait_status(authed, mid)["status"] == "planned"
            reads = ["/v1/missions", f"/v1/missions/{mid}", f"/v1/missions/{mid}/plan",
                     f"/v1/missions/{mid}/document", f"/v1/missions/{mid}/events",
                     "/v1/vehicles", "/v1/schema/mission"]
            for path in reads:
                r = anon.get(path)
                assert r.status_code == 401, path
                assert r.json()["error"]["field"] == "Authorization"
                assert anon.get(path, headers={"Authorization": "Bearer wrong"}).status_code \
                    == 401
                assert authed.get(path).status_code == 200, path
                # the query form is for EventSource only: the stream
                assert anon.get(path, params={"access_token": TOKEN}).status_code == 401
            assert anon.get("/v1/stream").status_code == 401
            lines: list[str] = []
            handler = logging.Handler()
            handler.emit = lambda record: lines.append(record.getMessage())  # type: ignore
            access = logging.getLogger("uvicorn.access")
            access.addHandler(handler)
            level = access.level
            access.setLevel(logging.INFO)
            try:
                with anon.stream("GET", "/v1/stream", params={"access_token": TOKEN}) as resp:
                    assert resp.status_code == 200
                    assert next(resp.iter_lines()).startswith(": connected ")
            finally:
                access.removeHandler(handler)
                access.setLevel(level)
            logged = [line for line in lines if "/v1/stream" in line]
            assert logged and all(TOKEN not in line for line in lines), lines
            assert "access_token=***" in logged[0]
            for open_path in ("/healthz", "/readyz", "/"):
                assert anon.get(open_path).status_code == 200, open_path
    finally:
        srv.stop()
