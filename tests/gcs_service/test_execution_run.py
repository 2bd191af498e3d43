"""The execution's run and its decisions, piece by piece (fast, no sockets): `MissionRun`'s
summary and states, the per-vehicle command refusals, the watchdog's and the tracking
check's abort reasons, how a flight ends (its final status, why it aborted), and the entry
points' refusals with nothing opened. Real in-memory links and a real SQLite store; the
flights themselves run in `test_vehicle_commands.py`, `test_pilot.py` and `tests/e2e`."""

from __future__ import annotations

import asyncio
import math

import numpy as np
import pytest

from gcs_service.errors import ServiceError
from gcs_service.execution import ExecutionConfig, MavlinkExecution
from gcs_service.execution.commands import known_vehicles, refusal, stop_and_brake
from gcs_service.execution.flight import abort_reason, final_status_of
from gcs_service.execution.stream import Streamer, heartbeat_lost, too_far
from gcs_service.links import Clock, CommandRefusedError, LinkError
from gcs_service.pilot import AbortError
from gcs_service.setpoints import SetpointSampler
from gcs_service.store import Store
from tests.gcs_service.test_execution_claims import DOC, make_run, set_position, timelines

# ------------------------------------------------------------------ MissionRun


def test_summary_reports_each_vehicle_and_the_run() -> None:
    run = make_run()
    a, b = run.vehicles
    a.errors_m["mission"] += [3.0, 4.0]
    a.errors_m["approach"].append(1.0)
    a.launch_enu_m, a.takeoff_enu_m = np.array([0.0, 0.0, 0.0]), np.array([0.0, 0.0, 2.0])
    run.min_separation_m, run.launch_delay_s, run.phase = math.inf, 2.0, "mission"
    run.solo = {"b": "returning"}
    out = run.summary()
    assert out["rms_tracking_error_m"] == {"a": pytest.approx(math.sqrt(12.5)), "b": None}
    assert out["max_tracking_error_m"] == {"a": 4.0, "b": None}
    assert out["samples"] == {"a": 2, "b": 0}
    assert out["approach_rms_tracking_error_m"]["a"] == pytest.approx(1.0)
    assert out["launch_enu_m"] == {"a": [0.0, 0.0, 0.0], "b": None}
    assert out["takeoff_enu_m"]["a"] == [0.0, 0.0, 2.0]
    assert out["planned_min_separation_m"] is None  # one pair at infinity: not a number
    assert out["vehicles"] == {"a": "mission", "b": "returning"}
    assert out["launch_delay_s"] == 2.0 and out["aborted"] is None and out["after"] == "hold"
    run.min_separation_m = 1.25
    run.fail(AbortError("a: heartbeat lost", "vehicles.a"))
    out = run.summary()
    assert out["planned_min_separation_m"] == 1.25 and out["aborted"] == "a: heartbeat lost"
    assert [v.id for v in run.fleet()] == ["a"]


def test_the_first_abort_reason_stays() -> None:
    run = make_run()
    run.fail(AbortError("first"))
    run.fail(AbortError("second"))
    assert run.abort is not None and run.abort.message == "first"


# ------------------------------------------------------------------ per-vehicle refusals


def test_command_refusals_name_the_vehicle_and_why() -> None:
    run = make_run()
    a, b = run.vehicles
    run.timeline_ready, run.phase = True, "mission"
    assert refusal(run, a, "hold") is None and refusal(run, a, "land") is None
    assert refusal(run, a, "return") is not None  # its launch point is not known
    a.takeoff_enu_m = np.array([0.0, 0.0, 2.0])
    assert refusal(run, a, "return") is None

    def why(what: str) -> str:
        err = refusal(run, a, what)
        assert err is not None and err.status == 409 and err.field == "vehicles.a"
        return err.message

    run.phase = "take-off"  # the fleet is not streaming its timeline
    assert "is in take-off" in why("hold")
    run.phase, run.solo = "mission", {"a": "holding"}
    assert "already holding" in why("hold")
    run.solo = {"a": "returning"}
    assert "hold it first" in why("land") and refusal(run, a, "hold") is None
    run.solo = {"a": "landed"}
    assert "has landed: nothing to return" in why("return")
    run.solo = {}
    set_position(a, (0.0, 0.0, 0.0), armed=False)  # on the ground, disarmed
    assert "has landed" in why("hold")
    set_position(a, (0.0, 0.0, 2.0), armed=True)
    a.frame = None
    assert "position unknown" in why("land")
    # the fleet's part over and holding: one cannot hold it again, but can land it
    b_err = refusal(run, b, "hold")
    assert b_err is None
    run.fleet_done, run.phase = True, "holding"
    b_err = refusal(run, b, "hold")
    assert b_err is not None and "already holding" in b_err.message
    assert refusal(run, b, "land") is None


def test_known_vehicles_refuse_an_empty_or_unknown_name_and_drop_repeats() -> None:
    assert known_vehicles("m1", ["a", "b"], ["b", "a", "b"]) == ["b", "a"]
    with pytest.raises(ServiceError) as empty:
        known_vehicles("m1", ["a", "b"], [])
    assert empty.value.status == 422 and empty.value.field == "vehicles"
    with pytest.raises(ServiceError) as ghost:
        known_vehicles("m1", ["a", "b"], ["a", "ghost"])
    assert ghost.value.status == 422 and ghost.value.field == "vehicles[1]"
    assert "'ghost'" in ghost.value.message and "a, b" in ghost.value.message


def test_a_moving_vehicle_stops_ahead_and_claims_its_braking_segment() -> None:
    run = make_run()
    a = run.vehicles[0]
    a.link.telemetry.velocity_ned_m_s = (0.0, 4.0, 0.0)  # 4 m/s east
    stop, brake = stop_and_brake(run, a, now_s=10.0, brake_m_s2=2.0)
    assert stop[0] == pytest.approx(4.0) and stop[1] == pytest.approx(0.0)  # v² / 2a ahead
    assert brake and all(c.t_start_s >= 10.0 - 1e-9 for c in brake)
    assert max(c.t_end_s or 0.0 for c in brake) == pytest.approx(10.0 + 2.0 + 2.0)
    run.solo = {"a": "holding"}  # holding: no velocity taken, it stays where it is
    stop, _ = stop_and_brake(run, a, now_s=10.0, brake_m_s2=2.0)
    assert np.allclose(stop, (0.0, 0.0, 2.0))


# ------------------------------------------------------------------ watchdogs and the end


def test_the_watchdog_names_the_first_vehicle_not_heard() -> None:
    run = make_run()
    a, b = run.vehicles
    a.link.telemetry.heartbeat_s = b.link.telemetry.heartbeat_s = 100.0
    assert heartbeat_lost(run, 102.9, 3.0) is None
    b.link.telemetry.heartbeat_s = 99.0
    lost = heartbeat_lost(run, 102.5, 3.0)
    assert lost is not None and lost.field == "vehicles.b"
    assert lost.message == "b: heartbeat lost (3.5 s without one)"
    a.link.telemetry.heartbeat_s = None  # never heard: lost at once, named first
    lost = heartbeat_lost(run, 100.0, 3.0)
    assert lost is not None and lost.field == "vehicles.a" and "0.0 s" in lost.message


def test_too_far_from_the_setpoint_aborts_beyond_the_limit_only() -> None:
    a = make_run().vehicles[0]
    assert too_far(a, 2.99, 3.0) is None
    err = too_far(a, 3.2, 3.0)
    assert err is not None and err.field == "vehicles.a"
    assert err.message == "a: 3.20 m from its setpoint (limit 3.0 m)"


def test_why_a_flight_aborted() -> None:
    run = make_run()
    assert abort_reason(run, asyncio.CancelledError()).message == "aborted"
    run.abort = AbortError("aborted by request")
    assert abort_reason(run, asyncio.CancelledError()).message == "aborted by request"
    refused = abort_reason(run, CommandRefusedError("b", "ARM", 4))
    assert refused.field == "vehicles.b" and refused.message.startswith("refused command: b")
    assert abort_reason(run, TimeoutError()).message == "link failure: timeout"
    assert abort_reason(run, LinkError("gone")).message == "link failure: gone"
    own = AbortError("take-off took longer", "vehicles.a")
    assert abort_reason(run, own) is own


def test_how_a_flight_ends() -> None:
    run = make_run()
    run.phase = "holding"
    assert final_status_of(run, "completed") == ("completed", None)
    assert final_status_of(run, "landed") == ("completed", None)  # not every one is down
    run.solo = {"b": "landed"}
    run.rest_status = ("interrupted", {"field": "status", "message": "restarted"})
    status, error = final_status_of(run, "completed")
    assert status == "interrupted" and error is not None
    assert error["message"] == "restarted — since then b landed; the others hold"
    run.solo = {"a": "landed", "b": "landed"}
    assert final_status_of(run, "completed") == ("landed", None) and run.phase == "landed"


# ------------------------------------------------------------------ the entry points' refusals


def test_commands_refused_before_any_link_is_opened(store: Store) -> None:
    mid = store.create_mission("claims", DOC, "d", "test", None)[0].id

    async def run() -> None:
        opened: list[str] = []

        def factory(vehicle_id: str, *_: object, **__: object) -> object:
            opened.append(vehicle_id)
            raise AssertionError("no link may be opened")

        ex = MavlinkExecution(ExecutionConfig(), store=store, link_factory=factory)
        try:
            cases = [(("hover", ["a"]), 422, "command"), (("hold", ["ghost"]), 422,
                                                           "vehicles[0]"),
                     (("hold", []), 422, "vehicles"), (("land", ["a"]), 409, "status")]
            for (what, ids), status, field in cases:
                with pytest.raises(ServiceError) as refused:
                    await ex.command(mid, what, ids)
                assert (refused.value.status, refused.value.field) == (status, field), what
            with pytest.raises(ServiceError) as never:
                await ex.command("no-such-mission", "hold", ["a"])
            assert never.value.status == 409 and "never flown" in never.value.message
            with pytest.raises(ServiceError) as late:
                await ex.command(mid, "return", ["a"], launch="later")
            assert late.value.status == 422 and late.value.field == "launch"
            with pytest.raises(ServiceError) as idle:
                await ex.abort(mid)
            assert idle.value.status == 409 and "not executing" in idle.value.message
            assert opened == [] and ex.links == {} and ex.runs == {}
            assert store.get(mid).status == "queued"  # type: ignore[union-attr]
        finally:
            await ex.close()

    asyncio.run(run())


def test_tracking_records_each_new_sample_by_phase_and_aborts_when_too_far() -> None:
    run = make_run()
    a = run.vehicles[0]
    trajs = timelines(run)
    assert a.frame is not None
    a.sampler = SetpointSampler(trajs["a"], a.frame)
    run.t_end_s, run.mission_offset_s = 6.0, 2.0
    published: list[str] = []
    streamer = Streamer(ExecutionConfig(max_tracking_error_m=1.0), Clock(),
                        lambda key, _obj: published.append(key))
    tel = a.link.telemetry

    def sample(t_s: float, off_m: float) -> None:  # a position `off_m` north of the reference
        x, y, z = trajs["a"].evaluate(t_s, 0)[0]
        tel.position_ned_m = (float(y + off_m), float(x), float(-z))
        tel.note_position(t_s, 100.0 + t_s)  # vehicle time t_s is clock time 100 + t_s

    sample(1.0, 0.2)
    streamer.track(run, a, 100.0)
    streamer.track(run, a, 100.0)  # the same sample again: not counted twice
    sample(3.0, 0.5)
    streamer.track(run, a, 100.0)
    assert a.errors_m["approach"] == [pytest.approx(0.2)]
    assert a.errors_m["mission"] == [pytest.approx(0.5)] and len(a.track) == 2
    assert run.abort is None
    sample(4.0, 1.5)
    streamer.track(run, a, 100.0)
    assert run.abort is not None and run.abort.field == "vehicles.a"
    assert "1.50 m from its setpoint" in run.abort.message
    sample(7.0, 5.0)  # past the timeline's end: not tracked
    streamer.track(run, a, 100.0)
    assert len(a.track) == 3 and published == []
