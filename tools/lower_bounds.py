"""Print pip constraints that pin every dependency of pyproject.toml to its declared lower bound.

Usage: ``python tools/lower_bounds.py [--extras dev] > lower.txt`` then
``pip install -c lower.txt -e '.[dev]'``: the install proves the lower bounds still resolve and the
tests run on them (``make lower-bounds`` does both). A requirement without a ``>=`` bound is left
free. Extras (``--extras``) are pinned as well, except the test tools' own upper-bounded pins.
"""

from __future__ import annotations

import argparse
import re
import sys
import tomllib
from pathlib import Path

_REQ = re.compile(r"^\s*([A-Za-z0-9_.\-]+)(\[[^\]]*\])?\s*(.*)$")


def lower_bound_pins(requirements: list[str]) -> list[str]:
    """``["numpy>=2.0,<2.6", "x"]`` → ``["numpy==2.0"]``: one ``name==version`` per ``>=`` bound."""
    pins = []
    for req in requirements:
        m = _REQ.match(req)
        if not m:
            raise ValueError(f"cannot read the requirement {req!r}")
        name, spec = m.group(1), m.group(3)
        lower = re.search(r">=\s*([0-9][0-9A-Za-z.\-]*)", spec)
        if lower:
            pins.append(f"{name}=={lower.group(1)}")
    return pins


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    here = Path(__file__).resolve().parents[1]
    ap.add_argument("--pyproject", default=str(here / "pyproject.toml"))
    ap.add_argument("--extras", nargs="*", default=[], help="optional-dependency groups to pin too")
    args = ap.parse_args(argv)
    project = tomllib.loads(Path(args.pyproject).read_text())["project"]
    reqs = list(project["dependencies"])
    for extra in args.extras:
        reqs += project["optional-dependencies"][extra]
    sys.stdout.write("".join(p + "\n" for p in lower_bound_pins(reqs)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
