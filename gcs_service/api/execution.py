"""Execution: fly a planned mission, land, return, abort (each needs an execution backend)."""

from __future__ import annotations

from fastapi import APIRouter
from fastapi.responses import JSONResponse

from gcs_service.api.deps import ERRORS, AuthDeps, Execution, Record, Store
from gcs_service.authority import flight_clearance
from gcs_service.errors import ServiceError
from gcs_service.schemas import ExecuteRequest, ReturnRequest

router = APIRouter(tags=["execution"], responses=ERRORS, dependencies=AuthDeps)


@router.post("/v1/missions/{mission_id}/execute", status_code=202)
async def execute_mission(rec: Record, store: Store, backend: Execution,
                          body: ExecuteRequest | None = None) -> JSONResponse:
    """Fly the mission: the plan is re-certified, take-off and approach from where the
    vehicles are are planned and certified, the flight is checked against and reserved in
    the airspace ledger — or 409 naming what fails, with nothing armed."""
    plan = store.plan(rec.id)
    if plan is None:
        raise ServiceError(409, f"mission {rec.id} is {rec.status}, not planned", "status")
    cleared = await flight_clearance(rec.id, rec.document, plan)  # 409 naming what fails
    req = body or ExecuteRequest()
    await backend.execute(cleared, launch=req.launch, after=req.after)
    return JSONResponse({"id": rec.id, "status": "executing"}, status_code=202)


@router.post("/v1/missions/{mission_id}/land", status_code=202)
async def land_mission(mission_id: str, backend: Execution) -> JSONResponse:
    """Land every vehicle of a completed, aborted or interrupted mission where it is
    (refused, naming the vehicle, where an obstacle is below it: use return)."""
    await backend.land(mission_id)
    return JSONResponse({"id": mission_id, "status": "landing"}, status_code=202)


@router.post("/v1/missions/{mission_id}/return", status_code=202)
async def return_mission(mission_id: str, backend: Execution,
                         body: ReturnRequest | None = None) -> JSONResponse:
    """Fly every vehicle of a completed, aborted or interrupted mission back to its
    take-off point on a planned, certified, reserved leg, then land it."""
    req = body or ReturnRequest()
    await backend.return_home(mission_id, launch=req.launch)
    return JSONResponse({"id": mission_id, "status": "returning"}, status_code=202)


@router.post("/v1/missions/{mission_id}/abort", status_code=202)
async def abort_mission(mission_id: str, backend: Execution) -> JSONResponse:
    """Make every vehicle of the mission hold position now (needs an execution backend)."""
    await backend.abort(mission_id)
    return JSONResponse({"id": mission_id, "status": "aborted"}, status_code=202)
