"""The planning library's exception tree: every error it raises derives from PlanningError.

Every error carries the mission field at fault (`field`, e.g. "vehicles[1]" or
"map.resolution_m") and the vehicle (`vehicle`, its id) when it knows them, so a caller never
parses the message for them; `str(exc)` puts them in front of the reason, as a user reads it.
"""

from __future__ import annotations

from typing import TypeVar

_E = TypeVar("_E", bound="PlanningError")


def _rebuild(cls: type[_E], reason: str, field: str | None, vehicle: str | None) -> _E:
    """Unpickle any PlanningError (errors cross the planner's worker processes)."""
    exc = cls.__new__(cls)
    PlanningError.__init__(exc, reason, field=field, vehicle=vehicle)
    return exc


class PlanningError(Exception):
    """Base class of every error raised by planning_core.

    reason: what went wrong; field: the mission field at fault or None; vehicle: the vehicle's
    id or None. The message is "field (vehicle): reason" with the parts that are known.
    """

    def __init__(self, reason: str = "", *, field: str | None = None,
                 vehicle: str | None = None) -> None:
        self.reason = reason
        self.field = field
        self.vehicle = vehicle
        where = self.field or ""
        if vehicle is not None:
            where = f"{where} ({vehicle})" if where else vehicle
        super().__init__(f"{where}: {reason}" if where else reason)

    def located(self: _E, field: str, vehicle: str | None = None) -> _E:
        """The same error (same class) placed at `field` / `vehicle`; its own text, field
        included, becomes the reason."""
        exc = type(self).__new__(type(self))
        PlanningError.__init__(exc, str(self), field=field, vehicle=vehicle)
        return exc

    def __reduce__(self) -> tuple[object, ...]:
        return (_rebuild, (type(self), self.reason, self.field, self.vehicle))


class NoPathError(PlanningError):
    """The global search found no collision-free path between start and goal."""


class CorridorError(PlanningError):
    """A safe flight corridor could not be built along the path."""


class CertificateError(PlanningError):
    """A feasibility or separation certificate cannot be computed from malformed inputs."""


class InternalPlanningError(PlanningError):
    """A defect inside the planner (an unexpected exception), reported with the vehicle or
    stage it happened in instead of a traceback."""
