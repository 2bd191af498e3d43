"""MissionService on its own: a real SQLite store and worker pool, no HTTP, no Zenoh."""

from __future__ import annotations

import asyncio
from pathlib import Path

import pytest

from gcs_service.errors import ServiceError
from gcs_service.jobs import WorkerPool
from gcs_service.missions import EventHub, MissionService
from gcs_service.settings import Settings
from gcs_service.store import Store
from tests.gcs_service.conftest import FAULTY, small_mission


async def _until(store: Store, mission_id: str, statuses: tuple[str, ...],
                 timeout_s: float = 60.0) -> str:
    loop = asyncio.get_running_loop()
    deadline = loop.time() + timeout_s
    while loop.time() < deadline:
        rec = store.get(mission_id)
        if rec is not None and rec.status in statuses:
            return rec.status
        await asyncio.sleep(0.05)
    raise AssertionError(f"{mission_id} never reached {statuses}")


def test_submit_plans_fails_with_the_field_and_keeps_idempotency(tmp_path: Path) -> None:
    settings = Settings(data_dir=tmp_path, workers=1, zenoh_enabled=False,
                        planner_function=FAULTY, warmup=False)

    async def scenario() -> None:
        store = Store.open(tmp_path)
        pool = WorkerPool(1, FAULTY, warmup=False)
        hub = EventHub()
        events = hub.subscribe()
        service = MissionService(settings, store, pool, None, hub)
        pool.start()
        await service.start()
        try:
            rec, created = await service.submit(small_mission("fine"), "key-1", "test")
            assert created and rec.status == "queued"
            again, created_again = await service.submit(small_mission("fine"), "key-1", "test")
            assert not created_again and again.id == rec.id  # the same mission, once
            with pytest.raises(ServiceError) as err:
                await service.submit(small_mission("other"), "key-1", "test")
            assert (err.value.status, err.value.field) == (422, "Idempotency-Key")
            with pytest.raises(ServiceError) as bad:
                await service.submit({**small_mission(), "vehicles": []}, None, "test")
            assert bad.value.status == 422 and bad.value.field == "vehicles"

            walled, _ = await service.submit(small_mission("walled", blocked=True), None, "test")
            assert await _until(store, rec.id, ("planned", "failed")) == "planned"
            assert await _until(store, walled.id, ("planned", "failed")) == "failed"
            failed = store.get(walled.id)
            assert failed is not None and failed.error is not None
            assert failed.error["field"] == "vehicles[0]"
            assert store.plan(rec.id) is not None and store.plan(walled.id) is None
            planned = store.get(rec.id)
            assert planned is not None and planned.summary["planned_by"].startswith(
                f"{settings.instance}/worker-")
            seen = []
            while not events.empty():
                ev = events.get_nowait()
                if ev["type"] == "mission" and ev["data"]["id"] == rec.id:
                    seen.append(ev["data"]["status"])
            assert seen == ["queued", "planning", "planned"]
        finally:
            await service.stop()
            await pool.close()
            hub.close()
            store.close()

    asyncio.run(scenario())


def test_a_restart_requeues_what_was_left_planning(tmp_path: Path) -> None:
    settings = Settings(data_dir=tmp_path, workers=1, zenoh_enabled=False,
                        planner_function=FAULTY, warmup=False)
    store = Store.open(tmp_path)
    rec, _ = store.create_mission("left", small_mission("left"), "d", "test", None)
    store.claim_for_planning(rec.id, settings.instance, count_attempt=True)  # then a crash
    store.close()

    async def scenario() -> None:
        store2 = Store.open(tmp_path)
        pool = WorkerPool(1, FAULTY, warmup=False)
        service = MissionService(settings, store2, pool, None, EventHub())
        pool.start()
        await service.start()
        try:
            assert await _until(store2, rec.id, ("planned", "failed")) == "planned"
            done = store2.get(rec.id)
            assert done is not None and done.attempts == 2
        finally:
            await service.stop()
            await pool.close()
            store2.close()

    asyncio.run(scenario())


def test_a_remote_planner_that_is_stopping_hands_the_mission_back(tmp_path: Path) -> None:
    """A planner node whose loop has ended answers `retry`: the mission goes back to the
    queue, no attempt counted (real Zenoh on loopback, the planner's bus half stopped)."""
    from corridor_gcs.harness import free_port
    from gcs_service.bus import ZenohBus

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    node = ZenohBus("gcs-handback", "node-stop", [endpoint], [])

    async def never(payload: bytes, attachment: dict) -> tuple[bool, dict]:
        raise AssertionError("the stopping node must not plan")

    node_loop = asyncio.new_event_loop()
    node_loop.run_until_complete(node.open(on_plan=never, role="planner"))
    node_loop.close()  # the node is stopping: its session answers, its loop is gone
    settings = Settings(data_dir=tmp_path, workers=1, zenoh_enabled=False,
                        planner_function=FAULTY, warmup=False, instance="st-1")

    async def scenario() -> None:
        store = Store.open(tmp_path)
        station = ZenohBus("gcs-handback", "st-1", [], [endpoint])
        await station.open(on_plan=never, role="service")
        hub = EventHub()
        service = MissionService(settings, store, WorkerPool(1, FAULTY, warmup=False), station,
                                 hub)
        try:
            reply = await station.plan_on("node-stop", small_mission("ask"), None, 30.0)
            assert reply is not None and reply.retry  # what the node answers: ask again
            rec, _ = store.create_mission("m", small_mission("remote"), "d", "test", None)
            # handed back, not failed (a mission error would fail it)
            assert await service._plan_remote(rec.id, "node-stop") is True
            back = store.get(rec.id)
            assert back is not None and (back.status, back.attempts, back.owner) == (
                "queued", 0, None)
            assert [e["data"]["status"] for e in store.events(rec.id)] == [
                "queued", "planning", "queued"]
        finally:
            await station.close()
            hub.close()
            store.close()

    try:
        asyncio.run(scenario())
    finally:
        node._close_sync()
        node._io.shutdown(wait=True)
        node._queries.shutdown(wait=False)
