"""The planning library's exception tree: every error it raises derives from PlanningError."""


class PlanningError(Exception):
    """Base class of every error raised by planning_core."""


class NoPathError(PlanningError):
    """The global search found no collision-free path between start and goal."""


class CorridorError(PlanningError):
    """A safe flight corridor could not be built along the path."""


class CertificateError(PlanningError):
    """A feasibility or separation certificate cannot be computed from malformed inputs."""


class InternalPlanningError(PlanningError):
    """A defect inside the planner (an unexpected exception), reported with the vehicle or
    stage it happened in instead of a traceback."""
