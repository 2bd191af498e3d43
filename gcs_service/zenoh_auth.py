"""Who may join the service's Zenoh network: Zenoh's own user-password authentication and
access control (eclipse-zenoh 1.x `transport/auth/usrpwd` and `access_control`).

With `protect_reads` or `remote_planners` (`Settings.zenoh_auth`), the service's listener admits
only peers that authenticate:

- user `client`, password the API token: may submit, query `p/plan` and read the publications;
  may not pose as a planner or the service (no planner/service liveliness tokens, no
  queryables on `p/plan` or `p/planners/**`, no puts on the service's publication keys);
- user `planner`, password the planner token: may declare planner liveliness tokens and
  queryables and reply; may not read mission publications, submit, or hold a service token.

An anonymous peer (or a wrong password) cannot connect at all, so it receives nothing. A planner
node connects with user `planner`; the service never sends it the API token. The dictionary
file Zenoh reads is written to a private temporary folder and deleted once the session is open.

Several stations on one Zenoh router (`python -m gcs_service router`, README "Several
stations"): the router's listener does the above for everyone, and admits a third user,
`station` with the station token, with no restriction; stations and planner nodes connect to it
in Zenoh `client` mode (measured with eclipse-zenoh 1.10.2: peers connected to a router were
admitted but saw none of each other's declarations; clients see everything through it).
"""

from __future__ import annotations

import dataclasses
import json
import logging
import os
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import zenoh

from gcs_service.settings import Settings

CLIENT_USER = "client"
PLANNER_USER = "planner"
STATION_USER = "station"
#: seconds a Zenoh client waits for its router at start (Zenoh refuses to open without one)
ROUTER_WAIT_S = 60.0

log = logging.getLogger("gcs_service.zenoh")


@dataclass(frozen=True)
class ZenohAuth:
    """Credentials this session presents (`user`, `password`) and, on a listening service,
    the accepted ones (`accepted`: user → password) and its access-control rules."""

    user: str | None = None
    password: str | None = None
    accepted: dict[str, str] | None = None
    acl: dict | None = None
    tls: dict | None = None  # Zenoh's transport/link/tls section (tls/ endpoints)


def tls_config(settings: Settings) -> dict | None:
    """`transport/link/tls` from the zenoh_tls_* settings (None: none set). The certificate
    and key serve both listening (a router) and connecting (a client); with a root CA as
    well, mutual TLS on both sides. Measured with eclipse-zenoh 1.10.2: a client must set
    enable_mtls too, or the mutual-TLS router refuses it even with a certificate."""
    tls: dict = {}
    if settings.zenoh_tls_root_ca is not None:
        tls["root_ca_certificate"] = str(settings.zenoh_tls_root_ca)
    if settings.zenoh_tls_certificate is not None and settings.zenoh_tls_private_key is not None:
        cert, key = str(settings.zenoh_tls_certificate), str(settings.zenoh_tls_private_key)
        tls.update(listen_certificate=cert, listen_private_key=key, connect_certificate=cert,
                   connect_private_key=key)
        if "root_ca_certificate" in tls:
            tls["enable_mtls"] = True
    return tls or None


def _with_tls(auth: ZenohAuth | None, settings: Settings) -> ZenohAuth | None:
    tls = tls_config(settings)
    if tls is None:
        return auth
    return ZenohAuth(tls=tls) if auth is None else dataclasses.replace(auth, tls=tls)


def _acl(prefix: str) -> dict:
    p = prefix
    service_keys = [f"{p}/missions/*/status", f"{p}/missions/*/plan", f"{p}/missions/ack/**",
                    f"{p}/vehicles/**"]
    rules = [
        {"id": "not-a-planner", "permission": "deny", "flows": ["ingress"],
         "messages": ["liveliness_token", "declare_queryable"],
         "key_exprs": [f"{p}/alive/**", f"{p}/plan", f"{p}/planners/**"]},
        {"id": "not-the-service", "permission": "deny", "flows": ["ingress"],
         "messages": ["put", "delete"], "key_exprs": service_keys},
        {"id": "not-a-station", "permission": "deny", "flows": ["ingress"],
         "messages": ["liveliness_token"], "key_exprs": [f"{p}/alive/service/**"]},
        {"id": "no-mission-reads", "permission": "deny", "flows": ["ingress", "egress"],
         "messages": ["declare_subscriber", "put", "delete"],
         "key_exprs": [f"{p}/missions/**", f"{p}/vehicles/**"]},
    ]
    return {"enabled": True, "default_permission": "allow", "rules": rules,
            "subjects": [{"id": "clients", "usernames": [CLIENT_USER]},
                         {"id": "planners", "usernames": [PLANNER_USER]}],
            "policies": [{"rules": ["not-a-planner", "not-the-service"],
                          "subjects": ["clients"]},
                         {"rules": ["not-the-service", "not-a-station", "no-mission-reads"],
                          "subjects": ["planners"]}]}


def service_auth(settings: Settings) -> ZenohAuth | None:
    """The service's side: who its listener admits and what each may do (None: open); in
    `client` mode (on a router) the credentials it presents, user `station`; and its TLS."""
    return _with_tls(_service_auth(settings), settings)


def _service_auth(settings: Settings) -> ZenohAuth | None:
    if settings.zenoh_mode == "client":
        secret = settings.station_secret
        return ZenohAuth(user=STATION_USER, password=secret) if secret else None
    if not settings.zenoh_auth or settings.token is None:
        return None
    accepted = {CLIENT_USER: settings.token}
    if settings.planner_secret:
        accepted[PLANNER_USER] = settings.planner_secret
    return ZenohAuth(accepted=accepted, acl=_acl(settings.zenoh_prefix))


def planner_auth(settings: Settings) -> ZenohAuth | None:
    """A planner node: it authenticates as `planner` with the planner token (None: anonymous),
    with its TLS settings."""
    if settings.planner_secret is None:
        return _with_tls(None, settings)
    return _with_tls(ZenohAuth(user=PLANNER_USER, password=settings.planner_secret), settings)


def router_auth(settings: Settings) -> ZenohAuth | None:
    """The router's listener: `station`, `planner` and `client` with the tokens that are set,
    the planners' and clients' access rules (None: no token set, an open router)."""
    accepted = {user: secret for user, secret in (
        (STATION_USER, settings.station_secret), (PLANNER_USER, settings.planner_secret),
        (CLIENT_USER, settings.token)) if secret}
    if not accepted:
        return _with_tls(None, settings)
    return _with_tls(ZenohAuth(accepted=accepted, acl=_acl(settings.zenoh_prefix)), settings)


def make_config(listen: list[str], connect: list[str], auth: ZenohAuth | None = None,
                dictionary_file: Path | None = None, mode: str = "peer") -> zenoh.Config:
    """Zenoh `mode` (peer, client or router), multicast scouting off, explicit endpoints, and
    the credentials of `auth`."""
    c = zenoh.Config()
    c.insert_json5("mode", json.dumps(mode))
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("listen/endpoints", json.dumps(listen))
    c.insert_json5("connect/endpoints", json.dumps(connect))
    if auth is None:
        return c
    usrpwd: dict[str, str] = {}
    if auth.user is not None and auth.password is not None:
        usrpwd = {"user": auth.user, "password": auth.password}
    if dictionary_file is not None:
        usrpwd["dictionary_file"] = str(dictionary_file)
    if usrpwd:
        c.insert_json5("transport/auth/usrpwd", json.dumps(usrpwd))
    if auth.acl is not None:
        c.insert_json5("access_control", json.dumps(auth.acl))
    if auth.tls is not None:
        c.insert_json5("transport/link/tls", json.dumps(auth.tls))
    return c


def open_session(listen: list[str], connect: list[str], auth: ZenohAuth | None = None,
                 mode: str = "peer", wait_s: float = ROUTER_WAIT_S) -> zenoh.Session:
    """zenoh.open with `auth`; the accepted credentials live on disk only while it opens.

    A `client` cannot open without its router: it tries again every 0.5 s for `wait_s` (wall
    s, logged), then raises ConnectionError naming the endpoints (setting zenoh_connect)."""
    if mode != "client":
        return _open(listen, connect, auth, mode)
    deadline = time.monotonic() + wait_s
    waited = False
    while True:
        try:
            return _open(listen, connect, auth, mode)
        except zenoh.ZError as exc:
            if time.monotonic() >= deadline:
                raise ConnectionError(
                    f"no Zenoh router answered at {', '.join(connect)} (setting zenoh_connect) "
                    f"within {wait_s:g} s, or it refused these credentials: {exc}") from None
            if not waited:
                log.warning("waiting for the Zenoh router", extra={"fields": {
                    "connect": connect, "wait_s": wait_s}})
                waited = True
            time.sleep(0.5)


def _open(listen: list[str], connect: list[str], auth: ZenohAuth | None,
          mode: str) -> zenoh.Session:
    if auth is None or not auth.accepted:
        return zenoh.open(make_config(listen, connect, auth, mode=mode))
    with tempfile.TemporaryDirectory(prefix="gcs-zenoh-") as tmp:
        path = Path(tmp) / "credentials.txt"
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.writelines(f"{user}:{password}\n" for user, password in auth.accepted.items())
        return zenoh.open(make_config(listen, connect, auth, path, mode=mode))
