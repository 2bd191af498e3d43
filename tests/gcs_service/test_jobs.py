"""The planner worker pool on its own: real spawned processes, faults injected by name."""

from __future__ import annotations

import asyncio
import time
from types import SimpleNamespace

from gcs_service.jobs import PRIORITY_MISSION, PRIORITY_QUERY, WorkerPool, _IdleWorkers
from tests.gcs_service.conftest import FAULTY, small_mission


def test_idle_workers_go_to_the_lowest_priority_first_and_survive_a_cancelled_wait() -> None:
    async def scenario() -> list[str]:
        idle = _IdleWorkers()
        got: list[str] = []

        async def want(name: str, priority: int) -> None:
            worker = await idle.get(priority)
            got.append(f"{name}:{worker.number}")

        query = asyncio.create_task(want("query", PRIORITY_QUERY))
        mission = asyncio.create_task(want("mission", PRIORITY_MISSION))
        gone = asyncio.create_task(want("gone", PRIORITY_MISSION))
        await asyncio.sleep(0)
        gone.cancel()
        await asyncio.sleep(0)
        for k in (1, 2):
            idle.put(SimpleNamespace(number=k))  # type: ignore[arg-type]
            await asyncio.sleep(0)
        await asyncio.gather(query, mission)
        return got

    # the mission (priority 0) gets the first worker although the query asked first; the
    # cancelled waiter takes nothing
    assert asyncio.run(scenario()) == ["mission:1", "query:2"]


def test_a_pool_plans_isolates_faults_and_replaces_its_workers() -> None:
    async def scenario() -> None:
        pool = WorkerPool(1, FAULTY, warmup=False)
        pool.start()
        try:
            assert await pool.wait_warm(120)
            ok = await pool.run(small_mission("fine"), timeout_s=60)
            assert ok.ok and ok.result is not None
            assert ok.result["plan"]["certificate"]["feasible"] is True

            blocked = await pool.run(small_mission("walled", blocked=True), timeout_s=60)
            assert not blocked.ok and blocked.error is not None
            assert blocked.error.field == "vehicles[0]" and "solo" in blocked.error.message

            boom = await pool.run(small_mission("boom"), timeout_s=60)
            assert not boom.ok and boom.error is not None and boom.error.field is None
            assert "secret" not in boom.error.message  # no internals leak

            crash = await pool.run(small_mission("crash"), timeout_s=60)
            assert not crash.ok and crash.error is not None
            assert "crashed (exit code 3)" in crash.error.message
            assert pool.stats.crashed == 1

            hang = await pool.run(small_mission("hang"), timeout_s=1.0)
            assert not hang.ok and hang.error is not None
            assert "time limit of 1 s" in hang.error.message
            assert pool.stats.timed_out == 1

            late = await pool.run(small_mission("late"), timeout_s=60,
                                  deadline=time.monotonic() - 1.0)
            assert not late.ok and late.error is not None and "deadline" in late.error.message

            again = await pool.run(small_mission("after the faults"), timeout_s=60)
            assert again.ok, again.error  # a replaced worker plans as the first did
            assert again.worker != ok.worker
        finally:
            await pool.close()

    asyncio.run(scenario())


def test_a_worker_speaks_the_typed_protocol() -> None:
    """A real spawned worker, driven over its pipe message by message."""
    import multiprocessing
    import os

    from gcs_service.errors import ErrorInfo
    from gcs_service.jobs import _worker_main
    from gcs_service.worker_messages import (
        PlanDone,
        PlanFailed,
        PlanRequest,
        StopWorker,
        WorkerReady,
    )

    ctx = multiprocessing.get_context("spawn")
    parent, child = ctx.Pipe(duplex=True)
    proc = ctx.Process(target=_worker_main, args=(child, FAULTY, False, os.getpid()),
                       daemon=True)
    proc.start()
    child.close()
    try:
        assert parent.poll(120)
        ready = parent.recv()
        assert isinstance(ready, WorkerReady) and ready.warm_s >= 0.0
        parent.send(PlanRequest(7, small_mission("boom")))
        failed = parent.recv()
        assert isinstance(failed, PlanFailed) and failed.job_id == 7
        assert failed.error == ErrorInfo(None, "internal planner error (RuntimeError); see the "
                                         "service log")
        assert failed.reason == "RuntimeError: secret internal detail"  # for the log only
        parent.send(PlanRequest(8, small_mission("fine")))
        done = parent.recv()
        assert isinstance(done, PlanDone) and done.job_id == 8
        assert done.result["plan"]["certificate"]["feasible"] is True
        parent.send(StopWorker())
        proc.join(30)
        assert proc.exitcode == 0
    finally:
        if proc.is_alive():
            proc.kill()
        parent.close()
