"""The repository documents itself: a fresh clone's README and docs/ need no file outside the
repository, every local link resolves, the published JSON Schema is the validator's own, every
setting is in docs/service.md's table, and the licence matches pyproject.toml."""

from __future__ import annotations

import json
import re
import tomllib
from pathlib import Path

import pytest

from gcs_service.mission_schema import mission_json_schema
from gcs_service.settings import Settings
from planning_core.scenarios import load_scenario, scenario_names

ROOT = Path(__file__).resolve().parents[2]
DOCS = ["README.md", *sorted(str(p.relative_to(ROOT)) for p in (ROOT / "docs").glob("*.md"))]
REGENERATE = (".venv/bin/python -c \"import json; from gcs_service.mission_schema import "
              "mission_json_schema as m; from gcs_service.settings import Settings as S; s = S(); "
              "print(json.dumps(m(s.max_vehicles, s.max_obstacles), indent=1, "
              "ensure_ascii=False))\" > docs/mission.schema.json")


@pytest.mark.parametrize("name", DOCS)
def test_no_file_outside_the_repository(name: str) -> None:
    text = (ROOT / name).read_text(encoding="utf-8")
    assert "../shared" not in text, f"{name} points outside the repository"
    assert "CONTRACTS.md" not in text and "seed-thesis" not in text, name
    for target in re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", text):  # markdown links
        if "://" in target:
            continue
        path = (ROOT / name).parent / target
        assert path.exists(), f"{name}: link to {target} does not resolve"


def test_published_schema_is_the_validators_and_accepts_the_scenarios() -> None:
    s = Settings()
    published = json.loads((ROOT / "docs" / "mission.schema.json").read_text(encoding="utf-8"))
    assert published == json.loads(json.dumps(mission_json_schema(s.max_vehicles,
                                                                  s.max_obstacles))), \
        f"docs/mission.schema.json is out of date; regenerate it: {REGENERATE}"
    jsonschema_rs = pytest.importorskip("jsonschema_rs")
    validator = jsonschema_rs.validator_for(published)
    for name in scenario_names():  # as the service receives them: JSON
        assert validator.is_valid(json.loads(json.dumps(load_scenario(name)))), name
    bad = load_scenario("narrow_passage")
    bad["vehicles"][0]["colour"] = "red"  # unknown fields are refused
    assert not validator.is_valid(bad)


def test_every_setting_is_in_the_service_table() -> None:
    table = (ROOT / "docs" / "service.md").read_text(encoding="utf-8")
    missing = [f"GCS_{k.upper()}" for k in Settings.model_fields
               if f"`GCS_{k.upper()}`" not in table]
    assert not missing, f"docs/service.md's settings table lacks {missing}"
    for stale in ("empty for now", "until an execution backend is installed"):
        assert stale not in table


def test_licence_and_console_command() -> None:
    meta = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))["project"]
    assert meta["license"] == "MIT"
    assert (ROOT / "LICENSE").read_text(encoding="utf-8").startswith("MIT License")
    assert meta["scripts"]["corridor-gcs"] == "corridor_gcs.cli:main"
