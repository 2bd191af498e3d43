"""The service's error tree and the one place that maps errors to HTTP codes and Zenoh replies.

Every error the service raises on purpose derives from `GcsError`, whose `http_status` says what
a request that meets it answers (`ServiceError` per instance; `StoreError` 503, `LinkError` 502,
`FencedError` and `AbortError` 409, a planner worker's death 500) and whose `field` names the
field or vehicle at fault. Every error a user sees has one JSON shape:
`{"error": {"field": str | None, "message": str}}`. planning_core errors become 422 with the
field they carry; anything else is a 500 that leaks no stack trace.
"""

from __future__ import annotations

from dataclasses import dataclass

from planning_core.errors import PlanningError


class GcsError(Exception):
    """Root of the service's errors: `http_status` (class-wide) and `field` (None: no field)."""

    http_status = 500
    field: str | None = None


class ServiceError(GcsError):
    """An error with an HTTP status, the field at fault (or None) and a user-facing message."""

    def __init__(self, status: int, message: str, field: str | None = None) -> None:
        super().__init__(message)
        self.status = self.http_status = status
        self.field = field
        self.message = message

    def body(self) -> dict:
        """The wire form `{"error": {"field", "message"}}`."""
        return error_body(self.field, self.message)


@dataclass(frozen=True)
class ErrorInfo:
    """An error as stored with a mission and sent on the wire."""

    field: str | None
    message: str

    def to_json(self) -> dict:
        return {"field": self.field, "message": self.message}


def printable(text: str) -> str:
    """`text` with anything UTF-8 cannot carry (a lone surrogate) written as a backslash escape."""
    return text.encode("utf-8", "backslashreplace").decode("utf-8")


def error_body(field: str | None, message: str) -> dict:
    """The one error shape of the service (always encodable, whatever the user sent)."""
    return {"error": {"field": None if field is None else printable(field),
                      "message": printable(message)}}


def planning_error_info(exc: BaseException) -> ErrorInfo:
    """The field and message of a planning_core error (or of an unexpected exception): the
    error carries its field (`PlanningError.field`); nothing is parsed out of the text."""
    if isinstance(exc, PlanningError):
        return ErrorInfo(exc.field or None, str(exc))
    return ErrorInfo(None, f"internal planner error ({type(exc).__name__}); see the service log")


def to_service_error(exc: BaseException) -> ServiceError:
    """Map any error to a ServiceError: the single mapping of errors to HTTP status codes."""
    if isinstance(exc, ServiceError):
        return exc
    if isinstance(exc, GcsError):
        return ServiceError(exc.http_status, str(exc), exc.field)
    if isinstance(exc, PlanningError):
        info = planning_error_info(exc)
        return ServiceError(422, info.message, info.field)
    return ServiceError(500, "internal error; see the service log")
