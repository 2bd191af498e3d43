"""The store's one interface on both back-ends (SQLite file, real PostgreSQL server)."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from gcs_service.store import (
    SCHEMA_VERSION,
    NotOwnerError,
    SqlStore,
    StoreError,
    open_store,
    parse_database_url,
)


def _open(url: str, tmp_path: Path) -> SqlStore:
    return open_store(url, tmp_path / "unused")


@pytest.fixture
def store(database_url: str, tmp_path: Path) -> Iterator[SqlStore]:
    """A new store on each back-end in turn, closed after the test."""
    s = _open(database_url, tmp_path)
    try:
        yield s
    finally:
        s.close()


def test_store_creates_schema_and_survives_reopen(database_url: str, tmp_path: Path) -> None:
    store = _open(database_url, tmp_path)
    assert store.schema_version() == SCHEMA_VERSION
    rec, created = store.create_mission("m", {"a": 1}, "d1", "http", "key-1")
    again, created2 = store.create_mission("m", {"a": 1}, "d1", "http", "key-1")
    assert created and not created2 and again.id == rec.id
    store.set_status(rec.id, "planning", count_attempt=True)
    store.close()
    store = _open(database_url, tmp_path)
    assert [r.id for r in store.unfinished()] == [rec.id]
    done = store.save_plan(rec.id, {"schema": "p"}, {"feasible": True})
    assert done.status == "planned" and done.attempts == 1 and store.plan(rec.id) == {"schema": "p"}
    again = store.save_plan(rec.id, {"schema": "q"}, {"feasible": True})  # replaces the plan
    assert store.plan(rec.id) == {"schema": "q"} and again.status == "planned"
    assert [e["data"]["status"] for e in store.events(rec.id)] == [
        "queued", "planning", "planned", "planned"]
    if store.backend == "sqlite":
        assert store._conn.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    store.close()


def test_store_lists_newest_first_and_deletes(store: SqlStore) -> None:
    ids = [store.create_mission(f"m{k}", {}, f"d{k}", "http", None)[0].id for k in range(3)]
    assert [r.id for r in store.list()] == ids[::-1]
    assert [r.id for r in store.list(limit=1)] == ids[2:]
    store.set_status(ids[0], "failed", error={"field": "map", "message": "no"})
    assert [r.id for r in store.list(status="failed")] == [ids[0]]
    assert store.get(ids[0]).error == {"field": "map", "message": "no"}
    assert [r.id for r in store.unfinished()] == ids[1:]
    assert store.delete(ids[1]) and not store.delete(ids[1])
    assert store.get(ids[1]) is None and store.events(ids[1]) == []
    with pytest.raises(KeyError):
        store.set_status("no-such-mission", "planning")


def test_store_transactions_are_all_or_nothing(store: SqlStore) -> None:
    rec, _ = store.create_mission("m", {}, "d", "http", None)
    with pytest.raises(ValueError):  # NaN cannot be stored: nothing of the change lands
        store.save_plan(rec.id, {"x": float("nan")}, {})
    assert store.get(rec.id).status == "queued" and store.plan(rec.id) is None
    assert len(store.events(rec.id)) == 1


def test_store_refuses_a_newer_schema(database_url: str, tmp_path: Path) -> None:
    store = _open(database_url, tmp_path)
    with store._tx() as c:
        c.execute("UPDATE schema_version SET version = 99")
    store.close()
    with pytest.raises(StoreError, match="newer"):
        _open(database_url, tmp_path)


def test_idempotency_keys_expire_after_their_ttl(store: SqlStore,
                                                 monkeypatch: pytest.MonkeyPatch) -> None:
    import gcs_service.store_missions as missions_module

    clock = {"now": 1000.0}
    monkeypatch.setattr(missions_module.time, "time", lambda: clock["now"])
    first, created = store.create_mission("m", {"a": 1}, "d1", "http", "key", 60.0)
    clock["now"] += 59.0
    again, created_again = store.create_mission("m", {"a": 1}, "d1", "http", "key", 60.0)
    assert created and not created_again and again.id == first.id
    clock["now"] += 2.0  # 61 s after the first
    fresh, created_fresh = store.create_mission("m", {"a": 2}, "d2", "http", "key", 60.0)
    assert created_fresh and fresh.id != first.id and fresh.idempotency_key == "key"
    old = store.get(first.id)
    assert old is not None and old.idempotency_key is None  # kept, without the key
    forever, made = store.create_mission("m", {"a": 2}, "d2", "http", "key", None)
    assert not made and forever.id == fresh.id  # no TTL: the key never expires


def test_a_guarded_change_that_does_not_hold_writes_nothing(store: SqlStore) -> None:
    rec, _ = store.create_mission("m", {}, "d", "http", None)
    assert store.requeue(rec.id, "A") is None  # not planning
    assert store.fail_if_planning(rec.id, {"field": None, "message": "x"}, "A") is None
    assert store.save_plan_if_planning(rec.id, {"schema": "p"}, {}, "A") is None
    claimed = store.claim_for_planning(rec.id, "A", count_attempt=True)
    assert claimed is not None and claimed.owner == "A" and claimed.attempts == 1
    assert store.claim_for_planning(rec.id, "B", count_attempt=True) is None  # taken
    assert store.save_plan_if_planning(rec.id, {"schema": "p"}, {}, "B") is None  # A's claim
    assert store.plan(rec.id) is None
    after = store.get(rec.id)
    assert after is not None and (after.status, after.owner, after.attempts,
                                  after.updated_at) == ("planning", "A", 1, claimed.updated_at)
    assert [e["data"]["status"] for e in store.events(rec.id)] == ["queued", "planning"]
    back = store.requeue(rec.id, "A")
    assert back is not None and back.status == "queued" and back.owner is None
    with pytest.raises(KeyError):
        store.save_plan("no-such-mission", {"schema": "p"}, {})


def test_reservations_round_trip_and_end(store: SqlStore) -> None:
    mid = store.create_mission("m", {}, "d", "http", None)[0].id
    row = {"vehicle_id": "v1", "instance": "i1", "radius_m": 0.3, "margin_m": 0.2,
           "origin": {"lat_deg": 47.0, "lon_deg": 8.0, "alt_m": 400.0},
           "trajectory": {"t0_s": 10.0, "pieces": [1, 2]}, "t_start": 10.0, "t_end": None}
    store.put_reservations(mid, [row, {**row, "vehicle_id": "v2", "origin": None}])
    got = store.reservations(active_at=50.0)
    assert [(r["vehicle_id"], r["instance"], r["origin"]) for r in got] == [
        ("v1", "i1", row["origin"]), ("v2", "i1", None)]
    assert got[0]["trajectory"] == row["trajectory"] and got[0]["radius_m"] == 0.3
    store.end_reservations(mid, 40.0, "v1")
    assert [r["vehicle_id"] for r in store.reservations(active_at=50.0)] == ["v2"]
    assert len(store.reservations()) == 2


def test_planning_is_claimed_by_exactly_one_instance(store: SqlStore) -> None:
    mid = store.create_mission("m", {}, "d", "http", None)[0].id
    results: list[object] = []

    def claim(name: str) -> None:
        results.append(store.claim_for_planning(mid, name, count_attempt=True))

    threads = [threading.Thread(target=claim, args=(f"i{k}",)) for k in range(6)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    won = [r for r in results if r is not None]
    assert len(won) == 1 and won[0].status == "planning" and won[0].attempts == 1
    assert store.get(mid).owner == won[0].owner


def test_leases_fence_and_take_over(store: SqlStore) -> None:
    a = store.register_instance("A", lease_s=0.5)
    b = store.register_instance("B", lease_s=30.0)
    mid = store.create_mission("m", {}, "d", "http", None)[0].id
    store.set_status(mid, "executing", owner=("A", a))
    assert store.get(mid).owner == "A" and store.get(mid).view()["owner"] == "A"
    with pytest.raises(NotOwnerError, match="executing on instance A"):
        store.set_status(mid, "aborted", owner=("B", b))  # A's lease is current
    assert store.take_over("A", a, "B", b) == []  # not expired yet
    assert store.renew_lease("A", a)
    time.sleep(0.7)
    assert store.orphaned_flights() == [(mid, "A", a)]
    assert [i["instance"] for i in store.instances() if i["expired"]] == ["A"]
    assert store.take_over("A", a, "B", b) == [mid]
    assert store.take_over("A", a, "B", b) == []  # exactly once
    assert store.owner(mid) == ("B", b)
    assert not store.renew_lease("A", a)  # A is fenced ...
    with pytest.raises(NotOwnerError, match="fenced"):
        store.set_status(mid, "aborted", owner=("A", a))  # ... and writes nothing
    rec = store.set_status(mid, "interrupted", owner=("B", b))
    assert rec.status == "interrupted" and rec.owner == "B"
    assert store.register_instance("A", lease_s=0.5) == a + 2  # a restart: a new epoch


def test_unfinished_skips_what_a_live_instance_is_planning(store: SqlStore) -> None:
    store.register_instance("live", lease_s=60.0)
    store.register_instance("dead", lease_s=0.01)
    ids = [store.create_mission(f"m{k}", {}, f"d{k}", "http", None)[0].id for k in range(4)]
    store.claim_for_planning(ids[1], "live", count_attempt=True)
    store.claim_for_planning(ids[2], "dead", count_attempt=True)
    store.claim_for_planning(ids[3], "me", count_attempt=True)
    time.sleep(0.05)
    assert [r.id for r in store.unfinished("me")] == [ids[0], ids[2], ids[3]]
    assert [r.id for r in store.unfinished()] == ids


def test_database_url_setting() -> None:
    data = Path("var")
    assert parse_database_url("", data) == ("sqlite", data / "gcs.sqlite3")
    assert parse_database_url("sqlite:///x/y.db", data) == ("sqlite", Path("x/y.db"))
    assert parse_database_url("sqlite:////abs/y.db", data) == ("sqlite", Path("/abs/y.db"))
    assert parse_database_url("postgresql://u@h:5/db", data)[0] == "postgresql"
    with pytest.raises(ValueError, match="database_url: 'mysql' is not supported"):
        parse_database_url("mysql://u@h/db", data)


def test_unreachable_postgres_is_a_clear_error(tmp_path: Path) -> None:
    pytest.importorskip("psycopg")
    from corridor_gcs.harness import free_port

    url = f"postgresql://gcs:secret-pw@127.0.0.1:{free_port()}/gcs"
    with pytest.raises(StoreError, match=r"cannot open database postgresql://gcs:\*\*\*@") as e:
        open_store(url, tmp_path)
    assert "secret-pw" not in str(e.value)
