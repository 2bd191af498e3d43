"""Request guards in front of every route (ASGI middleware): Host, Origin and body media type.

- Host: only the configured names (`Settings.host_names`: loopback names, the bind address and
  this machine's name by default, and any IP address unless `allowed_hosts` is set) are
  answered, so a DNS-rebinding page that points its own name at 127.0.0.1 gets 421 instead of
  the API.
- Origin / Sec-Fetch-Site: a mutating request (POST, PUT, PATCH, DELETE) sent by a browser from
  another site is refused (403), whatever its body: a cross-site form or `fetch` without a
  preflight cannot execute, abort or submit.
- Content-Type: a mutating request with a body must say `application/json` or
  `application/<anything>+json` (parameters such as `charset` allowed); `text/plain;charset=json`
  and friends get 415. Browsers send those types only after a CORS preflight, which we never
  grant.
"""

from __future__ import annotations

import ipaddress
import json
import re
from collections.abc import Awaitable, Callable, MutableMapping
from typing import Any
from urllib.parse import urlsplit

from gcs_service.errors import error_body

Scope = MutableMapping[str, Any]
Message = MutableMapping[str, Any]
Receive = Callable[[], Awaitable[Message]]
Send = Callable[[Message], Awaitable[None]]
ASGIApp = Callable[[Scope, Receive, Send], Awaitable[None]]

_MUTATING = {"POST", "PUT", "PATCH", "DELETE"}
_JSON_TYPE = re.compile(r"^application/(?:json|[a-z0-9!#$&^_.+-]+\+json)$")


def json_media_type(content_type: str) -> bool:
    """True for `application/json` and `application/*+json`, with or without parameters."""
    return bool(_JSON_TYPE.match(content_type.split(";", 1)[0].strip().lower()))


def host_name(host_header: str) -> str:
    """The name part of a Host header (`[::1]:8080` → `::1`, `Example.org:80` → `example.org`)."""
    h = host_header.strip().lower()
    if h.startswith("["):
        return h[1:h.find("]")] if "]" in h else h
    return h.rsplit(":", 1)[0] if h.count(":") == 1 else h


class RequestGuard:
    """Refuses requests for other hosts, cross-site mutations and non-JSON bodies."""

    def __init__(self, app: ASGIApp, host_names: list[str], ip_literals: bool = True) -> None:
        self.app = app
        self.any_host = "*" in host_names
        self.names = {host_name(n) if n.startswith("[") else n.lower() for n in host_names}
        # a rebinding page always sends its own *name*; an address typed by the operator
        # (http://192.168.1.5:8080/) is no such attack, so addresses pass unless names are set
        self.ip_literals = ip_literals

    def _known(self, host: str) -> bool:
        if self.any_host or host in self.names:
            return True
        if not self.ip_literals:
            return False
        try:
            ipaddress.ip_address(host)
        except ValueError:
            return False
        return True

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        headers = {k.decode("latin-1").lower(): v.decode("latin-1")
                   for k, v in scope.get("headers", [])}
        problem = self._problem(scope["method"].upper(), headers)
        if problem is None:
            await self.app(scope, receive, send)
            return
        status, field, message = problem
        body = json.dumps(error_body(field, message)).encode()
        await send({"type": "http.response.start", "status": status, "headers": [
            (b"content-type", b"application/json"), (b"content-length", str(len(body)).encode())]})
        await send({"type": "http.response.body", "body": body})

    def _problem(self, method: str, headers: dict[str, str]) -> tuple[int, str, str] | None:
        host = host_name(headers.get("host", ""))
        if not self._known(host):
            return (421, "Host", f"this service does not answer to the host name {host!r} "
                    "(setting allowed_hosts)")
        if method not in _MUTATING:
            return None
        if headers.get("sec-fetch-site", "").lower() == "cross-site":
            return (403, "Origin", "cross-site requests may not change anything here")
        origin = headers.get("origin")
        if origin is not None and origin != "null" and not self.any_host:
            if not self._known(host_name(urlsplit(origin).netloc)):
                return (403, "Origin", f"requests from the web origin {origin!r} may not change "
                        "anything here")
        elif origin == "null":
            return (403, "Origin", "requests from an opaque origin may not change anything here")
        ctype = headers.get("content-type")
        has_body = headers.get("content-length", "0") not in ("", "0") or \
            "transfer-encoding" in headers
        if ctype is None and not has_body:
            return None
        if ctype is None or not json_media_type(ctype):
            return (415, "Content-Type", f"content type {ctype!r} is not JSON; send "
                    "application/json (or application/*+json)")
        return None
