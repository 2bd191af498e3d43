"""The mission intake and planning loop, shared by HTTP and Zenoh.

submit → validate (schemas) → store (queued) → dispatcher → worker pool (planning) →
store (planned | failed); every status change goes to the event hub (live stream) and to Zenoh.
At start, missions left queued or planning by a crash are queued again.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import hmac
import logging
import time
import uuid

from gcs_service.authority import certify, describe
from gcs_service.bus import ZenohBus
from gcs_service.errors import ServiceError, error_body, to_service_error
from gcs_service.jobs import PRIORITY_QUERY, WorkerPool
from gcs_service.schemas import ACTIVE_STATUSES, decode_json_object, validate_mission_document
from gcs_service.settings import Settings
from gcs_service.store import MissionRecord, SqlStore

log = logging.getLogger("gcs_service.missions")


def token_ok(expected: str | None, supplied: str | None) -> bool:
    """Constant-time token check; True when auth is off."""
    if expected is None:
        return True
    return supplied is not None and hmac.compare_digest(
        expected.encode(), supplied.encode("utf-8", "surrogatepass"))


def query_deadline(settings: Settings, attachment: dict) -> float:
    """When a plan query is dropped (time.monotonic()): after the querier's own `timeout_s`
    (attachment; at most plan_timeout_s), else after plan_query_timeout_s."""
    try:
        wait = float(attachment["timeout_s"])
    except (KeyError, ValueError):
        wait = settings.plan_query_timeout_s
    if not wait > 0:  # also NaN
        wait = settings.plan_query_timeout_s
    return time.monotonic() + min(wait, settings.plan_timeout_s)


async def plan_query(settings: Settings, pool: WorkerPool, payload: bytes,
                     attachment: dict, deadline: float | None = None) -> tuple[bool, dict]:
    """Answer a plan query: (True, plan document) or (False, `{"error": ...}`); never raises.

    Stateless (nothing is stored), so any number of planner processes can answer `p/plan`.
    The payload is read and checked off the event loop; the plan waits for a worker behind
    stored missions and is dropped at the query's deadline (`query_deadline`).
    """
    deadline = query_deadline(settings, attachment) if deadline is None else deadline
    try:
        if not token_ok(settings.token, attachment.get("token")):
            raise ServiceError(401, "missing or wrong API token (attachment field 'token')",
                               "attachment.token")
        doc = await asyncio.to_thread(decode_json_object, payload, "payload")
        await asyncio.to_thread(validate_mission_document, doc, settings)
    except ServiceError as exc:
        return False, exc.body()
    res = await pool.run(doc, settings.plan_timeout_s, PRIORITY_QUERY, deadline)
    if res.ok and res.result is not None:
        return True, res.result["plan"]
    assert res.error is not None
    return False, error_body(res.error.field, res.error.message)


class EventHub:
    """Fan-out of live events to the stream's subscribers (bounded queues; slow ones dropped).

    Every event gets an id "{epoch}-{seq}" (epoch: this hub's random tag, seq counting from 1)
    and the last `replay` events are kept, so a client that reconnects with the id it saw last
    (SSE's Last-Event-ID) gets what it missed (`since`), or learns that it must refetch.
    """

    def __init__(self, maxsize: int = 1000, replay: int = 1000) -> None:
        self._subs: set[asyncio.Queue] = set()
        self._maxsize = maxsize
        self.epoch = uuid.uuid4().hex[:12]
        self._seq = 0
        self._recent: collections.deque[dict] = collections.deque(maxlen=max(1, replay))

    @property
    def position(self) -> str:
        """The id of the newest event ("{epoch}-0" before the first)."""
        return f"{self.epoch}-{self._seq}"

    def subscribe(self) -> asyncio.Queue:
        """A new queue that receives every later event (None means: stream over)."""
        q: asyncio.Queue = asyncio.Queue(self._maxsize)
        self._subs.add(q)
        return q

    def unsubscribe(self, q: asyncio.Queue) -> None:
        """Stop delivering to `q`."""
        self._subs.discard(q)

    def publish(self, event: dict) -> None:
        """Deliver `{"type", "data"}` (plus its new "id" and "seq") to every subscriber; a full
        queue ends that stream."""
        self._seq += 1
        event = {**event, "id": f"{self.epoch}-{self._seq}", "seq": self._seq}
        self._recent.append(event)
        for q in list(self._subs):
            try:
                q.put_nowait(event)
            except asyncio.QueueFull:
                self._subs.discard(q)
                with contextlib.suppress(asyncio.QueueEmpty):
                    q.get_nowait()
                q.put_nowait(None)

    def since(self, last_event_id: str) -> list[dict] | None:
        """The kept events after `last_event_id`, oldest first; None when they cannot be
        known (another epoch — the service restarted —, a malformed id, or older than the
        oldest kept event): the client must refetch its state."""
        epoch, _, seq_text = last_event_id.strip().rpartition("-")
        if epoch != self.epoch or not seq_text.isdigit():
            return None
        seq = int(seq_text)
        if seq > self._seq:
            return None
        if seq < self._seq and (not self._recent or self._recent[0]["seq"] > seq + 1):
            return None
        return [ev for ev in self._recent if ev["seq"] > seq]

    def close(self) -> None:
        """End every stream."""
        for q in list(self._subs):
            with contextlib.suppress(asyncio.QueueFull):
                q.put_nowait(None)
        self._subs.clear()


class MissionService:
    """Owns the planning queue; HTTP routes and Zenoh handlers call into it."""

    def __init__(self, settings: Settings, store: SqlStore, pool: WorkerPool,
                 bus: ZenohBus | None, hub: EventHub) -> None:
        self.settings = settings
        self.store = store
        self.pool = pool
        self.bus = bus
        self.hub = hub
        self._queue: asyncio.Queue[str] = asyncio.Queue()
        self._dispatchers: list[asyncio.Task] = []
        self._remote_alive: set[str] = set()
        self._remote: dict[str, asyncio.Task] = {}
        self._seen: set[str] = set()  # ids queued here (adopt_orphans skips them)
        # plan queries use at most all workers but one: stored missions always find one
        self._query_slots = asyncio.Semaphore(max(1, pool.size - 1))

    async def start(self) -> None:
        """Re-queue unfinished missions, then start one dispatcher per worker."""
        # on a shared database (several instances): only what no live instance plans
        shared = getattr(self.store, "backend", "sqlite") != "sqlite"
        recovered = self.store.unfinished(self.settings.instance if shared else None)
        for rec in recovered:
            if rec.status == "planning" and self.store.requeue(rec.id, rec.owner) is None:
                continue  # another instance took it meanwhile
            self._seen.add(rec.id)
            self._queue.put_nowait(rec.id)
        if recovered:
            log.info("re-queued unfinished missions", extra={"fields": {
                "count": len(recovered), "ids": [r.id for r in recovered]}})
        for k in range(self.pool.size):
            self._dispatchers.append(asyncio.create_task(self._dispatch(), name=f"dispatch-{k}"))

    async def adopt_orphans(self) -> list[str]:
        """On a shared database: queue what a dead instance left planning (back to `queued`)
        and the queued missions of any instance not yet queued here; each is planned once
        (`claim_for_planning`). Returns the ids queued."""
        rows = await asyncio.to_thread(self.store.orphaned_plans, self.settings.instance)
        out = []
        for mission_id, status, owner in rows:
            if mission_id in self._seen:
                continue
            if status == "planning" and self.store.requeue(mission_id, owner) is None:
                continue
            self._seen.add(mission_id)
            self._queue.put_nowait(mission_id)
            out.append(mission_id)
        if out:
            log.info("queued missions another instance left", extra={"fields": {
                "count": len(out), "ids": out}})
        return out

    async def start_remote(self) -> None:
        """With `remote_planners` and an open bus: follow the planner nodes (`planner_seen`)."""
        if self.settings.remote_planners and self.bus is not None:
            await self.bus.watch_planners(self.planner_seen)

    async def stop(self) -> None:
        """Stop dispatching; a mission being planned stays `planning` and resumes at restart."""
        self._remote_alive.clear()
        tasks = self._dispatchers + list(self._remote.values())
        for t in tasks:
            t.cancel()
        for t in tasks:
            with contextlib.suppress(asyncio.CancelledError):
                await t
        self._dispatchers.clear()
        self._remote.clear()

    def planner_seen(self, instance: str, alive: bool) -> None:
        """A planner node's liveliness changed: give it a dispatcher of its own, or retire it
        (after the mission it may be planning). The service's own token is not a remote one."""
        if instance == self.settings.instance:
            return
        was_alive = instance in self._remote_alive
        if not alive:
            self._remote_alive.discard(instance)
            if was_alive:
                log.info("remote planner gone", extra={"fields": {"planner": instance}})
            return
        self._remote_alive.add(instance)
        task = self._remote.get(instance)
        if task is None or task.done():
            self._remote[instance] = asyncio.create_task(self._dispatch_remote(instance),
                                                         name=f"dispatch-{instance}")
        if not was_alive:
            log.info("remote planner joined", extra={"fields": {"planner": instance}})

    @property
    def queue_depth(self) -> int:
        """Missions waiting for a worker."""
        return self._queue.qsize()

    # ------------------------------------------------------------------ intake

    async def submit(self, doc: dict, idempotency_key: str | None,
                     source: str) -> tuple[MissionRecord, bool]:
        """Validate and store a mission, queue it; returns (record, created).

        Raises ServiceError (422 naming the field) for bad input, and 422 on the field
        `Idempotency-Key` when the key was used before with a different body.
        """
        # off the event loop: a large mission takes a while to parse and check
        valid = await asyncio.to_thread(validate_mission_document, doc, self.settings)
        rec, created = self.store.create_mission(valid.mission.name, valid.document,
                                                 valid.digest, source, idempotency_key,
                                                 self.settings.idempotency_ttl_s)
        if not created:
            if rec.digest != valid.digest:
                raise ServiceError(422, "this Idempotency-Key was already used with a different "
                                   f"mission document (mission {rec.id})", "Idempotency-Key")
            return rec, False
        log.info("mission accepted", extra={"fields": {
            "mission_id": rec.id, "name": rec.name, "source": source,
            "vehicles": len(valid.mission.vehicles)}})
        await self._announce(rec)
        self._seen.add(rec.id)
        self._queue.put_nowait(rec.id)
        return rec, True

    async def submit_zenoh(self, payload: bytes, attachment: dict) -> None:
        """A put on `p/missions/submit`: outcome on `p/missions/ack/{request_id}`, never silence."""
        request_id = attachment.get("request_id") or uuid.uuid4().hex
        try:
            if not token_ok(self.settings.token, attachment.get("token")):
                raise ServiceError(401, "missing or wrong API token (attachment field 'token')",
                                   "attachment.token")
            if self.queue_depth >= self.settings.max_queued_missions:
                raise ServiceError(503, f"{self.queue_depth} missions are waiting to be planned "
                                   "(setting max_queued_missions); try again later")
            key = attachment.get("idempotency_key")
            if key is None and self.settings.zenoh_mode == "client":
                # on a router every station hears the put: its request id makes it one mission
                if "request_id" not in attachment:
                    raise ServiceError(422, "stations on a Zenoh router need a request_id (or "
                                       "an idempotency_key) in the attachment: every station "
                                       "receives the submission", "attachment.request_id")
                key = f"zenoh-request:{attachment['request_id']}"
            doc = await asyncio.to_thread(decode_json_object, payload, "payload")
            rec, _ = await self.submit(doc, key, "zenoh")
            ack = {"request_id": request_id, "id": rec.id, "status": rec.status}
        except Exception as exc:  # broad: every submission gets an ack, whatever went wrong
            err = to_service_error(exc)
            if err.status >= 500:
                log.exception("zenoh submission failed")
            log.info("zenoh submission rejected", extra={"fields": {
                "request_id": request_id, "field": err.field, "reason": err.message}})
            ack = {"request_id": request_id, "status": "rejected", **err.body()}
        if self.bus is not None:
            await self.bus.publish_ack(request_id, ack)

    async def plan_query(self, payload: bytes, attachment: dict) -> tuple[bool, dict]:
        """A get on `p/plan`: plan without storing; (True, plan document) or (False, error).

        Queries leave one worker to stored missions and are dropped at their deadline."""
        deadline = query_deadline(self.settings, attachment)
        try:
            await asyncio.wait_for(self._query_slots.acquire(),
                                   max(0.0, deadline - time.monotonic()))
        except TimeoutError:
            return False, error_body(None, "the query's deadline passed while other plan "
                                     "queries held the workers")
        try:
            return await plan_query(self.settings, self.pool, payload, attachment, deadline)
        finally:
            self._query_slots.release()

    # ------------------------------------------------------------------ planning

    async def _dispatch(self) -> None:
        while True:
            mission_id = await self._queue.get()
            try:
                await self._plan_one(mission_id)
            except asyncio.CancelledError:
                raise
            except Exception:  # broad: one mission's failure must not stop the dispatcher
                log.exception("planning loop error", extra={"fields": {"mission_id": mission_id}})
            self._seen.discard(mission_id)

    async def _dispatch_remote(self, instance: str) -> None:
        """Feed missions from the shared queue to one remote planner while it is alive; a
        mission it does not answer goes back to the queue (another planner takes it)."""
        while instance in self._remote_alive:
            mission_id = await self._queue.get()
            if instance not in self._remote_alive:
                self._queue.put_nowait(mission_id)
                return
            try:
                handed_back = await self._plan_remote(mission_id, instance)
            except asyncio.CancelledError:
                raise
            except Exception:  # broad: the mission goes back to the queue, the loop goes on
                log.exception("remote planning error", extra={"fields": {
                    "mission_id": mission_id, "planner": instance}})
                handed_back = True
            if handed_back:
                self._queue.put_nowait(mission_id)
                await asyncio.sleep(1.0)  # let a local worker or another planner take it

    async def _begin(self, mission_id: str, count_attempt: bool) -> MissionRecord | None:
        """Mark a queued mission `planning` (None if it is no longer to be planned)."""
        rec = self.store.get(mission_id)
        if rec is None or rec.status not in ACTIVE_STATUSES:
            return None
        if rec.attempts >= self.settings.max_attempts:
            rec = self.store.set_status(mission_id, "failed", error={
                "field": None, "message": f"planning was interrupted {rec.attempts} times "
                "(service restarts); giving up (setting max_attempts)"})
            await self._announce(rec)
            return None
        claimed = self.store.claim_for_planning(mission_id, self.settings.instance,
                                                count_attempt=count_attempt)
        if claimed is None:  # another instance (or dispatcher) is planning it
            return None
        await self._announce(claimed)
        return claimed

    async def _planned(self, mission_id: str, plan_doc: dict, summary: dict,
                       planned_by: str) -> None:
        summary = {**summary, "planned_by": planned_by}
        rec = self.store.save_plan_if_planning(mission_id, plan_doc, summary,
                                               self.settings.instance)
        if rec is None:  # our claim is gone (lease expired, another instance planned it)
            log.warning("plan discarded: the mission is no longer planning here", extra={
                "fields": {"mission_id": mission_id, "planned_by": planned_by}})
            return
        log.info("mission planned", extra={"fields": {
            "mission_id": mission_id, "feasible": summary.get("feasible"),
            "conflict_free": summary.get("conflict_free"), "planned_by": planned_by,
            "plan_s": round(float(summary.get("planner_wall_s", 0.0)), 3)}})
        await self._announce(rec)
        if self.bus is not None:
            await self.bus.publish_plan(mission_id, plan_doc)

    async def _failed(self, mission_id: str, error: dict) -> None:
        rec = self.store.fail_if_planning(mission_id, error, self.settings.instance)
        if rec is None:  # our claim is gone, as in _planned
            log.warning("failure discarded: the mission is no longer planning here", extra={
                "fields": {"mission_id": mission_id, "reason": error.get("message")}})
            return
        log.info("mission failed", extra={"fields": {
            "mission_id": mission_id, "field": error.get("field"),
            "reason": error.get("message")}})
        await self._announce(rec)

    async def _plan_one(self, mission_id: str) -> None:
        rec = await self._begin(mission_id, count_attempt=True)
        if rec is None:
            return
        res = await self.pool.run(rec.document, self.settings.plan_timeout_s)
        if res.ok and res.result is not None:
            summary = {**res.result["summary"], "planner_wall_s": res.elapsed_s}
            await self._planned(mission_id, res.result["plan"], summary,
                                f"{self.settings.instance}/worker-{res.worker}")
        else:
            assert res.error is not None
            await self._failed(mission_id, res.error.to_json())

    async def _plan_remote(self, mission_id: str, instance: str) -> bool:
        """Plan one mission on a remote planner; True when it must go back to the queue (no
        answer, the planner refused our token, or it is shutting down). A remote plan cannot
        crash this service, so it does not count as an attempt."""
        from planning_core.document import document_summary

        assert self.bus is not None
        rec = await self._begin(mission_id, count_attempt=False)
        if rec is None:
            return False
        t0 = time.monotonic()
        # never the API token: a planner proves itself with its own credential (zenoh_auth)
        reply = await self.bus.plan_on(instance, rec.document, None,
                                       self.settings.plan_timeout_s)
        error = (reply.body.get("error") or {}) if reply is not None and not reply.ok else {}
        if reply is None or reply.retry or error.get("field") == "attachment.token":
            log.warning("remote planner did not plan; mission back in the queue", extra={
                "fields": {"mission_id": mission_id, "planner": instance,
                           "reason": error.get("message", "no answer")}})
            if error.get("field") == "attachment.token":
                self._remote_alive.discard(instance)  # it never will, with this token
            requeued = self.store.requeue(mission_id, self.settings.instance)
            if requeued is None:  # no longer ours to hand back
                return False
            await self._announce(requeued)
            return True
        if reply.ok:
            try:
                verdict = await certify(rec.document, reply.body)
                summary = document_summary(reply.body)
            except (ServiceError, KeyError, TypeError, ValueError) as exc:
                await self._failed(mission_id, {"field": "plan", "message": "the plan from "
                                                f"planner {instance} is unreadable ({exc})"})
                return False
            if not verdict.ok:
                log.warning("remote plan failed re-certification", extra={"fields": {
                    "mission_id": mission_id, "planner": instance,
                    "reason": describe(verdict)}})
                await self._failed(mission_id, {"field": "plan", "message": "the plan from "
                                                f"planner {instance} failed re-certification: "
                                                f"{describe(verdict)}"})
                return False
            summary = {**summary, "feasible": verdict.feasible,
                       "conflict_free": verdict.conflict_free,
                       "planner_wall_s": time.monotonic() - t0}
            await self._planned(mission_id, reply.body, summary, instance)
        else:
            await self._failed(mission_id, {"field": error.get("field"),
                                            "message": str(error.get("message", "failed"))})
        return False

    async def _announce(self, rec: MissionRecord) -> None:
        view = rec.view()
        self.hub.publish({"type": "mission", "data": view})
        if self.bus is not None:
            await self.bus.publish_status(rec.id, view)
