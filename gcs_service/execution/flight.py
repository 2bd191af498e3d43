"""The fleet's flight sequence, once it is certified and reserved: take-off (each vehicle up
its column), the timeline streamed from the reserved start, then ``after`` (hold, land, or a
planned return and land); under the watchdog, any failure → every vehicle holds where it is
(`Flight.guarded`, `Flight.abort_all`)."""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Awaitable, Callable, Sequence
from typing import Any

from gcs_service import pilot
from gcs_service.authority import plan_return
from gcs_service.execution.config import ExecutionConfig
from gcs_service.execution.ledger import Ledger
from gcs_service.execution.publish import Publisher
from gcs_service.execution.run import MissionRun, only, positions
from gcs_service.execution.stream import Streamer
from gcs_service.lease import FencedError
from gcs_service.links import Clock, CommandRefusedError, LinkError
from gcs_service.pilot import AbortError, PilotConfig, VehicleRun
from gcs_service.setpoints import SetpointSampler
from planning_core.trajectory import PiecewisePolynomial

log = logging.getLogger("gcs_service.execution")


class Flight:
    """Flies runs: `ledger` books them, `streamer` streams them, `publisher` records their
    status."""

    def __init__(self, config: ExecutionConfig, clock: Clock, ledger: Ledger,
                 streamer: Streamer, publisher: Publisher) -> None:
        self.config, self.clock = config, clock
        self.pilot_cfg = config.pilot()
        self.ledger, self.streamer, self.publisher = ledger, streamer, publisher

    def mode_lead_s(self) -> float:
        """Time to (re-)enter the setpoint mode before a timeline: PX4's pre-stream and a
        mode change or two (clock s)."""
        return self.config.prestream_s + 4.0

    async def plan_return(self, run: MissionRun, fleet: Sequence[VehicleRun]
                          ) -> dict[str, PiecewisePolynomial]:
        """Certified legs for `fleet` from where they are to their take-off points."""
        ids = {v.id for v in fleet}
        here = {k: p for k, p in positions(run).items() if k in ids}
        targets = {v.id: v.takeoff_enu_m for v in fleet}
        return await plan_return(only(run.mission, here), here,
                                 targets,  # type: ignore[arg-type]
                                 self.config.leg_margin_m)

    def install(self, run: MissionRun, trajs: dict[str, PiecewisePolynomial], t0_clock: float,
                phase: str) -> None:
        """Make `trajs` the run's timeline from clock time `t0_clock` (``phase`` "mission" or
        "return"); each vehicle's sampler in its frame."""
        if phase == "return":
            for vid, tr in trajs.items():
                run.legs.setdefault(vid, {})["return"] = tr.to_json()
        for v in run.vehicles:
            if v.id not in trajs:
                continue
            assert v.frame is not None
            v.sampler = SetpointSampler(trajs[v.id], v.frame, self.config.yaw_mode)  # type: ignore[arg-type]
            v.last_pos_s = None
        run.t0_s = t0_clock
        run.timeline_ready = False
        run.t_end_s = max(t.end_time_s for t in trajs.values())
        run.timeline_phase = phase
        run.trajectories = dict(trajs)

    # ------------------------------------------------------------------ the bodies
    async def fly(self, run: MissionRun) -> None:
        """The whole mission: wait for the launch, take off, stream, then ``run.after``."""
        async def body() -> None:
            assert run.t0_s is not None
            climb_at = run.t0_s - self.config.start_lead_s - self.config.climb_budget_s
            if self.clock.now() < climb_at:
                run.phase = "waiting to launch"
                await self.clock.sleep_until(climb_at)
            run.phase = "take-off"
            await self.streaming(run, pilot.climb_to_takeoff_point,
                                 f"take-off took longer than its reserved "
                                 f"{self.config.climb_budget_s:g} s; holding at the take-off "
                                 "points")
            await self.after(run, run.after)
        await self.guarded(run, body, "completed")

    async def fly_return(self, run: MissionRun) -> None:
        """The installed return timeline, then land."""
        async def body() -> None:
            run.phase = "return"
            await self.streaming(run, pilot.enter_setpoint_mode,
                                 "the setpoint mode took longer than the return's lead")
            await self.after(run, "land")
        await self.guarded(run, body, "landed")

    async def land_all(self, run: MissionRun) -> None:
        """Land the fleet where it is."""
        async def body() -> None:
            await self.after(run, "land")
        await self.guarded(run, body, "landed")

    async def streaming(self, run: MissionRun,
                        step: Callable[[VehicleRun, PilotConfig], Any], late: str) -> None:
        """Start the stream (the hold setpoint until t0), run `step` on every vehicle, check
        it ended before t0 (else AbortError `late`), then stream the timeline to its end."""
        streamer = asyncio.create_task(self.streamer.stream_timeline(run))
        steps = asyncio.ensure_future(asyncio.gather(*(step(v, self.pilot_cfg)
                                                       for v in run.fleet())))
        try:
            assert run.t0_s is not None
            budget = max(0.0, self.clock.to_wall(run.t0_s - self.clock.now()))
            done, _ = await asyncio.wait({steps}, timeout=budget)
            if not done:  # past the booked start: claim only where each vehicle waits
                self.ledger.claim_waiting_points(run)
            await steps
            await self.ledger.rebook(run, late)
            run.timeline_ready = True
            await streamer
        finally:
            steps.cancel()
            streamer.cancel()

    async def after(self, run: MissionRun, what: str) -> None:
        """What the fleet does once its timeline ended: "hold", "land" or "return" (a planned
        leg back, then land)."""
        fleet = run.fleet()  # not those commanded one by one meanwhile
        if not fleet:
            return
        if what == "return":
            # the stream has ended: hold each vehicle explicitly (pilotless) while the way
            # back is planned, rather than leave it to the autopilot's setpoint-loss failsafe
            run.phase = "holding"
            await asyncio.gather(*(pilot.hold_at_end(v) for v in fleet))
            fleet = run.fleet()
            trajs = await self.plan_return(run, fleet)
            t0 = await self.ledger.reserve(run, trajs, "earliest", self.mode_lead_s())
            self.install(run, trajs, t0, "return")
            run.phase = "return"
            await self.streaming(run, pilot.enter_setpoint_mode,
                                 "the setpoint mode took longer than the return's lead")
            what = "land"
        if what == "land":
            run.phase = "landing"
            fleet = run.fleet()
            self.ledger.claim_landing_columns(run, fleet)
            failed = await pilot.land_all(fleet, self.pilot_cfg)
            for v in fleet:
                if v.id not in failed:
                    self.ledger.end(run, v.id)
            if failed:
                raise AbortError(f"landing not confirmed by {', '.join(failed)}",
                                 f"vehicles.{failed[0]}")
            run.phase = "landed"
        else:
            await asyncio.gather(*(pilot.hold_at_end(v) for v in run.fleet()))
            run.phase = "holding"

    # ------------------------------------------------------------------ guard and abort
    async def guarded(self, run: MissionRun, body: Callable[[], Awaitable[None]],
                      final: str) -> None:
        """Run a flight body under the watchdog, then wait for the vehicles commanded one by
        one; any failure → every vehicle holds. The mission ends ``landed`` once every vehicle
        is on the ground, else `final` (or the status it was resumed from)."""
        watchdog = asyncio.create_task(self.streamer.watchdog(run))
        try:
            await body()
            run.fleet_done = True
            while True:  # the per-vehicle commands (more may come while these fly)
                pending = [t for t in run.solo_tasks.values() if not t.done()]
                if not pending:
                    break
                await asyncio.wait(pending)
            run.done = True
            final_status, error = final_status_of(run, final)
            await self.publisher.status(run.mission_id, final_status, error=error,
                                        execution=run.summary())
        except FencedError as exc:  # another instance took the mission over: hands off
            run.fenced(exc)
        except (asyncio.CancelledError, AbortError, LinkError, TimeoutError) as exc:
            run.abort = abort_reason(run, exc)
            await self.abort_all(run)
        except Exception as exc:  # any bug in a body must still leave every vehicle held
            log.exception("mission %s: execution failed", run.mission_id)
            run.abort = AbortError(f"internal error: {exc}")
            await self.abort_all(run)
        finally:
            watchdog.cancel()

    async def abort_all(self, run: MissionRun) -> None:
        """Every vehicle (those commanded one by one too) holds where it is, its spot
        reserved; the mission ``aborted`` with `run.abort`'s reason."""
        assert run.abort is not None
        log.warning("mission %s aborted: %s", run.mission_id, run.abort.message)
        for task in run.solo_tasks.values():  # the vehicles commanded one by one hold too
            task.cancel()
        await asyncio.gather(*run.solo_tasks.values(), return_exceptions=True)
        for vid, st in list(run.solo.items()):
            if st != "landed":
                del run.solo[vid]
        try:
            await asyncio.gather(*(self.hold_and_reserve(run, v) for v in run.vehicles))
        except FencedError as exc:  # taken over meanwhile: the new owner holds them
            return run.fenced(exc)
        run.done = True
        run.phase = "holding"
        if not run.fleet():  # every vehicle had landed
            run.phase = "landed"
        await self.publisher.status(run.mission_id, "aborted",
                                    error={"field": run.abort.field,
                                           "message": run.abort.message},
                                    execution=run.summary())

    async def hold_and_reserve(self, run: MissionRun, v: VehicleRun) -> None:
        """Hold where it is; from now on its claim is that spot (or none, on the ground)."""
        here = await pilot.hold_here(v)
        self.ledger.hold(run, v, here)


def final_status_of(run: MissionRun, final: str) -> tuple[str, dict | None]:
    """(status, error) of a run whose flight ended well: ``landed`` once every vehicle is on
    the ground (the phase too), else the status it was resumed from (its error saying who
    landed since), else `final` (``completed`` for a "landed" that is not)."""
    states = run.vehicle_states()
    if all(st == "landed" for st in states.values()):
        run.phase = "landed"
        return "landed", None
    if run.rest_status is not None:
        status, error = run.rest_status
        down = [k for k, st in states.items() if st == "landed"]
        if error and down:  # say what changed since, not the same alarm again
            error = {**error, "message": f"{error.get('message')} — since then "
                     f"{', '.join(down)} landed; the others hold"}
        return status, error
    return (final if final != "landed" else "completed"), None


def abort_reason(run: MissionRun, exc: BaseException) -> AbortError:
    """Why the run stops, from what stopped it: its own reason if it has one (a watchdog,
    a request), else the AbortError, refused command or link failure raised."""
    if isinstance(exc, AbortError):
        return exc
    if isinstance(exc, CommandRefusedError):
        return AbortError(f"refused command: {exc}", f"vehicles.{exc.vehicle}")
    if isinstance(exc, LinkError | TimeoutError):
        return AbortError(f"link failure: {str(exc) or 'timeout'}")
    return run.abort or AbortError("aborted")
