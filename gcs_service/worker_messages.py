"""The messages between the service and its planner worker processes (`gcs_service.jobs`).

Small frozen dataclasses, pickled across the process boundary over a `multiprocessing` pipe:

    worker → service   WorkerReady            once, after the warm-up
    service → worker   PlanRequest | StopWorker
    worker → service   PlanDone | PlanFailed  one per PlanRequest, with its job id

Imported by the spawned workers: keep its imports light.
"""

from __future__ import annotations

from dataclasses import dataclass

from gcs_service.errors import ErrorInfo


@dataclass(frozen=True)
class WorkerReady:
    """The worker warmed up (`warm_s` seconds) and takes jobs."""

    warm_s: float


@dataclass(frozen=True)
class PlanRequest:
    """Plan the mission `document` (a mission JSON object) as job `job_id`."""

    job_id: int
    document: dict


@dataclass(frozen=True)
class StopWorker:
    """Finish: the worker returns after its current job."""


@dataclass(frozen=True)
class PlanDone:
    """Job `job_id` planned: `result` is the planner function's answer ({"plan", "summary"});
    `elapsed_s` the seconds it took on the worker."""

    job_id: int
    result: dict
    elapsed_s: float


@dataclass(frozen=True)
class PlanFailed:
    """Job `job_id` failed: `error` is what the user sees (field, message); `reason` the
    exception's type and text, for the service's log only."""

    job_id: int
    error: ErrorInfo
    elapsed_s: float
    reason: str


ToWorker = PlanRequest | StopWorker
FromWorker = WorkerReady | PlanDone | PlanFailed
