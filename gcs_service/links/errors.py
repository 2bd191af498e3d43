"""The links' errors: one branch of the service's `GcsError` tree (502: the vehicle is the
upstream)."""

from __future__ import annotations

from gcs_service.errors import GcsError


class LinkError(GcsError):
    """A link problem: cannot open, not connected (502: the vehicle is the upstream)."""

    http_status = 502


class CommandRefusedError(LinkError):
    """A command the vehicle refused (``result`` = MAV_RESULT) or never acknowledged (None)."""

    def __init__(self, vehicle: str, command: str, result: int | None, detail: str = "") -> None:
        what = "no COMMAND_ACK" if result is None else f"MAV_RESULT {result}"
        super().__init__(f"{vehicle}: {command} refused ({what}){': ' + detail if detail else ''}")
        self.vehicle, self.command, self.result = vehicle, command, result


class ParamError(LinkError):
    """A firmware parameter that could not be read or set (``name``; ``reason`` says why:
    no PARAM_VALUE answer, an unknown name, a value the vehicle did not take)."""

    def __init__(self, vehicle: str, name: str, reason: str) -> None:
        super().__init__(f"{vehicle}: parameter {name}: {reason}")
        self.vehicle, self.name, self.reason = vehicle, name, reason
