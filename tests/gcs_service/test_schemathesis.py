"""schemathesis against the live service (real uvicorn, real SQLite, real planner workers):
no server error, every response as documented, schema-invalid bodies refused (issue 13).

The run is bounded (a few examples per operation, a fixed seed). POST /v1/missions may answer
422 to a schema-valid body: the schema states every field-level rule the validator has, but a
JSON Schema cannot say "max above min" or "the start clears every obstacle" (its `x-checks`
list those), so positive_data_acceptance takes 422 there.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.gcs_service.conftest import ServerThread, make_settings

pytest.importorskip("schemathesis")

# 404: a generated mission id names no mission; 409: no plan yet, no vehicle links; 413: a
# generated body beyond max_body_bytes (a refusal, which schemathesis does not count as one)
CONFIG = """
[checks.positive_data_acceptance]
expected-statuses = ["2xx", "401", "404", "409", "413", "422", "503"]

[checks.negative_data_rejection]
expected-statuses = ["400", "401", "403", "404", "405", "406", "409", "413", "415", "422", "428"]
"""
CHECKS = ("not_a_server_error,status_code_conformance,content_type_conformance,"
          "response_headers_conformance,response_schema_conformance,negative_data_rejection,"
          "positive_data_acceptance,allow_header_conformance,unsupported_method")
TOKEN = "schemathesis-token-1"


@pytest.mark.slow
def test_schemathesis_finds_no_server_error_and_no_schema_violation(tmp_path: Path) -> None:
    st = shutil.which("st", path=str(Path(sys.executable).parent))
    assert st is not None, "schemathesis's `st` is not installed next to this Python"
    settings = make_settings(tmp_path, api_token=TOKEN, workers=1, warmup=False,
                             zenoh_enabled=False, execution_enabled=False, plan_timeout_s=5.0,
                             max_voxels=200_000, max_vehicles=4, max_body_bytes=200_000)
    config = tmp_path / "schemathesis.toml"
    config.write_text(CONFIG)
    srv = ServerThread(settings).start()
    try:
        t0 = time.monotonic()
        r = subprocess.run(
            [st, "--config-file", str(config), "run", f"{srv.url}/openapi.json",
             "-H", f"Authorization: Bearer {TOKEN}", "--checks", CHECKS,
             "--max-examples", "4", "--seed", "20261217", "--generation-database", "none",
             "--phases", "examples,coverage,fuzzing", "--workers", "1", "--no-color",
             "--request-timeout", "20", "--no-shrink",
             # an event stream never ends: it has tests of its own (test_http)
             "--exclude-path", "/v1/stream"],
            capture_output=True, text=True, timeout=240, cwd=tmp_path)
        took = time.monotonic() - t0
    finally:
        srv.stop()
    summary = [line for line in r.stdout.splitlines() if "generated" in line or "passed" in line]
    print(f"schemathesis: {took:.1f} s; {' | '.join(s.strip() for s in summary)}")
    assert r.returncode == 0, r.stdout[-6000:] + r.stderr[-2000:]
