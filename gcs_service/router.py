"""A Zenoh router for several stations and planner nodes: `python -m gcs_service router`.

eclipse-zenoh's Python package opens a session in `router` mode (no zenohd needed). Its
listener is the one door of the network: with any token set it admits only

- `station` with the station token (GCS_STATION_TOKEN): the service instances, unrestricted;
- `planner` with the planner token (GCS_PLANNER_TOKEN): planner nodes, which may declare
  planner tokens and queryables and reply, but neither read missions nor pose as a station;
- `client` with the API token (GCS_API_TOKEN): submit, query `p/plan`, read publications, but
  never pose as a planner or a station (gcs_service.zenoh_auth's access rules).

Stations and planner nodes connect with `--zenoh-mode client --zenoh-connect tcp/ROUTER:7447`.
The router holds no mission state: stopping it stops the traffic, not the missions.
"""

from __future__ import annotations

import contextlib
import logging
import os
import signal
import threading
from typing import TYPE_CHECKING

from gcs_service.zenoh_auth import open_session, router_auth

if TYPE_CHECKING:
    import zenoh

    from gcs_service.settings import Settings

log = logging.getLogger("gcs_service.router")

HEALTH_PERIOD_S = 5.0


def open_router(settings: Settings) -> zenoh.Session:
    """The router session on `settings.zenoh_listen`, authenticating as `router_auth` says."""
    return open_session(list(settings.zenoh_listen), list(settings.zenoh_connect),
                        router_auth(settings), mode="router")


def run_router(settings: Settings, health_file: str | None = None) -> int:
    """Run the router until SIGINT/SIGTERM; touch `health_file` every 5 s while it is open.
    Returns the exit status."""
    auth = router_auth(settings)
    session = open_router(settings)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    log.info("zenoh router up", extra={"fields": {
        "listen": settings.zenoh_listen, "connect": settings.zenoh_connect,
        "prefix": settings.zenoh_prefix, "zid": str(session.zid()),
        "users": sorted(auth.accepted) if auth and auth.accepted else "anyone (no token set)"}})
    try:
        while not stop.is_set():
            if health_file and not session.is_closed():
                with open(health_file, "a"):
                    os.utime(health_file)
            stop.wait(HEALTH_PERIOD_S)
    finally:
        with contextlib.suppress(Exception):
            session.close()
        log.info("zenoh router stopped")
    return 0
