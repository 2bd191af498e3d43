"""Mission files (`load_mission`: JSON, its errors with the line) and fuzzed documents and files:
only a `MissionError`, never anything else."""

from __future__ import annotations

import json
import math
import tempfile
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from planning_core.mission import (
    Mission,
    MissionError,
    load_mission,
    parse_mission,
)
from tests.planning_core.mission_docs import (
    Path_,
    _get,
    valid_doc,
)

# ---------------------------------------------------------------- files


def test_load_mission_valid_file(tmp_path: Path) -> None:
    f = tmp_path / "m.json"
    f.write_text(json.dumps(valid_doc(), indent=2), encoding="utf-8")
    assert load_mission(f).vehicles == parse_mission(valid_doc()).vehicles
    assert load_mission(str(f)).name == "test-mission"


@pytest.mark.parametrize(
    ("content", "match"),
    [
        (b'{"schema": "corridor-gcs/mission/v1",', "not valid JSON"),
        (b"{'schema': 1}", "not valid JSON"),
        (b"", "not valid JSON"),
        (b"\xff\xfe{}", "not UTF-8"),
        (b"[" * 100_000 + b"]" * 100_000, "not valid JSON"),
    ],
    ids=["truncated", "single-quotes", "empty", "binary", "deeply-nested"],
)
def test_malformed_json_file(tmp_path: Path, content: bytes, match: str) -> None:
    f = tmp_path / "m.json"
    f.write_bytes(content)
    with pytest.raises(MissionError) as info:
        load_mission(f)
    assert info.value.field == ""
    assert match in str(info.value)
    assert str(f) in str(info.value)


def test_malformed_json_names_the_line(tmp_path: Path) -> None:
    f = tmp_path / "m.json"
    f.write_text('{\n "schema": "corridor-gcs/mission/v1",\n "map": {,\n}', encoding="utf-8")
    with pytest.raises(MissionError, match="line 3"):
        load_mission(f)


def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(MissionError) as info:
        load_mission(tmp_path / "nope.json")
    assert info.value.field == ""
    assert "cannot read mission file" in str(info.value) and "nope.json" in str(info.value)


def test_directory_instead_of_file(tmp_path: Path) -> None:
    with pytest.raises(MissionError, match="cannot read mission file"):
        load_mission(tmp_path)


@pytest.mark.parametrize("text", ["[1, 2]", '"mission"', "null", "3"])
def test_non_object_top_level_file(tmp_path: Path, text: str) -> None:
    f = tmp_path / "m.json"
    f.write_text(text, encoding="utf-8")
    with pytest.raises(MissionError, match="expected an object"):
        load_mission(f)


# ---------------------------------------------------------------- fuzzing

_floats = st.one_of(
    st.floats(min_value=-1e6, max_value=1e6),
    st.sampled_from([math.nan, math.inf, -math.inf, 0.0, -0.0, 1e-300]),
)
_leaves = st.one_of(
    st.none(), st.booleans(), st.integers(-10, 60), st.integers(), _floats,
    st.text(max_size=6), st.sampled_from(["box", "cylinder", "sphere", "sto", "l1", "px4"]),
)
_json = st.recursive(
    _leaves,
    lambda inner: st.one_of(
        st.lists(inner, max_size=4),
        st.dictionaries(st.sampled_from(["type", "min", "max", "id", "x", "points"]), inner,
                        max_size=3),
    ),
    max_leaves=8,
)


def _containers(doc: Any, path: Path_ = ()) -> list[Path_]:
    out: list[Path_] = []
    if isinstance(doc, dict | list):
        out.append(path)
        items = doc.items() if isinstance(doc, dict) else enumerate(doc)
        for k, v in items:
            out.extend(_containers(v, (*path, k)))
    return out


def _mutate(data: st.DataObject, doc: dict) -> dict:
    paths = _containers(doc)
    path = data.draw(st.sampled_from(paths))
    node = _get(doc, path)
    action = data.draw(st.sampled_from(["replace", "delete", "insert", "numeric"]))
    keys = list(node) if isinstance(node, dict) else list(range(len(node)))
    if action == "insert" or not keys:
        if isinstance(node, dict):
            node[data.draw(st.text(max_size=8))] = data.draw(_json)
        else:
            node.insert(data.draw(st.integers(0, len(node))), data.draw(_json))
        return doc
    key = data.draw(st.sampled_from(keys))
    if action == "delete":
        del node[key]
    elif action == "numeric":
        node[key] = data.draw(_floats | st.integers(-100, 100) | st.just(10**400))
    else:
        node[key] = data.draw(_json)
    return doc


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data(), n=st.integers(1, 4))
def test_fuzzed_documents_raise_only_mission_error(data: st.DataObject, n: int) -> None:
    doc = valid_doc()
    for _ in range(n):
        doc = _mutate(data, doc)
    try:
        m = parse_mission(doc)
    except MissionError as exc:
        assert isinstance(exc.field, str)
        assert str(exc)
    else:
        assert isinstance(m, Mission)


@settings(max_examples=150, deadline=None)
@given(content=st.one_of(
    st.binary(max_size=80),
    st.builds(lambda d: json.dumps(d).encode(), _json),
    st.builds(lambda cut: json.dumps(valid_doc()).encode()[:cut], st.integers(0, 1500)),
))
def test_fuzzed_files_raise_only_mission_error(content: bytes) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        f = Path(tmp) / "m.json"
        f.write_bytes(content)
        try:
            m = load_mission(f)
        except MissionError as exc:
            assert str(exc)
        else:
            assert isinstance(m, Mission)
