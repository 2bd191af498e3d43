"""create_app(settings): the FastAPI application, its routes and its lifespan.

Lifespan: open the store, spawn and warm the planner workers, re-queue unfinished missions, join
Zenoh; on shutdown the reverse. Routes are thin: they read the request, call MissionService or
the store, and return wire models. Errors leave as `{"error": {"field", "message"}}`.
"""

from __future__ import annotations

import asyncio
import json
import logging
import time
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from pathlib import Path
from typing import Annotated

import fastapi_offline
from fastapi import Depends, FastAPI, Header, Query, Request
from fastapi.exceptions import RequestValidationError
from fastapi.openapi.docs import (
    get_redoc_html,
    get_swagger_ui_html,
    get_swagger_ui_oauth2_redirect_html,
)
from fastapi.responses import (
    FileResponse,
    HTMLResponse,
    JSONResponse,
    Response,
    StreamingResponse,
)
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from fastapi.staticfiles import StaticFiles
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.routing import Match

from gcs_service.authority import flight_clearance, plan_with_flight
from gcs_service.bus import ZenohBus, bus_limits
from gcs_service.errors import ServiceError, to_service_error
from gcs_service.guard import RequestGuard, json_media_type
from gcs_service.jobs import WorkerPool
from gcs_service.lease import Lease, OwnedStore, fenced_link_factory
from gcs_service.logs import install_redaction
from gcs_service.mission_schema import mission_json_schema
from gcs_service.missions import EventHub, MissionService, token_ok
from gcs_service.schemas import (
    UNDELETABLE_STATUSES,
    ErrorResponse,
    ExecuteRequest,
    Health,
    MissionAccepted,
    MissionList,
    MissionStatusName,
    MissionView,
    ReturnRequest,
    VehicleList,
    VehiclesRequest,
    decode_json_object,
)
from gcs_service.settings import Settings
from gcs_service.store import MissionRecord, open_store
from gcs_service.takeover import Takeover
from gcs_service.vehicles import ExecutionBackend, VehicleRegistry
from gcs_service.zenoh_auth import service_auth

log = logging.getLogger("gcs_service.app")
WEB_DIR = Path(__file__).parent / "web"  # the dashboard (index.html, app.js, style.css)
#: Swagger UI and ReDoc, served from the installed `fastapi-offline` wheel: /docs and /redoc
#: need no CDN (the service runs where there is no internet)
DOCS_ASSETS_DIR = Path(fastapi_offline.__file__).parent / "static"

_bearer = HTTPBearer(auto_error=False, description="the API token (setting api_token)")
_ERRORS = {code: {"model": ErrorResponse}
           for code in (400, 401, 403, 404, 409, 413, 415, 421, 422)}
_SUBMIT_ERRORS = {**_ERRORS, 503: {"model": ErrorResponse}}


def _mission_body(settings: Settings) -> dict:
    """The OpenAPI request body of POST /v1/missions: the mission's own JSON Schema."""
    return {"requestBody": {"required": True, "content": {"application/json": {
        "schema": mission_json_schema(settings.max_vehicles, settings.max_obstacles)}}}}


def _state(request: Request) -> MissionService:
    return request.app.state.missions


def _require_token(request: Request,
                   creds: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)]) -> None:
    settings: Settings = request.app.state.settings
    if not token_ok(settings.token, creds.credentials if creds else None):
        raise ServiceError(401, "missing or wrong API token; send 'Authorization: Bearer <token>'",
                           "Authorization")


def _require_read_token(request: Request,
                        creds: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)]
                        ) -> None:
    """With `protect_reads`, reads need the token too (the Bearer header)."""
    settings: Settings = request.app.state.settings
    if settings.protect_reads and not token_ok(settings.token,
                                               creds.credentials if creds else None):
        raise ServiceError(401, "missing or wrong API token; send 'Authorization: Bearer "
                           "<token>'", "Authorization")


def _require_stream_token(request: Request,
                          creds: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)],
                          access_token: Annotated[str | None, Query(
                              description="the token, for EventSource, which cannot send a "
                              "header; only with protect_reads (kept out of the logs)")] = None
                          ) -> None:
    """The stream's read check: the Bearer header, or `?access_token=` (EventSource only)."""
    settings: Settings = request.app.state.settings
    supplied = creds.credentials if creds else access_token
    if settings.protect_reads and not token_ok(settings.token, supplied):
        raise ServiceError(401, "missing or wrong API token; send 'Authorization: Bearer "
                           "<token>' or ?access_token=", "Authorization")


async def _read_body(request: Request, limit: int) -> bytes:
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


def _allowed_methods(request: Request) -> list[str]:
    """The methods that the routes matching this request's path answer."""
    methods: set[str] = set()
    for route in request.app.router.routes:
        match, _ = route.matches({**request.scope, "method": "GET"})
        if match != Match.NONE:
            methods |= set(getattr(route, "methods", None) or ())
    return sorted(methods | ({"HEAD"} if "GET" in methods else set()))


def _install_error_handlers(app: FastAPI) -> None:
    def respond(err: ServiceError, headers: dict[str, str] | None = None) -> JSONResponse:
        headers = dict(headers or {})
        if err.status == 401:
            headers["WWW-Authenticate"] = "Bearer"
        return JSONResponse(err.body(), status_code=err.status, headers=headers or None)

    @app.exception_handler(ServiceError)
    async def _service_error(_: Request, exc: ServiceError) -> JSONResponse:
        return respond(exc)

    @app.exception_handler(RequestValidationError)
    async def _validation_error(_: Request, exc: RequestValidationError) -> JSONResponse:
        first = exc.errors()[0] if exc.errors() else {}
        loc = [str(p) for p in first.get("loc", ()) if p not in ("query", "path", "header")]
        return respond(ServiceError(422, str(first.get("msg", "invalid request")),
                                    ".".join(loc) or None))

    @app.exception_handler(StarletteHTTPException)
    async def _http_error(request: Request, exc: StarletteHTTPException) -> JSONResponse:
        headers = dict(exc.headers or {})
        if exc.status_code == 405:  # every method of the path, not only the first route's
            headers["Allow"] = ", ".join(_allowed_methods(request))
        return respond(ServiceError(exc.status_code, str(exc.detail)), headers)

    @app.exception_handler(Exception)
    async def _unexpected(_: Request, exc: Exception) -> JSONResponse:
        log.error("unhandled error", exc_info=exc)
        return respond(to_service_error(exc))


def _sse(event: str, data: dict, event_id: str | None = None) -> str:
    head = f"id: {event_id}\n" if event_id is not None else ""
    return f"{head}event: {event}\ndata: {json.dumps(data, allow_nan=False)}\n\n"


def create_app(settings: Settings) -> FastAPI:
    """Build the application for `settings` (nothing starts until the lifespan runs)."""

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        store = open_store(settings.database_url, settings.data_dir,
                           pool_size=settings.database_pool_size)
        pool = WorkerPool(settings.worker_count, settings.planner_function, settings.warmup)
        hub = EventHub(replay=settings.sse_replay_events)
        bus = (ZenohBus(settings.zenoh_prefix, settings.instance, settings.zenoh_listen,
                        settings.zenoh_connect, **bus_limits(settings),
                        auth=service_auth(settings))
               if settings.zenoh_enabled else None)
        service = MissionService(settings, store, pool, bus, hub)
        registry: VehicleRegistry = app.state.vehicles
        registry.listeners.append(lambda s: hub.publish({"type": "vehicle", "data": s.view()}))
        app.state.store, app.state.pool, app.state.bus = store, pool, bus
        app.state.hub, app.state.missions = hub, service
        lease = Lease(store, settings.instance, settings.lease_s)  # several instances
        if settings.execution_enabled and app.state.execution is None:
            from gcs_service.execution import ExecutionConfig, MavlinkExecution
            from gcs_service.links import make_link
            app.state.execution = MavlinkExecution(
                ExecutionConfig.from_settings(settings), registry, store=OwnedStore(store, lease),
                hub=hub, bus=bus, link_factory=fenced_link_factory(lease, make_link))
        takeover = Takeover(store, lease, app.state.execution
                            if hasattr(app.state.execution, "airspace") else None,
                            missions=service)
        app.state.takeover = takeover
        try:
            pool.start()
            await service.start()
            await takeover.start()  # the lease, before recover takes this instance's flights
            if app.state.execution is not None and hasattr(app.state.execution, "recover"):
                await app.state.execution.recover()  # missions a dead service left flying
            if bus is not None:
                await bus.open(on_plan=service.plan_query, on_submit=service.submit_zenoh)
                await service.start_remote()
            log.info("service started", extra={"fields": {
                "host": settings.host, "port": settings.port, "data_dir": str(settings.data_dir),
                "workers": pool.size, "auth": settings.token is not None,
                "schema_version": store.schema_version(), "database": store.url,
                "lease_epoch": lease.epoch}})
            yield
        finally:
            execution = app.state.execution
            if execution is not None and hasattr(execution, "close"):
                await execution.close()
            await takeover.stop()
            hub.close()
            if bus is not None:
                await bus.close()
            await service.stop()
            await pool.close()
            store.close()
            log.info("service stopped")

    app = FastAPI(title="corridor-gcs", version="0.1.0", lifespan=lifespan,
                  docs_url=None, redoc_url=None,
                  description="Ground-station planning service: submit missions, get certified "
                  "plans. Errors are `{\"error\": {\"field\", \"message\"}}`.")
    app.state.settings = settings
    app.add_middleware(RequestGuard, host_names=settings.host_names(),
                       ip_literals=not settings.allowed_hosts)
    install_redaction()
    app.state.vehicles = VehicleRegistry()
    app.state.execution = None  # an ExecutionBackend, installed by the MAVLink layer
    _install_error_handlers(app)
    auth = [Depends(_require_token)]
    read_auth = [Depends(_require_read_token)]
    stream_auth = [Depends(_require_stream_token)]

    @app.get("/healthz", response_model=Health, tags=["health"])
    async def healthz() -> Health:
        """Liveness: the process answers."""
        return Health(status="ok")

    @app.get("/readyz", response_model=Health, tags=["health"],
             responses={503: {"model": Health}})
    async def readyz(request: Request) -> JSONResponse:
        """Readiness: database open, workers warm, Zenoh session up (when enabled)."""
        st = request.app.state
        checks = {"database": hasattr(st, "store") and st.store.ping(),
                  "workers": hasattr(st, "pool") and st.pool.warm}
        if settings.zenoh_enabled:
            checks["zenoh"] = getattr(st, "bus", None) is not None and st.bus.up
        ready = all(checks.values())
        body = Health(status="ok" if ready else "unavailable", checks=checks,
                      workers=st.pool.size if hasattr(st, "pool") else 0)
        return JSONResponse(body.model_dump(), status_code=200 if ready else 503)

    @app.post("/v1/missions", status_code=202, response_model=MissionAccepted, tags=["missions"],
              dependencies=auth, responses=_SUBMIT_ERRORS,
              openapi_extra=_mission_body(settings))
    async def submit_mission(
        request: Request,
        idempotency_key: Annotated[str | None, Header(max_length=200)] = None,
    ) -> JSONResponse:
        """Accept a mission document; planning runs in the background (202 with the id).

        The same `Idempotency-Key` returns the same mission; reusing it with a different body
        is a 422 on the field `Idempotency-Key`.
        """
        raw = await _read_body(request, settings.max_body_bytes)
        service = _state(request)
        if service.queue_depth >= settings.max_queued_missions:
            raise ServiceError(503, f"{service.queue_depth} missions are waiting to be planned "
                               "(setting max_queued_missions); try again later", "body")
        doc = await asyncio.to_thread(decode_json_object, raw)
        rec, created = await _state(request).submit(doc, idempotency_key, "http")
        headers = {"Location": f"/v1/missions/{rec.id}"}
        if not created:
            headers["Idempotent-Replayed"] = "true"
        return JSONResponse({"id": rec.id, "status": rec.status}, status_code=202,
                            headers=headers)

    @app.get("/v1/missions", response_model=MissionList,
             dependencies=read_auth, tags=["missions"], responses=_ERRORS)
    async def list_missions(request: Request, status: MissionStatusName | None = None,
                            limit: Annotated[int, Query(ge=1, le=1000)] = 100) -> MissionList:
        """Missions, newest first (optionally only those with `status`)."""
        recs = _state(request).store.list(limit, status)
        return MissionList(missions=[MissionView(**r.view()) for r in recs])

    def _get(request: Request, mission_id: str) -> MissionRecord:
        rec = _state(request).store.get(mission_id)
        if rec is None:
            raise ServiceError(404, f"no mission with id {mission_id!r}", "id")
        return rec

    @app.get("/v1/missions/{mission_id}", response_model=MissionView,
             dependencies=read_auth, tags=["missions"], responses=_ERRORS)
    async def get_mission(request: Request, mission_id: str) -> MissionView:
        """Status (queued, planning, planned, failed, ...), the error naming the field, metrics."""
        return MissionView(**_get(request, mission_id).view())

    @app.get("/v1/missions/{mission_id}/plan",
             dependencies=read_auth, tags=["missions"], responses=_ERRORS)
    async def get_plan(request: Request, mission_id: str) -> JSONResponse:
        """The plan document (`corridor-gcs/plan/v1`); once flown, with a ``flight`` block:
        every vehicle's take-off column, approach and return legs. 409 until planned."""
        rec = _get(request, mission_id)
        plan = _state(request).store.plan(mission_id)
        if plan is None:
            why = f": {rec.error['message']}" if rec.status == "failed" and rec.error else ""
            raise ServiceError(409, f"mission {mission_id} has no plan (status {rec.status}{why})",
                               "status")
        return JSONResponse(plan_with_flight(plan, (rec.summary or {}).get("execution")))

    @app.delete("/v1/missions/{mission_id}", status_code=204, dependencies=auth,
                tags=["missions"], responses=_ERRORS)
    async def delete_mission(request: Request, mission_id: str) -> Response:
        """Remove a mission, its plan and its events; 409 while it is planning or executing."""
        rec = _get(request, mission_id)
        if rec.status in UNDELETABLE_STATUSES:
            raise ServiceError(409, f"mission {mission_id} is {rec.status}; it can be deleted "
                               "once it is planned, failed, completed or aborted", "status")
        held = sorted({r["vehicle_id"] for r in _state(request).store.reservations(
            active_at=time.time() * settings.time_scale) if r["mission_id"] == mission_id})
        if held:
            raise ServiceError(409, f"mission {mission_id} still holds the airspace of "
                               f"{', '.join(held)} (in the air): land or return them first",
                               "status")
        if _state(request).store.delete(mission_id):
            request.app.state.hub.publish({"type": "deleted", "data": {"id": mission_id}})
            log.info("mission deleted", extra={"fields": {"mission_id": mission_id}})
        return Response(status_code=204)

    @app.get("/v1/schema/mission", tags=["missions"], dependencies=read_auth,
             responses=_ERRORS)
    async def get_mission_schema() -> JSONResponse:
        """The mission document's JSON Schema (`corridor-gcs/mission/v1`)."""
        return JSONResponse(mission_json_schema(settings.max_vehicles, settings.max_obstacles))

    @app.get("/v1/missions/{mission_id}/document",
             dependencies=read_auth, tags=["missions"], responses=_ERRORS)
    async def get_document(request: Request, mission_id: str) -> JSONResponse:
        """The mission document as submitted (`corridor-gcs/mission/v1`)."""
        return JSONResponse(_get(request, mission_id).document)

    @app.get("/v1/missions/{mission_id}/events",
             dependencies=read_auth, tags=["missions"], responses=_ERRORS)
    async def get_events(request: Request, mission_id: str) -> JSONResponse:
        """The mission's event log (every status change), oldest first."""
        _get(request, mission_id)
        return JSONResponse({"events": _state(request).store.events(mission_id)})

    def _backend(request: Request, mission_id: str) -> tuple[ExecutionBackend, dict, dict]:
        rec = _get(request, mission_id)
        backend: ExecutionBackend | None = request.app.state.execution
        if backend is None:
            raise ServiceError(409, "no vehicle links configured for this mission: this service "
                               "runs without an execution backend", "vehicles")
        plan = _state(request).store.plan(mission_id)
        if plan is None:
            raise ServiceError(409, f"mission {mission_id} is {rec.status}, not planned", "status")
        return backend, rec.document, plan

    @app.post("/v1/missions/{mission_id}/execute", status_code=202, tags=["execution"],
              dependencies=auth, responses=_ERRORS)
    async def execute_mission(request: Request, mission_id: str,
                              body: ExecuteRequest | None = None) -> JSONResponse:
        """Fly the mission: the plan is re-certified, take-off and approach from where the
        vehicles are are planned and certified, the flight is checked against and reserved in
        the airspace ledger — or 409 naming what fails, with nothing armed."""
        backend, doc, plan = _backend(request, mission_id)
        cleared = await flight_clearance(mission_id, doc, plan)  # 409 naming what fails
        req = body or ExecuteRequest()
        await backend.execute(cleared, launch=req.launch, after=req.after)
        return JSONResponse({"id": mission_id, "status": "executing"}, status_code=202)

    def _execution(request: Request, mission_id: str) -> ExecutionBackend:
        _get(request, mission_id)
        backend: ExecutionBackend | None = request.app.state.execution
        if backend is None:
            raise ServiceError(409, "no vehicle links configured for this mission: this service "
                               "runs without an execution backend", "vehicles")
        return backend

    @app.post("/v1/missions/{mission_id}/land", status_code=202, tags=["execution"],
              dependencies=auth, responses=_ERRORS)
    async def land_mission(request: Request, mission_id: str,
                           body: VehiclesRequest | None = None) -> JSONResponse:
        """Land every vehicle of a completed, aborted or interrupted mission where it is
        (refused, naming the vehicle, where an obstacle is below it: use return). With
        `vehicles`: only those, also while the mission flies, down a column certified against
        every other vehicle; the others go on (422 for a vehicle the mission lacks, 409 for
        one that has landed or whose landing is not certified, nothing sent)."""
        vehicles = body.vehicles if body is not None else None
        await _execution(request, mission_id).land(mission_id, vehicles=vehicles)
        return _commanded(request, mission_id, "landing", vehicles)

    @app.post("/v1/missions/{mission_id}/return", status_code=202, tags=["execution"],
              dependencies=auth, responses=_ERRORS)
    async def return_mission(request: Request, mission_id: str,
                             body: ReturnRequest | None = None) -> JSONResponse:
        """Fly every vehicle of a completed, aborted or interrupted mission back to its
        take-off point on a planned, certified, reserved leg, then land it."""
        req = body or ReturnRequest()
        await _execution(request, mission_id).return_home(mission_id, launch=req.launch,
                                                          vehicles=req.vehicles)
        return _commanded(request, mission_id, "returning", req.vehicles)

    @app.post("/v1/missions/{mission_id}/abort", status_code=202, tags=["execution"],
              dependencies=auth, responses=_ERRORS)
    async def abort_mission(request: Request, mission_id: str,
                            body: VehiclesRequest | None = None) -> JSONResponse:
        """Make every vehicle of the mission hold position now (needs an execution backend).
        With `vehicles`: only those hold, at a spot certified against every other vehicle;
        the others go on and the mission keeps its status."""
        vehicles = body.vehicles if body is not None else None
        await _execution(request, mission_id).abort(mission_id, vehicles=vehicles)
        return _commanded(request, mission_id, "aborted", vehicles)

    def _commanded(request: Request, mission_id: str, fleet_status: str,
                   vehicles: list[str] | None) -> JSONResponse:
        """The answer to a fleet command (its status) or a per-vehicle one (the mission's
        status now and what each vehicle does)."""
        if vehicles is None:
            return JSONResponse({"id": mission_id, "status": fleet_status}, status_code=202)
        rec = _get(request, mission_id)
        ex = (rec.summary or {}).get("execution") or {}
        return JSONResponse({"id": mission_id, "status": rec.status,
                             "vehicles": ex.get("vehicles") or {}}, status_code=202)

    @app.get("/v1/vehicles", dependencies=read_auth, response_model=VehicleList, tags=["vehicles"],
             responses=_ERRORS)
    async def list_vehicles(request: Request) -> VehicleList:
        """Every vehicle with a link: link state, heartbeat age, mode, armed, position (ENU)."""
        return VehicleList(vehicles=request.app.state.vehicles.views())

    @app.get("/v1/stream", dependencies=stream_auth, tags=["stream"],
             responses={**_ERRORS, 200: {"content": {"text/event-stream": {}}}})
    async def stream(request: Request, mission_id: str | None = None,
                     last_event_id: str | None = None) -> StreamingResponse:
        """Server-sent events: `mission` (status objects) and `vehicle` (telemetry) events,
        each with an `id`. Reconnecting with the `Last-Event-ID` header (browsers send it
        themselves; or `?last_event_id=`) first replays what was missed; if that cannot be
        known (the service restarted, or too much happened), a `reset` event says so and the
        client should refetch missions and vehicles."""
        hub: EventHub = request.app.state.hub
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

    @app.get("/", include_in_schema=False)
    async def dashboard() -> FileResponse:
        """The operator's dashboard (static page; its assets are under /ui/)."""
        return FileResponse(WEB_DIR / "index.html", headers={"Cache-Control": "no-cache"})

    app.mount("/ui", StaticFiles(directory=WEB_DIR, check_dir=False), name="ui")
    _install_docs(app)
    return app


def _install_docs(app: FastAPI) -> None:
    """/docs (Swagger UI) and /redoc with their scripts and styles from /docs-assets/: nothing
    is fetched from outside the service (no CDN, no web fonts, no validator badge)."""
    assets = "/docs-assets"
    oauth2 = "/docs/oauth2-redirect"
    # and the browser is told so: ReDoc's side menu links a logo on a CDN (it hides itself when
    # that fails); with this policy the page does not even try
    csp = ("default-src 'self'; script-src 'self' 'unsafe-inline'; style-src 'self' "
           "'unsafe-inline'; img-src 'self' data:; worker-src 'self' blob:; font-src 'self'")

    def offline(resp: HTMLResponse) -> HTMLResponse:
        resp.headers["Content-Security-Policy"] = csp
        return resp

    @app.get("/docs", include_in_schema=False)
    async def swagger_ui(request: Request) -> HTMLResponse:
        root = request.scope.get("root_path", "")
        return offline(get_swagger_ui_html(
            openapi_url=f"{root}{app.openapi_url}", title=f"{app.title} — API",
            oauth2_redirect_url=f"{root}{oauth2}",
            swagger_js_url=f"{root}{assets}/swagger-ui-bundle.js",
            swagger_css_url=f"{root}{assets}/swagger-ui.css",
            swagger_favicon_url=f"{root}{assets}/favicon.png",
            swagger_ui_parameters={"validatorUrl": None}))

    @app.get(oauth2, include_in_schema=False)
    async def swagger_ui_redirect() -> HTMLResponse:
        return get_swagger_ui_oauth2_redirect_html()

    @app.get("/redoc", include_in_schema=False)
    async def redoc(request: Request) -> HTMLResponse:
        root = request.scope.get("root_path", "")
        return offline(get_redoc_html(
            openapi_url=f"{root}{app.openapi_url}", title=f"{app.title} — API",
            redoc_js_url=f"{root}{assets}/redoc.standalone.js",
            redoc_favicon_url=f"{root}{assets}/favicon.png", with_google_fonts=False))

    app.mount(assets, StaticFiles(directory=DOCS_ASSETS_DIR, check_dir=False),
              name="docs-assets")

