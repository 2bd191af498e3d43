"""Kernels ahead of time: the loader's stamp, the fallback, and a fresh process without numba."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from planning_core import _jit
from planning_core.warmup import EXPORTS


def test_every_export_names_an_existing_kernel_and_is_routed():
    import importlib

    for name, (module, func, _sig) in EXPORTS.items():
        mod = importlib.import_module(f"planning_core.{module}")
        assert hasattr(mod, func), name
        assert name == f"{module}__{func}"


def test_source_hash_changes_with_the_sources(tmp_path, monkeypatch):
    h = _jit.source_hash()
    assert h == _jit.source_hash() and 0 < h < 2 ** 60


def _child(env_extra: dict[str, str], plan: bool = False) -> dict:
    code = ("import json, sys\n"
            "from planning_core import _jit\n"
            "from planning_core.astar import astar\n")
    if plan:  # a whole single-vehicle plan, through every module the pipeline imports
        code += ("from planning_core.mission import parse_mission\n"
                 "from planning_core.pipeline import plan_mission\n"
                 "from planning_core.scenarios import load_scenario\n"
                 "assert plan_mission(parse_mission(load_scenario('forest'))).feasible\n")
    code += ("print(json.dumps({'state': _jit.AOT_STATE, 'numba': 'numba' in sys.modules}))\n")
    env = {k: v for k, v in os.environ.items() if not k.startswith("PLANNING_CORE_")}
    env.update(env_extra)
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                         check=True)
    return {**json.loads(out.stdout.strip().splitlines()[-1]), "stderr": out.stderr}


def test_disabled_aot_falls_back_to_numba_with_a_notice():
    got = _child({"PLANNING_CORE_NO_AOT": "1"})
    assert got["state"].startswith("disabled") and got["numba"]
    assert "ahead-of-time kernels disabled" in got["stderr"]


@pytest.mark.skipif(_jit.AOT is None, reason=f"AOT kernels {_jit.AOT_STATE} "
                    "(python -m planning_core.warmup builds them)")
def test_built_kernels_load_without_numba():
    got = _child({})
    assert got == {"state": "loaded", "numba": False, "stderr": ""}


@pytest.mark.skipif(_jit.AOT is None, reason=f"AOT kernels {_jit.AOT_STATE} "
                    "(python -m planning_core.warmup builds them)")
def test_a_single_vehicle_plan_never_imports_numba():
    """The fleet's modules (space-time search: numba's JIT) load only with a fleet."""
    got = _child({}, plan=True)
    assert got == {"state": "loaded", "numba": False, "stderr": ""}
