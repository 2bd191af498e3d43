"""Leases and fencing over a real store (both back-ends); the link under the fence is a
recorder (the real links are fenced in tests/e2e/test_several_stations.py)."""

from __future__ import annotations

import asyncio
from pathlib import Path

import pytest

from gcs_service.lease import FencedError, FencedLink, Lease, OwnedStore
from gcs_service.store import NotOwnerError, open_store


class _Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


class _Recorder:
    """Stands for a VehicleLink: records the commands that reach it."""

    def __init__(self) -> None:
        self.vehicle_id = "uav_1"
        self.telemetry = "telemetry"
        self.sent: list[str] = []

    def send_setpoint_nowait(self, sp: object) -> None:
        self.sent.append(f"setpoint {sp}")

    async def hold(self, sp: object) -> None:
        self.sent.append("hold")

    async def connect(self, timeout_s: float) -> None:
        self.sent.append("connect")


def test_a_fenced_owner_sends_nothing_and_writes_nothing(database_url: str,
                                                         tmp_path: Path) -> None:
    store = open_store(database_url, tmp_path)
    clock = _Clock()
    a = Lease(store, "A", lease_s=1.0, monotonic=clock)
    b = Lease(store, "B", lease_s=30.0)
    a.acquire()
    b.acquire()
    fenced: list[bool] = []
    a.on_fenced.append(lambda: fenced.append(True))
    mid = store.create_mission("m", {}, "d", "http", None)[0].id
    owned_a = OwnedStore(store, a)
    owned_a.set_status(mid, "executing")
    link = FencedLink(_Recorder(), a)
    link.send_setpoint_nowait(1)
    asyncio.run(link.hold(None))
    assert link.telemetry == "telemetry"  # reads pass through

    clock.t += 5.0  # A stalls past its validity; nobody took over: it renews and goes on
    link.send_setpoint_nowait(2)
    assert a.renewals == 1 and not a.fenced

    # A pauses; B waits out A's lease (database clock) and takes the mission over
    with store._tx() as c:
        c.execute("UPDATE instances SET heartbeat_at = heartbeat_at - 10 WHERE instance = 'A'")
    assert store.take_over("A", a.epoch, "B", b.epoch) == [mid]
    clock.t += 5.0  # A wakes up
    with pytest.raises(FencedError, match=r"setpoint not sent: this instance \(A, epoch 1\)"):
        link.send_setpoint_nowait(3)
    with pytest.raises(FencedError):
        asyncio.run(link.hold(None))
    asyncio.run(link.connect(1.0))  # connecting is no command
    assert link._inner.sent == ["setpoint 1", "hold", "setpoint 2", "connect"]
    assert a.fenced and fenced == [True] and a.refused == 2
    with pytest.raises(NotOwnerError):
        owned_a.set_status(mid, "aborted")
    with pytest.raises(FencedError):
        owned_a.end_reservations(mid, 0.0)
    rec = OwnedStore(store, b).set_status(mid, "interrupted")
    assert rec.owner == "B" and store.get(mid).status == "interrupted"
    assert not a.renew()  # for good
    store.close()


def test_renewal_keeps_the_lease_and_release_ends_it(database_url: str,
                                                     tmp_path: Path) -> None:
    store = open_store(database_url, tmp_path)
    lease = Lease(store, "A", lease_s=0.2)
    lease.acquire()

    async def beat() -> None:
        task = asyncio.create_task(lease.run())
        await asyncio.sleep(0.6)
        task.cancel()

    asyncio.run(beat())
    assert lease.renewals >= 3 and not lease.fenced
    assert [i["expired"] for i in store.instances()] == [False]
    lease.release()
    assert [i["expired"] for i in store.instances()] == [True]
    store.close()
