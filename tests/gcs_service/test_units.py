"""Settings, limits and error mapping, without a server (the store: test_store.py)."""

from __future__ import annotations

from pathlib import Path

import pytest

from gcs_service.schemas import validate_mission_document, voxel_count
from gcs_service.settings import Settings, is_loopback_host
from planning_core.mission import parse_mission
from tests.gcs_service.conftest import narrow_passage, small_mission


def test_settings_from_environment_and_exposure(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("GCS_PORT", "9001")
    monkeypatch.setenv("GCS_ZENOH_CONNECT", '["tcp/zenohd:7447"]')
    s = Settings()
    assert s.port == 9001 and s.zenoh_connect == ["tcp/zenohd:7447"]
    # connected to a router beyond loopback, the service is reachable through it
    assert "Zenoh connect tcp/zenohd:7447" in (s.exposure_problem() or "")
    assert Settings(zenoh_connect=["tcp/127.0.0.1:7447"]).exposure_problem() is None
    assert "0.0.0.0" in (Settings(host="0.0.0.0").exposure_problem() or "")
    assert Settings(host="0.0.0.0", api_token="token-123").exposure_problem() is None
    assert Settings(host="0.0.0.0", allow_remote_without_token=True).exposure_problem() is None
    assert is_loopback_host("127.0.0.2") and is_loopback_host("::1")
    assert not is_loopback_host("10.0.0.1")
    with pytest.raises(ValueError):
        Settings(zenoh_listen=["7447"])
    assert Settings(workers=0).worker_count >= 1


def test_voxel_count_and_limits() -> None:
    assert voxel_count(parse_mission(narrow_passage())) == 200 * 100 * 30
    valid = validate_mission_document(small_mission(), Settings())
    assert valid.mission.vehicles[0].id == "solo" and len(valid.digest) == 64


def test_event_hub_keeps_the_last_events_for_replay() -> None:
    from gcs_service.missions import EventHub

    hub = EventHub(replay=3)
    assert hub.position == f"{hub.epoch}-0"
    assert hub.since(hub.position) == []
    for k in range(5):
        hub.publish({"type": "mission", "data": {"k": k}})
    assert hub.position == f"{hub.epoch}-5"
    assert [e["data"]["k"] for e in hub.since(f"{hub.epoch}-2")] == [2, 3, 4]
    assert [e["data"]["k"] for e in hub.since(f"{hub.epoch}-4")] == [4]
    assert hub.since(f"{hub.epoch}-5") == []
    assert hub.since(f"{hub.epoch}-1") is None  # event 2 is no longer kept
    assert hub.since(f"{hub.epoch}-6") is None  # from the future
    assert hub.since("other-3") is None and hub.since("nonsense") is None
    assert hub.since(f"{hub.epoch}-x") is None


def test_protect_reads_needs_a_token(tmp_path: Path) -> None:
    bare = Settings(data_dir=tmp_path, protect_reads=True)
    problem = bare.exposure_problem()
    assert problem is not None and "protect_reads" in problem and "--api-token-file" in problem
    assert Settings(data_dir=tmp_path, protect_reads=True,
                    api_token="token-123").exposure_problem() is None
    for short in ("t", "has space 123", "x" * 7):
        with pytest.raises(ValueError, match="at least 8 printable"):
            Settings(api_token=short)


def _report_env(queue) -> None:  # runs in a spawned process
    import os

    queue.put({k: os.environ.get(k) for k in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS")})


def test_spawned_workers_get_one_math_thread_unless_set(monkeypatch) -> None:
    import multiprocessing
    import os

    from gcs_service.jobs import single_threaded_math

    monkeypatch.delenv("OPENBLAS_NUM_THREADS", raising=False)
    monkeypatch.setenv("OMP_NUM_THREADS", "3")  # the user's choice is kept
    ctx = multiprocessing.get_context("spawn")
    queue = ctx.Queue()
    with single_threaded_math():
        proc = ctx.Process(target=_report_env, args=(queue,))
        proc.start()
    got = queue.get(timeout=60)
    proc.join(30)
    assert got == {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "3"}
    assert "OPENBLAS_NUM_THREADS" not in os.environ  # the parent's environment is restored
    assert os.environ["OMP_NUM_THREADS"] == "3"
