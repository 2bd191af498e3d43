"""`MavlinkExecution`, the service's `ExecutionBackend` over MAVLink links: the entry points
(execute, abort, land, return_home, command, recover, close, wait), each checking the request
and handing the run to its collaborators — `Links` (connect), `Ledger` (ledger), `Streamer`
(stream), `Flight` (flight), `Commands` (commands), `Recovery` (recovery), `Publisher`
(publish)."""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import Collection, Sequence
from typing import Any

import numpy as np

from gcs_service.airspace import Airspace
from gcs_service.allowance import warn_allowances
from gcs_service.authority import CertifiedPlan, plan_timeline
from gcs_service.errors import ServiceError
from gcs_service.execution.claims import check_column
from gcs_service.execution.commands import Commands
from gcs_service.execution.config import AFTER, LAUNCH, ExecutionConfig
from gcs_service.execution.connect import LinkFactory, Links
from gcs_service.execution.flight import Flight
from gcs_service.execution.ledger import Ledger
from gcs_service.execution.publish import Publisher
from gcs_service.execution.recovery import Recovery
from gcs_service.execution.run import MissionRun, head_json, positions
from gcs_service.execution.stream import Streamer
from gcs_service.links import Clock, VehicleLink, make_link
from gcs_service.links.flavours import ON_GROUND
from gcs_service.pilot import AbortError
from gcs_service.setpoints import check_rate
from gcs_service.vehicles import VehicleRegistry
from planning_core.mission import LinkSpec


class MavlinkExecution:
    """`ExecutionBackend` over MAVLink links (see `gcs_service.execution`).

    ``store``/``hub``/``bus`` are the service's (status records, live stream, Zenoh); all three
    are optional so the backend also runs stand-alone (tests, demo). Without a store there is
    no ledger (``airspace`` None): every launch is then granted on its own certificate.
    """

    def __init__(self, config: ExecutionConfig, registry: VehicleRegistry | None = None, *,
                 store: Any = None, hub: Any = None, bus: Any = None,
                 link_factory: LinkFactory = make_link) -> None:
        check_rate(config.setpoint_rate_hz)
        self.config = config
        self.clock = Clock(config.time_scale)
        self.registry = registry if registry is not None else VehicleRegistry()
        self.store = store
        self.airspace = Airspace(store, config.time_scale, config.instance) \
            if store is not None else None
        self.runs: dict[str, MissionRun] = {}
        self.fleet_links = Links(config, self.clock, self.registry, link_factory, self.runs)
        self.publisher = Publisher(config, self.clock, self.registry, store=store, hub=hub,
                                   bus=bus, runs=self.runs, current=self.fleet_links.current,
                                   frames=self.fleet_links.frames)
        self.ledger = Ledger(self.airspace, self.clock, config)
        self.streamer = Streamer(config, self.clock, self.publisher.publish)
        self.flight = Flight(config, self.clock, self.ledger, self.streamer, self.publisher)
        self.recovery = Recovery(config, store, self.runs, self.fleet_links, self.publisher,
                                 self.flight)
        self.commands = Commands(config, self.clock, self.runs, store, self.ledger,
                                 self.streamer, self.publisher, self.flight,
                                 self.recovery.resume)

    @property
    def links(self) -> dict[tuple[str, int], VehicleLink]:
        """Every open link, by (url, system id)."""
        return self.fleet_links.links

    # ------------------------------------------------------------------ ExecutionBackend
    async def execute(self, plan: CertifiedPlan, *, launch: str = "now",
                      after: str | None = None) -> None:
        """Certify and reserve the whole flight of a plan the gate certified
        (`authority.flight_clearance`), mark it ``executing`` and fly it in the background;
        ServiceError (409 naming the vehicle or the other mission) otherwise."""
        if not isinstance(plan, CertifiedPlan) or not plan.verdict.ok:
            raise ServiceError(409, "only a plan certified by the execution gate can fly", "plan")
        mission_id, mission = plan.mission_id, plan.mission
        after = after or ("land" if self.config.land_at_end else "hold")
        if launch not in LAUNCH or after not in AFTER:
            raise ServiceError(422, f"launch must be one of {LAUNCH} and after one of {AFTER}",
                               "launch" if launch not in LAUNCH else "after")
        old = self.runs.get(mission_id)
        if old is not None and not old.done:
            raise ServiceError(409, f"mission {mission_id} is already executing", "status")
        run = self.fleet_links.new_run(mission_id, mission, set(plan.trajectories), after)
        warn_allowances(mission_id, run.vehicles)  # a plan with less than its autopilot needs
        self.runs[mission_id] = run
        self.publisher.ensure_telemetry()
        try:
            await self.fleet_links.connect_all(run, self.flight.pilot_cfg)
            here = positions(run)
            timeline = await plan_timeline(plan, here, self.config.max_approach_m,
                                           self.config.settle_s, self.config.leg_margin_m)
            for v in run.vehicles:
                v.launch_enu_m = np.asarray(here[v.id], float)
                v.airborne = v.link.flavour.landed_state(v.link.telemetry) not in (ON_GROUND,
                                                                                   None)
                v.takeoff_enu_m = timeline.takeoff_m[v.id]
            run.mission_offset_s, run.min_separation_m = (timeline.mission_offset_s,
                                                          timeline.min_separation_m)
            t0_clock = await self.ledger.reserve(run, timeline.trajectories, launch,
                                                 self.config.climb_budget_s)
        except BaseException:
            run.done = True
            raise
        self.flight.install(run, timeline.trajectories, t0_clock, "mission")
        for v in run.vehicles:
            run.legs.setdefault(v.id, {})["approach"] = head_json(
                timeline.trajectories[v.id], timeline.mission_offset_s)
        await self.publisher.status(mission_id, "executing", execution=run.summary())
        run.task = asyncio.create_task(self.flight.fly(run), name=f"fly-{mission_id}")

    async def abort(self, mission_id: str, *, vehicles: Sequence[str] | None = None) -> None:
        """Stop streaming and make every vehicle of the mission hold where it is; with
        `vehicles`, only those (`command`)."""
        if vehicles is not None:
            await self.command(mission_id, "hold", vehicles)
            return
        run = self.runs.get(mission_id)
        if run is None or run.done or run.task is None:
            raise ServiceError(409, f"mission {mission_id} is not executing", "status")
        if run.abort is None:
            run.abort = AbortError("aborted by request")
            run.task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await asyncio.shield(run.task)

    async def land(self, mission_id: str, *, vehicles: Sequence[str] | None = None) -> None:
        """Land every vehicle of a completed, aborted or interrupted mission where it is
        (each column below it checked first); ``landing`` → ``landed``. With `vehicles`, only
        those, also while the mission flies (`command`)."""
        if vehicles is not None:
            await self.command(mission_id, "land", vehicles)
            return
        run = await self.recovery.resume(mission_id)
        try:
            _some_in_the_air(run)
            for v in run.fleet():
                here = v.position_enu_m()
                if here is None:
                    raise ServiceError(409, f"{v.id}: position unknown", f"vehicles.{v.id}")
                check_column(run, v, here)
        except BaseException:
            run.done = True
            raise
        await self.publisher.status(mission_id, "landing")
        run.task = asyncio.create_task(self.flight.land_all(run), name=f"land-{mission_id}")

    async def return_home(self, mission_id: str, *, launch: str = "now",
                          vehicles: Sequence[str] | None = None) -> None:
        """Fly every vehicle back to its take-off point on a planned, certified, reserved leg,
        then land it; ``returning`` → ``landed``. With `vehicles`, only those, also while the
        mission flies (`command`)."""
        if vehicles is not None:
            await self.command(mission_id, "return", vehicles, launch=launch)
            return
        run = await self.recovery.resume(mission_id)
        try:
            _some_in_the_air(run)
            fleet = run.fleet()
            missing = [v.id for v in fleet if v.takeoff_enu_m is None]
            if missing:
                raise ServiceError(409, f"{missing[0]}: its launch point is not known",
                                   f"vehicles.{missing[0]}")
            trajs = await self.flight.plan_return(run, fleet)
            t0_clock = await self.ledger.reserve(run, trajs, launch, self.flight.mode_lead_s())
        except BaseException:
            run.done = True
            raise
        self.flight.install(run, trajs, t0_clock, "return")
        await self.publisher.status(mission_id, "returning")
        run.task = asyncio.create_task(self.flight.fly_return(run),
                                       name=f"return-{mission_id}")

    async def command(self, mission_id: str, what: str, vehicles: Sequence[str], *,
                      launch: str = "now") -> None:
        """Hold, land or return only `vehicles` of the mission; the others go on with what
        they do (the fleet's timeline, or their hold).

        Each commanded vehicle leaves the fleet's timeline for a leg of its own, planned from
        where it comes to rest braking (`pilot.stopping_point`) and certified, exactly, against
        every other claim — the rest of its fleet (their timelines, and the columns they will
        land down), the vehicles commanded before, and every other mission's reservations —
        then reserved for it alone: "hold" holds that spot; "land" lands down the column
        below it (checked against the obstacles first); "return" flies a planned leg back to
        its take-off point (``launch: earliest``: delayed until it is separated) and lands.
        Refused, with nothing sent: 422 for a vehicle the mission does not have; 409 for one
        that has landed, one already doing that, a leg that is not certified (naming why), and
        while the fleet is not streaming its timeline (connecting, take-off, landing).
        A mission that was not flying (completed, aborted, interrupted) becomes ``returning``
        or ``landing`` meanwhile; a flying one stays as it is. Either ends ``landed`` once every
        vehicle is on the ground, else as it was (``completed`` after a flight)."""
        await self.commands.command(mission_id, what, vehicles, launch=launch)

    async def recover(self, reason: str = "the service restarted during the flight",
                      only: Collection[str] | None = None) -> list[str]:
        """At start: take back every mission found executing (a dead service's), hold every
        vehicle where it is, mark the mission ``interrupted`` (`Recovery.recover`)."""
        return await self.recovery.recover(reason, only)

    async def close(self) -> None:
        """Abort running missions, stop the telemetry feed, close every link."""
        for run in list(self.runs.values()):
            if not run.done and run.task is not None:
                run.abort = run.abort or AbortError("service shutting down")
                run.task.cancel()
                with contextlib.suppress(asyncio.CancelledError, Exception):
                    await run.task
        await self.publisher.close()
        await self.fleet_links.close()

    async def wait(self, mission_id: str) -> MissionRun:
        """Wait until the mission's current task ends."""
        run = self.runs[mission_id]
        if run.task is not None:
            with contextlib.suppress(asyncio.CancelledError):
                await asyncio.shield(run.task)
        return run

    # ------------------------------------------------------------------ for tests and tools
    def _link(self, vehicle_id: str, spec: LinkSpec) -> VehicleLink:
        """`Links.link` (the tests open a link without a mission)."""
        return self.fleet_links.link(vehicle_id, spec)

    def _report(self, link: VehicleLink, now: float) -> None:
        """`Publisher.report` (the tests report a link at once)."""
        self.publisher.report(link, now)


def _some_in_the_air(run: MissionRun) -> None:
    if not run.fleet():
        raise ServiceError(409, f"every vehicle of mission {run.mission_id} has landed",
                           "status")
