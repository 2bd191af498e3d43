"""Vehicles and live events: the vehicle list and the server-sent event stream."""

from __future__ import annotations

import asyncio
import json
from collections.abc import AsyncIterator

from fastapi import APIRouter, Request
from fastapi.responses import StreamingResponse

from gcs_service.api.deps import ERRORS, Config, Hub, ReadAuthDeps, Registry, StreamAuthDeps
from gcs_service.schemas import VehicleList

router = APIRouter(responses=ERRORS)


def _sse(event: str, data: dict, event_id: str | None = None) -> str:
    head = f"id: {event_id}\n" if event_id is not None else ""
    return f"{head}event: {event}\ndata: {json.dumps(data, allow_nan=False)}\n\n"


@router.get("/v1/vehicles", dependencies=ReadAuthDeps, response_model=VehicleList,
            tags=["vehicles"])
async def list_vehicles(registry: Registry) -> VehicleList:
    """Every vehicle with a link: link state, heartbeat age, mode, armed, position (ENU)."""
    return VehicleList(vehicles=registry.views())


@router.get("/v1/stream", dependencies=StreamAuthDeps, tags=["stream"],
            responses={200: {"content": {"text/event-stream": {}}}})
async def stream(request: Request, hub: Hub, settings: Config, mission_id: str | None = None,
                 last_event_id: str | None = None) -> StreamingResponse:
    """Server-sent events: `mission` (status objects) and `vehicle` (telemetry) events,
    each with an `id`. Reconnecting with the `Last-Event-ID` header (browsers send it
    themselves; or `?last_event_id=`) first replays what was missed; if that cannot be
    known (the service restarted, or too much happened), a `reset` event says so and the
    client should refetch missions and vehicles."""
    queue = hub.subscribe()  # before reading the backlog, so nothing falls in between
    resume = request.headers.get("last-event-id") or last_event_id
    backlog = hub.since(resume) if resume else []

    def wanted(ev: dict) -> bool:
        return mission_id is None or ev["data"].get("id") == mission_id

    async def events() -> AsyncIterator[str]:
        try:
            yield f": connected {hub.position}\n\n"  # the id of the newest event so far
            last_seq = 0
            if backlog is None:
                yield _sse("reset", {"reason": "events since that id are not known here; "
                                               "refetch missions and vehicles"})
            else:
                for ev in backlog:
                    last_seq = ev["seq"]
                    if wanted(ev):
                        yield _sse(ev["type"], ev["data"], ev["id"])
            while True:
                try:
                    ev = await asyncio.wait_for(queue.get(), settings.sse_keepalive_s)
                except TimeoutError:
                    yield ": keepalive\n\n"
                    continue
                if ev is None:
                    return
                if ev["seq"] <= last_seq or not wanted(ev):
                    continue
                yield _sse(ev["type"], ev["data"], ev["id"])
        finally:
            hub.unsubscribe(queue)

    return StreamingResponse(events(), media_type="text/event-stream",
                             headers={"Cache-Control": "no-cache", "X-Accel-Buffering": "no"})
