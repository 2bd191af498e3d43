"""Per-vehicle hold, land and return on in-memory links (fast, no sockets; the real UDP
fleet flies the same in `tests/e2e/test_vehicle_commands.py`).

Two vehicles fly one line, 6 m apart, in lockstep: ``lead`` ahead, ``follow`` behind it. The
follower can stop (the leader flies away from it) and fly back home on a leg of its own, while
the leader goes on; the leader cannot stop (the follower would run into it): refused, nothing
sent. The store records the mission `executing` until both are done, with each vehicle's state.
"""

from __future__ import annotations

import asyncio
import math
from collections.abc import Awaitable, Callable
from dataclasses import dataclass

import numpy as np
import pytest

from gcs_service.authority import flight_clearance
from gcs_service.errors import ServiceError
from gcs_service.execution import ExecutionConfig, MavlinkExecution, MissionRun
from gcs_service.links import Clock
from gcs_service.links.memory import MemoryLink
from gcs_service.store import Store
from planning_core.mission import LinkSpec
from tests.gcs_service.test_pilot import line

SCALE = 5.0
STARTS_NED = {"lead": (0.0, 0.0, 0.0), "follow": (0.0, -6.0, 0.0)}  # below each start


def _vehicle(vid: str, x0: float, system_id: int, autopilot: str) -> dict:
    return {"id": vid, "start": [x0, 0, 2], "goal": [x0 + 20, 0, 2], "radius_m": 0.3,
            "v_max": 5.0, "a_max": 5.0, "link": {"url": f"memory:{vid}",
                                                 "system_id": system_id,
                                                 "autopilot": autopilot}}


MISSION = {"schema": "corridor-gcs/mission/v1", "name": "follow",
           "map": {"bounds": {"min": [-10, -4, 0], "max": [24, 4, 5]}, "resolution_m": 0.25,
                   "obstacles": []},
           "vehicles": [_vehicle("lead", 0.0, 1, "px4"), _vehicle("follow", -6.0, 2,
                                                                  "ardupilot")]}
PLAN = {"vehicles": [{"id": "lead", **line((0, 0, 2), (20, 0, 2), 12.0)},
                     {"id": "follow", **line((-6, 0, 2), (14, 0, 2), 12.0)}]}


class Factory:
    def __init__(self) -> None:
        self.links: dict[str, MemoryLink] = {}

    def __call__(self, vehicle_id: str, spec: LinkSpec, clock: Clock, **_: object) -> MemoryLink:
        link = MemoryLink(vehicle_id, spec.autopilot, clock, system_id=spec.system_id,
                          start_ned_m=STARTS_NED[vehicle_id], rate_hz=25.0)
        self.links[vehicle_id] = link
        return link


async def _in_mission(ex: MavlinkExecution, run: MissionRun, after_s: float) -> None:
    """Until the fleet has flown `after_s` of its mission (clock s)."""
    while not (run.phase == "mission" and run.t0_s is not None
               and ex.clock.now() > run.t0_s + run.mission_offset_s + after_s):
        assert not run.done, run.abort and run.abort.message
        await asyncio.sleep(0.01)


def _status(store: Store, mid: str) -> str:
    rec = store.get(mid)
    assert rec is not None
    return rec.status


Body = Callable[[MavlinkExecution, MissionRun], Awaitable[None]]


@dataclass
class Fleet:
    """The follow mission stored, its in-memory links, and a flight of it (`fly`)."""

    store: Store
    mid: str
    factory: Factory

    def link(self, vid: str) -> MemoryLink:
        return self.factory.links[vid]

    def fly(self, body: Body, after: str | None = None) -> None:
        """Execute the mission (``after`` as given), wait until the fleet has flown 3 s of
        it, then run `body`; the execution is closed whatever happens."""
        async def main() -> None:
            ex = MavlinkExecution(ExecutionConfig(time_scale=SCALE, connect_timeout_s=5.0,
                                                  step_timeout_s=20.0),
                                  link_factory=self.factory, store=self.store)
            try:
                await ex.execute(await flight_clearance(self.mid, MISSION, PLAN), after=after)
                run = ex.runs[self.mid]
                await _in_mission(ex, run, 3.0)
                await body(ex, run)
            finally:
                await ex.close()

        asyncio.run(main())


@pytest.fixture
def fleet(store: Store) -> Fleet:
    return Fleet(store, store.create_mission("follow", MISSION, "d", "test", None)[0].id,
                 Factory())


def test_a_follower_returns_alone_while_the_leader_flies_on(fleet: Fleet) -> None:
    store, mid = fleet.store, fleet.mid

    async def body(ex: MavlinkExecution, r: MissionRun) -> None:
        lead, follow = fleet.link("lead"), fleet.link("follow")

        # a vehicle the mission does not have: 422 naming it, nothing sent
        with pytest.raises(ServiceError) as bad:
            await ex.abort(mid, vehicles=["ghost"])
        assert bad.value.status == 422 and bad.value.field == "vehicles[0]"
        assert "'ghost'" in bad.value.message and "lead, follow" in bad.value.message

        # the leader cannot stop here: the follower would run into it — 409, nothing sent
        sent = len(lead.log)
        with pytest.raises(ServiceError) as refused:
            await ex.abort(mid, vehicles=["lead"])
        assert refused.value.status == 409 and refused.value.field == "vehicles.lead"
        assert "vehicle follow" in refused.value.message, refused.value.message
        assert len(lead.log) == sent and not r.solo and lead.mode == "OFFBOARD"
        with pytest.raises(ServiceError) as refused:
            await ex.land(mid, vehicles=["lead"])
        assert refused.value.status == 409 and "vehicle follow" in refused.value.message

        # the follower flies home alone; the leader goes on with its mission
        x_lead = lead.pos[1]
        await ex.return_home(mid, vehicles=["follow"])
        assert r.solo == {"follow": "returning"} and not r.done
        assert _status(store, mid) == "executing"
        rec = store.get(mid)
        assert rec is not None
        assert rec.summary["execution"]["vehicles"]["follow"] == "returning"
        rows = [x for x in store.reservations() if x["vehicle_id"] == "follow"]
        assert rows and all(x["part"] != "flight" or x["t_start"] >= 0 for x in rows)
        with pytest.raises(ServiceError) as again:  # one command at a time per vehicle
            await ex.return_home(mid, vehicles=["follow"])
        assert again.value.status == 409 and "already returning" in again.value.message
        await asyncio.sleep(0.5)
        assert lead.pos[1] > x_lead + 1.0  # (east) the leader keeps flying
        done = await asyncio.wait_for(ex.wait(mid), 90)
        while any(not t.done() for t in done.solo_tasks.values()):
            await asyncio.sleep(0.05)
        assert done.abort is None, done.abort and done.abort.message
        assert done.vehicle_states() == {"lead": "holding", "follow": "landed"}
        assert _status(store, mid) == "completed"  # the leader still holds at its goal
        assert math.dist(follow.pos, STARTS_NED["follow"]) < 0.1 and not follow.armed
        assert math.dist(lead.pos, (0.0, 20.0, -2.0)) < 0.1 and lead.armed
        ex_sum = store.get(mid).summary["execution"]  # type: ignore[union-attr]
        assert ex_sum["legs"]["follow"]["return"] is not None
        assert ex_sum["return_rms_tracking_error_m"]["follow"] is not None

        # a landed vehicle: 409 saying so; the leader then lands alone → mission landed
        with pytest.raises(ServiceError) as landed:
            await ex.land(mid, vehicles=["follow"])
        assert landed.value.status == 409 and "has landed" in landed.value.message
        await ex.land(mid, vehicles=["lead"])
        assert _status(store, mid) == "landing"
        await asyncio.wait_for(ex.wait(mid), 60)
        assert _status(store, mid) == "landed"
        assert lead.pos[2] == 0.0 and not lead.armed
        assert not [x for x in store.reservations(active_at=ex.airspace.now_s())  # type: ignore[union-attr]
                    if x["mission_id"] == mid]

    fleet.fly(body)


def test_the_follower_holds_and_the_fleet_abort_holds_everyone(fleet: Fleet) -> None:
    store, mid = fleet.store, fleet.mid

    async def body(ex: MavlinkExecution, r: MissionRun) -> None:
        follow, lead = fleet.link("follow"), fleet.link("lead")
        await ex.abort(mid, vehicles=["follow"])
        assert r.solo == {"follow": "holding"} and follow.log[-1] == "hold"
        here = follow.pos.copy()
        await asyncio.sleep(0.4)
        assert np.linalg.norm(follow.pos - here) < 0.5 and _status(store, mid) == "executing"
        with pytest.raises(ServiceError) as again:
            await ex.abort(mid, vehicles=["follow"])
        assert again.value.status == 409 and "already holding" in again.value.message
        rows = [x for x in store.reservations(active_at=ex.airspace.now_s())  # type: ignore[union-attr]
                if x["vehicle_id"] == "follow"]
        assert rows and any(x["t_end"] is None for x in rows)  # its hold spot, open
        x_lead = lead.pos[1]
        await ex.abort(mid)  # the whole fleet now
        assert _status(store, mid) == "aborted" and r.done
        assert abs(lead.pos[1] - x_lead) < 4.0 and lead.armed  # held mid-mission

    fleet.fly(body)


def test_the_follower_lands_alone_and_the_mission_waits_for_the_leader(fleet: Fleet) -> None:
    store, mid = fleet.store, fleet.mid

    async def body(ex: MavlinkExecution, r: MissionRun) -> None:
        follow, lead = fleet.link("follow"), fleet.link("lead")
        await ex.land(mid, vehicles=["follow"])
        assert r.solo == {"follow": "landing"} and _status(store, mid) == "executing"
        done = await asyncio.wait_for(ex.wait(mid), 90)
        assert done.abort is None, done.abort and done.abort.message
        # both landed (the leader at its goal, by the mission's own end): landed
        assert done.vehicle_states() == {"lead": "landed", "follow": "landed"}
        assert _status(store, mid) == "landed"
        assert follow.pos[2] == 0.0 and not follow.armed
        assert follow.pos[1] < 14.0 - 3.0  # (east) it came down before its goal
        assert math.dist(lead.pos, (0.0, 20.0, 0.0)) < 0.1 and not lead.armed

    fleet.fly(body, after="land")


def test_the_leader_lands_at_its_goal_while_the_follower_still_returns(fleet: Fleet) -> None:
    """The fleet's part is over (the leader holds at its goal) while the follower flies home
    alone: the mission is still `executing`, and the leader can be landed on its own too."""
    store, mid = fleet.store, fleet.mid

    async def body(ex: MavlinkExecution, r: MissionRun) -> None:
        await ex.return_home(mid, vehicles=["follow"])
        while not r.fleet_done:
            assert not r.done
            await asyncio.sleep(0.01)
        assert r.solo["follow"] in ("returning", "landing"), r.solo
        assert _status(store, mid) == "executing"
        with pytest.raises(ServiceError) as held:
            await ex.abort(mid, vehicles=["lead"])
        assert held.value.status == 409 and "already holding" in held.value.message
        await ex.land(mid, vehicles=["lead"])
        assert r.vehicle_states()["lead"] == "landing"
        done = await asyncio.wait_for(ex.wait(mid), 90)
        assert done.abort is None, done.abort and done.abort.message
        assert done.vehicle_states() == {"lead": "landed", "follow": "landed"}
        assert _status(store, mid) == "landed"
        lead = fleet.link("lead")
        assert math.dist(lead.pos, (0.0, 20.0, 0.0)) < 0.1 and not lead.armed

    fleet.fly(body)
