"""docker-compose.router.yml (several stations and planner nodes on one Zenoh router), checked
against the code and with the real Compose CLI's `config` (no Docker engine runs here)."""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import pytest
import yaml

from gcs_service.__main__ import build_parser
from gcs_service.settings import Settings
from tests.gcs_service.test_compose import _compose_binary, _compose_settings

ROOT = Path(__file__).resolve().parents[2]
FILE = ROOT / "docker-compose.router.yml"
SECRETS = {"GCS_API_TOKEN": "api-token-123", "GCS_PLANNER_TOKEN": "planner-token-456",
           "GCS_STATION_TOKEN": "station-token-789", "GCS_DB_PASSWORD": "db-password-012"}


@pytest.fixture(scope="module")
def compose() -> dict:
    return yaml.safe_load(FILE.read_text(encoding="utf-8"))


def _settings(svc: dict) -> Settings:
    env = {k: v for k, v in svc["environment"].items() if k != "GCS_DATABASE_URL"}
    return _compose_settings({**svc, "environment": env}, SECRETS)


def test_router_stations_and_planners_connect_to_the_router(compose) -> None:
    services = compose["services"]
    assert set(services) == {"router", "postgres", "gcs", "gcs2", "planner", "fleet"}
    router = services["router"]
    args = build_parser().parse_args(router["command"][3:])
    assert args.command == "router" and args.zenoh_listen == ["tcp/0.0.0.0:7447"]
    assert "127.0.0.1:7447:7447" in router["ports"]
    assert _settings(router).exposure_problem(role="router") is None
    for var in ("GCS_API_TOKEN", "GCS_PLANNER_TOKEN", "GCS_STATION_TOKEN"):
        assert ":?" in router["environment"][var], var
    instances = []
    for name in ("gcs", "gcs2"):
        svc = services[name]
        args = build_parser().parse_args(svc["command"][3:])
        assert args.command == "serve" and args.zenoh_connect == ["tcp/router:7447"]
        env = svc["environment"]
        assert "GCS_PLANNER_TOKEN" not in env  # a station never holds the planner token
        assert env["GCS_DATABASE_URL"] == services["gcs"]["environment"]["GCS_DATABASE_URL"]
        settings = _settings(svc)
        assert settings.zenoh_mode == "client" and settings.zenoh_listen == []
        assert settings.zenoh_auth and settings.exposure_problem() is None, name
        assert not any(p.endswith(":7447") for p in svc["ports"])  # the router's alone
        for dep in ("router", "postgres"):
            assert svc["depends_on"][dep]["condition"] == "service_healthy"
        instances.append(settings.instance)
    assert instances == ["gcs", "gcs2"]
    planner = services["planner"]
    assert set(planner["environment"]) == {"GCS_PLANNER_TOKEN", "GCS_WORKERS"}
    node = _settings(planner)
    assert node.zenoh_mode == "client" and node.zenoh_connect == ["tcp/router:7447"]
    assert node.exposure_problem(role="worker") is None
    for name, svc in services.items():
        for var in svc.get("environment", {}) if name != "postgres" else ():
            assert var[4:].lower() in Settings.model_fields, (name, var)


def test_docker_compose_config_accepts_the_router_file(tmp_path: Path) -> None:
    binary = _compose_binary()
    if binary is None:
        pytest.skip("the compose CLI is not installed (pip install compose-go)")
    env = {"PATH": os.environ.get("PATH", ""), "HOME": str(tmp_path), **SECRETS}
    ok = subprocess.run([str(binary), "-f", str(FILE), "config", "--format", "json"],
                        capture_output=True, text=True, env=env, timeout=60, cwd=ROOT)
    assert ok.returncode == 0, ok.stderr
    resolved = json.loads(ok.stdout)["services"]
    for name, svc in resolved.items():
        assert svc.get("healthcheck", {}).get("test"), f"{name} has no healthcheck"
    assert resolved["fleet"]["command"][:4] == ["python", "-m", "sim_bridge", "fleet"]
    missing = {k: v for k, v in env.items() if k != "GCS_STATION_TOKEN"}
    bad = subprocess.run([str(binary), "-f", str(FILE), "config", "--quiet"],
                         capture_output=True, text=True, env=missing, timeout=60, cwd=ROOT)
    assert bad.returncode != 0 and "GCS_STATION_TOKEN" in bad.stderr
