"""Built-in missions: deterministic generators, and the committed JSON files they wrote."""

from __future__ import annotations

import json
from collections.abc import Callable
from typing import Any

from planning_core.scenarios.bench_maps import (
    bug_trap,
    forest_dense,
    forest_dense2,
    forest_sparse,
    window,
)
from planning_core.scenarios.generators import (
    crossing,
    forest,
    narrow_passage,
    swap,
    wall_gap,
)

GENERATORS: dict[str, Callable[..., dict[str, Any]]] = {
    "forest": forest,
    "narrow_passage": narrow_passage,
    "wall_gap": wall_gap,
    "swap": swap,
    "crossing": crossing,
    # bench maps of issue 14 (one vehicle each)
    "forest_sparse": forest_sparse,
    "forest_dense": forest_dense,
    "forest_dense2": forest_dense2,
    "window": window,
    "bug_trap": bug_trap,
}


def scenario_names() -> list[str]:
    """Names accepted by `scenario`."""
    return sorted(GENERATORS)


def load_scenario(name: str, **kwargs: int) -> dict[str, Any]:
    """The mission document of a built-in scenario (the committed file when one exists)."""
    if name not in GENERATORS:
        raise KeyError(f"unknown scenario {name!r}; choose from {', '.join(scenario_names())}")
    if not kwargs:
        from importlib import resources  # here: it imports tempfile and shutil (~15 ms)

        ref = resources.files("planning_core.scenarios").joinpath(f"{name}.json")
        if ref.is_file():
            doc: dict[str, Any] = json.loads(ref.read_text(encoding="utf-8"))
            return doc
    return GENERATORS[name](**kwargs)
