"""Typed readers of a mission document's fields, each raising `MissionError` naming the field.

`where` is the field's path in the document (``vehicles[2].goal``; "" for the document
itself); the readers return plain Python values (floats, ints, strings, tuples).
"""

from __future__ import annotations

import math
from typing import Any

from planning_core.errors import PlanningError


class MissionError(PlanningError):
    """A mission document is malformed or cannot be planned; `field` names the culprit."""

    def __init__(self, field_path: str, message: str) -> None:
        super().__init__(message, field=field_path)  # "" is the document itself


def type_name(value: Any) -> str:
    """The JSON-ish name of ``value``'s type, for messages ("null", "str", ...)."""
    return "null" if value is None else type(value).__name__


def check_object(value: Any, where: str, required: set[str], optional: set[str]
                 ) -> dict[str, Any]:
    """``value`` as an object holding every ``required`` key and no key outside both sets."""
    if not isinstance(value, dict):
        raise MissionError(where, f"expected an object, got {type_name(value)}")
    for key in sorted(required):
        if key not in value:
            raise MissionError(f"{where}.{key}" if where else key, "missing required field")
    for key in value:
        if key not in required and key not in optional:
            raise MissionError(f"{where}.{key}" if where else key, "unknown field")
    return value


def read_number(value: Any, where: str, positive: bool = False, nonneg: bool = False) -> float:
    """A finite number (optionally > 0 or ≥ 0) as a float."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise MissionError(where, f"expected a number, got {type_name(value)}")
    try:
        x = float(value)
    except OverflowError:
        raise MissionError(where, "must be finite (number too large)") from None
    if not math.isfinite(x):
        raise MissionError(where, "must be finite (no NaN or infinity)")
    if positive and x <= 0:
        raise MissionError(where, f"must be positive, got {x:g}")
    if nonneg and x < 0:
        raise MissionError(where, f"must be non-negative, got {x:g}")
    return x


def read_int(value: Any, where: str, minimum: int | None = None) -> int:
    """An integer (not a bool), at least ``minimum`` when given."""
    if isinstance(value, bool) or not isinstance(value, int):
        raise MissionError(where, f"expected an integer, got {type_name(value)}")
    if minimum is not None and value < minimum:
        raise MissionError(where, f"must be at least {minimum}, got {value}")
    return int(value)


def read_str(value: Any, where: str, choices: tuple[str, ...] | None = None) -> str:
    """A string, one of ``choices`` when given."""
    if not isinstance(value, str):
        raise MissionError(where, f"expected a string, got {type_name(value)}")
    if choices is not None and value not in choices:
        raise MissionError(where, f"must be one of {', '.join(choices)}; got {value!r}")
    return value


def read_vec(value: Any, where: str, n: int = 3) -> tuple[float, ...]:
    """A list of ``n`` finite numbers as a tuple of floats."""
    if not isinstance(value, list | tuple) or len(value) != n:
        raise MissionError(where, f"expected a list of {n} numbers")
    return tuple(read_number(v, f"{where}[{k}]") for k, v in enumerate(value))
