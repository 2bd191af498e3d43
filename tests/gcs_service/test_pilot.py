"""The pilot sequence on in-memory links (fast, no sockets): connect, take-off only from the
ground, the setpoint mode each flavour wants, the plan, the pilotless hold at the end and on
abort (ArduPilot: GUIDED with a target, never LOITER), land; plus the flavour objects."""

from __future__ import annotations

import asyncio
import math

import numpy as np
import pytest

from gcs_service.authority import flight_clearance
from gcs_service.execution import ExecutionConfig, MavlinkExecution
from gcs_service.links import ArduPilotFlavour, Clock, Px4Flavour, Telemetry, flavour_for
from gcs_service.links.flavours import IN_AIR, ON_GROUND
from gcs_service.links.memory import MemoryLink
from gcs_service.setpoints import VehicleFrame, hold_setpoint
from gcs_service.tuning import TRACKING_PARAMS
from planning_core.geodesy import Geodetic
from planning_core.mission import LinkSpec
from planning_core.trajectory import PiecewisePolynomial

SCALE = 5.0
ORIGIN = Geodetic(47.397742, 8.545594, 488.0)


def line(a: tuple[float, float, float], b: tuple[float, float, float],
         duration_s: float) -> dict:
    """A plan document's vehicle entry: the rest-to-rest minimum-jerk line from ``a`` to ``b``
    (mission ENU) in one box around it (0.5 m each side)."""
    pa, d, T = np.array(a), np.subtract(b, a), duration_s
    coef = np.stack([pa, 0 * d, 0 * d, 10 * d / T**3, -15 * d / T**4, 6 * d / T**5], axis=1)
    lo, hi = np.minimum(a, b) - 0.5, np.maximum(a, b) + 0.5
    box = {"A": np.vstack([np.eye(3), -np.eye(3)]).tolist(), "b": [*hi, *(-lo)]}
    return {"trajectory": PiecewisePolynomial(np.array([T]), coef[None]).to_json(),
            "corridor": [box], "segment_corridor": [0]}


def _vehicle(vid: str, y: float, system_id: int, autopilot: str) -> dict:
    return {"id": vid, "start": [0, y, 2], "goal": [4, y, 2], "radius_m": 0.3, "v_max": 2.0,
            "a_max": 2.0, "link": {"url": f"memory:{vid}", "system_id": system_id,
                                   "autopilot": autopilot}}


MISSION = {"schema": "corridor-gcs/mission/v1", "name": "pilot",
           "map": {"bounds": {"min": [-2, -2, 0], "max": [8, 6, 5]}, "resolution_m": 0.25,
                   "obstacles": []},
           "vehicles": [_vehicle("p", 0.0, 1, "px4"), _vehicle("a", 3.0, 2, "ardupilot")]}
PLAN = {"vehicles": [{"id": "p", **line((0, 0, 2), (4, 0, 2), 4.0)},
                     {"id": "a", **line((0, 3, 2), (4, 3, 2), 4.0)}]}
STARTS_NED = {"p": (0.0, 0.0, 0.0), "a": (3.0, 0.0, 0.0)}


class Factory:
    """`make_link` stand-in: one `MemoryLink` per vehicle, kept for inspection."""

    def __init__(self, **kw: object) -> None:
        self.links: dict[str, MemoryLink] = {}
        self.kw = kw

    def __call__(self, vehicle_id: str, spec: LinkSpec, clock: Clock, **_: object) -> MemoryLink:
        link = MemoryLink(vehicle_id, spec.autopilot, clock, system_id=spec.system_id,
                          start_ned_m=STARTS_NED[vehicle_id], rate_hz=25.0,
                          **self.kw)  # type: ignore[arg-type]
        self.links[vehicle_id] = link
        return link


def _execution(factory: Factory, **cfg: object) -> MavlinkExecution:
    config = ExecutionConfig(time_scale=SCALE, connect_timeout_s=5.0, step_timeout_s=20.0,
                             **cfg)  # type: ignore[arg-type]
    return MavlinkExecution(config, link_factory=factory)


async def _altitude_kept(link: MemoryLink, seconds: float) -> float:
    """Largest altitude change (m) over ``seconds`` of vehicle time."""
    z0 = link.pos[2]
    worst = 0.0
    t_end = link.clock.now() + seconds
    while link.clock.now() < t_end:
        await link.clock.sleep(0.1)
        worst = max(worst, abs(link.pos[2] - z0))
    return worst


def test_pilot_sequence_and_end_hold() -> None:
    async def run() -> None:
        factory = Factory()
        ex = _execution(factory)
        try:
            await ex.execute(await flight_clearance("m1", MISSION, PLAN))
            run = await asyncio.wait_for(ex.wait("m1"), 60)
            assert run.abort is None, run.abort and run.abort.message
            p, a = factory.links["p"], factory.links["a"]
            gains = TRACKING_PARAMS["px4"]  # set before arming, each confirmed
            assert p.log[:len(gains)] == [f"set_param {k} {v:g}" for k, v in gains.items()]
            assert all(p.params[k] == v for k, v in gains.items())
            p.log = p.log[len(gains):]
            assert p.log[0] == "arm" and p.log[1] == "takeoff 490.0"  # PX4: AMSL
            # PX4 holds in OFFBOARD on a target the link keeps sending (its Hold wanders)
            assert "set_mode offboard" in p.log and p.log[-2:] == ["hold", "keep"]
            assert a.log[:3] == ["set_mode guided", "arm", "takeoff 2.0"]  # above home
            assert a.log[-1] == "hold" and not any("loiter" in e for e in a.log)
            assert p.mode == "OFFBOARD" and a.mode == "GUIDED" and p.armed and a.armed
            for link, goal in ((p, (0.0, 4.0, -2.0)), (a, (3.0, 4.0, -2.0))):
                assert math.dist(link.pos, goal) < 0.05
                assert await _altitude_kept(link, 5.0) < 0.05
            rms = run.summary()["rms_tracking_error_m"]
            assert all(e is not None and e < 0.3 for e in rms.values()), rms
            for link in (p, a):  # the firmware's own return: back over the launch point, land
                await link.return_home()
            await p.clock.sleep(8.0)
            for link, launch in ((p, STARTS_NED["p"]), (a, STARTS_NED["a"])):
                assert math.dist(link.pos, launch) < 0.05 and not link.armed
            assert p.log[-1] == "set_mode rtl" and a.log[-1] == "set_mode rtl"
        finally:
            await ex.close()

    asyncio.run(run())


def test_abort_holds_in_guided_not_loiter_and_land_lands() -> None:
    async def run() -> None:
        factory = Factory()
        ex = _execution(factory)
        try:
            await ex.execute(await flight_clearance("m2", MISSION, PLAN))
            r = ex.runs["m2"]
            while r.t0_s is None or ex.clock.now() < r.t0_s + 1.5:
                await asyncio.sleep(0.01)
            await ex.abort("m2")
            assert r.abort is not None and r.abort.message == "aborted by request"
            p, a = factory.links["p"], factory.links["a"]
            assert a.mode == "GUIDED" and not any("loiter" in e for e in a.log)
            assert p.mode == "OFFBOARD" and p.log[-1] == "keep"
            assert 0.3 < a.pos[1] < 3.7  # stopped mid-plan, where it was
            here = a.pos.copy()
            assert await _altitude_kept(a, 5.0) < 0.05 and math.dist(a.pos, here) < 0.3
            # The same hold in LOITER would have put it on the ground: the rule matters.
            await a.set_mode("loiter")
            assert await _altitude_kept(a, 1.0) > 1.9  # down to the ground
            for link in (p, a):
                await link.land()
            await p.clock.sleep(5.0)
            assert p.pos[2] == a.pos[2] == 0.0 and not p.armed and not a.armed
        finally:
            await ex.close()

    asyncio.run(run())


def test_tracking_gains_can_be_left_to_the_operator() -> None:
    async def run() -> None:
        factory = Factory()
        ex = _execution(factory, tracking_params=False)
        try:
            await ex.execute(await flight_clearance("m5", MISSION, PLAN))
            r = await asyncio.wait_for(ex.wait("m5"), 60)
            assert r.abort is None, r.abort and r.abort.message
            p = factory.links["p"]
            assert not any(e.startswith("set_param") for e in p.log), p.log
            assert p.params["MPC_XY_P"] == 0.95  # the firmware's default, untouched
        finally:
            await ex.close()

    asyncio.run(run())


def test_a_vehicle_without_the_gain_aborts_before_arming_naming_it() -> None:
    async def run() -> None:
        factory = Factory(params={"MPC_XY_P": 0.95})  # a firmware without the others
        ex = _execution(factory)
        try:
            await ex.execute(await flight_clearance("m6", MISSION, PLAN))
            r = await asyncio.wait_for(ex.wait("m6"), 60)
            assert r.abort is not None and r.abort.field == "vehicles.p"
            assert "MPC_XY_VEL_P_ACC" in r.abort.message, r.abort.message
            assert "GCS_TRACKING_PARAMS" in r.abort.message
            assert not factory.links["p"].armed and "arm" not in factory.links["p"].log
        finally:
            await ex.close()

    asyncio.run(run())


def test_no_takeoff_for_a_vehicle_already_in_the_air() -> None:
    async def run() -> None:
        factory = Factory(extended_sys_state=False)  # ArduPilot not asked: inferred state
        ex = _execution(factory)
        mission = {**MISSION, "vehicles": [MISSION["vehicles"][1]]}
        plan = {"vehicles": [PLAN["vehicles"][1]]}
        try:
            ex._link("a", LinkSpec(**mission["vehicles"][0]["link"]))
            a = factory.links["a"]
            a.armed, a.mode = True, "GUIDED"
            a.pos = a.target = np.array([3.0, 0.0, -2.0])
            await ex.execute(await flight_clearance("m3", mission, plan))
            r = await asyncio.wait_for(ex.wait("m3"), 60)
            assert r.abort is None, r.abort and r.abort.message
            assert not any(e.startswith("takeoff") for e in a.log), a.log
        finally:
            await ex.close()

    asyncio.run(run())


def test_heartbeat_loss_aborts_and_the_others_hold() -> None:
    async def run() -> None:
        factory = Factory()
        ex = _execution(factory)
        try:
            await ex.execute(await flight_clearance("m4", MISSION, PLAN))
            r = ex.runs["m4"]
            while r.t0_s is None or ex.clock.now() < r.t0_s + 1.0:
                await asyncio.sleep(0.01)
            factory.links["p"].radio = False
            await asyncio.wait_for(ex.wait("m4"), 30)
            assert r.abort is not None and r.abort.field == "vehicles.p"
            assert "heartbeat" in r.abort.message
            a = factory.links["a"]
            assert a.mode == "GUIDED" and a.log[-1] == "hold"
        finally:
            await ex.close()

    asyncio.run(run())


# ---------------------------------------------------------------------- the flavour objects
def test_flavour_modes_and_takeoff_rules() -> None:
    px4, ap = flavour_for("px4"), flavour_for("ardupilot")
    assert isinstance(px4, Px4Flavour) and isinstance(ap, ArduPilotFlavour)
    assert px4.mode_params("offboard") == (1.0, 6.0, 0.0)
    assert px4.mode_params("hold") == (1.0, 4.0, 3.0)
    assert px4.mode_name(4 << 16 | 3 << 24) == "HOLD" and px4.is_mode(6 << 16, "offboard")
    assert ap.mode_params("guided") == (1.0, 4.0, 0.0) and ap.mode_params("brake")[1] == 17
    assert ap.mode_name(5) == "LOITER" and ap.is_mode(4, "guided")
    assert px4.takeoff_param7(490.0, 2.0) == 490.0 and ap.takeoff_param7(490.0, 2.0) == 2.0
    assert ap.setpoint_mode == "guided" and ap.setpoint_mode_before_arming
    assert px4.setpoint_mode == "offboard" and px4.needs_prestream
    with pytest.raises(ValueError, match="not available on px4"):
        px4.mode_params("guided")
    with pytest.raises(ValueError, match="px4 or ardupilot"):
        flavour_for("inav")
    for f in (px4, ap):  # what execution and the dashboard read is asked for
        names = {s.name for s in f.streams}
        assert {"LOCAL_POSITION_NED", "GLOBAL_POSITION_INT", "EXTENDED_SYS_STATE",
                "SYS_STATUS", "GPS_RAW_INT", "HOME_POSITION", "GPS_GLOBAL_ORIGIN"} <= names


def test_landed_state_reported_or_inferred() -> None:
    f, t = flavour_for("ardupilot"), Telemetry()
    assert f.landed_state(t) is None
    t.armed = False
    assert f.landed_state(t) == ON_GROUND and f.can_take_off(t)
    t.armed, t.origin = True, ORIGIN
    t.position_ned_m, t.velocity_ned_m_s = (0.0, 0.0, -3.0), (0.0, 0.0, 0.0)
    assert f.landed_state(t) == IN_AIR and not f.can_take_off(t)
    t.position_ned_m = (0.0, 0.0, -0.1)
    assert f.landed_state(t) == ON_GROUND
    t.landed_state = IN_AIR  # EXTENDED_SYS_STATE wins when the vehicle sends it
    assert f.landed_state(t) == IN_AIR


def test_each_flavour_projects_with_its_firmwares_earth() -> None:
    mission = Geodetic(ORIGIN.lat_deg + 0.001, ORIGIN.lon_deg + 0.002, 490.0)
    px4 = flavour_for("px4").frame(mission, ORIGIN)
    ap = flavour_for("ardupilot").frame(mission, ORIGIN)
    assert px4.offset_ned_m[2] == ap.offset_ned_m[2] == -2.0
    assert px4.offset_ned_m == pytest.approx(VehicleFrame.from_origins(mission, ORIGIN)
                                             .offset_ned_m)
    ratio = math.hypot(*ap.offset_ned_m[:2]) / math.hypot(*px4.offset_ned_m[:2])
    assert ratio == pytest.approx(6_378_137 / 6_371_000, rel=2e-5)
    # GLOBAL_INT targets round-trip through each vehicle's own projection.
    for f in (flavour_for("px4"), flavour_for("ardupilot")):
        sp = hold_setpoint(f.frame(mission, ORIGIN), (30.0, -40.0, 5.0))
        lat, lon, alt = f.global_int(sp, mission)
        n, e = f.ned_from_geodetic(Geodetic(lat * 1e-7, lon * 1e-7, alt), ORIGIN)
        assert abs(n - sp.pos_ned_m[0]) < 0.02 and abs(e - sp.pos_ned_m[1]) < 0.02
        assert alt == pytest.approx(ORIGIN.alt_m - sp.pos_ned_m[2])


def test_execute_takes_only_a_plan_the_gate_certified() -> None:
    """A dict, or a `CertifiedPlan` whose verdict failed, is refused before any link opens."""
    from gcs_service.authority import CertifiedPlan
    from gcs_service.errors import ServiceError
    from planning_core.mission import parse_mission
    from planning_core.verify import PlanVerdict

    async def run() -> None:
        factory = Factory()
        ex = _execution(factory)
        bad = PlanVerdict(True, False, ("p and a: 0.1 m apart",), 0.1)
        try:
            for plan in (PLAN, CertifiedPlan("m5", parse_mission(MISSION), {}, bad)):
                with pytest.raises(ServiceError, match="certified by the execution gate"):
                    await ex.execute(plan)  # type: ignore[arg-type]
            assert factory.links == {}
        finally:
            await ex.close()

    asyncio.run(run())


def test_a_take_off_past_its_budget_claims_only_the_waiting_points(tmp_path) -> None:
    """The climb overruns its reserved budget: from the booked start until the fleet is ready,
    the ledger holds each vehicle's waiting point (not the timeline it is not flying); then
    the timeline is booked again and flown."""
    from gcs_service.store import Store

    async def run() -> None:
        store = Store.open(tmp_path / "data")
        mid = store.create_mission("slow", MISSION, "d", "test", None)[0].id
        factory = Factory(speed_m_s=0.3)  # 2 m of climb: ~7 s against a 1 s budget
        config = ExecutionConfig(time_scale=SCALE, connect_timeout_s=5.0, step_timeout_s=30.0,
                                 climb_budget_s=1.0)
        ex = MavlinkExecution(config, link_factory=factory, store=store)
        try:
            await ex.execute(await flight_clearance(mid, MISSION, PLAN))
            r = ex.runs[mid]
            booked = r.t0_s
            assert booked is not None
            while ex.clock.now() < booked + 1.0:
                await asyncio.sleep(0.02)
            assert r.phase == "take-off"  # still climbing, past the booked start
            rows = {row["vehicle_id"]: row for row in store.reservations()}
            for vid, y in (("p", 0.0), ("a", 3.0)):
                claim = PiecewisePolynomial.from_json(rows[vid]["trajectory"])
                assert claim.num_pieces == 1 and rows[vid]["t_end"] is None
                np.testing.assert_allclose(claim.start_m, (0.0, y, 2.0), atol=1e-9)
            done = await asyncio.wait_for(ex.wait(mid), 90)
            assert done.abort is None, done.abort and done.abort.message
            rows = {row["vehicle_id"]: row for row in store.reservations()}
            assert all(PiecewisePolynomial.from_json(row["trajectory"]).num_pieces > 1
                       for row in rows.values())
        finally:
            await ex.close()
            store.close()

    asyncio.run(run())


def test_a_one_vehicle_mission_is_executed_and_recorded(tmp_path) -> None:
    """One vehicle: no pair, so the planned separation is infinite — recorded as null, not a
    JSON error (it once made execute answer 500)."""
    from gcs_service.store import Store

    mission = {**MISSION, "vehicles": [MISSION["vehicles"][0]]}
    plan = {"vehicles": [PLAN["vehicles"][0]]}

    async def run() -> None:
        store = Store.open(tmp_path / "data")
        mid = store.create_mission("one", mission, "d", "test", None)[0].id
        ex = MavlinkExecution(ExecutionConfig(time_scale=SCALE, connect_timeout_s=5.0,
                                              step_timeout_s=20.0),
                              link_factory=Factory(), store=store)
        try:
            await ex.execute(await flight_clearance(mid, mission, plan))
            rec = store.get(mid)
            assert rec is not None and rec.status == "executing"
            assert rec.summary["execution"]["planned_min_separation_m"] is None
            done = await asyncio.wait_for(ex.wait(mid), 60)
            assert done.abort is None, done.abort and done.abort.message
        finally:
            await ex.close()
            store.close()

    asyncio.run(run())


def test_ready_to_arm_reads_the_firmwares_own_signals() -> None:
    f, t = flavour_for("px4"), Telemetry()
    assert f.not_ready_to_arm(t) == ""  # a vehicle that reports none of them is not held
    t.gps_fix_type = 2
    assert "GPS fix type 2" in f.not_ready_to_arm(t)
    t.gps_fix_type = 3
    t.ekf_flags = 1 | 2 | 4 | 8  # no absolute position or altitude yet
    why = f.not_ready_to_arm(t)
    assert "estimator not ready" in why and "no absolute position" in why, why
    t.ekf_flags = 1 | 2 | 4 | 8 | 16 | 32 | 1024  # PX4: GPS glitch
    assert "GPS glitch" in f.not_ready_to_arm(t)
    t.ekf_flags = 0x3FF  # what PX4 SITL reports on the ground, ready (constant-position bit set)
    assert f.not_ready_to_arm(t) == ""
    t.ekf_flags = 1 | 2 | 4 | 8 | 16 | 32
    prearm = 0x10000000
    t.sensors_present, t.sensors_health = prearm | 1, 1  # pre-arm checks reported failing
    t.statustext.append("Preflight Fail: heading estimate not stable")
    why = f.not_ready_to_arm(t)
    assert "pre-arm checks failing" in why and "heading estimate" in why, why
    t.sensors_health = prearm | 1
    assert f.not_ready_to_arm(t) == ""
    t.sensors_present, t.sensors_health = 1, 1  # a firmware without the bit: not held back
    assert f.not_ready_to_arm(t) == ""


class _NotReadyFactory(Factory):
    """Vehicle "p" reports its pre-arm checks failing (SYS_STATUS) until ``clear_after_s``
    (clock s, None: never)."""

    def __init__(self, clear_after_s: float | None) -> None:
        super().__init__()
        self.clear_after_s = clear_after_s

    def __call__(self, vehicle_id: str, spec: LinkSpec, clock: Clock,
                 **kw: object) -> MemoryLink:
        link = super().__call__(vehicle_id, spec, clock, **kw)
        if vehicle_id == "p":
            t = link.telemetry
            t.sensors_present, t.sensors_health = 0x10000000, 0
            t.statustext.append("Preflight Fail: heading estimate not stable")
            if self.clear_after_s is not None:
                asyncio.get_running_loop().call_later(
                    clock.to_wall(self.clear_after_s),
                    lambda: setattr(t, "sensors_health", 0x10000000))
        return link


def test_arming_waits_until_the_pre_arm_checks_pass() -> None:
    async def run() -> None:
        factory = _NotReadyFactory(clear_after_s=4.0)
        ex = _execution(factory)
        try:
            await ex.execute(await flight_clearance("m9", MISSION, PLAN))
            r = await asyncio.wait_for(ex.wait("m9"), 60)
            assert r.abort is None, r.abort and r.abort.message
            assert "arm" in factory.links["p"].log
        finally:
            await ex.close()

    asyncio.run(run())


def test_a_vehicle_never_ready_aborts_before_arming_naming_it_and_why() -> None:
    async def run() -> None:
        factory = _NotReadyFactory(clear_after_s=None)
        ex = _execution(factory)
        try:
            await ex.execute(await flight_clearance("m10", MISSION, PLAN))
            r = await asyncio.wait_for(ex.wait("m10"), 60)
            assert r.abort is not None and r.abort.field == "vehicles.p"
            assert "not ready to arm" in r.abort.message, r.abort.message
            assert "heading estimate not stable" in r.abort.message, r.abort.message
            assert "arm" not in factory.links["p"].log
        finally:
            await ex.close()

    asyncio.run(run())
