"""Missions: submit, list, read (status, plan, document, events, schema) and delete."""

from __future__ import annotations

import asyncio
import logging
import time
from typing import Annotated

from fastapi import APIRouter, Header, Query, Request
from fastapi.responses import JSONResponse, Response

from gcs_service.api.deps import (
    ERRORS,
    SUBMIT_ERRORS,
    AuthDeps,
    Config,
    Hub,
    Missions,
    ReadAuthDeps,
    Record,
    Store,
    read_body,
)
from gcs_service.authority import plan_with_flight
from gcs_service.errors import ServiceError
from gcs_service.mission_schema import mission_json_schema
from gcs_service.schemas import (
    UNDELETABLE_STATUSES,
    MissionAccepted,
    MissionList,
    MissionStatusName,
    MissionView,
    decode_json_object,
)
from gcs_service.settings import Settings

log = logging.getLogger("gcs_service.app")


def build_router(settings: Settings) -> APIRouter:
    """The missions router; `settings` sizes the mission schema its OpenAPI entry shows."""
    router = APIRouter(tags=["missions"], responses=ERRORS)
    schema = mission_json_schema(settings.max_vehicles, settings.max_obstacles)
    mission_body = {"requestBody": {"required": True,
                                    "content": {"application/json": {"schema": schema}}}}

    @router.post("/v1/missions", status_code=202, response_model=MissionAccepted,
                 dependencies=AuthDeps, responses=SUBMIT_ERRORS, openapi_extra=mission_body)
    async def submit_mission(
        request: Request, settings: Config, service: Missions,
        idempotency_key: Annotated[str | None, Header(max_length=200)] = None,
    ) -> JSONResponse:
        """Accept a mission document; planning runs in the background (202 with the id).

        The same `Idempotency-Key` returns the same mission; reusing it with a different body
        is a 422 on the field `Idempotency-Key`.
        """
        raw = await read_body(request, settings.max_body_bytes)
        if service.queue_depth >= settings.max_queued_missions:
            raise ServiceError(503, f"{service.queue_depth} missions are waiting to be planned "
                               "(setting max_queued_missions); try again later", "body")
        doc = await asyncio.to_thread(decode_json_object, raw)
        rec, created = await service.submit(doc, idempotency_key, "http")
        headers = {"Location": f"/v1/missions/{rec.id}"}
        if not created:
            headers["Idempotent-Replayed"] = "true"
        return JSONResponse({"id": rec.id, "status": rec.status}, status_code=202,
                            headers=headers)

    @router.get("/v1/missions", response_model=MissionList, dependencies=ReadAuthDeps)
    async def list_missions(store: Store, status: MissionStatusName | None = None,
                            limit: Annotated[int, Query(ge=1, le=1000)] = 100) -> MissionList:
        """Missions, newest first (optionally only those with `status`)."""
        return MissionList(missions=[MissionView(**r.view()) for r in store.list(limit, status)])

    @router.get("/v1/missions/{mission_id}", response_model=MissionView,
                dependencies=ReadAuthDeps)
    async def get_mission(rec: Record) -> MissionView:
        """Status (queued, planning, planned, failed, ...), the error naming the field, metrics."""
        return MissionView(**rec.view())

    @router.get("/v1/missions/{mission_id}/plan", dependencies=ReadAuthDeps)
    async def get_plan(rec: Record, store: Store) -> JSONResponse:
        """The plan document (`corridor-gcs/plan/v1`); once flown, with a ``flight`` block:
        every vehicle's take-off column, approach and return legs. 409 until planned."""
        plan = store.plan(rec.id)
        if plan is None:
            why = f": {rec.error['message']}" if rec.status == "failed" and rec.error else ""
            raise ServiceError(409, f"mission {rec.id} has no plan (status {rec.status}{why})",
                               "status")
        return JSONResponse(plan_with_flight(plan, (rec.summary or {}).get("execution")))

    @router.delete("/v1/missions/{mission_id}", status_code=204, dependencies=AuthDeps)
    async def delete_mission(rec: Record, store: Store, hub: Hub, settings: Config) -> Response:
        """Remove a mission, its plan and its events; 409 while it is planning or executing."""
        mission_id = rec.id
        if rec.status in UNDELETABLE_STATUSES:
            raise ServiceError(409, f"mission {mission_id} is {rec.status}; it can be deleted "
                               "once it is planned, failed, completed or aborted", "status")
        held = sorted({r["vehicle_id"] for r in store.reservations(
            active_at=time.time() * settings.time_scale) if r["mission_id"] == mission_id})
        if held:
            raise ServiceError(409, f"mission {mission_id} still holds the airspace of "
                               f"{', '.join(held)} (in the air): land or return them first",
                               "status")
        if store.delete(mission_id):
            hub.publish({"type": "deleted", "data": {"id": mission_id}})
            log.info("mission deleted", extra={"fields": {"mission_id": mission_id}})
        return Response(status_code=204)

    @router.get("/v1/schema/mission", dependencies=ReadAuthDeps)
    async def get_mission_schema() -> JSONResponse:
        """The mission document's JSON Schema (`corridor-gcs/mission/v1`)."""
        return JSONResponse(schema)

    @router.get("/v1/missions/{mission_id}/document", dependencies=ReadAuthDeps)
    async def get_document(rec: Record) -> JSONResponse:
        """The mission document as submitted (`corridor-gcs/mission/v1`)."""
        return JSONResponse(rec.document)

    @router.get("/v1/missions/{mission_id}/events", dependencies=ReadAuthDeps)
    async def get_events(rec: Record, store: Store) -> JSONResponse:
        """The mission's event log (every status change), oldest first."""
        return JSONResponse({"events": store.events(rec.id)})

    return router
