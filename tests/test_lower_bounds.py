"""`tools/lower_bounds.py`: every dependency has a lower bound, and the pins are those bounds."""

from __future__ import annotations

import importlib.util
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _tool():
    spec = importlib.util.spec_from_file_location("lower_bounds", ROOT / "tools/lower_bounds.py")
    assert spec and spec.loader
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_pins_read_the_lower_bound_and_ignore_upper_bounds_and_extras():
    pins = _tool().lower_bound_pins(["numpy>=2.0,<2.6", "psycopg[binary]>=3.2.1", "free", "a<2"])
    assert pins == ["numpy==2.0", "psycopg==3.2.1"]


def test_every_runtime_dependency_has_a_lower_bound_to_check():
    deps = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["dependencies"]
    pins = _tool().lower_bound_pins(deps)
    assert len(pins) == len(deps), "a dependency without a >= bound escapes `make lower-bounds`"
