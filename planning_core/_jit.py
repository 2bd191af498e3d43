"""Compiled kernels: ahead of time (built once at install) or numba's JIT.

The numeric kernels of `astar`, `corridor`, `lbfgs`, `minco`, `occupancy`, `sto`, `sto_penalty`
and `time_map` are written for numba.
`python -m planning_core.warmup` (the Makefile's install step runs it) compiles them ahead of
time into the extension module `planning_core._kernels_aot`, stamped with a hash of those
source files. When that module is present and its stamp matches the sources, the kernels run
from it and numba is never imported: no JIT start-up (type-context refresh, cache loading) in a
fresh process, and the first plan is as fast as a warm one. Otherwise the kernels are numba
`njit(cache=True)` functions, and a one-line notice (logging, once per process) says so.

Both paths run the same numba lowering of the same code without fast-math, so their results
are bit-identical (and independent of the BLAS kernels: no kernel calls BLAS).
"""

from __future__ import annotations

import os
import zlib
from collections.abc import Callable
from pathlib import Path
from types import ModuleType
from typing import Any

KERNEL_MODULES = ("astar", "corridor", "lbfgs", "minco", "occupancy", "sto", "sto_penalty",
                  "time_map")
AOT_MODULE = "_kernels_aot"
_BUILDING = os.environ.get("PLANNING_CORE_AOT_BUILD") == "1"
_DISABLED = os.environ.get("PLANNING_CORE_NO_AOT") == "1"


def source_hash() -> int:
    """A 60-bit stamp of the kernel modules' source text (what the AOT module was built from):
    CRC-32 and Adler-32 of the sources (zlib: importing hashlib and OpenSSL cost every process
    a few ms; the stamp only tells an edited source from the built one)."""
    here = Path(__file__).resolve().parent
    data = b"".join((here / f"{name}.py").read_bytes() for name in KERNEL_MODULES)
    return (zlib.crc32(data) << 28) ^ zlib.adler32(data)


def _load() -> tuple[ModuleType | None, str]:
    if _BUILDING:
        return None, "building"
    if _DISABLED:
        return None, "disabled by PLANNING_CORE_NO_AOT=1"
    try:
        from planning_core import _kernels_aot as mod  # type: ignore[attr-defined]
    except ImportError:
        return None, "not built"
    if int(mod.source_hash()) != source_hash():
        return None, "stale (the kernel sources changed since the build)"
    return mod, "loaded"


AOT, AOT_STATE = _load()
if AOT is None and not _BUILDING:
    import logging  # only for this notice (importing it cost every process ~3 ms)

    logging.getLogger("planning_core").warning(
        "planning_core: ahead-of-time kernels %s; numba compiles them on first use (or loads "
        "its cache): run `python -m planning_core.warmup` to build them", AOT_STATE)


Function = Callable[..., Any]  # a kernel: numba's dispatcher, the AOT entry point or plain Python


def njit(**options: Any) -> Callable[[Function], Function]:
    """`numba.njit(**options)`; with the AOT kernels loaded, the plain function (numba is not
    imported, and `kernel` supplies the compiled entry points)."""
    if AOT is not None:
        return lambda f: f
    import numba

    decorate: Callable[[Function], Function] = numba.njit(**options)
    return decorate


def kernel(name: str, jitted: Function) -> Function:
    """The AOT entry point `name` when the AOT kernels are loaded, else `jitted`."""
    entry: Function = getattr(AOT, name) if AOT is not None else jitted
    return entry
