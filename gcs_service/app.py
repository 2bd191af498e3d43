"""create_app(settings): the FastAPI application — its lifespan, error handlers and routers.

Lifespan: open the store, spawn and warm the planner workers, re-queue unfinished missions, take
the lease, recover flights a dead service left, join Zenoh; on shutdown the reverse. The routes
live in `gcs_service.api` (one router per resource, typed dependencies); they read the request,
call MissionService, the store or the execution backend, and return wire models. Errors leave
as `{"error": {"field", "message"}}`.
"""

from __future__ import annotations

import logging
from collections.abc import AsyncIterator, Iterator, Sequence
from contextlib import asynccontextmanager

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.routing import BaseRoute, Match

from gcs_service.api import execution, health, missions, vehicles
from gcs_service.api.deps import ServiceState
from gcs_service.api.pages import install_pages
from gcs_service.bus import ZenohBus, bus_limits
from gcs_service.errors import ServiceError, to_service_error
from gcs_service.guard import RequestGuard
from gcs_service.jobs import WorkerPool
from gcs_service.lease import Lease, OwnedStore, fenced_link_factory
from gcs_service.logs import install_redaction
from gcs_service.missions import EventHub, MissionService
from gcs_service.settings import Settings
from gcs_service.store import open_store
from gcs_service.takeover import Takeover
from gcs_service.vehicles import VehicleRegistry
from gcs_service.zenoh_auth import service_auth

log = logging.getLogger("gcs_service.app")


def _leaf_routes(routes: Sequence[BaseRoute]) -> Iterator[BaseRoute]:
    """Every route, the included routers' own included (FastAPI keeps an included router as
    one route; ours have no prefix, so their routes match the request's path as they are)."""
    for route in routes:
        inner = getattr(route, "original_router", None)
        if inner is not None:
            yield from _leaf_routes(inner.routes)
        else:
            yield route


def _allowed_methods(request: Request) -> list[str]:
    """The methods that the routes matching this request's path answer."""
    methods: set[str] = set()
    for route in _leaf_routes(request.app.router.routes):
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
        lease = Lease(store, settings.instance, settings.lease_s)  # several instances
        execution = None
        if settings.execution_enabled:
            from gcs_service.execution import ExecutionConfig, MavlinkExecution
            from gcs_service.links import make_link
            execution = MavlinkExecution(
                ExecutionConfig.from_settings(settings), registry, store=OwnedStore(store, lease),
                hub=hub, bus=bus, link_factory=fenced_link_factory(lease, make_link))
        app.state.service = ServiceState(settings, store, service, hub, registry, pool, bus,
                                         execution)
        takeover = Takeover(store, lease, execution, missions=service)
        try:
            pool.start()
            await service.start()
            await takeover.start()  # the lease, before recover takes this instance's flights
            if execution is not None:
                await execution.recover()  # missions a dead service left flying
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
            if execution is not None:
                await execution.close()
            await takeover.stop()
            hub.close()
            if bus is not None:
                await bus.close()
            await service.stop()
            await pool.close()
            store.close()
            app.state.service = None
            log.info("service stopped")

    app = FastAPI(title="corridor-gcs", version="0.1.0", lifespan=lifespan,
                  docs_url=None, redoc_url=None,
                  description="Ground-station planning service: submit missions, get certified "
                  "plans. Errors are `{\"error\": {\"field\", \"message\"}}`.")
    app.state.settings = settings
    app.state.service = None  # a ServiceState while the lifespan runs
    app.state.vehicles = VehicleRegistry()
    app.add_middleware(RequestGuard, host_names=settings.host_names(),
                       ip_literals=not settings.allowed_hosts)
    install_redaction()
    _install_error_handlers(app)
    app.include_router(health.router)
    app.include_router(missions.build_router(settings))
    app.include_router(execution.router)
    app.include_router(vehicles.router)
    install_pages(app)
    return app
