"""Planning in worker processes, with a time limit per plan and crash isolation.

`WorkerPool` keeps `size` spawned processes, each warmed once at start (it plans a tiny mission
so that numba's caches are loaded before the first real plan). A job goes to one idle worker over
a pipe; the event loop watches the pipe and the process sentinel, so a worker that crashes
(`os._exit`, a segfault) or exceeds the time limit is killed and replaced, and the job fails
with a clear error, while the service keeps running. What goes over the pipe is typed
(`gcs_service.worker_messages`).

This module is imported by the spawned workers: keep its imports light.
"""

from __future__ import annotations

import asyncio
import contextlib
import heapq
import importlib
import itertools
import logging
import multiprocessing
import os
import signal
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from multiprocessing.connection import Connection
from multiprocessing.process import BaseProcess

from gcs_service.errors import ErrorInfo, GcsError, planning_error_info
from gcs_service.worker_messages import (
    FromWorker,
    PlanDone,
    PlanFailed,
    PlanRequest,
    StopWorker,
    ToWorker,
    WorkerReady,
)

log = logging.getLogger("gcs_service.jobs")

WARMUP_MISSION: dict = {
    "schema": "corridor-gcs/mission/v1",
    "name": "warmup",
    "map": {"bounds": {"min": [0, 0, 0], "max": [6, 4, 2]}, "resolution_m": 0.25,
            "obstacles": [{"type": "box", "min": [2.5, 0, 0], "max": [3.5, 2, 2]}]},
    "vehicles": [
        {"id": "w0", "start": [1, 1, 1], "goal": [5, 1, 1], "radius_m": 0.3, "v_max": 2.0,
         "a_max": 2.0},
        {"id": "w1", "start": [1, 3, 1], "goal": [5, 3, 1], "radius_m": 0.3, "v_max": 2.0,
         "a_max": 2.0},
    ],
}


def plan_job(document: dict) -> dict:
    """Parse and plan a mission document; returns {"plan": plan document, "summary": ...}.

    Raises planning_core errors (MissionError, NoPathError, ...) unchanged.
    """
    from planning_core.document import plan_document, plan_summary
    from planning_core.mission import parse_mission
    from planning_core.pipeline import plan_mission

    plan = plan_mission(parse_mission(document))
    return {"plan": plan_document(plan), "summary": plan_summary(plan)}


def resolve_function(spec: str) -> Callable[[dict], dict]:
    """Import `module:function`."""
    module_name, _, attr = spec.partition(":")
    if not module_name or not attr:
        raise ValueError(f"planner function {spec!r} must look like 'package.module:function'")
    fn = getattr(importlib.import_module(module_name), attr)
    if not callable(fn):
        raise ValueError(f"planner function {spec!r} is not callable")
    return fn


#: math libraries' thread pools, one thread each in a worker (unless the user set otherwise)
THREAD_ENV = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


@contextlib.contextmanager
def single_threaded_math() -> Iterator[None]:
    """Within the block, processes started (spawned) get one BLAS/OpenMP thread each.

    A worker plans one mission at a time on small matrices; parallelism comes from the workers.
    OpenBLAS's default — as many threads as cores, spinning after each call — put 2 workers × 2
    threads on 2 cores and slowed every plan several-fold (bench_service_load: 2.7 → 18 missions
    per second with one thread). Variables the user set are left alone; the parent's own
    libraries are already loaded and keep theirs.
    """
    saved = {k: os.environ.get(k) for k in THREAD_ENV}
    for k in THREAD_ENV:
        os.environ.setdefault(k, "1")
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def _orphan_watchdog(parent_pid: int) -> None:
    """Exit when the service that spawned us is gone (e.g. killed with SIGKILL mid-plan)."""
    while True:
        time.sleep(1.0)
        if os.getppid() != parent_pid:
            os._exit(0)


def _worker_main(conn: Connection, planner_function: str, warmup: bool, parent_pid: int) -> None:
    """Body of a worker process: warm up, say ready, then plan jobs until the pipe closes."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the service decides when workers stop
    threading.Thread(target=_orphan_watchdog, args=(parent_pid,), daemon=True).start()
    fn = resolve_function(planner_function)
    t0 = time.perf_counter()
    if warmup:
        plan_job(WARMUP_MISSION)
    conn.send(WorkerReady(time.perf_counter() - t0))
    while True:
        try:
            msg: ToWorker = conn.recv()
        except (EOFError, OSError):
            return
        if not isinstance(msg, PlanRequest):  # StopWorker
            return
        t1 = time.perf_counter()
        reply: PlanDone | PlanFailed
        try:
            reply = PlanDone(msg.job_id, fn(msg.document), time.perf_counter() - t1)
        # broad: whatever the planner function raises is the job's failure, not the worker's
        except Exception as exc:
            reply = PlanFailed(msg.job_id, planning_error_info(exc), time.perf_counter() - t1,
                               f"{type(exc).__name__}: {exc}")
        try:
            conn.send(reply)
        except (OSError, ValueError):
            return


class _WorkerDiedError(GcsError):
    def __init__(self, exitcode: int | None) -> None:
        super().__init__(f"exit code {exitcode}")
        self.exitcode = exitcode


@dataclass(eq=False)
class _Worker:
    number: int
    process: BaseProcess
    conn: Connection
    warm_s: float | None = None


#: WorkerPool.run priorities: stored missions go before plan queries
PRIORITY_MISSION = 0
PRIORITY_QUERY = 1


class _IdleWorkers:
    """Idle workers handed out by priority (lower first), then in order of asking."""

    def __init__(self) -> None:
        self._free: list[_Worker] = []
        self._waiters: list[tuple[int, int, asyncio.Future]] = []
        self._seq = itertools.count()

    def put(self, worker: _Worker) -> None:
        """A worker is idle: give it to the first waiter by priority, else keep it."""
        while self._waiters:
            _, _, fut = heapq.heappop(self._waiters)
            if not fut.done():
                fut.set_result(worker)
                return
        self._free.append(worker)

    async def get(self, priority: int) -> _Worker:
        """Wait for an idle worker; a cancelled wait hands a worker it got to the next one."""
        if self._free:
            return self._free.pop(0)
        fut: asyncio.Future = asyncio.get_running_loop().create_future()
        heapq.heappush(self._waiters, (priority, next(self._seq), fut))
        try:
            return await fut
        except asyncio.CancelledError:
            if fut.done() and not fut.cancelled():
                self.put(fut.result())
            raise


@dataclass(frozen=True)
class JobResult:
    """Outcome of one plan: `result` ({"plan", "summary"}) or `error`; seconds on the worker."""

    ok: bool
    result: dict | None = None
    error: ErrorInfo | None = None
    elapsed_s: float = 0.0
    worker: int = -1


@dataclass
class PoolStats:
    """Counters for logs and /readyz."""

    started: int = 0
    crashed: int = 0
    timed_out: int = 0
    jobs: int = 0
    warm_s: list[float] = field(default_factory=list)


class WorkerPool:
    """A fixed-size pool of warmed planner processes; `await run(doc, timeout_s)` plans one."""

    def __init__(self, size: int, planner_function: str, warmup: bool = True,
                 warmup_timeout_s: float = 120.0) -> None:
        self.size = size
        self._fn = planner_function
        self._warmup = warmup
        self._warmup_timeout_s = warmup_timeout_s
        self._ctx = multiprocessing.get_context("spawn")
        self._idle = _IdleWorkers()
        self._workers: set[_Worker] = set()
        self._tasks: set[asyncio.Task] = set()
        self._counter = 0
        self._jobs = 0
        self._closing = False
        self._initial_ready = asyncio.Event()
        self._ready_count = 0
        self.stats = PoolStats()

    # ------------------------------------------------------------------ lifecycle

    def start(self) -> None:
        """Spawn the workers; they warm up in the background (see `warm`)."""
        for _ in range(self.size):
            self._spawn()

    @property
    def warm(self) -> bool:
        """True once every initial worker has warmed up and at least one is alive."""
        return self._initial_ready.is_set() and any(
            w.warm_s is not None for w in self._workers)

    async def wait_warm(self, timeout_s: float) -> bool:
        """Wait until `warm`; False on timeout."""
        try:
            await asyncio.wait_for(self._initial_ready.wait(), timeout_s)
        except TimeoutError:
            return False
        return True

    def _spawn(self) -> None:
        if self._closing:
            return
        self._counter += 1
        parent, child = self._ctx.Pipe(duplex=True)
        proc = self._ctx.Process(target=_worker_main, name=f"gcs-planner-{self._counter}",
                                 args=(child, self._fn, self._warmup, os.getpid()), daemon=True)
        with single_threaded_math():
            proc.start()
        child.close()
        worker = _Worker(self._counter, proc, parent)
        self._workers.add(worker)
        self.stats.started += 1
        task = asyncio.get_running_loop().create_task(self._await_ready(worker))
        self._tasks.add(task)
        task.add_done_callback(self._tasks.discard)

    async def _await_ready(self, worker: _Worker) -> None:
        try:
            msg = await self._receive(worker, self._warmup_timeout_s)
        except (_WorkerDiedError, TimeoutError) as exc:
            log.error("planner worker failed to start", extra={"fields": {
                "worker": worker.number, "reason": str(exc) or "warm-up timed out"}})
            await self._retire(worker)
            await asyncio.sleep(1.0)
            self._spawn()
            return
        if not isinstance(msg, WorkerReady):
            log.error("planner worker spoke out of turn", extra={"fields": {
                "worker": worker.number, "message": type(msg).__name__}})
            await self._retire(worker)
            self._spawn()
            return
        worker.warm_s = float(msg.warm_s)
        self.stats.warm_s.append(worker.warm_s)
        log.info("planner worker ready", extra={"fields": {
            "worker": worker.number, "pid": worker.process.pid, "warm_s": round(worker.warm_s, 3)}})
        self._ready_count += 1
        if self._ready_count >= self.size:
            self._initial_ready.set()
        self._idle.put(worker)

    async def _receive(self, worker: _Worker, timeout_s: float) -> FromWorker:
        """The next message from the worker; raises _WorkerDiedError or TimeoutError."""
        loop = asyncio.get_running_loop()
        fut: asyncio.Future = loop.create_future()

        def on_message() -> None:
            if fut.done():
                return
            try:
                fut.set_result(worker.conn.recv())
            except (EOFError, OSError):
                fut.set_exception(_WorkerDiedError(worker.process.exitcode))

        def on_exit() -> None:
            if fut.done():
                return
            if worker.conn.poll():
                on_message()
                return
            worker.process.join(0)
            fut.set_exception(_WorkerDiedError(worker.process.exitcode))

        fd, sentinel = worker.conn.fileno(), worker.process.sentinel
        loop.add_reader(fd, on_message)
        loop.add_reader(sentinel, on_exit)
        try:
            return await asyncio.wait_for(fut, timeout_s)
        finally:
            loop.remove_reader(fd)
            loop.remove_reader(sentinel)

    async def _retire(self, worker: _Worker) -> None:
        """Kill a worker (if alive) and reap it without blocking the loop."""
        self._workers.discard(worker)
        if worker.process.is_alive():
            worker.process.kill()
        await asyncio.to_thread(worker.process.join, 5.0)
        worker.conn.close()
        with contextlib.suppress(ValueError):
            worker.process.close()

    async def close(self) -> None:
        """Stop every worker (politely, then by force)."""
        self._closing = True
        for task in list(self._tasks):
            task.cancel()
        for w in list(self._workers):
            with contextlib.suppress(OSError, ValueError):
                w.conn.send(StopWorker())
        deadline = time.monotonic() + 3.0
        for w in list(self._workers):
            await asyncio.to_thread(w.process.join, max(0.0, deadline - time.monotonic()))
            await self._retire(w)

    # ------------------------------------------------------------------ jobs

    async def run(self, document: dict, timeout_s: float, priority: int = PRIORITY_MISSION,
                  deadline: float | None = None) -> JobResult:
        """Plan `document` on an idle worker within `timeout_s` of worker time.

        Idle workers go to the lowest `priority` first. With a `deadline` (time.monotonic()),
        the job waits for a worker and plans only until then: past it, it fails and its worker
        is stopped and replaced.
        """
        while True:
            try:
                worker = await asyncio.wait_for(
                    self._idle.get(priority),
                    None if deadline is None else max(0.0, deadline - time.monotonic()))
            except TimeoutError:
                return JobResult(False, error=ErrorInfo(None, (
                    "the deadline passed before a planner worker was free")))
            if worker.process.is_alive():
                break
            log.warning("planner worker found dead while idle; replacing it",
                        extra={"fields": {"worker": worker.number}})
            self.stats.crashed += 1
            await self._retire(worker)
            self._spawn()
        self._jobs += 1
        job_id = self._jobs
        self.stats.jobs += 1
        t0 = time.perf_counter()
        limit_s = timeout_s
        if deadline is not None:
            timeout_s = min(timeout_s, deadline - time.monotonic())
            if timeout_s <= 0:
                self._idle.put(worker)
                return JobResult(False, error=ErrorInfo(None, "the deadline passed before "
                                                        "planning began"), worker=worker.number)
        try:
            worker.conn.send(PlanRequest(job_id, document))
            msg = await self._receive(worker, timeout_s)
        except TimeoutError:  # before OSError, of which it is a subclass
            self.stats.timed_out += 1
            log.error("plan exceeded the time limit; killing the worker", extra={"fields": {
                "worker": worker.number, "timeout_s": timeout_s}})
            await self._retire(worker)
            self._spawn()
            why = (f"the time limit of {timeout_s:g} s (setting plan_timeout_s)"
                   if timeout_s >= limit_s else "the query's deadline")
            return JobResult(False, error=ErrorInfo(None, (
                f"planning exceeded {why}; the planner worker was stopped and replaced")),
                elapsed_s=time.perf_counter() - t0, worker=worker.number)
        except (_WorkerDiedError, OSError):
            await asyncio.to_thread(worker.process.join, 2.0)  # reap it to learn the exit code
            code = worker.process.exitcode
            self.stats.crashed += 1
            log.error("planner worker crashed", extra={"fields": {
                "worker": worker.number, "exit_code": code}})
            await self._retire(worker)
            self._spawn()
            return JobResult(False, error=ErrorInfo(None, (
                f"the planner worker crashed (exit code {code}) while planning this mission; "
                "it was replaced")), elapsed_s=time.perf_counter() - t0, worker=worker.number)
        except asyncio.CancelledError:
            await self._retire(worker)
            self._spawn()
            raise
        self._idle.put(worker)
        if isinstance(msg, PlanDone):
            return JobResult(True, result=msg.result, elapsed_s=msg.elapsed_s,
                             worker=worker.number)
        if isinstance(msg, PlanFailed):
            log.info("plan failed", extra={"fields": {"worker": worker.number,
                                                      "reason": msg.reason}})
            return JobResult(False, error=msg.error, elapsed_s=msg.elapsed_s,
                             worker=worker.number)
        return JobResult(False, error=ErrorInfo(None, "the planner worker answered out of turn "
                                                f"({type(msg).__name__})"),
                         worker=worker.number)
