"""A run's bookings in the airspace ledger (`gcs_service.airspace`): the launch's check and
reservation, the re-booking once the fleet is ready, the claims of landing columns, waiting
points and hold spots. `Ledger` is the only part of the execution that writes the ledger;
without a store (``airspace`` None) every launch is granted on its own certificate."""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import AsyncIterator

import numpy as np

from gcs_service.airspace import Airspace, Reservation, first_conflict, moved_since_planned
from gcs_service.errors import ServiceError
from gcs_service.execution.claims import column, earliest, ledger_claims, split_ledger
from gcs_service.execution.config import ExecutionConfig
from gcs_service.execution.run import MissionRun, positions
from gcs_service.links import Clock
from gcs_service.pilot import AbortError, VehicleRun
from planning_core.trajectory import PiecewisePolynomial


class Ledger:
    """The execution's side of the ledger: `airspace` (None: no ledger), one decision at a
    time within this instance (`decision`), times converted between the ledger's clock and
    the vehicles' (`clock`)."""

    def __init__(self, airspace: Airspace | None, clock: Clock, config: ExecutionConfig) -> None:
        self.airspace, self.clock, self.config = airspace, clock, config
        self.lock = asyncio.Lock()  # one launch at a time: its check and its reservation

    @contextlib.asynccontextmanager
    async def decision(self) -> AsyncIterator[None]:
        """One check-and-reserve at a time: this instance's lock, then the ledger's (all
        instances)."""
        async with self.lock:
            if self.airspace is None:
                yield
                return
            async with self.airspace.decision():
                yield

    async def reserve(self, run: MissionRun, trajs: dict[str, PiecewisePolynomial],
                      launch: str, climb_s: float) -> float:
        """Check the run's claims (its timelines from now + lead + climb_s) against the
        ledger, delay them (``earliest``) or refuse; reserve. Returns the clock time of the
        timelines' t = 0."""
        lead = self.config.start_lead_s + climb_s
        if self.airspace is None:
            return self.clock.now() + lead
        airspace = self.airspace
        async with self.decision():  # the ledger, all instances
            stale = moved_since_planned(positions(run), trajs)  # after a wait for it
            if stale is not None:
                raise ServiceError(409, stale, "launch")
            now_l = airspace.now_s()
            to_clock = self.clock.now() - now_l
            others, keep = split_ledger(run, airspace.active(now_l), trajs)

            def claims(delay_s: float) -> list[Reservation]:
                return ledger_claims(run, trajs, now_l + lead + delay_s, now_l, delay_s)

            why = first_conflict(claims(0.0), others)
            delay = 0.0
            if why is not None:
                if launch != "earliest":
                    raise ServiceError(409, f"the airspace is reserved: {why}; retry later or "
                                       "launch with \"launch\": \"earliest\"", "launch")
                found = await asyncio.to_thread(earliest, claims, others,
                                                self.config.earliest_step_s,
                                                self.config.earliest_horizon_s)
                if found is None:
                    raise ServiceError(409, f"the airspace stays reserved for the next "
                                       f"{self.config.earliest_horizon_s:g} s: {why}", "launch")
                delay = found
            airspace.reserve(run.mission_id, claims(delay) + keep)
            run.launch_delay_s = delay
            return now_l + lead + delay + to_clock

    async def rebook(self, run: MissionRun, late: str) -> None:
        """Every vehicle is ready: start the timeline `start_lead_s` from now if the ledger
        allows it (re-reserved), else keep the booked start if it is still ahead, else the
        earliest separated start (the vehicles hold meanwhile, which their claims cover);
        AbortError `late` when there is none."""
        assert run.t0_s is not None
        for v in run.fleet():
            v.airborne = True  # at their take-off points now: their claims start at once
        lead = self.config.start_lead_s
        if self.airspace is None:
            run.t0_s = self.clock.now() + lead
            return
        airspace = self.airspace
        async with self.decision():  # the ledger, all instances
            now_l = airspace.now_s()
            to_clock = self.clock.now() - now_l
            others, keep = split_ledger(run, airspace.active(now_l), run.trajectories)

            def claims(delay_s: float) -> list[Reservation]:
                return ledger_claims(run, run.trajectories, now_l + lead + delay_s, now_l,
                                     delay_s)

            if first_conflict(claims(0.0), others) is None:
                delay: float | None = 0.0
            elif run.t0_s > self.clock.now() + lead:
                return  # the booked start still holds
            else:
                delay = await asyncio.to_thread(earliest, claims, others,
                                                self.config.earliest_step_s,
                                                self.config.earliest_horizon_s)
            if delay is None:
                raise AbortError(f"{late}, and the airspace is reserved since")
            airspace.reserve(run.mission_id, claims(delay) + keep)
            run.t0_s = now_l + lead + delay + to_clock

    def claim_landing_columns(self, run: MissionRun, vehicles: list[VehicleRun]) -> None:
        """Before landing: each vehicle also claims the column below it (open, until it has
        landed and its claims end)."""
        if self.airspace is None:
            return
        now = self.airspace.now_s()
        for v in vehicles:
            here = v.position_enu_m()
            if here is not None:
                self.airspace.add(run.mission_id, v.id, column(run, v, here, now))

    def claim_waiting_points(self, run: MissionRun) -> None:
        """The fleet is not ready at its booked start: from now on each vehicle's claim is the
        point it waits at (its timeline's start), open, until `rebook` books the timeline
        again — not the timeline it is not flying."""
        for v in run.fleet():
            tr = run.trajectories.get(v.id)
            if tr is not None:
                self.hold(run, v, tr.start_m)

    def hold(self, run: MissionRun, v: VehicleRun, here_m: np.ndarray | None) -> None:
        """From now on `v`'s claim is the spot `here_m` (3,) it holds (None: on the ground,
        no claim)."""
        if self.airspace is None:
            return
        if here_m is None:
            self.airspace.end(run.mission_id, v.id)
        else:
            self.airspace.hold(run.mission_id, v.id, here_m, v.spec.radius_m,
                               run.mission.planner.safety_margin_m, run.origin)

    def end(self, run: MissionRun, vehicle_id: str) -> None:
        """`vehicle_id` has landed: its claims end."""
        if self.airspace is not None:
            self.airspace.end(run.mission_id, vehicle_id)

    def others_on_clock(self, run: MissionRun) -> list[Reservation]:
        """Every other mission's active claims, on the vehicles' clock."""
        if self.airspace is None:
            return []
        to_clock = self.clock.now() - self.airspace.now_s()
        return [r.shifted(to_clock) for r in self.airspace.active()
                if r.mission_id != run.mission_id]

    def replace_vehicles(self, run: MissionRun, claims: dict[str, list[Reservation]]) -> None:
        """Vehicle id → its claims from now (clock s), replacing what it had."""
        if self.airspace is None:
            return
        to_ledger = self.airspace.now_s() - self.clock.now()
        for vid, cs in claims.items():
            self.airspace.replace_vehicle(run.mission_id, vid, [c.shifted(to_ledger) for c in cs])

