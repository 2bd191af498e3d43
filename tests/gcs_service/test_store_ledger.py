"""The shared ledger lock on a real PostgreSQL server: decisions of two instances never
interleave, and a decision cancelled while it waits leaves the lock to the next one."""

from __future__ import annotations

import asyncio
import contextlib
import threading
import time
from pathlib import Path

from gcs_service.airspace import Airspace
from gcs_service.store import open_store


def test_two_instances_decide_one_at_a_time(pg_url: str, tmp_path: Path) -> None:
    stores = [open_store(pg_url, tmp_path) for _ in range(2)]  # two pools: two instances
    spaces = [Airspace(s, 1.0, f"i{k}") for k, s in enumerate(stores)]
    spans: list[tuple[float, float]] = []

    def decide(space: Airspace) -> None:
        async def run() -> None:
            for _ in range(5):
                async with space.decision():
                    t0 = time.monotonic()
                    space.active()
                    await asyncio.sleep(0.02)  # the certification would run here
                    spans.append((t0, time.monotonic()))
        asyncio.run(run())

    threads = [threading.Thread(target=decide, args=(s,)) for s in spaces]
    for t in threads:
        t.start()
    for t in threads:
        t.join(60)
    spans.sort()
    assert len(spans) == 10
    assert all(a[1] <= b[0] for a, b in zip(spans, spans[1:], strict=False)), spans
    for s in stores:
        s.close()


def test_a_decision_cancelled_while_waiting_gives_the_lock_back(pg_url: str,
                                                                tmp_path: Path) -> None:
    holder, waiter = open_store(pg_url, tmp_path), open_store(pg_url, tmp_path)
    space = Airspace(waiter, 1.0, "w")
    release = threading.Event()
    held = threading.Event()

    def hold() -> None:
        with holder.ledger():
            held.set()
            release.wait(30)

    t = threading.Thread(target=hold)
    t.start()
    held.wait(10)

    async def run() -> None:
        async def decide() -> None:
            async with space.decision():
                pass
        task = asyncio.create_task(decide())
        await asyncio.sleep(0.3)  # waiting for the holder's lock
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task
        release.set()  # the cancelled wait now gets the lock in its thread, and gives it back
        async with space.decision():  # else stuck until the lock timeout, then an error
            pass

    asyncio.run(run())
    t.join(10)
    with holder.ledger():  # and free for another instance too
        pass
    holder.close()
    waiter.close()
