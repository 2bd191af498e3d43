"""Typed dependencies of the routes: what they need from the running service, and the checks
every request passes (the API token, the body's size and type, the mission's existence).

The lifespan of `gcs_service.app.create_app` puts the service's parts on `app.state`
(`ServiceState`); a route declares what it needs (`Missions`, `Store`, `Hub`, `Registry`,
`Execution`, `Config`) and FastAPI hands it in, typed.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Annotated, Any

from fastapi import Depends, Query, Request
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

from gcs_service.errors import ServiceError
from gcs_service.guard import json_media_type
from gcs_service.missions import EventHub, MissionService, token_ok
from gcs_service.schemas import ErrorResponse
from gcs_service.settings import Settings
from gcs_service.store import MissionRecord, SqlStore
from gcs_service.vehicles import ExecutionBackend, VehicleRegistry

if TYPE_CHECKING:
    from gcs_service.bus import ZenohBus
    from gcs_service.jobs import WorkerPool

__all__ = ["ERRORS", "SUBMIT_ERRORS", "AuthDeps", "Config", "Execution", "Hub", "Missions",
           "ReadAuthDeps", "Record", "Registry", "ServiceState", "Store", "StreamAuthDeps",
           "read_body", "service_state"]

#: the error answers every route documents (all `{"error": {"field", "message"}}`)
ERRORS: dict[int | str, dict[str, Any]] = {
    code: {"model": ErrorResponse} for code in (400, 401, 403, 404, 409, 413, 415, 421, 422)}
SUBMIT_ERRORS: dict[int | str, dict[str, Any]] = {**ERRORS, 503: {"model": ErrorResponse}}


@dataclass
class ServiceState:
    """The running service's parts (`app.state.service`): set by the lifespan before the first
    request, cleared after the last. `execution` is None without vehicle links."""

    settings: Settings
    store: SqlStore
    missions: MissionService
    hub: EventHub
    vehicles: VehicleRegistry
    pool: WorkerPool
    bus: ZenohBus | None
    execution: ExecutionBackend | None


def service_state(request: Request) -> ServiceState:
    """The running service (503 while it starts or stops)."""
    state: ServiceState | None = getattr(request.app.state, "service", None)
    if state is None:
        raise ServiceError(503, "the service is starting or stopping; try again")
    return state


def _settings(request: Request) -> Settings:
    settings: Settings = request.app.state.settings
    return settings


def _missions(state: Annotated[ServiceState, Depends(service_state)]) -> MissionService:
    return state.missions


def _store(state: Annotated[ServiceState, Depends(service_state)]) -> SqlStore:
    return state.store


def _hub(state: Annotated[ServiceState, Depends(service_state)]) -> EventHub:
    return state.hub


def _registry(request: Request) -> VehicleRegistry:
    registry: VehicleRegistry = request.app.state.vehicles
    return registry


def _record(store: Annotated[SqlStore, Depends(_store)], mission_id: str) -> MissionRecord:
    rec = store.get(mission_id)
    if rec is None:
        raise ServiceError(404, f"no mission with id {mission_id!r}", "id")
    return rec


def _execution(state: Annotated[ServiceState, Depends(service_state)],
               _: Annotated[MissionRecord, Depends(_record)]) -> ExecutionBackend:
    """The execution backend for an existing mission (404 first, then 409 without links)."""
    if state.execution is None:
        raise ServiceError(409, "no vehicle links configured for this mission: this service "
                           "runs without an execution backend", "vehicles")
    return state.execution


Config = Annotated[Settings, Depends(_settings)]
Missions = Annotated[MissionService, Depends(_missions)]
Store = Annotated[SqlStore, Depends(_store)]
Hub = Annotated[EventHub, Depends(_hub)]
Registry = Annotated[VehicleRegistry, Depends(_registry)]
Record = Annotated[MissionRecord, Depends(_record)]
Execution = Annotated[ExecutionBackend, Depends(_execution)]

# ---------------------------------------------------------------------------- the API token
_bearer = HTTPBearer(auto_error=False, description="the API token (setting api_token)")
_Bearer = Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)]
_MISSING = "missing or wrong API token; send 'Authorization: Bearer <token>'"


def _require_token(settings: Config, creds: _Bearer) -> None:
    if not token_ok(settings.token, creds.credentials if creds else None):
        raise ServiceError(401, _MISSING, "Authorization")


def _require_read_token(settings: Config, creds: _Bearer) -> None:
    """With `protect_reads`, reads need the token too (the Bearer header)."""
    if settings.protect_reads and not token_ok(settings.token,
                                               creds.credentials if creds else None):
        raise ServiceError(401, _MISSING, "Authorization")


def _require_stream_token(settings: Config, creds: _Bearer,
                          access_token: Annotated[str | None, Query(
                              description="the token, for EventSource, which cannot send a "
                              "header; only with protect_reads (kept out of the logs)")] = None
                          ) -> None:
    """The stream's read check: the Bearer header, or `?access_token=` (EventSource only)."""
    supplied = creds.credentials if creds else access_token
    if settings.protect_reads and not token_ok(settings.token, supplied):
        raise ServiceError(401, f"{_MISSING} or ?access_token=", "Authorization")


#: route dependencies: writes need the token; reads and the stream with `protect_reads`
AuthDeps = [Depends(_require_token)]
ReadAuthDeps = [Depends(_require_read_token)]
StreamAuthDeps = [Depends(_require_stream_token)]


async def read_body(request: Request, limit: int) -> bytes:
    """The request body, refusing more than `limit` bytes (413) before reading them all."""
    ctype = request.headers.get("content-type")
    if ctype is None or not json_media_type(ctype):
        raise ServiceError(415, f"content type {ctype!r} is not JSON; send application/json "
                           "(or application/*+json)", "Content-Type")
    declared = request.headers.get("content-length")
    if declared is not None and declared.isdigit() and int(declared) > limit:
        raise ServiceError(413, f"body of {declared} bytes exceeds the limit of {limit} bytes "
                           "(setting max_body_bytes)", "body")
    chunks: list[bytes] = []
    size = 0
    async for chunk in request.stream():
        size += len(chunk)
        if size > limit:
            raise ServiceError(413, f"body exceeds the limit of {limit} bytes "
                               "(setting max_body_bytes)", "body")
        chunks.append(chunk)
    return b"".join(chunks)
