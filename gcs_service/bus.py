"""The Zenoh adapter: every Zenoh call of the service lives in this module.

Keys (prefix `p`, default `gcs`; CONTRACTS.md §5):
- `p/missions/submit`            subscriber: a mission document → the HTTP intake path
- `p/missions/ack/{request_id}`  publication: the outcome of one submission (id + status, or error)
- `p/plan`                       queryable: mission → plan document, or `reply_err` with an error
- `p/planners/{instance}/plan`   queryable: the same, addressed to one planner (load balancing)
- `p/missions/{id}/status`, `p/missions/{id}/plan`  publications
- `p/alive/service/{instance}`, `p/alive/planner/{instance}`  liveliness tokens

With `remote_planners`, the service also follows the planners' liveliness tokens and sends
stored missions to the other planners' `p/planners/{instance}/plan` (`watch_planners`,
`plan_on`). A station's own planner token is not a planner node's: on a shared router the other
stations' (those that also hold `p/alive/service/{instance}`) are left out.

A planner that is stopping answers `{"error": {...}, "retry": true}` (`PlanReply.retry`).

Submissions and queries carry an optional attachment: a UTF-8 JSON object with `token` (the API
token), `request_id` and `idempotency_key`; an attachment that is not a JSON object is taken as
the bare token. Callbacks run on a Zenoh (Rust) thread: they only copy bytes and hand the work to
the asyncio loop with `call_soon_threadsafe`. Puts and replies run on one dedicated thread, in
order, with `CongestionControl.BLOCK`, so the loop never blocks on the network.
"""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import json
import logging
import re
import threading
import uuid
from collections.abc import Awaitable, Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import zenoh

from gcs_service.errors import error_body
from gcs_service.zenoh_auth import ZenohAuth, make_config, open_session

__all__ = ["PlanReply", "PlannerClient", "ZenohBus", "ask_planner", "make_config", "retry_body"]

if TYPE_CHECKING:
    from gcs_service.settings import Settings

log = logging.getLogger("gcs_service.bus")

SubmitHandler = Callable[[bytes, dict], Awaitable[None]]
PlanHandler = Callable[[bytes, dict], Awaitable[tuple[bool, dict]]]


def parse_attachment(raw: bytes | None) -> dict:
    """The attachment as a dict: `{"token"?, "request_id"?, "idempotency_key"?}`."""
    if not raw:
        return {}
    try:
        obj = json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, ValueError):
        return {"token": raw.decode("utf-8", "replace")}
    if not isinstance(obj, dict):
        return {"token": raw.decode("utf-8", "replace")}
    out = {k: v for k, v in obj.items() if isinstance(v, str) and _is_text(v)}
    timeout = obj.get("timeout_s")
    if isinstance(timeout, int | float) and not isinstance(timeout, bool):
        out["timeout_s"] = str(timeout)
    if "request_id" in out and not _REQUEST_ID.fullmatch(out["request_id"]):
        del out["request_id"]  # it names a key expression: letters, digits, '_' and '-' only
    return out


_REQUEST_ID = re.compile(r"[A-Za-z0-9_-]{1,128}")


def _is_text(value: str) -> bool:
    """False for a string with a lone surrogate (it could not be stored or sent back)."""
    try:
        value.encode("utf-8")
    except UnicodeEncodeError:
        return False
    return True


def bus_limits(settings: Settings) -> dict[str, Any]:
    """ZenohBus's options from the settings: intake bounds (payload size, submissions,
    queries) and the Zenoh mode (peer, or client of a router)."""
    return {"max_payload_bytes": settings.max_body_bytes,
            "max_submissions": settings.zenoh_max_inflight,
            "max_queries": settings.max_plan_queries, "mode": settings.zenoh_mode}


def _json_bytes(obj: Any) -> bytes:
    return json.dumps(obj, allow_nan=False, separators=(",", ":")).encode()


def _bytes_of(zb: zenoh.ZBytes | None) -> bytes:
    return zb.to_bytes() if zb is not None else b""


class ZenohBus:
    """One Zenoh session with the service's (or a planner worker's) declarations."""

    def __init__(self, prefix: str, instance: str, listen: list[str], connect: list[str], *,
                 max_payload_bytes: int | None = None, max_submissions: int | None = None,
                 max_queries: int | None = None, auth: ZenohAuth | None = None,
                 mode: str = "peer") -> None:
        self.prefix = prefix
        self._auth = auth
        self._mode = mode
        # intake bounds, checked on the Zenoh thread before a payload is copied
        self._max_payload = max_payload_bytes
        self._limits = {"submit": max_submissions, "query": max_queries}
        self._inflight = {"submit": 0, "query": 0}
        self._inflight_lock = threading.Lock()
        self.instance = instance
        self._listen = listen
        self._connect = connect
        self._session: zenoh.Session | None = None
        self._decls: list[Any] = []
        self._io = ThreadPoolExecutor(max_workers=1, thread_name_prefix="zenoh-io")
        self._loop: asyncio.AbstractEventLoop | None = None
        self._tasks: set[asyncio.Task] = set()
        self._on_submit: SubmitHandler | None = None
        self._on_plan: PlanHandler | None = None
        # queries to remote planners wait for a whole plan: their own threads, not the io one
        self._queries = ThreadPoolExecutor(max_workers=16, thread_name_prefix="zenoh-query")

    @property
    def up(self) -> bool:
        """True while the session is open and the declarations are in place."""
        return self._session is not None and not self._session.is_closed()

    async def open(self, *, on_plan: PlanHandler, on_submit: SubmitHandler | None = None,
                   role: str = "service") -> None:
        """Open the session and declare: plan queryables, submit subscriber (if given), tokens."""
        self._loop = asyncio.get_running_loop()
        self._on_plan, self._on_submit = on_plan, on_submit
        await self._loop.run_in_executor(self._io, self._open_sync, role)
        log.info("zenoh session up", extra={"fields": {
            "listen": self._listen, "connect": self._connect, "prefix": self.prefix,
            "instance": self.instance, "role": role, "mode": self._mode}})

    def _open_sync(self, role: str) -> None:
        s = open_session(self._listen, self._connect, self._auth, self._mode)
        self._session = s
        p = self.prefix
        self._decls.append(s.declare_queryable(f"{p}/plan", self._on_query, complete=True))
        self._decls.append(s.declare_queryable(f"{p}/planners/{self.instance}/plan",
                                               self._on_query, complete=True))
        if self._on_submit is not None:
            self._decls.append(s.declare_subscriber(f"{p}/missions/submit", self._on_sample))
        if role == "service":  # before its planner token: others see it is a station first
            self._decls.append(s.liveliness().declare_token(f"{p}/alive/service/{self.instance}"))
        self._decls.append(s.liveliness().declare_token(f"{p}/alive/planner/{self.instance}"))

    async def watch_planners(self, on_change: Callable[[str, bool], None]) -> None:
        """Call `on_change(instance, alive)` on the event loop whenever a planner's liveliness
        token (`p/alive/planner/{instance}`) appears or goes; the ones alive now first.

        Another station's planner token is not reported (and reported gone if its service
        token is seen after it): stations plan on their own workers and the planner nodes."""
        assert self._loop is not None, "open() first"
        loop = self._loop
        lock = threading.Lock()
        reported: set[str] = set()  # planners reported alive
        services: set[str] = set()

        pending: set[str] = set()  # planner tokens being checked for a station's
        def report(name: str, alive: bool) -> None:
            with contextlib.suppress(RuntimeError):  # the loop closed
                loop.call_soon_threadsafe(on_change, name, alive)

        def confirm_planner(name: str) -> None:
            # a new planner token: a station's service token, declared before its planner
            # token, may still be on its way through a router — ask for it before reporting
            with contextlib.suppress(Exception):  # the session closing: decide on what is seen
                if self._session is not None and any(
                        r.ok is not None for r in self._session.liveliness().get(
                            f"{self.prefix}/alive/service/{name}", timeout=1.0)):
                    with lock:
                        services.add(name)
            with lock:
                if name not in pending:  # gone meanwhile
                    return
                pending.discard(name)
                if name in services or name in reported:
                    return
                reported.add(name)
            report(name, True)

        def on_alive(sample: zenoh.Sample) -> None:
            # one subscriber for both kinds; a planner that turns out to be a station (its
            # service token seen after its planner token) is taken back
            kind, _, name = str(sample.key_expr).rpartition("/")
            alive = sample.kind == zenoh.SampleKind.PUT
            with lock:
                if kind.endswith("/service"):
                    (services.add if alive else services.discard)(name)
                    if not alive or name not in reported:
                        return
                    alive = False
                elif not kind.endswith("/planner") or (alive and name in services):
                    return
                elif not alive:
                    pending.discard(name)
                    if name not in reported:
                        return
                elif self._session is not None:  # checked off the subscriber's thread
                    pending.add(name)
                    try:
                        self._io.submit(confirm_planner, name)
                        return
                    except RuntimeError:  # the executor shut down: report as seen
                        pending.discard(name)
                (reported.add if alive else reported.discard)(name)
            report(name, alive)

        def declare() -> None:
            assert self._session is not None
            live = self._session.liveliness()
            for reply in live.get(f"{self.prefix}/alive/service/*", timeout=2.0):
                if reply.ok is not None:  # the stations up now, before any planner is told
                    services.add(str(reply.ok.key_expr).rsplit("/", 1)[-1])
            self._decls.append(live.declare_subscriber(
                f"{self.prefix}/alive/*/*", on_alive, history=True))

        await loop.run_in_executor(self._io, declare)

    async def plan_on(self, instance: str, document: dict, token: str | None,
                      timeout_s: float) -> PlanReply | None:
        """Ask planner `instance` (`p/planners/{instance}/plan`) for a plan; None when it does
        not answer within `timeout_s` (gone, or too slow)."""
        assert self._loop is not None, "open() first"
        return await self._loop.run_in_executor(self._queries, self._plan_on_sync, instance,
                                                document, token, timeout_s)

    def _plan_on_sync(self, instance: str, document: dict, token: str | None,
                      timeout_s: float) -> PlanReply | None:
        if self._session is None or self._session.is_closed():
            return None
        try:
            return ask_planner(self._session, self.prefix, instance, document, token, timeout_s)
        except Exception:  # broad: a failed query is an unanswered one (None), logged
            log.exception("zenoh query to a planner failed", extra={"fields": {
                "instance": instance}})
        return None

    async def close(self) -> None:
        """Undeclare everything, then close the session; idempotent."""
        if self._loop is not None and self._session is not None:
            await self._loop.run_in_executor(self._io, self._close_sync)
        self._io.shutdown(wait=True)
        self._queries.shutdown(wait=False, cancel_futures=True)

    def _close_sync(self) -> None:
        for d in reversed(self._decls):
            with contextlib.suppress(Exception):
                d.undeclare()
        self._decls.clear()
        if self._session is not None:
            with contextlib.suppress(Exception):
                self._session.close()

    # ------------------------------------------------------------ callbacks (Rust thread)

    def _hand_off(self, coro_fn: Callable[..., Awaitable[None]], *args: Any) -> bool:
        loop = self._loop
        if loop is None or loop.is_closed():
            return False
        try:
            loop.call_soon_threadsafe(self._start_task, coro_fn, args)
        except RuntimeError:  # the loop closed between the check and the call
            return False
        return True

    def _start_task(self, coro_fn: Callable[..., Awaitable[None]], args: tuple) -> None:
        task = asyncio.ensure_future(coro_fn(*args))
        self._tasks.add(task)
        task.add_done_callback(self._tasks.discard)

    def _refusal(self, kind: str, payload: zenoh.ZBytes | None) -> dict | None:
        """An error body when this submission or query must be refused before it is read (too
        large, or too many in flight); otherwise None, and one more is counted in flight."""
        size = len(payload) if payload is not None else 0
        if self._max_payload is not None and size > self._max_payload:
            return error_body("payload", f"payload of {size} bytes exceeds the limit of "
                              f"{self._max_payload} bytes (setting max_body_bytes)")
        limit = self._limits[kind]
        with self._inflight_lock:
            if limit is not None and self._inflight[kind] >= limit:
                setting = "zenoh_max_inflight" if kind == "submit" else "max_plan_queries"
                return error_body(None, f"busy: {limit} {kind}s are in flight (setting "
                                  f"{setting}); try again later")
            self._inflight[kind] += 1
        return None

    def _done(self, kind: str) -> None:
        with self._inflight_lock:
            self._inflight[kind] -= 1

    def _on_sample(self, sample: zenoh.Sample) -> None:
        att = parse_attachment(_bytes_of(sample.attachment))
        refusal = self._refusal("submit", sample.payload)
        if refusal is not None:
            self._hand_off(self._reject_submit, att, refusal)
        elif not self._hand_off(self._handle_submit, _bytes_of(sample.payload), att):
            self._done("submit")

    def _on_query(self, query: zenoh.Query) -> None:
        refusal = self._refusal("query", query.payload)
        if refusal is not None:
            self._io.submit(self._reply_sync, query, False, refusal)
            return
        payload, att = _bytes_of(query.payload), parse_attachment(_bytes_of(query.attachment))
        if not self._hand_off(self._handle_query, query, payload, att):
            self._done("query")
            self._reply_sync(query, False, retry_body("service is shutting down"))

    @property
    def in_flight(self) -> dict[str, int]:
        """Submissions and queries being handled now."""
        with self._inflight_lock:
            return dict(self._inflight)

    # ------------------------------------------------------------ handlers (event loop)

    async def _reject_submit(self, attachment: dict, body: dict) -> None:
        request_id = attachment.get("request_id") or uuid.uuid4().hex
        log.info("zenoh submission refused unread", extra={"fields": {
            "request_id": request_id, "reason": body["error"]["message"]}})
        await self.publish_ack(request_id, {"request_id": request_id, "status": "rejected",
                                            **body})

    async def _handle_submit(self, payload: bytes, attachment: dict) -> None:
        assert self._on_submit is not None
        try:
            await self._on_submit(payload, attachment)
        except Exception:  # broad: a task on the loop; nothing above it would log the error
            log.exception("zenoh submission handler failed")
        finally:
            self._done("submit")

    async def _handle_query(self, query: zenoh.Query, payload: bytes, attachment: dict) -> None:
        assert self._on_plan is not None and self._loop is not None
        try:
            ok, body = await self._on_plan(payload, attachment)
        except Exception:  # broad: every query is answered, with an error if need be
            log.exception("zenoh plan query handler failed")
            ok, body = False, error_body(None, "internal error; see the service log")
        finally:
            self._done("query")
        await self._loop.run_in_executor(self._io, self._reply_sync, query, ok, body)

    def _reply_sync(self, query: zenoh.Query, ok: bool, body: dict) -> None:
        """Answer and finish the query (always drops it, so the querier never waits)."""
        try:
            if ok:
                query.reply(query.key_expr, _json_bytes(body),
                            encoding=zenoh.Encoding.APPLICATION_JSON,
                            attachment=_json_bytes({"instance": self.instance}))
            else:
                query.reply_err(_json_bytes(body), encoding=zenoh.Encoding.APPLICATION_JSON)
        except Exception:  # broad: the query is dropped below whatever the reply raised
            log.exception("zenoh reply failed")
            with contextlib.suppress(Exception):
                query.reply_err(_json_bytes(error_body(None, "internal error; see the log")))
        finally:
            query.drop()

    # ------------------------------------------------------------ publications

    async def publish(self, key_suffix: str, obj: dict) -> None:
        """Put `obj` (JSON) on `prefix/key_suffix`, reliably and in order."""
        if not self.up or self._loop is None:
            return
        await self._loop.run_in_executor(self._io, self._put_sync, key_suffix, obj)

    def _put_sync(self, key_suffix: str, obj: dict) -> None:
        if self._session is None:
            return
        try:
            self._session.put(f"{self.prefix}/{key_suffix}", _json_bytes(obj),
                              encoding=zenoh.Encoding.APPLICATION_JSON,
                              congestion_control=zenoh.CongestionControl.BLOCK)
        except Exception:  # broad: a publication is best effort; the io thread goes on
            log.exception("zenoh put failed", extra={"fields": {"key": key_suffix}})

    async def publish_status(self, mission_id: str, status: dict) -> None:
        """`p/missions/{id}/status`."""
        await self.publish(f"missions/{mission_id}/status", status)

    async def publish_plan(self, mission_id: str, plan_doc: dict) -> None:
        """`p/missions/{id}/plan`."""
        await self.publish(f"missions/{mission_id}/plan", plan_doc)

    async def publish_ack(self, request_id: str, ack: dict) -> None:
        """`p/missions/ack/{request_id}`: the outcome of one Zenoh submission."""
        await self.publish(f"missions/ack/{request_id}", ack)


# ---------------------------------------------------------------- client side


def retry_body(message: str) -> dict:
    """The error reply of a planner that cannot take the query now: ask again or elsewhere."""
    return {**error_body(None, message), "retry": True}


@dataclass(frozen=True)
class PlanReply:
    """Answer of a planner: `ok` with the plan document, or the error object; `retry`: the
    planner could not take the query now (it is stopping), nothing is wrong with the mission."""

    ok: bool
    body: dict
    instance: str | None
    retry: bool = False


def ask_planner(session: zenoh.Session, prefix: str, instance: str, document: dict,
                token: str | None, timeout_s: float) -> PlanReply | None:
    """One blocking query on `prefix/planners/{instance}/plan`: its first reply, or None when
    there is none within `timeout_s`. An ok reply names the instance that answered."""
    # the deadline travels with the query: the planner drops it once we have stopped waiting
    # (a second later, so that its "deadline passed" reply is never what we read)
    attachment = _json_bytes({"timeout_s": timeout_s + 1.0,
                              **({"token": token} if token else {})})
    replies = session.get(f"{prefix}/planners/{instance}/plan", payload=_json_bytes(document),
                          attachment=attachment, timeout=timeout_s,
                          congestion_control=zenoh.CongestionControl.BLOCK)
    for r in replies:
        if r.ok is not None:
            att = parse_attachment(_bytes_of(r.ok.attachment))
            return PlanReply(True, json.loads(_bytes_of(r.ok.payload)),
                             att.get("instance", instance))
        if r.err is not None:
            body = json.loads(_bytes_of(r.err.payload))
            return PlanReply(False, body, instance,
                             retry=isinstance(body, dict) and body.get("retry") is True)
    return None


class PlannerClient:
    """Load-balancing client of the planners on a Zenoh network.

    Zenoh routes a `get` on `p/plan` to one best-matching queryable, always the same one; to share
    the work, this client follows the planners' liveliness tokens and sends each query to the
    next planner in turn on `p/planners/{instance}/plan`, trying the others if one is silent.
    """

    def __init__(self, prefix: str = "gcs", connect: list[str] | None = None,
                 listen: list[str] | None = None, user: str | None = None,
                 password: str | None = None, mode: str = "peer") -> None:
        self.prefix = prefix
        auth = ZenohAuth(user=user, password=password) if user and password else None
        self._session = zenoh.open(make_config(listen or [], connect or [], auth, mode=mode))
        self._planners: set[str] = set()
        self._lock = threading.Lock()
        self._rr = itertools.count()
        self._sub = self._session.liveliness().declare_subscriber(
            f"{prefix}/alive/planner/*", self._on_alive, history=True)

    def _on_alive(self, sample: zenoh.Sample) -> None:
        name = str(sample.key_expr).rsplit("/", 1)[-1]
        with self._lock:
            if sample.kind == zenoh.SampleKind.PUT:
                self._planners.add(name)
            else:
                self._planners.discard(name)

    def planners(self) -> list[str]:
        """Instances whose liveliness token is visible, sorted."""
        with self._lock:
            return sorted(self._planners)

    def plan(self, document: dict, token: str | None = None, timeout_s: float = 60.0,
             instance: str | None = None) -> PlanReply:
        """Plan `document` on the next planner (or on `instance`); blocking.

        Raises LookupError when no planner answers.
        """
        names = [instance] if instance else self.planners()
        if not names:
            raise LookupError(f"no planner is alive under {self.prefix}/alive/planner/*")
        start = next(self._rr) % len(names)
        for name in names[start:] + names[:start]:
            reply = ask_planner(self._session, self.prefix, name, document, token, timeout_s)
            if reply is not None:
                return reply
        raise LookupError("no planner answered")

    def close(self) -> None:
        """Undeclare and close the session."""
        with contextlib.suppress(Exception):
            self._sub.undeclare()
        self._session.close()
