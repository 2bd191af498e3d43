"""docker-compose.yml and the Dockerfile, checked against the code (no Docker engine runs here).

Every command must parse with the real command-line parsers, every GCS_* variable must be a
setting, the database volume must be where the service keeps its data, and every service has a
healthcheck.
"""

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
    assert set(services) >= {"zenohd", "gcs", "planner", "fleet"}
    assert services["zenohd"]["image"].startswith("eclipse/zenoh")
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
    connect = argv[argv.index("--zenoh-connect") + 1]
    assert connect.startswith("tcp/zenohd:")
    assert "7447:7447" in " ".join(compose["services"]["zenohd"]["ports"])
    # bound beyond loopback, the service needs a token: compose must insist on one
    assert "0.0.0.0" in argv and "GCS_API_TOKEN" in gcs["environment"]
    assert ":?" in gcs["environment"]["GCS_API_TOKEN"]


def test_environment_names_are_settings(compose):
    fields = set(Settings.model_fields)
    for name in ("gcs", "planner"):
        for key in compose["services"][name].get("environment", {}):
            assert key.startswith("GCS_")
            assert key[4:].lower() in fields, f"{name}: {key} is not a setting"


def test_planner_and_fleet_commands_parse(compose):
    planner = compose["services"]["planner"]["command"]
    args = build_parser().parse_args(_python_module_args(planner, "gcs_service"))
    assert args.command == "worker"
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
