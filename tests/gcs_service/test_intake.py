"""Values that cannot be stored or served are refused at intake, naming the field; every stored
record stays readable; DELETE removes missions that are not flying (issue 13, items 8 and 9)."""

from __future__ import annotations

import json
import sqlite3
import time
import uuid

import httpx
import pytest
import zenoh

from corridor_gcs.harness import wait_status
from tests.gcs_service.conftest import TOKEN, Collector, ServerThread, small_mission


def _raw(doc: dict) -> str:
    return json.dumps(doc)


def _post_text(client: httpx.Client, text: str) -> httpx.Response:
    return client.post("/v1/missions", content=text.encode("ascii"),
                       headers={"Content-Type": "application/json"})


def _error(r: httpx.Response, status: int) -> dict:
    assert r.status_code == status, r.text
    assert "Traceback" not in r.text
    return r.json()["error"]


# each case: (placeholder, replacement in the JSON text, field named)
SURROGATES = [
    ('"solo"', r'"\ud800"', "vehicles[0].id"),
    ('"solo"', r'"a\udfffb"', "vehicles[0].id"),
    ('"solo"', r'"\udc00\ud800"', "vehicles[0].id"),  # a pair in the wrong order
    ('"surrogates"', r'"\ud83d"', "name"),
    ('"box"', r'"\ud800box"', "map.obstacles[0].type"),
    ('"schema": ', r'"\ud800": 1, "schema": ', "body"),  # a key
]


@pytest.mark.parametrize(("old", "new", "field"), SURROGATES)
def test_lone_surrogates_are_refused_naming_the_field(client: httpx.Client, old: str, new: str,
                                                      field: str) -> None:
    doc = small_mission("surrogates", blocked=True)
    text = _raw(doc).replace(old, new, 1)
    assert text != _raw(doc)
    err = _error(_post_text(client, text), 422)
    assert err["field"] == field and "surrogate" in err["message"], err
    assert client.get("/v1/missions").status_code == 200


def test_a_proper_surrogate_pair_is_accepted(client: httpx.Client) -> None:
    text = _raw(small_mission("pair")).replace('"pair"', r'"drone \ud83d\ude81"')
    r = _post_text(client, text)
    assert r.status_code == 202, r.text
    assert client.get(f"/v1/missions/{r.json()['id']}").json()["name"] == "drone \U0001f681"


HUGE = [
    ('"start": [1, 3, 1.5]', '"start": [1' + "0" * 5000 + ', 3, 1.5]', "vehicles[0].start[0]"),
    ('"start": [1, 3, 1.5]', '"start": [-' + "9" * 4301 + ', 3, 1.5]', "vehicles[0].start[0]"),
    ('"start": [1, 3, 1.5]', '"start": [' + "7" * 301 + ', 3, 1.5]', "vehicles[0].start[0]"),
    ('"resolution_m": 0.25', '"resolution_m": 0.25, "extra": 1' + "0" * 4400, "map.extra"),
    ('"schema"', '"planner": {"max_rounds": ' + "1" * 6000 + '}, "schema"', "planner.max_rounds"),
]


@pytest.mark.parametrize(("old", "new", "field"), HUGE)
def test_integers_beyond_300_digits_are_refused_naming_the_field(
        client: httpx.Client, old: str, new: str, field: str) -> None:
    text = _raw(small_mission("huge")).replace(old, new, 1)
    assert text != _raw(small_mission("huge"))
    err = _error(_post_text(client, text), 422)
    assert err["field"] == field and "digits" in err["message"], err


@pytest.mark.parametrize("value", [0, 256, -1, 10**40, True, "1", 1.5])
def test_link_system_id_is_a_mavlink_id(client: httpx.Client, value: object) -> None:
    doc = small_mission("sysid")
    doc["vehicles"][0]["link"] = {"url": "udpout:127.0.0.1:14540", "system_id": value}
    err = _error(client.post("/v1/missions", json=doc), 422)
    assert err["field"] == "vehicles[0].link.system_id", err


@pytest.mark.parametrize("value", [1, 255])
def test_link_system_id_bounds_are_accepted(client: httpx.Client, value: int) -> None:
    doc = small_mission("sysid-ok", blocked=True)
    doc["vehicles"][0]["link"] = {"url": "udpout:127.0.0.1:14540", "system_id": value}
    assert client.post("/v1/missions", json=doc).status_code == 202


def test_zenoh_refusals_name_the_field(zsession: zenoh.Session) -> None:
    got = Collector()
    sub = zsession.declare_subscriber("gcs/missions/ack/*", got)
    cases = {
        "sur": (_raw(small_mission()).replace('"solo"', r'"\ud800"'), TOKEN, "vehicles[0].id"),
        "int": (_raw(small_mission()).replace('"start": [1,', '"start": [1' + "0" * 5000 + ","),
                TOKEN, "vehicles[0].start[0]"),
        "tok": (_raw(small_mission()), "\ud800", "attachment.token"),
    }
    try:
        for rid, (text, token, _) in cases.items():
            att = json.dumps({"token": token, "request_id": rid}).encode()
            zsession.put("gcs/missions/submit", text.encode(), attachment=att,
                         congestion_control=zenoh.CongestionControl.BLOCK)
        for rid, (_, _, field) in cases.items():
            _, ack = got.wait_for(lambda k, d, rid=rid: k == f"gcs/missions/ack/{rid}")
            assert ack["status"] == "rejected" and ack["error"]["field"] == field, ack
        text = cases["int"][0]
        replies = list(zsession.get("gcs/plan", payload=text.encode(), timeout=30,
                                    attachment=json.dumps({"token": TOKEN}).encode()))
        err = json.loads(replies[0].err.payload.to_bytes())
        assert err["error"]["field"] == "vehicles[0].start[0]"
    finally:
        sub.undeclare()


def _insert_legacy(server: ServerThread, document: str, plan: str | None) -> str:
    """A mission row as an older service (or a damaged disk) may have left it."""
    mid = uuid.uuid4().hex
    db = sqlite3.connect(server.settings.data_dir / "gcs.sqlite3", timeout=10)
    try:
        now = time.time()
        db.execute("INSERT INTO missions (id, name, status, source, document, digest, "
                   "created_at, updated_at, attempts) VALUES (?, ?, 'planned', 'http', ?, 'x', "
                   "?, ?, 1)", (mid, "legacy", document, now, now))
        if plan is not None:
            db.execute("INSERT INTO plans (mission_id, document, created_at) VALUES (?, ?, ?)",
                       (mid, plan, now))
        db.execute("INSERT INTO events (mission_id, kind, data, created_at) VALUES "
                   "(?, 'status', ?, ?)", (mid, '{"status": "\\ud800', now))
        db.commit()
    finally:
        db.close()
    return mid


def test_legacy_and_damaged_records_are_readable_and_deletable(
        client: httpx.Client, server: ServerThread) -> None:
    bad_text = _raw(small_mission()).replace('"solo"', r'"\ud800"')
    surrogate = _insert_legacy(server, bad_text, '{"schema": "corridor-gcs/plan/v1", '
                               r'"mission": "\udfff"}')
    garbage = _insert_legacy(server, '{"schema": "corri', "not json at all")
    listing = client.get("/v1/missions", params={"limit": 1000})
    assert listing.status_code == 200, listing.text
    ids = {m["id"] for m in listing.json()["missions"]}
    assert {surrogate, garbage} <= ids
    doc = client.get(f"/v1/missions/{surrogate}/document")
    assert doc.status_code == 200 and doc.json()["vehicles"][0]["id"] == "\ufffd"
    plan = client.get(f"/v1/missions/{surrogate}/plan")
    assert plan.status_code == 200 and plan.json()["mission"] == "\ufffd"
    damaged = client.get(f"/v1/missions/{garbage}")
    assert damaged.status_code == 200
    assert damaged.json()["error"]["field"] == "document"
    assert "damaged" in damaged.json()["error"]["message"]
    assert client.get(f"/v1/missions/{garbage}/document").json() == {}
    assert client.get(f"/v1/missions/{garbage}/plan").status_code == 409
    events = client.get(f"/v1/missions/{garbage}/events")
    assert events.status_code == 200 and events.json()["events"][0]["data"] == {
        "unreadable": True}
    for mid in (surrogate, garbage):
        assert client.delete(f"/v1/missions/{mid}").status_code == 204
        assert client.get(f"/v1/missions/{mid}").status_code == 404
    assert client.get("/v1/missions").status_code == 200


def _set_status(server: ServerThread, mid: str, status: str) -> None:
    db = sqlite3.connect(server.settings.data_dir / "gcs.sqlite3", timeout=10)
    try:
        db.execute("UPDATE missions SET status = ? WHERE id = ?", (status, mid))
        db.commit()
    finally:
        db.close()


def test_delete_removes_a_mission_that_is_not_flying(client: httpx.Client,
                                                     server: ServerThread) -> None:
    key = uuid.uuid4().hex
    r = client.post("/v1/missions", json=small_mission("to-delete"),
                    headers={"Idempotency-Key": key})
    mid = r.json()["id"]
    assert wait_status(client, mid)["status"] == "planned"
    anon = httpx.delete(f"{server.url}/v1/missions/{mid}")
    assert anon.status_code == 401
    for status in ("executing", "planning"):
        _set_status(server, mid, status)
        err = _error(client.delete(f"/v1/missions/{mid}"), 409)
        assert err["field"] == "status" and status in err["message"]
    _set_status(server, mid, "completed")
    assert client.delete(f"/v1/missions/{mid}").status_code == 204
    for path in ("", "/plan", "/events", "/document"):
        assert client.get(f"/v1/missions/{mid}{path}").status_code == 404
    assert _error(client.delete(f"/v1/missions/{mid}"), 404)["field"] == "id"
    again = client.post("/v1/missions", json=small_mission("to-delete"),
                        headers={"Idempotency-Key": key})
    assert again.status_code == 202 and again.json()["id"] != mid  # the key was freed
