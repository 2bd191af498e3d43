"""Compile the planner's kernels at install time: `python -m planning_core.warmup`.

Writes the package's byte code, then builds `planning_core._kernels_aot` (numba's ahead-of-time
compiler; a C compiler needed) from the numba kernels (`planning_core._jit.KERNEL_MODULES`),
stamped with their source hash (see `planning_core._jit`), then checks it in a fresh process:
that process must load it, plan the built-in forest without importing numba, and give the same
trajectory, bit for bit, as the JIT.
If the build is impossible (no compiler), it warms numba's on-disk cache instead by planning
once, and says that the first plan of each process will still load that cache.
Progress on stderr; exit status 0 when the kernels are ready either way.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

# Exported entry points: name → (module, function, signature); every array C-contiguous (the
# Python wrappers make them so).
_OCC = "b1[:, :, ::1]"
_F1 = "f8[::1]"
_F2 = "f8[:, ::1]"
_F3 = "f8[:, :, ::1]"
_I1 = "i8[::1]"
_I3 = "i4[:, :, ::1]"
EXPORTS: dict[str, tuple[str, str, str]] = {
    "astar___astar": ("astar", "_astar",
                      f"Tuple((i8[:, ::1], i8))({_OCC}, {_I1}, {_I1}, i8[:, ::1], {_I1})"),
    "astar__supercover": ("astar", "supercover",
                          f"Tuple((i8, b1))({_OCC}, f8[::1], f8[::1], i8[:, ::1])"),
    "astar___prune": ("astar", "_prune", f"i8[::1]({_OCC}, f8[:, ::1])"),
    "corridor___prefix_sum_3d": ("corridor", "_prefix_sum_3d", f"void(b1[:, :, ::1], {_I3})"),
    "corridor___box_count": ("corridor", "_box_count", f"i8({_I3}, i8, i8, i8, i8, i8, i8)"),
    "corridor__grow_box": ("corridor", "grow_box", f"void({_I3}, {_I1}, {_I1}, {_I1}, {_I1})"),
    "occupancy___cylinder_blocks": ("occupancy", "_cylinder_blocks",
                                    f"void({_OCC}, {_F1}, {_F1}, {_F1}, {_F1}, {_F1}, {_F1}, "
                                    f"{_F2}, i8[:, ::1], f8)"),
    "minco__solve_coefficients": ("minco", "solve_coefficients",
                                  f"UniTuple({_F2}, 2)({_F2}, {_F2}, {_F2}, {_F1})"),
    "minco__jerk_cost_grad": ("minco", "jerk_cost_grad", f"f8({_F2}, {_F1}, {_F2}, {_F1}, f8)"),
    "minco__propagate_grad": ("minco", "propagate_grad",
                              f"void({_F2}, {_F2}, {_F1}, {_F2}, {_F1}, {_F2})"),
    "time_map__tau_to_T": ("time_map", "tau_to_T", f"{_F1}({_F1})"),
    "sto__sto_objective": ("sto", "sto_objective",
                           f"UniTuple(f8, 2)({_F2}, {_F1}, {_F2}, {_F2}, {_F3}, {_F2}, {_I1}, "
                           f"i8, f8, f8, f8, f8, f8, f8, f8, i8, f8, {_F2}, {_F1}, {_F1}, i8)"),
    "sto___sto_phases_flat": (
        "sto", "_sto_phases_flat",
        f"Tuple(({_F1}, f8, i8[:, ::1], b1))({_F1}, {_F1}, {_F1}, {_F2}, {_F1}, {_I1}, {_I1}, "
        f"f8, {_F2}, {_F2}, {_F3}, {_F2}, {_I1}, i8, f8, f8, f8, f8, i8, f8, {_F2}, {_F1}, "
        f"{_F1}, i8, {_I1}, {_F1}, f8, i8, f8, i8, i8, f8, f8)"),
}


def _say(msg: str) -> None:
    print(f"warmup: {msg}", file=sys.stderr, flush=True)


def build_aot(out_dir: Path | None = None) -> Path:
    """Compile EXPORTS into planning_core/_kernels_aot*.so; returns its path. Must run in a
    process with PLANNING_CORE_AOT_BUILD=1 set before planning_core is imported."""
    import importlib
    import warnings

    from planning_core import _jit

    if os.environ.get("PLANNING_CORE_AOT_BUILD") != "1":
        raise RuntimeError("build_aot needs PLANNING_CORE_AOT_BUILD=1 before importing "
                           "planning_core")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # numba.pycc's deprecation notice
        # numba ships no type information: its compiler is used through Any
        pycc: Any = importlib.import_module("numba.pycc")
        cc = pycc.CC(_jit.AOT_MODULE)
    cc.output_dir = str(out_dir or Path(_jit.__file__).resolve().parent)
    cc.verbose = False
    stamp = _jit.source_hash()
    # the stamp as a compiled constant: a function returning a literal
    namespace: dict[str, Any] = {}
    exec(f"def source_hash():\n    return {stamp}\n", namespace)
    cc.export("source_hash", "i8()")(namespace["source_hash"])
    for name, (module, func, sig) in EXPORTS.items():
        mod = importlib.import_module(f"planning_core.{module}")
        target = getattr(mod, func)
        cc.export(name, sig)(getattr(target, "py_func", target))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        cc.compile()
    found = sorted(Path(cc.output_dir).glob(f"{_jit.AOT_MODULE}*.so"))
    if not found:
        raise RuntimeError("the ahead-of-time build wrote no module")
    return found[-1]


_CHECK = """
import json, sys
from planning_core import _jit
from planning_core.mission import parse_mission
from planning_core.pipeline import plan_mission
from planning_core.scenarios import load_scenario
plan = plan_mission(parse_mission(load_scenario("forest")))
vp = plan.vehicles[0]
print(json.dumps({"aot": _jit.AOT_STATE, "numba": "numba" in sys.modules,
                  "trajectory": vp.trajectory.to_json(), "feasible": plan.feasible}))
"""


def _plan_in_child(no_aot: bool) -> dict[str, Any]:
    import json

    env = dict(os.environ)
    env.pop("PLANNING_CORE_AOT_BUILD", None)
    if no_aot:
        env["PLANNING_CORE_NO_AOT"] = "1"
    else:
        env.pop("PLANNING_CORE_NO_AOT", None)
    out = subprocess.run([sys.executable, "-c", _CHECK], env=env, capture_output=True,
                         text=True, check=False)
    if out.returncode != 0:
        raise RuntimeError(f"check plan failed: {out.stderr.strip()[-400:]}")
    result: dict[str, Any] = json.loads(out.stdout.strip().splitlines()[-1])
    return result


def compile_bytecode() -> bool:
    """Write the package's .pyc files (a process then skips compiling ~0.2 s of source, even
    where PYTHONDONTWRITEBYTECODE keeps imports from writing them); True when all compiled."""
    import compileall

    return bool(compileall.compile_dir(str(Path(__file__).resolve().parent), quiet=1))


def main() -> int:
    t0 = time.perf_counter()
    if not compile_bytecode():
        _say("some modules did not byte-compile (see above)")
    _say("planning once with numba's JIT (fills its cache; the reference plan)")
    ref = _plan_in_child(no_aot=True)
    _say(f"JIT plan done ({time.perf_counter() - t0:.0f} s); compiling the kernels ahead of "
         "time (about a minute)")
    env = dict(os.environ, PLANNING_CORE_AOT_BUILD="1")
    build = subprocess.run([sys.executable, "-c",
                            "from planning_core.warmup import build_aot; print(build_aot())"],
                           env=env, capture_output=True, text=True, check=False)
    if build.returncode != 0:
        _say("the ahead-of-time build failed (is a C compiler installed?); numba's cache is "
             "warm, but each new process still loads it on its first plan:\n"
             + build.stderr.strip()[-600:])
        return 0
    _say(f"built {build.stdout.strip()}")
    aot = _plan_in_child(no_aot=False)
    if aot["aot"] != "loaded" or aot["numba"]:
        _say(f"the built kernels were not used ({aot['aot']}, numba imported: {aot['numba']})")
        return 1
    if aot["trajectory"] != ref["trajectory"]:
        _say("the ahead-of-time kernels give a different plan from the JIT: not used")
        for so in Path(build.stdout.strip()).parent.glob("_kernels_aot*.so"):
            so.unlink()
        return 1
    _say(f"ready: ahead-of-time kernels, plan identical to the JIT's "
         f"({time.perf_counter() - t0:.0f} s in all)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
