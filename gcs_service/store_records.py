"""What the store keeps and how it reads it back: the mission record, the JSON columns, the
store's errors and the connection shape every back-end hands to the queries.

A stored JSON column always decodes to something servable: lone surrogates (stored before
intake refused them) become U+FFFD, and a column that does not decode marks the record damaged
instead of failing the read.
"""

from __future__ import annotations

import json
import logging
import re
from dataclasses import dataclass
from typing import Any, Protocol

from gcs_service.errors import GcsError

log = logging.getLogger("gcs_service.store")

# a JSON escape of a UTF-16 surrogate: only then can a stored string hold a lone one
_SURROGATE_ESCAPE = re.compile(r"\\u[dD][89a-fA-F]")

#: statuses of a mission that an instance flies (its lease covers them)
FLYING_STATUSES = ("executing", "returning", "landing")

#: the columns of `missions` that make a MissionRecord, in its order
COLUMNS = ("id, name, status, source, document, digest, idempotency_key, created_at, "
           "updated_at, attempts, error, summary, owner")


class StoreError(GcsError):
    """The database cannot be opened, or holds a schema newer than this code (503)."""

    http_status = 503


class NotOwnerError(KeyError):
    """A write refused because this instance no longer owns the mission (its lease's epoch was
    superseded: another instance took the mission over). A KeyError, so callers that skip
    vanished missions skip fenced ones too."""


class Exec(Protocol):
    """A DB-API connection (or cursor-like wrapper) taking `?` placeholders."""

    def execute(self, sql: str, args: tuple | list = ...) -> Any: ...


@dataclass(frozen=True)
class MissionRecord:
    """One row of `missions`, decoded."""

    id: str
    name: str
    status: str
    source: str
    document: dict
    digest: str
    idempotency_key: str | None
    created_at: float
    updated_at: float
    attempts: int
    error: dict | None
    summary: dict | None
    owner: str | None = None  # the instance planning or flying it

    def view(self) -> dict:
        """The public status object (HTTP `GET /v1/missions/{id}`, Zenoh status publication)."""
        return {
            "id": self.id, "name": self.name, "status": self.status, "source": self.source,
            "created_at": self.created_at, "updated_at": self.updated_at,
            "attempts": self.attempts, "error": self.error, "metrics": self.summary,
            "owner": self.owner,
        }


class UnreadableError(Exception):
    """A stored JSON column that does not decode."""


def dumps(obj: object) -> str:
    """The stored JSON form (compact; NaN refused with ValueError)."""
    return json.dumps(obj, allow_nan=False, separators=(",", ":"))


def _scrub(obj: object) -> object:
    """`obj` with every lone surrogate in its strings replaced by U+FFFD."""
    if isinstance(obj, str):
        return obj.encode("utf-16", "surrogatepass").decode("utf-16", "replace")
    if isinstance(obj, list):
        return [_scrub(v) for v in obj]
    if isinstance(obj, dict):
        return {_scrub(k): _scrub(v) for k, v in obj.items()}
    return obj


def loads(text: str | None) -> object:
    """Decode a stored JSON column so that it can always be served again: lone surrogates
    become U+FFFD; undecodable text raises UnreadableError."""
    if text is None:
        return None
    try:
        obj = json.loads(text)
    except (ValueError, RecursionError) as exc:
        raise UnreadableError(str(exc)) from None
    return _scrub(obj) if _SURROGATE_ESCAPE.search(text) else obj


def record(row: tuple) -> MissionRecord:
    """A `missions` row (the `COLUMNS`) as a MissionRecord; damaged JSON columns are replaced
    by defaults and reported in `error` (the record can still be listed and deleted)."""
    problems: list[str] = []

    def column(k: int, name: str, default: object) -> object:
        try:
            value = loads(row[k]) if row[k] else None
        except UnreadableError as exc:
            problems.append(f"{name} ({exc})")
            return default
        return value if value is not None else default

    document = column(4, "document", {})
    error = column(10, "error", None)
    summary = column(11, "summary", None)
    if problems:
        log.warning("unreadable stored columns", extra={"fields": {
            "mission_id": row[0], "columns": problems}})
        error = {"field": "document", "message": "this stored record is damaged: "
                 f"{', '.join(problems)} could not be read; delete the mission"}
    return MissionRecord(
        id=row[0], name=row[1], status=row[2], source=row[3],
        document=document if isinstance(document, dict) else {},
        digest=row[5], idempotency_key=row[6], created_at=row[7], updated_at=row[8],
        attempts=row[9], error=error if isinstance(error, dict) else None,
        summary=summary if isinstance(summary, dict) else None, owner=row[12],
    )
