"""Execution: fly a planned mission, land, return, abort (each needs an execution backend)."""

from __future__ import annotations

from fastapi import APIRouter
from fastapi.responses import JSONResponse

from gcs_service.api.deps import ERRORS, AuthDeps, Execution, Record, Store
from gcs_service.authority import flight_clearance
from gcs_service.errors import ServiceError
from gcs_service.schemas import ExecuteRequest, ReturnRequest, VehiclesRequest
from gcs_service.store import SqlStore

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
async def land_mission(mission_id: str, backend: Execution, store: Store,
                       body: VehiclesRequest | None = None) -> JSONResponse:
    """Land every vehicle of a completed, aborted or interrupted mission where it is
    (refused, naming the vehicle, where an obstacle is below it: use return). With
    `vehicles`: only those, also while the mission flies, down a column certified against
    every other vehicle; the others go on (422 for a vehicle the mission lacks, 409 for
    one that has landed or whose landing is not certified, nothing sent)."""
    vehicles = body.vehicles if body is not None else None
    await backend.land(mission_id, vehicles=vehicles)
    return _commanded(store, mission_id, "landing", vehicles)


@router.post("/v1/missions/{mission_id}/return", status_code=202)
async def return_mission(mission_id: str, backend: Execution, store: Store,
                         body: ReturnRequest | None = None) -> JSONResponse:
    """Fly every vehicle of a completed, aborted or interrupted mission back to its
    take-off point on a planned, certified, reserved leg, then land it."""
    req = body or ReturnRequest()
    await backend.return_home(mission_id, launch=req.launch, vehicles=req.vehicles)
    return _commanded(store, mission_id, "returning", req.vehicles)


@router.post("/v1/missions/{mission_id}/abort", status_code=202)
async def abort_mission(mission_id: str, backend: Execution, store: Store,
                        body: VehiclesRequest | None = None) -> JSONResponse:
    """Make every vehicle of the mission hold position now (needs an execution backend).
    With `vehicles`: only those hold, at a spot certified against every other vehicle;
    the others go on and the mission keeps its status."""
    vehicles = body.vehicles if body is not None else None
    await backend.abort(mission_id, vehicles=vehicles)
    return _commanded(store, mission_id, "aborted", vehicles)


def _commanded(store: SqlStore, mission_id: str, fleet_status: str,
               vehicles: list[str] | None) -> JSONResponse:
    """The answer to a fleet command (its status) or a per-vehicle one (the mission's
    status now and what each vehicle does)."""
    if vehicles is None:
        return JSONResponse({"id": mission_id, "status": fleet_status}, status_code=202)
    rec = store.get(mission_id)
    if rec is None:
        raise ServiceError(404, f"no mission with id {mission_id!r}", "id")
    ex = (rec.summary or {}).get("execution") or {}
    return JSONResponse({"id": mission_id, "status": rec.status,
                         "vehicles": ex.get("vehicles") or {}}, status_code=202)
