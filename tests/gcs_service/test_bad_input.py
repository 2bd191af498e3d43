"""Every class of bad input gets a 4xx (or a failed status) naming the field; the service lives."""

from __future__ import annotations

from pathlib import Path

import httpx
import pytest

from corridor_gcs.harness import wait_status
from tests.gcs_service.conftest import (
    FAULTY,
    ServerThread,
    make_settings,
    narrow_passage,
    small_mission,
)


def _post_raw(client: httpx.Client, raw: bytes, ctype: str = "application/json") -> httpx.Response:
    return client.post("/v1/missions", content=raw, headers={"Content-Type": ctype})


def _error(r: httpx.Response, status: int) -> dict:
    assert r.status_code == status, r.text
    body = r.json()
    assert set(body) == {"error"} and set(body["error"]) == {"field", "message"}
    assert "Traceback" not in r.text
    return body["error"]


@pytest.mark.parametrize(("raw", "status", "field"), [
    (b'{"schema": ', 400, "body"),
    (b"", 400, "body"),
    (b"\xff\xfe", 400, "body"),
    (b"[1, 2]", 422, "body"),
    (b'{"a": 1, "a": 2}', 422, "a"),
    (b"[" * 100_000, 400, "body"),
])
def test_malformed_json(client: httpx.Client, raw: bytes, status: int, field: str) -> None:
    assert _error(_post_raw(client, raw), status)["field"] == field


def test_not_json_content_type(client: httpx.Client) -> None:
    assert _error(_post_raw(client, b"x=1", "text/plain"), 415)["field"] == "Content-Type"


def _mutated(path: str, value: object) -> dict:
    doc = narrow_passage()
    *parents, last = path.split(".")
    node: object = doc
    for p in parents:
        node = node[int(p)] if isinstance(node, list) else node[p]  # type: ignore[index]
    if value is KeyError:
        del node[last]  # type: ignore[arg-type]
    elif isinstance(node, list):
        node[int(last)] = value
    else:
        node[last] = value  # type: ignore[index]
    return doc


@pytest.mark.parametrize(("path", "value", "field"), [
    ("schema", "corridor-gcs/mission/v0", "schema"),
    ("map", KeyError, "map"),
    ("map.resolution_m", "fine", "map.resolution_m"),
    ("map.resolution_m", -1, "map.resolution_m"),
    ("vehicles", [], "vehicles"),
    ("vehicles.0.v_max", True, "vehicles[0].v_max"),
    ("vehicles.0.start", [1, 2], "vehicles[0].start"),
    ("vehicles.1.colour", "red", "vehicles[1].colour"),
    ("planner.turbo", True, "planner.turbo"),
    ("extra", 1, "extra"),
    ("vehicles.2.goal", [50, 10, 1.5], "vehicles[2].goal"),
    ("vehicles.0.goal", [20, 4, 1.5], "vehicles[0].goal"),
    ("map.point_cloud", {"path": "/etc/passwd"}, "map.point_cloud.path"),
])
def test_schema_and_type_errors_name_the_field(client: httpx.Client, path: str, value: object,
                                               field: str) -> None:
    err = _error(client.post("/v1/missions", json=_mutated(path, value)), 422)
    assert err["field"] == field, err
    assert err["message"]


@pytest.mark.parametrize("token", [b"NaN", b"Infinity", b"-Infinity", b"1e999"])
def test_nan_and_infinity_are_rejected(client: httpx.Client, token: bytes) -> None:
    doc = b'{"schema": "corridor-gcs/mission/v1", "map": {"bounds": {"min": [0, 0, 0], ' \
          b'"max": [8, 6, 3]}, "resolution_m": 0.25}, "vehicles": [{"id": "a", "start": [1, ' \
          + token + b', 1.5], "goal": [7, 3, 1.5], "radius_m": 0.3, "v_max": 2, "a_max": 2}]}'
    err = _error(_post_raw(client, doc), 422)
    assert err["field"] == "vehicles[0].start[1]"
    assert "finite" in err["message"]


def test_oversized_body_is_413(client: httpx.Client, server: ServerThread) -> None:
    limit = server.settings.max_body_bytes
    doc = small_mission()
    doc["name"] = "x" * (limit + 1)
    assert _error(client.post("/v1/missions", json=doc), 413)["field"] == "body"

    def chunks():  # no Content-Length: the limit applies while streaming
        for _ in range(limit // 1000 + 2):
            yield b" " * 1000

    r = client.post("/v1/missions", content=chunks(), headers={"Content-Type": "application/json"})
    assert _error(r, 413)["field"] == "body"


def test_too_many_vehicles_and_voxels(client: httpx.Client, server: ServerThread) -> None:
    doc = small_mission()
    v = doc["vehicles"][0]
    doc["vehicles"] = [dict(v, id=f"v{k}", start=[1, 0.5 + k * 0.9, 1.5],
                            goal=[7, 0.5 + k * 0.9, 1.5]) for k in range(6)]
    err = _error(client.post("/v1/missions", json=doc), 422)
    assert err["field"] == "vehicles" and "limit of 4" in err["message"]
    big = small_mission()
    big["map"]["resolution_m"] = 0.01  # 800 x 600 x 300 voxels
    err = _error(client.post("/v1/missions", json=big), 422)
    assert err["field"] == "map.resolution_m" and "144000000 voxels" in err["message"]


def test_unplannable_mission_fails_naming_the_vehicle(client: httpx.Client) -> None:
    r = client.post("/v1/missions", json=small_mission("walled", blocked=True))
    assert r.status_code == 202
    done = wait_status(client, r.json()["id"])
    assert done["status"] == "failed"
    assert done["error"]["field"] == "vehicles[0]"
    assert "solo" in done["error"]["message"]
    plan = client.get(f"/v1/missions/{r.json()['id']}/plan")
    assert plan.status_code == 409 and "failed" in plan.json()["error"]["message"]


def test_unexpected_planner_error_hides_internals(client: httpx.Client) -> None:
    done = wait_status(client, client.post("/v1/missions", json=small_mission("boom")).json()["id"])
    assert done["status"] == "failed"
    assert "RuntimeError" in done["error"]["message"]
    assert "secret internal detail" not in done["error"]["message"]


def test_worker_crash_and_hang_fail_the_mission_and_the_service_lives(tmp_path: Path) -> None:
    srv = ServerThread(make_settings(tmp_path, workers=1, plan_timeout_s=2.0,
                                     planner_function=FAULTY, zenoh_enabled=False)).start()
    try:
        with httpx.Client(base_url=srv.url, timeout=30) as client:
            crash = client.post("/v1/missions", json=small_mission("crash-1")).json()["id"]
            hang = client.post("/v1/missions", json=small_mission("hang-1")).json()["id"]
            after = client.post("/v1/missions", json=small_mission("after-faults")).json()["id"]
            c = wait_status(client, crash)
            assert c["status"] == "failed" and "crashed (exit code 3)" in c["error"]["message"]
            h = wait_status(client, hang, timeout_s=30)
            assert h["status"] == "failed" and "time limit of 2 s" in h["error"]["message"]
            assert wait_status(client, after, timeout_s=60)["status"] == "planned"
            stats = srv.app.state.service.pool.stats
            assert (stats.crashed, stats.timed_out, stats.started) == (1, 1, 3)
            assert client.get("/healthz").status_code == 200
            assert client.get("/readyz").status_code == 200
    finally:
        srv.stop()
