"""The bench maps of issue 14 stay the maps they were when measured (one builder per shape)."""

import hashlib
import json

import pytest

from planning_core.scenarios import bench_maps, load_scenario

# sha256 of each map's document (json.dumps, sorted keys) as first written by the separate
# builders: the parametrised builders must reproduce them exactly
DIGESTS = {
    "forest_sparse": "b1cfba3d05036fc1d68edf46e06949e06c8d3e241a7c7b98377e2273fd0ea5a3",
    "forest_dense": "afd4bd956cc52dd46c448b1561b2693ef0ea2b56681402d706ba067acf27636a",
    "forest_dense2": "f0d129dbc3d841fdaa2ac3f36d68edcd913b7bced0ebbf8058def8ca59a11134",
    "window": "46ba4ed5ccf822710dd4cdd196246361b8173ae2db981df2bae8fb37839e0b2f",
    "bug_trap": "9728506d868d365c7e2d83d028d75351537ba5b11d955062b5838dc1a43a5402",
}


def _digest(doc):
    return hashlib.sha256(json.dumps(doc, sort_keys=True).encode()).hexdigest()


@pytest.mark.parametrize("name", sorted(DIGESTS))
def test_bench_map_is_unchanged(name):
    assert _digest(load_scenario(name)) == DIGESTS[name]


def test_the_dense_forests_are_one_builder_with_other_parameters():
    a = bench_maps.forest_map("forest-dense", 30.0, 160, 24, 0.15, 0.3, 1.0)
    assert _digest(a) == DIGESTS["forest_dense"]
    b = bench_maps.forest_dense2()
    assert len(b["map"]["obstacles"]) == 200
    assert a["map"]["bounds"] == b["map"]["bounds"]

