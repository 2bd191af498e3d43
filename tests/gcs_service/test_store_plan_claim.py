"""A plan is stored only while the planning claim is the storer's (both back-ends): a late
answer — a planner node that answered twice, a station paused past its lease whose mission
another station planned and launched since — changes nothing (issue 18, item 4)."""

from __future__ import annotations

from pathlib import Path

from gcs_service.store import open_store


def test_a_plan_is_stored_only_under_its_own_claim(database_url: str, tmp_path: Path) -> None:
    store = open_store(database_url, tmp_path)
    try:
        rec, _ = store.create_mission("m", {"name": "m"}, "d1", "http", None)
        plan = {"schema": "corridor-gcs/plan/v1", "by": "a"}
        # not claimed yet: nobody's plan is stored
        assert store.save_plan_if_planning(rec.id, plan, {"planned_by": "a"}, "a") is None
        assert store.claim_for_planning(rec.id, "a", count_attempt=True) is not None
        assert store.claim_for_planning(rec.id, "b", count_attempt=True) is None
        # a's claim: b's answer is refused, a's stored
        assert store.save_plan_if_planning(rec.id, {"by": "b"}, {"planned_by": "b"}, "b") is None
        saved = store.save_plan_if_planning(rec.id, plan, {"planned_by": "a"}, "a")
        assert saved is not None and saved.status == "planned"
        # a second answer to a's own query (a node answering twice) changes nothing
        assert store.save_plan_if_planning(rec.id, {"by": "again"}, {}, "a") is None
        assert store.plan(rec.id) == plan
        # a's claim given back (its lease expired) and taken by b: a's late plan is refused
        other, _ = store.create_mission("n", {"name": "n"}, "d2", "http", None)
        store.claim_for_planning(other.id, "a", count_attempt=True)
        assert store.requeue(other.id, "a") is not None
        assert store.requeue(other.id, "a") is None  # once
        assert store.claim_for_planning(other.id, "b", count_attempt=True) is not None
        assert store.save_plan_if_planning(other.id, {"by": "a"}, {}, "a") is None
        assert store.save_plan_if_planning(other.id, {"by": "b"}, {}, "b") is not None
        assert store.plan(other.id) == {"by": "b"}
        events = [e["data"]["status"] for e in store.events(other.id) if e["kind"] == "status"]
        assert events == ["queued", "planning", "queued", "planning", "planned"]
    finally:
        store.close()


def test_a_failure_is_stored_only_under_its_own_claim(database_url: str,
                                                      tmp_path: Path) -> None:
    store = open_store(database_url, tmp_path)
    try:
        rec, _ = store.create_mission("m", {"name": "m"}, "d1", "http", None)
        error = {"field": "plan", "message": "failed re-certification"}
        assert store.fail_if_planning(rec.id, error, "a") is None  # not claimed
        store.claim_for_planning(rec.id, "a", count_attempt=True)
        assert store.fail_if_planning(rec.id, error, "b") is None  # a's claim
        failed = store.fail_if_planning(rec.id, error, "a")
        assert failed is not None and failed.status == "failed" and failed.error == error
        assert store.fail_if_planning(rec.id, {"field": None, "message": "late"}, "a") is None
        got = store.get(rec.id)
        assert got is not None and got.error == error
    finally:
        store.close()
