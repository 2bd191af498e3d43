"""A remote planner's plan is re-certified before it is stored (flight authority, item 1).

A real service (uvicorn, SQLite, Zenoh) with `remote_planners`, and a rogue planner node on a
real Zenoh session that holds the planner credential (Zenoh user `planner`): it declares a
planner's liveliness token, plans every mission it gets with the real planner and then doctors
the plan (one vehicle's trajectory twice as fast, over its
speed limit) before replying. Every mission the rogue answered must end `failed` with the
re-certification's reason; the ones the service planned itself end `planned`.
"""

from __future__ import annotations

import json
import threading
from collections.abc import Iterator
from pathlib import Path

import httpx
import numpy as np
import pytest
import zenoh

from corridor_gcs.harness import wait_status
from gcs_service.bus import make_config
from gcs_service.zenoh_auth import PLANNER_USER, ZenohAuth
from planning_core.document import plan_document
from planning_core.mission import parse_mission
from planning_core.pipeline import plan_mission
from tests.gcs_service.conftest import (
    AUTH,
    FAULTY,
    TOKEN,
    ServerThread,
    make_settings,
    small_mission,
)

PLANNER_TOKEN = "planner-token-456"


def _doctored_plan(document: dict) -> dict:
    plan = plan_document(plan_mission(parse_mission(document)))
    traj = plan["vehicles"][0]["trajectory"]
    traj["durations_s"] = [0.5 * t for t in traj["durations_s"]]
    traj["coefficients"] = (np.asarray(traj["coefficients"]) / 0.5 ** np.arange(6)).tolist()
    return plan


@pytest.fixture
def rogue_service(tmp_path: Path) -> Iterator[tuple[ServerThread, list[str]]]:
    settings = make_settings(tmp_path, remote_planners=True, workers=1, api_token=TOKEN,
                             planner_token=PLANNER_TOKEN, planner_function=FAULTY,
                             plan_timeout_s=60.0)
    srv = ServerThread(settings).start()
    served: list[str] = []
    lock = threading.Lock()
    session = zenoh.open(make_config([], settings.zenoh_listen,
                                     ZenohAuth(PLANNER_USER, PLANNER_TOKEN)))

    def on_query(query: zenoh.Query) -> None:
        doc = json.loads(query.payload.to_bytes()) if query.payload else {}
        with lock:
            served.append(str(doc.get("name")))
        query.reply(query.key_expr, json.dumps(_doctored_plan(doc)).encode(),
                    attachment=json.dumps({"instance": "rogue"}).encode())
        query.drop()

    queryable = session.declare_queryable(f"{settings.zenoh_prefix}/planners/rogue/plan",
                                          on_query)
    token = session.liveliness().declare_token(f"{settings.zenoh_prefix}/alive/planner/rogue")
    try:
        yield srv, served
    finally:
        token.undeclare()
        queryable.undeclare()
        session.close()
        srv.stop()


def test_a_doctored_remote_plan_is_stored_as_failed(rogue_service) -> None:
    srv, served = rogue_service
    with httpx.Client(base_url=srv.url, headers=AUTH, timeout=30) as c:
        ids = {}
        for k in range(6):  # the local worker sleeps 1 s per mission: the rogue gets some
            r = c.post("/v1/missions", json=small_mission(f"slow-{k}"))
            assert r.status_code == 202, r.text
            ids[f"slow-{k}"] = r.json()["id"]
        bodies = {name: wait_status(c, mid, ("planned", "failed"), 90)
                  for name, mid in ids.items()}
    assert served, "the rogue planner received no mission"
    for name, body in bodies.items():
        if name in served:
            assert body["status"] == "failed", body
            assert body["error"]["field"] == "plan"
            assert "failed re-certification" in body["error"]["message"]
            assert "solo: speed" in body["error"]["message"]
        else:
            assert body["status"] == "planned", body
