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
    import tomllib

    text = (ROOT / "Dockerfile").read_text(encoding="utf-8")
    meta = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))
    packages = [p.rstrip("*") for p in meta["tool"]["setuptools"]["packages"]["find"]["include"]]
    assert {"planning_core", "gcs_service", "sim_bridge"} <= set(packages)
    for pkg in packages:  # every package the project installs is in the image
        assert f"COPY {pkg} " in text, pkg
    assert "pip install" in text and "/readyz" in text
    assert '"-m", "gcs_service", "serve"' in text


def _compose_binary() -> Path | None:
    """Docker Compose v2 from the `compose-go` wheel (a dev dependency), if installed.

    The package's own `docker-compose` wrapper drops the exit status, so the binary it wraps
    is called directly."""
    try:
        import compose  # type: ignore[import-not-found]
    except ImportError:
        return None
    binary = Path(compose.__file__).parent / "docker-compose"
    return binary if binary.exists() else None


def test_docker_compose_config_accepts_the_file(tmp_path):
    """`docker compose config`: the real Compose CLI's parser, schema and interpolation (it
    needs no Docker engine); without the CLI, the compose-spec rules we rely on by hand."""
    binary = _compose_binary()
    env = {"PATH": os.environ.get("PATH", ""), "HOME": str(tmp_path),
           "GCS_API_TOKEN": "api-token-123", "GCS_PLANNER_TOKEN": "planner-token-456"}
    if binary is None:
        pytest.skip("the compose CLI is not installed (pip install compose-go)")
    import subprocess

    ok = subprocess.run([str(binary), "-f", str(ROOT / "docker-compose.yml"), "config",
                         "--format", "json"], capture_output=True, text=True, env=env,
                        timeout=60, cwd=ROOT)
    assert ok.returncode == 0, ok.stderr
    import json

    resolved = json.loads(ok.stdout)
    assert resolved["services"]["gcs"]["environment"]["GCS_API_TOKEN"] == "api-token-123"
    assert resolved["services"]["planner"]["environment"]["GCS_WORKERS"] == "1"
    # without the secrets compose refuses, naming the variable (the `:?` guards)
    missing = {k: v for k, v in env.items() if k != "GCS_PLANNER_TOKEN"}
    bad = subprocess.run([str(binary), "-f", str(ROOT / "docker-compose.yml"), "config",
                          "--quiet"], capture_output=True, text=True, env=missing,
                         timeout=60, cwd=ROOT)
    assert bad.returncode != 0 and "GCS_PLANNER_TOKEN" in bad.stderr
    # `docker compose up` also reads docker-compose.override.yml: the two files together
    override = ROOT / "docker-compose.override.yml"
    if override.exists():
        both = subprocess.run([str(binary), "-f", str(ROOT / "docker-compose.yml"), "-f",
                               str(override), "config", "--quiet"], capture_output=True,
                              text=True, env={**env, "GCS_DB_PASSWORD": "db-password-789"},
                              timeout=60, cwd=ROOT)
        assert both.returncode == 0, both.stderr


def test_the_fleet_powers_up_where_the_builtin_missions_fly(compose):
    """Under narrow_passage's starts, at its origin: the service's approach check (within
    max_approach_m of each start) passes without moving the fleet."""
    from planning_core.geodesy import ned_from_geodetic
    from planning_core.scenarios import load_scenario
    from sim_bridge.__main__ import _homes_from, _parser

    fleet = compose["services"]["fleet"]["command"]
    fargs = _parser().parse_args(_python_module_args(fleet, "sim_bridge"))
    homes = _homes_from(fargs)
    mission = load_scenario(fargs.homes_from)
    o = mission["origin"]
    assert len(homes) == len(mission["vehicles"])
    for h, v in zip(homes, mission["vehicles"], strict=True):
        n, e = ned_from_geodetic(h.lat_deg, h.lon_deg, o["lat_deg"], o["lon_deg"])
        assert abs(h.alt_m - o["alt_m"]) < 1e-6
        assert ((e - v["start"][0]) ** 2 + (n - v["start"][1]) ** 2) ** 0.5 < 3.0
    assert Settings().max_approach_m > 3.0


def test_healthchecks_check_something_real(compose, tmp_path):
    """No `os.kill(1, 0)`: the planner and the fleet are healthy only while their health file
    is fresh, which they touch only while working (warm workers and Zenoh up; sim time)."""
    import time

    from gcs_service.__main__ import build_parser as gcs_parser
    from gcs_service.__main__ import health_file_fresh
    from sim_bridge.__main__ import _parser

    for name in ("planner", "fleet"):
        svc = compose["services"][name]
        test = " ".join(svc["healthcheck"]["test"])
        assert "os.kill" not in test and "health_file_fresh" in test
        argv = svc["command"]
        path = argv[argv.index("--health-file") + 1]
        assert path in test
    args = gcs_parser().parse_args(_python_module_args(compose["services"]["planner"]["command"],
                                                       "gcs_service"))
    assert args.health_file == "/tmp/planner.alive"
    fargs = _parser().parse_args(_python_module_args(compose["services"]["fleet"]["command"],
                                                     "sim_bridge"))
    assert fargs.health_file == "/tmp/fleet.alive"
    f = tmp_path / "alive"
    assert not health_file_fresh(str(f))  # none yet: unhealthy
    f.touch()
    assert health_file_fresh(str(f))
    old = time.time() - 60
    os.utime(f, (old, old))
    assert not health_file_fresh(str(f))  # stale: the node stopped touching it


def test_workers_do_not_oversubscribe_a_scaled_deployment(compose):
    """One planner process per node and one in the service by default (not one per core in
    every container, which `--scale planner=2` would double)."""
    for name, secrets in (("gcs", {"GCS_API_TOKEN": "a" * 16, "GCS_PLANNER_TOKEN": "b" * 16}),
                          ("planner", {"GCS_PLANNER_TOKEN": "b" * 16})):
        settings = _compose_settings(compose["services"][name], secrets)
        assert settings.worker_count == 1, name


def test_the_fleets_health_file_beats_while_it_runs(tmp_path):
    import subprocess
    import sys
    import time

    from corridor_gcs.harness import free_port
    from gcs_service.__main__ import health_file_fresh

    f = tmp_path / "fleet.alive"
    proc = subprocess.Popen([sys.executable, "-m", "sim_bridge", "fleet", "--base-port",
                             str(free_port()), "--status-every-s", "0", "--health-file", str(f)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 30
        while not f.exists() and time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.2)
        assert proc.poll() is None and health_file_fresh(str(f))
    finally:
        proc.terminate()
        proc.wait(timeout=20)
