"""Host, Origin and media-type guards, HTTP details, a damaged database and token files
(issue 13, items 12, 13, 15 and 16), against a real server or the real command line."""

from __future__ import annotations

import os
import sqlite3
import subprocess
import sys
from pathlib import Path

import httpx
import pytest

from gcs_service.mission_schema import mission_json_schema
from gcs_service.settings import Settings
from gcs_service.store import DB_FILE, Store
from tests.gcs_service.conftest import AUTH, TOKEN, ServerThread, make_settings, small_mission

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.parametrize("host", ["attacker.example", "attacker.example:8080",
                                  "localhost.attacker.example", "127.0.0.1.nip.io", ""])
def test_foreign_host_names_get_421(server: ServerThread, host: str) -> None:
    for method, path in (("GET", "/healthz"), ("GET", "/v1/missions"),
                         ("POST", "/v1/missions")):
        r = httpx.request(method, f"{server.url}{path}", headers={**AUTH, "Host": host},
                          json=small_mission())
        assert r.status_code == 421, (host, path, r.text)
        assert r.json()["error"]["field"] == "Host"


@pytest.mark.parametrize("host", ["127.0.0.1", "localhost", "LOCALHOST", "[::1]",
                                  "127.0.0.2", "192.168.1.5"])  # addresses are no rebinding
def test_loopback_host_names_are_answered(server: ServerThread, host: str) -> None:
    r = httpx.get(f"{server.url}/healthz", headers={"Host": f"{host}:{server.settings.port}"})
    assert r.status_code == 200, r.text


def test_host_names_setting() -> None:
    s = Settings(host="0.0.0.0", api_token=TOKEN)
    assert "0.0.0.0" not in s.host_names() and "localhost" in s.host_names()
    assert Settings(host="10.1.2.3", api_token=TOKEN).host_names()[-1] == "10.1.2.3"
    assert Settings(allowed_hosts=["GCS.example"]).host_names() == ["gcs.example"]


def test_with_allowed_hosts_only_those_names_are_answered(tmp_path: Path) -> None:
    srv = ServerThread(make_settings(tmp_path, workers=1, warmup=False, zenoh_enabled=False,
                                     allowed_hosts=["gcs.example", "127.0.0.1"])).start()
    try:
        for host, code in (("gcs.example:80", 200), ("127.0.0.1", 200), ("localhost", 421),
                           ("192.168.1.5", 421)):
            r = httpx.get(f"{srv.url}/healthz", headers={"Host": host})
            assert r.status_code == code, (host, r.text)
    finally:
        srv.stop()


@pytest.mark.parametrize("ctype", [
    "text/plain;charset=json", "text/plain", "application/x-www-form-urlencoded",
    "multipart/form-data; boundary=x", "application/jsonx", "application/json-seq",
    "text/json", "application/x-json-stream", None,
])
def test_only_json_media_types_are_accepted(client: httpx.Client, ctype: str | None) -> None:
    headers = {"Content-Type": ctype} if ctype else {}
    req = client.build_request("POST", "/v1/missions", content=b'{"schema": 1}',
                               headers=headers)
    if ctype is None:
        req.headers.pop("Content-Type", None)
    r = client.send(req)
    assert r.status_code == 415, r.text
    assert r.json()["error"]["field"] == "Content-Type"


@pytest.mark.parametrize("ctype", ["application/json", "application/json; charset=utf-8",
                                   "Application/JSON", "application/vnd.corridor+json"])
def test_json_media_types_are_accepted(client: httpx.Client, ctype: str) -> None:
    import json

    r = client.post("/v1/missions", content=json.dumps(small_mission("ct", blocked=True)),
                    headers={"Content-Type": ctype})
    assert r.status_code == 202, r.text


@pytest.mark.parametrize("headers", [
    {"Origin": "http://attacker.example"},
    {"Origin": "null"},
    {"Origin": "http://127.0.0.1.attacker.example:8080"},
    {"Sec-Fetch-Site": "cross-site"},
])
def test_cross_site_mutations_are_refused(client: httpx.Client, headers: dict) -> None:
    for path in ("/v1/missions/x/abort", "/v1/missions/x/execute"):
        r = client.post(path, headers=headers)
        assert r.status_code == 403, r.text
        assert r.json()["error"]["field"] == "Origin"
    assert client.delete("/v1/missions/x", headers=headers).status_code == 403
    assert client.get("/v1/missions", headers=headers).status_code == 200  # reads are open


def test_same_origin_mutations_pass(client: httpx.Client, server: ServerThread) -> None:
    r = client.post("/v1/missions/x/abort",
                    headers={"Origin": server.url, "Sec-Fetch-Site": "same-origin"})
    assert r.status_code == 404, r.text  # reached the route


def test_405_keeps_allow_and_our_error_shape(client: httpx.Client) -> None:
    r = client.put("/v1/missions", json={})
    assert r.status_code == 405
    assert set(r.headers["allow"].replace(" ", "").split(",")) == {"GET", "HEAD", "POST"}
    r = client.post("/v1/missions/x/plan")
    assert r.status_code == 405 and r.headers["allow"] == "GET, HEAD"
    assert set(r.json()["error"]) == {"field", "message"}


def test_openapi_documents_the_real_body_and_every_401(client: httpx.Client,
                                                       server: ServerThread) -> None:
    spec = client.get("/openapi.json").json()
    body = spec["paths"]["/v1/missions"]["post"]["requestBody"]["content"]["application/json"]
    s = server.settings
    assert body["schema"] == mission_json_schema(s.max_vehicles, s.max_obstacles)
    assert body["schema"]["additionalProperties"] is False
    for path, ops in spec["paths"].items():
        for method, op in ops.items():
            if path.startswith("/v1/"):
                assert "401" in op["responses"], (method, path)
    assert "204" in spec["paths"]["/v1/missions/{mission_id}"]["delete"]["responses"]
    assert client.get("/v1/schema/mission").json() == body["schema"]


def _validates(schema: dict, doc: dict) -> bool:
    """The few JSON Schema keywords mission_json_schema uses (no jsonschema package here)."""
    if "anyOf" in schema:
        return any(_validates(s, doc) for s in schema["anyOf"])
    if "oneOf" in schema:
        return sum(_validates(s, doc) for s in schema["oneOf"]) == 1
    if "const" in schema:
        return doc == schema["const"]
    kind = schema.get("type")
    checks = {"object": isinstance(doc, dict), "array": isinstance(doc, list),
              "string": isinstance(doc, str), "null": doc is None,
              "integer": isinstance(doc, int) and not isinstance(doc, bool),
              "number": isinstance(doc, int | float) and not isinstance(doc, bool)}
    if kind is not None and not checks[kind]:
        return False
    if kind == "string" and "enum" in schema and doc not in schema["enum"]:
        return False
    if kind in ("number", "integer"):
        if "minimum" in schema and doc < schema["minimum"]:
            return False
        if "maximum" in schema and doc > schema["maximum"]:
            return False
        if "exclusiveMinimum" in schema and doc <= schema["exclusiveMinimum"]:
            return False
    if kind == "array":
        if not schema.get("minItems", 0) <= len(doc) <= schema.get("maxItems", 10**9):
            return False
        return all(_validates(schema["items"], x) for x in doc)
    if kind == "object":
        props = schema.get("properties", {})
        if any(k not in doc for k in schema.get("required", [])):
            return False
        if schema.get("additionalProperties") is False and any(k not in props for k in doc):
            return False
        return all(_validates(props[k], v) for k, v in doc.items() if k in props)
    return True


def test_mission_schema_accepts_the_scenarios_and_refuses_what_the_validator_refuses() -> None:
    from planning_core.scenarios import load_scenario

    schema = mission_json_schema(16, 10_000)
    for name in ("narrow_passage", "forest"):
        assert _validates(schema, load_scenario(name)), name
    good = small_mission()
    good["vehicles"][0]["link"] = {"url": "udpout:127.0.0.1:14540", "system_id": 255}
    assert _validates(schema, good)
    bad = [("extra", 1), ("vehicles", []), ("schema", "v0")]
    for key, value in bad:
        assert not _validates(schema, {**small_mission(), key: value}), key
    sysid = small_mission()
    sysid["vehicles"][0]["link"] = {"url": "u", "system_id": 256}
    assert not _validates(schema, sysid)


# ------------------------------------------------------------------ damaged databases


def _damaged(kind: str, data: Path) -> None:
    data.mkdir(parents=True)
    path = data / DB_FILE
    if kind == "empty":
        path.write_bytes(b"")
        return
    if kind == "garbage":
        path.write_bytes(os.urandom(20_000))
        return
    if kind == "other-app":
        db = sqlite3.connect(path)
        db.execute("CREATE TABLE accounts (id INTEGER)")
        db.commit()
        db.close()
        return
    store = Store.open(data)
    for k in range(60):
        store.create_mission(f"m{k}", small_mission(f"m{k}"), f"d{k}", "http", None)
    store.close()
    raw = bytearray(path.read_bytes())
    assert len(raw) > 5 * 4096
    if kind == "bad-page":
        raw[2 * 4096:3 * 4096] = os.urandom(4096)
    else:  # truncated
        raw = raw[: len(raw) // 2 + 100]
    path.write_bytes(bytes(raw))


@pytest.mark.parametrize("kind", ["empty", "garbage", "bad-page", "truncated", "other-app"])
def test_a_damaged_database_is_refused_with_one_line(tmp_path: Path, kind: str) -> None:
    data = tmp_path / "data"
    _damaged(kind, data)
    r = subprocess.run([sys.executable, "-m", "gcs_service", "serve", "--data-dir", str(data),
                        "--no-zenoh", "--workers", "1"], cwd=ROOT, capture_output=True,
                       text=True, timeout=60)
    lines = [line for line in r.stderr.splitlines() if line.strip()]
    assert r.returncode == 2, r.stderr
    assert len(lines) == 1 and lines[0].startswith("error: refusing to start: database "), lines
    assert "Traceback" not in r.stderr


# ------------------------------------------------------------------ tokens


def _cli(args: list[str], env: dict[str, str] | None = None) -> subprocess.CompletedProcess:
    full = {**os.environ, **(env or {})}
    return subprocess.run([sys.executable, "-c", (
        "import sys; from gcs_service.__main__ import build_parser, _settings; "
        "s = _settings(build_parser().parse_args(sys.argv[1:])); "
        "print('TOKEN', s.token if s else None, s.planner_secret if s else None)"), *args],
        cwd=ROOT, capture_output=True, text=True, timeout=60, env=full)


def test_tokens_come_from_files_or_the_environment(tmp_path: Path) -> None:
    api, planner = tmp_path / "api", tmp_path / "planner"
    api.write_text("file-token-123\n")
    planner.write_text("planner-secret-9\n")
    r = _cli(["serve", "--api-token-file", str(api), "--planner-token-file", str(planner)])
    assert "TOKEN file-token-123 planner-secret-9" in r.stdout, r.stderr
    r = _cli(["serve"], {"GCS_API_TOKEN": "env-token-456"})
    assert "TOKEN env-token-456" in r.stdout, r.stderr
    (tmp_path / "empty").write_text("\n")
    for args, words in [
        (["serve", "--api-token-file", str(tmp_path / "missing")], "cannot read"),
        (["serve", "--api-token-file", str(tmp_path / "empty")], "is empty"),
        (["serve", "--api-token-file", str(api), "--planner-token-file", str(api)],
         "must differ"),
    ]:
        r = _cli(args)
        assert r.stderr.startswith("error: ") and words in r.stderr, r.stderr
        assert "Traceback" not in r.stderr


def test_api_token_on_the_command_line_warns(tmp_path: Path) -> None:
    r = subprocess.run([sys.executable, "-m", "gcs_service", "serve", "--api-token",
                        "cmdline-token-1", "--host", "0.0.0.0", "--protect-reads",
                        "--zenoh-connect", "tcp/10.0.0.1:7447", "--data-dir", str(tmp_path)],
                       cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert "deprecated" in r.stderr and "ps" in r.stderr
    assert r.returncode == 2  # and protect_reads refuses a router it cannot vouch for
    assert "tcp/10.0.0.1:7447" in r.stderr
