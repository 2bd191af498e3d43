"""docker-compose.override.yml (several stations on PostgreSQL), checked against the code."""

from pathlib import Path

import yaml

from gcs_service.__main__ import build_parser
from gcs_service.settings import Settings
from gcs_service.store import parse_database_url
from tests.gcs_service.test_compose import _compose_settings

ROOT = Path(__file__).resolve().parents[2]


def test_the_override_adds_postgres_and_a_second_station_on_it() -> None:
    base = yaml.safe_load((ROOT / "docker-compose.yml").read_text(encoding="utf-8"))
    over = yaml.safe_load((ROOT / "docker-compose.override.yml").read_text(encoding="utf-8"))
    services = over["services"]
    assert set(services) == {"postgres", "gcs", "gcs2"}
    for name in ("postgres", "gcs2"):
        assert "test" in services[name]["healthcheck"], name
    assert "pg_isready" in services["postgres"]["healthcheck"]["test"]
    secrets = {"GCS_API_TOKEN": "api-token-123", "GCS_PLANNER_TOKEN": "planner-token-456",
               "GCS_DB_PASSWORD": "db-password-789"}
    urls = []
    for name in ("gcs", "gcs2"):
        svc = {**base["services"].get(name, {}), **services[name]}
        svc["environment"] = {**base["services"].get(name, {}).get("environment", {}),
                              **services[name]["environment"]}
        for var in svc["environment"]:
            assert var[4:].lower() in Settings.model_fields, var
        url = svc["environment"]["GCS_DATABASE_URL"].replace(
            "${GCS_DB_PASSWORD:?set GCS_DB_PASSWORD}", secrets["GCS_DB_PASSWORD"])
        assert parse_database_url(url, Path("/data")) == (
            "postgresql", "postgresql://gcs:db-password-789@postgres:5432/gcs")
        urls.append(url)
        assert svc["depends_on"]["postgres"]["condition"] == "service_healthy"
        args = build_parser().parse_args(svc["command"][3:])
        assert args.command == "serve"
        settings = _compose_settings({**svc, "environment": {
            k: v for k, v in svc["environment"].items() if k != "GCS_DATABASE_URL"}}, secrets)
        assert settings.exposure_problem() is None, name
    assert urls[0] == urls[1]  # one database, one airspace
    gcs2 = services["gcs2"]["command"]
    assert gcs2[gcs2.index("--instance") + 1] == "gcs2"
    assert "pg-data" in over["volumes"]
