"""docker-compose.yml and the Dockerfile, checked against the code (no Docker engine runs here).

Every command must parse with the real command-line parsers, every GCS_* variable must be a
setting, the database volume must be where the service keeps its data, and every service has a
healthcheck.
"""

import os
from pathlib import Path

import pytest
import yaml

from gcs_service.__main__ import build_parser
from gcs_service.settings import Settings

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def compose() -> dict:
    return yaml.safe_load((ROOT / "docker-compose.yml").read_text(encoding="utf-8"))


def _python_module_args(command: list[str], module: str) -> list[str]:
    assert command[:3] == ["python", "-m", module], command
    return command[3:]


def test_services_and_healthchecks(compose):
    services = compose["services"]
    assert set(services) >= {"gcs", "planner", "fleet"}
    for name, svc in services.items():
        assert "test" in svc.get("healthcheck", {}), f"{name} has no healthcheck"
    for name in ("gcs", "planner", "fleet"):
        assert services[name]["build"] == "."


def test_gcs_command_parses_and_keeps_its_database_on_the_volume(compose):
    gcs = compose["services"]["gcs"]
    args = build_parser().parse_args(_python_module_args(gcs["command"], "gcs_service"))
    assert args.command == "serve"
    argv = gcs["command"]
    data_dir = argv[argv.index("--data-dir") + 1]
    mounts = {v.split(":")[1]: v.split(":")[0] for v in gcs["volumes"]}
    assert data_dir in mounts and mounts[data_dir] in compose["volumes"]
    listen = argv[argv.index("--zenoh-listen") + 1]
    assert listen == "tcp/0.0.0.0:7447" and "--zenoh-connect" not in argv
    assert "127.0.0.1:7447:7447" in gcs["ports"]
    # bound beyond loopback with remote planners, the service needs both tokens: compose must
    # insist on them, and the configuration must pass the service's own exposure rule
    assert "0.0.0.0" in argv
    for var in ("GCS_API_TOKEN", "GCS_PLANNER_TOKEN"):
        assert ":?" in gcs["environment"][var]
    settings = _compose_settings(gcs, {"GCS_API_TOKEN": "api-token-123",
                                       "GCS_PLANNER_TOKEN": "planner-token-456"})
    assert settings.zenoh_auth and settings.exposure_problem() is None


def _compose_settings(svc: dict, secrets: dict[str, str]) -> Settings:
    """The settings a compose service would start with (secrets filled in)."""
    from gcs_service.__main__ import _settings

    env = {k: secrets.get(k, v) for k, v in svc["environment"].items()}
    env = {k: v.split(":-", 1)[1].rstrip("}") if v.startswith("${") and ":-" in v else v
           for k, v in env.items()}
    old = {k: os.environ.get(k) for k in env}
    os.environ.update(env)
    try:
        settings = _settings(build_parser().parse_args(svc["command"][3:]))
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
    assert settings is not None
    return settings


def test_environment_names_are_settings(compose):
    fields = set(Settings.model_fields)
    for name in ("gcs", "planner"):
        for key in compose["services"][name].get("environment", {}):
            assert key.startswith("GCS_")
            assert key[4:].lower() in fields, f"{name}: {key} is not a setting"


def test_planner_and_fleet_commands_parse(compose):
    planner = compose["services"]["planner"]["command"]
    args = build_parser().parse_args(_python_module_args(planner, "gcs_service"))
    assert args.command == "worker" and args.zenoh_connect == ["tcp/gcs:7447"]
    env = compose["services"]["planner"]["environment"]
    assert "GCS_API_TOKEN" not in env and ":?" in env["GCS_PLANNER_TOKEN"]
    node = _compose_settings(compose["services"]["planner"],
                             {"GCS_PLANNER_TOKEN": "planner-token-456"})
    assert node.exposure_problem(role="worker") is None
    from sim_bridge.__main__ import _parser

    fleet = compose["services"]["fleet"]["command"]
    fargs = _parser().parse_args(_python_module_args(fleet, "sim_bridge"))
    assert fargs.vehicles >= 1 and fargs.host == "0.0.0.0"


def test_dockerfile_installs_every_package_and_serves():
    text = (ROOT / "Dockerfile").read_text(encoding="utf-8")
    for pkg in ("planning_core", "gcs_service", "sim_bridge"):
        assert f"COPY {pkg}" in text
    assert "pip install" in text and "/readyz" in text
    assert '"-m", "gcs_service", "serve"' in text
