"""Liveness and readiness."""

from __future__ import annotations

from fastapi import APIRouter, Request
from fastapi.responses import JSONResponse

from gcs_service.api.deps import Config, ServiceState
from gcs_service.schemas import Health

router = APIRouter(tags=["health"])


@router.get("/healthz", response_model=Health)
async def healthz() -> Health:
    """Liveness: the process answers."""
    return Health(status="ok")


@router.get("/readyz", response_model=Health, responses={503: {"model": Health}})
async def readyz(request: Request, settings: Config) -> JSONResponse:
    """Readiness: database open, workers warm, Zenoh session up (when enabled)."""
    state: ServiceState | None = getattr(request.app.state, "service", None)
    checks = {"database": state is not None and state.store.ping(),
              "workers": state is not None and state.pool.warm}
    if settings.zenoh_enabled:
        checks["zenoh"] = state is not None and state.bus is not None and state.bus.up
    ready = all(checks.values())
    body = Health(status="ok" if ready else "unavailable", checks=checks,
                  workers=state.pool.size if state is not None else 0)
    return JSONResponse(body.model_dump(), status_code=200 if ready else 503)
