"""Zenoh faces of the service on loopback: submit subscriber, plan queryable, publications."""

from __future__ import annotations

import json
import uuid

import httpx
import zenoh

from corridor_gcs.harness import wait_status
from tests.gcs_service.conftest import TOKEN, Collector, ServerThread, small_mission


def _att(**kw: str) -> bytes:
    return json.dumps(kw).encode()


def _query(session: zenoh.Session, payload: bytes, attachment: bytes | None) -> list[tuple]:
    out = []
    for r in session.get("gcs/plan", payload=payload, attachment=attachment, timeout=30):
        if r.ok is not None:
            out.append(("ok", json.loads(r.ok.payload.to_bytes())))
        else:
            out.append(("err", json.loads(r.err.payload.to_bytes())))
    return out


def test_submit_over_zenoh_publishes_ack_status_and_plan(
        zsession: zenoh.Session, client: httpx.Client) -> None:
    got = Collector()
    sub = zsession.declare_subscriber("gcs/missions/**", got)
    try:
        request_id = uuid.uuid4().hex
        zsession.put("gcs/missions/submit", json.dumps(small_mission("via-zenoh")).encode(),
                     attachment=_att(token=TOKEN, request_id=request_id),
                     congestion_control=zenoh.CongestionControl.BLOCK)
        _, ack = got.wait_for(lambda k, d: k == f"gcs/missions/ack/{request_id}")
        assert ack["status"] == "queued" and ack["request_id"] == request_id
        mid = ack["id"]
        _, final = got.wait_for(lambda k, d: k == f"gcs/missions/{mid}/status"
                                and d["status"] == "planned")
        assert final["source"] == "zenoh" and final["metrics"]["vehicles"] == 1
        _, plan = got.wait_for(lambda k, d: k == f"gcs/missions/{mid}/plan")
        assert plan["schema"] == "corridor-gcs/plan/v1"
        statuses = [d["status"] for k, d in got.items if k == f"gcs/missions/{mid}/status"]
        assert statuses == ["queued", "planning", "planned"]
        assert wait_status(client, mid)["status"] == "planned"  # same intake path as HTTP
    finally:
        sub.undeclare()


def test_bad_zenoh_submissions_get_a_rejection(zsession: zenoh.Session) -> None:
    got = Collector()
    sub = zsession.declare_subscriber("gcs/missions/ack/*", got)
    try:
        cases = {
            "nojson": (b"{nope", _att(token=TOKEN), "payload", 0),
            "badfield": (json.dumps(dict(small_mission(), extra=1)).encode(), _att(token=TOKEN),
                         "extra", 0),
            "notoken": (json.dumps(small_mission()).encode(), None, "attachment.token", 0),
            "wrongtoken": (json.dumps(small_mission()).encode(), b"not-the-token",
                           "attachment.token", 0),
        }
        for rid, (payload, att, _, _) in cases.items():
            if att is not None and att.startswith(b"{"):
                att = _att(token=TOKEN, request_id=rid)
            elif att is None:
                att = _att(request_id=rid)
            else:
                att = _att(token="wrong", request_id=rid)
            zsession.put("gcs/missions/submit", payload, attachment=att,
                         congestion_control=zenoh.CongestionControl.BLOCK)
        for rid, (_, _, field, _) in cases.items():
            _, ack = got.wait_for(lambda k, d, rid=rid: k == f"gcs/missions/ack/{rid}")
            assert ack["status"] == "rejected"
            assert ack["error"]["field"] == field, ack
        # no request id: the service makes one up, the outcome is still published
        zsession.put("gcs/missions/submit", b"[]", attachment=_att(token=TOKEN))
        _, anon = got.wait_for(lambda k, d: d.get("request_id") not in cases)
        assert anon["status"] == "rejected" and anon["error"]["field"] == "payload"
    finally:
        sub.undeclare()


def test_plan_queryable_answers_with_a_plan_or_an_error(zsession: zenoh.Session) -> None:
    [(kind, plan)] = _query(zsession, json.dumps(small_mission("q")).encode(), _att(token=TOKEN))
    assert kind == "ok" and plan["schema"] == "corridor-gcs/plan/v1"
    assert plan["vehicles"][0]["id"] == "solo"
    [(kind, err)] = _query(zsession, b"{bad json", _att(token=TOKEN))
    assert kind == "err" and err["error"]["field"] == "payload"
    doc = small_mission()
    doc["vehicles"][0]["radius_m"] = float("nan")
    [(kind, err)] = _query(zsession, json.dumps(doc).encode(), _att(token=TOKEN))
    assert kind == "err" and err["error"]["field"] == "vehicles[0].radius_m"
    [(kind, err)] = _query(zsession, json.dumps(small_mission("w", blocked=True)).encode(),
                           _att(token=TOKEN))
    assert kind == "err" and err["error"]["field"] == "vehicles[0]"
    assert "solo" in err["error"]["message"]
    [(kind, err)] = _query(zsession, json.dumps(small_mission()).encode(), None)
    assert kind == "err" and err["error"]["field"] == "attachment.token"
    [(kind, err)] = _query(zsession, json.dumps(small_mission()).encode(), TOKEN.encode())
    assert kind == "ok"  # a bare-token attachment works too


def test_liveliness_tokens(zsession: zenoh.Session, server: ServerThread) -> None:
    inst = server.settings.instance
    keys = {str(r.ok.key_expr) for r in zsession.liveliness().get("gcs/alive/**", timeout=5)
            if r.ok is not None}
    assert f"gcs/alive/service/{inst}" in keys and f"gcs/alive/planner/{inst}" in keys


def test_a_stopping_planner_says_ask_again_and_the_asker_reads_it_typed() -> None:
    """A bus whose event loop is gone (the service stopping) but whose session still answers:
    the reply is an error with `retry`, read as `PlanReply.retry`, not from its text."""
    import asyncio

    from corridor_gcs.harness import free_port
    from gcs_service.bus import ZenohBus, ask_planner, make_config

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    bus = ZenohBus("gcs-stop", "p-stop", [endpoint], [])

    async def never(payload: bytes, attachment: dict) -> tuple[bool, dict]:
        raise AssertionError("the handler must not run")

    loop = asyncio.new_event_loop()
    loop.run_until_complete(bus.open(on_plan=never, role="planner"))
    loop.close()  # the service's loop ended; its session is still up
    session = zenoh.open(make_config([], [endpoint], None))
    try:
        reply = ask_planner(session, "gcs-stop", "p-stop", small_mission("late"), None, 10.0)
        assert reply is not None and not reply.ok and reply.retry
        assert reply.body["error"]["field"] is None
        answered = ask_planner(session, "gcs-stop", "nobody", small_mission("x"), None, 1.0)
        assert answered is None
    finally:
        session.close()
        bus._close_sync()
        bus._io.shutdown(wait=True)
        bus._queries.shutdown(wait=False)
