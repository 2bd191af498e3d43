"""Command line: `python -m gcs_service serve ...` and `python -m gcs_service worker ...`.

serve   the whole service: HTTP API, Zenoh intake and queryable, SQLite store, planner workers.
worker  a planner node only: answers `p/plan` (and `p/planners/{instance}/plan`) over Zenoh with
        its own worker processes; no HTTP, no database. Run several to scale out.
router  a Zenoh router that several stations and planner nodes connect to (`--zenoh-mode
        client`), authenticating each (gcs_service.router).

Command-line flags override `GCS_*` environment variables. Exit status 2 on a refused
configuration (e.g. bound beyond loopback without a token) or a busy port, with one line saying
which: the HTTP socket is bound before anything starts (so "service started" means it listens),
and the Zenoh listen endpoints are checked first.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import logging
import os
import signal
import socket
import sys
import time
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from gcs_service.settings import Settings

log = logging.getLogger("gcs_service")


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--zenoh-listen", action="append", metavar="ENDPOINT",
                   help="Zenoh endpoint to listen on (repeatable), e.g. tcp/127.0.0.1:7447")
    p.add_argument("--zenoh-connect", action="append", metavar="ENDPOINT",
                   help="Zenoh endpoint to connect to (repeatable), e.g. tcp/zenohd:7447")
    p.add_argument("--zenoh-prefix", help="key prefix (default gcs)")
    p.add_argument("--zenoh-mode", choices=("peer", "client"),
                   help="peer (default) or client: connect to a Zenoh router only (several "
                   "stations; see `router`)")
    p.add_argument("--instance", help="name on the Zenoh network (default host-pid)")
    p.add_argument("--workers", type=int, help="planner processes (default: one per core)")
    p.add_argument("--plan-timeout", dest="plan_timeout_s", type=float,
                   help="seconds allowed for one plan")
    p.add_argument("--api-token", help="deprecated: visible to every user in `ps`; use "
                   "GCS_API_TOKEN or --api-token-file")
    p.add_argument("--api-token-file", metavar="FILE",
                   help="read the API token (Bearer / Zenoh attachment) from FILE's first line")
    p.add_argument("--planner-token-file", metavar="FILE",
                   help="read the planner credential (GCS_PLANNER_TOKEN) from FILE's first line")
    p.add_argument("--allow-remote-without-token", action="store_true", default=None,
                   help="allow binding beyond loopback with no token (unsafe)")
    p.add_argument("--log-level", help="debug, info, warning, error")


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of `python -m gcs_service`."""
    parser = argparse.ArgumentParser(prog="python -m gcs_service",
                                     description="corridor-gcs ground-station service")
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("serve", help="run the service (HTTP + Zenoh + store + planners)")
    p.add_argument("--host", help="HTTP bind address (default 127.0.0.1)")
    p.add_argument("--port", type=int, help="HTTP port (default 8080)")
    p.add_argument("--data-dir", help="folder of the SQLite database (default ./var)")
    p.add_argument("--database-url", help="the store: sqlite:///path or "
                   "postgresql://user@host:port/db (default: SQLite in --data-dir); with "
                   "PostgreSQL several instances share one airspace (see README)")
    p.add_argument("--lease", dest="lease_s", type=float,
                   help="seconds after an instance's last heartbeat before another takes its "
                   "flights over (default 5)")
    p.add_argument("--no-zenoh", dest="zenoh_enabled", action="store_false", default=None,
                   help="run without Zenoh")
    p.add_argument("--remote-planners", action="store_true", default=None,
                   help="also plan stored missions on the planner nodes seen over Zenoh")
    p.add_argument("--protect-reads", action="store_true", default=None,
                   help="GET /v1/* and the Zenoh publications need the API token too")
    p.add_argument("--allowed-host", dest="allowed_hosts", action="append", metavar="NAME",
                   help="a Host header name to answer to (repeatable; default: loopback names, "
                   "the bind address and this machine's name)")
    p.add_argument("--station-token-file", metavar="FILE",
                   help="read the station credential (GCS_STATION_TOKEN, Zenoh user "
                   "'station' on a router) from FILE's first line")
    _common(p)
    p = sub.add_parser("worker", help="run a planner node that answers gcs/plan over Zenoh")
    p.add_argument("--health-file", metavar="FILE",
                   help="touch FILE every 5 s while the node is healthy (workers warm, Zenoh "
                   "session up), for a container healthcheck: it has no HTTP")
    _common(p)
    p = sub.add_parser("router", help="run a Zenoh router for several stations and planner "
                       "nodes (they connect with --zenoh-mode client)")
    p.add_argument("--zenoh-listen", action="append", metavar="ENDPOINT",
                   help="endpoint to listen on (repeatable; default tcp/127.0.0.1:7447)")
    p.add_argument("--zenoh-prefix", help="key prefix of the access rules (default gcs)")
    p.add_argument("--api-token-file", metavar="FILE",
                   help="admit Zenoh user 'client' with the API token in FILE")
    p.add_argument("--planner-token-file", metavar="FILE",
                   help="admit Zenoh user 'planner' with the planner token in FILE")
    p.add_argument("--station-token-file", metavar="FILE",
                   help="admit Zenoh user 'station' with the station token in FILE")
    p.add_argument("--allow-remote-without-token", action="store_true", default=None,
                   help="listen beyond loopback with no token: anyone may join (unsafe)")
    p.add_argument("--health-file", metavar="FILE",
                   help="touch FILE every 5 s while the router is open (container healthcheck)")
    p.add_argument("--log-level", help="debug, info, warning, error")
    return parser


HEALTH_PERIOD_S = 5.0


def health_file_fresh(path: str, max_age_s: float = 3 * HEALTH_PERIOD_S) -> bool:
    """True when `path` was touched within `max_age_s` (the container healthchecks' test)."""
    import time

    try:
        return time.time() - os.path.getmtime(path) < max_age_s
    except OSError:
        return False


def _settings(args: argparse.Namespace) -> Settings | None:
    from pydantic import ValidationError

    from gcs_service.settings import Settings

    keys = ("host", "port", "data_dir", "database_url", "lease_s", "zenoh_enabled",
            "zenoh_listen", "zenoh_connect", "zenoh_prefix", "instance", "workers",
            "plan_timeout_s", "api_token", "zenoh_mode", "station_token_file",
            "api_token_file", "planner_token_file", "allowed_hosts",
            "allow_remote_without_token", "log_level", "remote_planners", "protect_reads")
    overrides = {k: getattr(args, k) for k in keys if getattr(args, k, None) is not None}
    if args.command == "worker" and "zenoh_listen" not in overrides \
            and "GCS_ZENOH_LISTEN" not in os.environ:
        overrides["zenoh_listen"] = []  # a worker connects; it need not listen
    try:
        return Settings(**overrides)
    except ValidationError as exc:
        first = exc.errors()[0]
        field = ".".join(str(p) for p in first["loc"])
        where = f"setting {field}: " if field else "settings: "
        msg = str(first["msg"]).removeprefix("Value error, ")
        print(f"error: {where}{msg}", file=sys.stderr)
        return None


class PortBusyError(Exception):
    """A port the service must listen on is taken (or not ours to take)."""


def _bind_tcp(host: str, port: int, what: str) -> socket.socket:
    """A TCP socket bound to (host, port), not yet listening; PortBusyError says why not."""
    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)
    except socket.gaierror as exc:
        raise PortBusyError(f"{what}: cannot resolve {host!r} ({exc.strerror})") from None
    family, _, _, _, addr = infos[0]
    sock = socket.socket(family, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        sock.bind(addr)
    except OSError as exc:
        sock.close()
        raise PortBusyError(f"{what}: cannot listen on {host}:{port} ({exc.strerror or exc}); "
                            "is another service running there?") from None
    return sock


def check_zenoh_endpoints(endpoints: list[str]) -> None:
    """Each `tcp/HOST:PORT` listen endpoint is free now (PortBusyError otherwise)."""
    for ep in endpoints:
        proto, _, rest = ep.partition("/")
        host, _, port = rest.split("#")[0].rpartition(":")
        if proto != "tcp" or not port.isdigit() or int(port) == 0:
            continue
        _bind_tcp(host.strip("[]"), int(port),
                  f"Zenoh listen endpoint {ep} (setting zenoh_listen)").close()


def cmd_serve(settings: Settings) -> int:
    """Run uvicorn with the app until SIGINT/SIGTERM, on a socket bound before the start."""
    import uvicorn

    from gcs_service.app import create_app

    try:
        if settings.zenoh_enabled:
            check_zenoh_endpoints(list(settings.zenoh_listen))
        sock = _bind_tcp(settings.host, settings.port, "HTTP (settings host, port)")
    except PortBusyError as exc:
        log.error(str(exc))
        print(f"error: {exc}", file=sys.stderr)
        return 2
    config = uvicorn.Config(create_app(settings), host=settings.host, port=settings.port,
                            log_config=None, timeout_graceful_shutdown=3, lifespan="on")
    server = uvicorn.Server(config)
    try:
        server.run(sockets=[sock])
    finally:
        sock.close()
    return 0 if server.started else 1


def _mission_name(payload: bytes) -> str | None:
    """The `name` of a mission document in a query's payload, for the log (None if unread)."""
    import json

    try:
        name = json.loads(payload).get("name")
    except (ValueError, AttributeError):
        return None
    return name if isinstance(name, str) else None


async def _planner_node(settings: Settings, health_file: str | None = None) -> None:
    from gcs_service.bus import ZenohBus, bus_limits
    from gcs_service.jobs import WorkerPool
    from gcs_service.missions import plan_query
    from gcs_service.zenoh_auth import planner_auth

    pool = WorkerPool(settings.worker_count, settings.planner_function, settings.warmup)
    bus = ZenohBus(settings.zenoh_prefix, settings.instance, settings.zenoh_listen,
                   settings.zenoh_connect, **bus_limits(settings),
                   auth=planner_auth(settings))
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    pool.start()
    try:
        await pool.wait_warm(300.0)

        async def on_plan(payload: bytes, attachment: dict) -> tuple[bool, dict]:
            name = await asyncio.to_thread(_mission_name, payload)
            log.info("plan query received", extra={"fields": {"mission": name}})
            t0 = time.perf_counter()
            ok, body = await plan_query(settings, pool, payload, attachment)
            log.info("plan query answered", extra={"fields": {
                "mission": name, "ok": ok, "plan_s": round(time.perf_counter() - t0, 3),
                "error": None if ok else body.get("error", {}).get("message")}})
            return ok, body

        await bus.open(on_plan=on_plan, role="planner")
        log.info("planner node ready", extra={"fields": {
            "instance": settings.instance, "workers": pool.size}})
        while not stop.is_set():
            if health_file and pool.warm and bus.up:
                with open(health_file, "a"):
                    os.utime(health_file)
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(stop.wait(), HEALTH_PERIOD_S)
    finally:
        await bus.close()
        await pool.close()
        log.info("planner node stopped")


def main(argv: list[str] | None = None) -> int:
    """Entry point; returns the exit status."""
    from gcs_service.jobs import THREAD_ENV

    for var in THREAD_ENV:  # one BLAS/OpenMP thread here too (see jobs.single_threaded_math)
        os.environ.setdefault(var, "1")
    args = build_parser().parse_args(argv)
    settings = _settings(args)
    if settings is None:
        return 2
    from gcs_service.logs import configure_logging

    configure_logging(settings.log_level)
    if getattr(args, "api_token", None) is not None:
        log.warning("--api-token on the command line is deprecated: every user of this machine "
                    "sees it in `ps`; use GCS_API_TOKEN or --api-token-file")
    problem = settings.exposure_problem(role=args.command)
    if problem:
        log.error(problem)
        print(f"error: {problem}", file=sys.stderr)
        return 2
    if args.command == "serve":
        from pathlib import Path

        from gcs_service.store import check_database_file, parse_database_url

        kind, where = parse_database_url(settings.database_url, settings.data_dir)
        problem = check_database_file(Path(where)) if kind == "sqlite" else None
        if problem:
            print(f"error: refusing to start: {problem}", file=sys.stderr)
            return 2
        return cmd_serve(settings)
    if args.command == "router":
        from gcs_service.router import run_router

        try:
            check_zenoh_endpoints(list(settings.zenoh_listen))
        except PortBusyError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
        return run_router(settings, args.health_file)
    try:
        asyncio.run(_planner_node(settings, getattr(args, "health_file", None)))
    except ConnectionError as exc:  # no router, or it refused our credentials
        log.error(str(exc))
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
