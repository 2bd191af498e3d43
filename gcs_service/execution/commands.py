"""Per-vehicle commands: hold, land or return some vehicles of a mission while the others go
on (`Commands.command`). Each commanded vehicle leaves the fleet's timeline for a leg of its
own from where it comes to rest braking, certified exactly against every other claim and
reserved for it alone; refused (`refusal`) with nothing sent."""

from __future__ import annotations

import asyncio
import logging
import math
from collections.abc import Callable, Coroutine, Sequence
from typing import Any

import numpy as np

from gcs_service import pilot
from gcs_service.airspace import Reservation, first_conflict, segment_claims
from gcs_service.authority import parse_stored_mission, plan_return
from gcs_service.errors import ServiceError
from gcs_service.execution.claims import (
    check_column,
    claim,
    claims_besides,
    column,
    earliest,
    hover_claim,
)
from gcs_service.execution.config import LAUNCH, ExecutionConfig
from gcs_service.execution.flight import Flight
from gcs_service.execution.ledger import Ledger
from gcs_service.execution.publish import Publisher
from gcs_service.execution.run import MissionRun, on_ground, only
from gcs_service.execution.stream import Streamer
from gcs_service.lease import FencedError
from gcs_service.links import Clock, CommandRefusedError, LinkError
from gcs_service.pilot import AbortError, VehicleRun
from gcs_service.setpoints import SetpointSampler, hold_setpoint
from planning_core.legs import chain
from planning_core.trajectory import PiecewisePolynomial

log = logging.getLogger("gcs_service.execution")
COMMANDS = ("hold", "land", "return")
DOING = {"hold": "holding", "land": "landing", "return": "returning"}  # a vehicle's state
BRAKE_SLACK_S = 2.0  # a vehicle told to hold claims its braking segment this much longer (s)
HOLD_CONFIRM_S = 4.0  # a hold not confirmed within this (clock s): the vehicle's own failsafe
Resume = Callable[[str], Coroutine[Any, Any, MissionRun]]  # `Recovery.resume`


def fleet_streaming(run: MissionRun) -> bool:
    """The fleet flies its timeline (approach, mission, return) or its part is over (it holds
    or has landed): its vehicles may leave it one by one."""
    return not run.done and (run.fleet_done or (run.timeline_ready and run.phase in (
        "approach", "mission", "return")))


def refusal(run: MissionRun, v: VehicleRun, what: str) -> ServiceError | None:
    """Why `v` cannot be told `what` ("hold", "land", "return") now (409 naming it), or None."""
    state = run.solo.get(v.id)
    where = f"vehicles.{v.id}"
    if state == "landed" or (state is None and on_ground(v)):
        return ServiceError(409, f"{v.id} has landed: nothing to {what}", where)
    if state is None and not fleet_streaming(run):
        return ServiceError(409, f"mission {run.mission_id} is in {run.phase}: a vehicle "
                            "can be commanded on its own while the fleet flies its "
                            "timeline (approach, mission, return) or once it holds; "
                            "abort holds the whole fleet now", where)
    if state == DOING[what] or (state is None and what == "hold" and run.fleet_done
                                and run.phase == "holding"):
        return ServiceError(409, f"{v.id} is already {DOING[what]}", where)
    if state in ("returning", "landing") and what != "hold":
        return ServiceError(409, f"{v.id} is {state}: hold it first", where)
    if v.position_enu_m() is None or v.frame is None:
        return ServiceError(409, f"{v.id}: position unknown", where)
    if what == "return" and v.takeoff_enu_m is None:
        return ServiceError(409, f"{v.id}: its launch point is not known", where)
    return None


def known_vehicles(mission_id: str, known: Sequence[str],
                   vehicles: Sequence[str]) -> list[str]:
    """`vehicles` without repeats, each one of `known` (the mission's); ServiceError 422
    naming the first that is not, or when `vehicles` is empty."""
    if not vehicles:
        raise ServiceError(422, "vehicles is empty: name at least one vehicle, or leave it "
                           "out for the whole fleet", "vehicles")
    out: list[str] = []
    for k, vid in enumerate(vehicles):
        if vid not in known:
            raise ServiceError(422, f"mission {mission_id} has no vehicle {vid!r} (its "
                               f"vehicles: {', '.join(known)})", f"vehicles[{k}]")
        if vid not in out:
            out.append(vid)
    return out


def stop_and_brake(run: MissionRun, v: VehicleRun, now_s: float,
                   brake_m_s2: float) -> tuple[np.ndarray, list[Reservation]]:
    """(where `v` comes to rest braking at `brake_m_s2` (3,), or where it already holds; the
    claims of its braking segment from `now_s`, clock s)."""
    here = v.position_enu_m()
    assert here is not None
    moving = run.solo.get(v.id) in (None, "returning")
    vel = v.link.telemetry.velocity_ned_m_s if moving else None
    stop = pilot.stopping_point(here, vel, brake_m_s2)
    if run.solo.get(v.id) == "holding" and run.solo_claims.get(v.id):
        stop = run.solo_claims[v.id][-1].trajectory.end_m  # where it holds
    speed = 0.0 if vel is None else math.hypot(vel[0], vel[1])
    brake = segment_claims(run.mission_id, v.id, v.spec.radius_m,
                           run.mission.planner.safety_margin_m, run.origin, here, stop,
                           now_s, now_s + speed / brake_m_s2 + BRAKE_SLACK_S)
    return stop, brake


def command_claims(run: MissionRun, vs: Sequence[VehicleRun], what: str,
                   stops: dict[str, np.ndarray], brake: dict[str, list[Reservation]],
                   trajs: dict[str, PiecewisePolynomial], leg_start_s: float, now_s: float,
                   instance: str) -> dict[str, list[Reservation]]:
    """Vehicle id → its claims for the command (clock s): its braking segment, then its
    hold spot (and the column below it, landing), or its return leg from `leg_start_s` and
    the column it lands down."""
    out = {}
    for v in vs:
        cs = list(brake[v.id])
        if what == "return":
            tr = trajs[v.id]
            leg = PiecewisePolynomial(tr.durations_s, tr.coefficients, leg_start_s)
            cs.append(claim(run, v, chain([leg], now_s), instance))
            cs += column(run, v, leg.end_m, leg.end_time_s, instance)
        else:
            cs.append(hover_claim(run, v, stops[v.id], now_s, instance))
            if what == "land":
                cs += column(run, v, stops[v.id], now_s, instance)
        out[v.id] = cs
    return out


class Commands:
    """Carries out per-vehicle commands on the execution's `runs`; `resume` brings back a
    mission that is not flying (`Recovery.resume`), `flight` guards what the run does next."""

    def __init__(self, config: ExecutionConfig, clock: Clock, runs: dict[str, MissionRun],
                 store: Any, ledger: Ledger, streamer: Streamer, publisher: Publisher,
                 flight: Flight, resume: Resume) -> None:
        self.config, self.clock, self.runs, self.store = config, clock, runs, store
        self.pilot_cfg = config.pilot()
        self.ledger, self.streamer, self.publisher = ledger, streamer, publisher
        self.flight, self.resume = flight, resume

    async def command(self, mission_id: str, what: str, vehicles: Sequence[str], *,
                      launch: str = "now") -> None:
        """Hold, land or return only `vehicles` of the mission (see
        `MavlinkExecution.command`)."""
        if what not in COMMANDS:
            raise ServiceError(422, f"unknown command {what!r}", "command")
        if launch not in LAUNCH:
            raise ServiceError(422, f"launch must be one of {LAUNCH}", "launch")
        ids = self.known_vehicles(mission_id, vehicles)
        run = self.runs.get(mission_id)
        resumed = run is None or run.done
        if resumed:
            run = await self.resume(mission_id)
            for v in run.fleet():  # held where they are (pilotless), by the hold they are in
                here = v.position_enu_m()
                run.solo[v.id] = "holding"
                run.solo_claims[v.id] = [] if here is None else [
                    hover_claim(run, v, here, self.clock.now(), self.config.instance)]
        assert run is not None
        try:
            apply = await self.plan(run, what, ids, launch)
        except BaseException:
            if resumed:
                run.done = True
            raise
        for vid in ids:  # a hold stops a vehicle's own return or landing
            task = run.solo_tasks.get(vid)
            if task is not None and not task.done():
                task.cancel()
                await asyncio.gather(task, return_exceptions=True)
        apply()
        for v in run.vehicles:  # /v1/vehicles says it at once, not at the next report
            if v.id in ids:
                self.publisher.report(v.link, self.clock.now())
        if what == "hold":  # answered once each vehicle was told to hold, as the fleet's abort
            await asyncio.gather(*(asyncio.shield(run.solo_tasks[vid]) for vid in ids),
                                 return_exceptions=True)
        rec = self.store.get(mission_id) if self.store is not None else None
        if resumed:
            status = {"return": "returning", "land": "landing"}.get(what) or (
                rec.status if rec is not None else "completed")
            run.phase = "holding"
            run.task = asyncio.create_task(self.flight.guarded(run, _idle, status),
                                           name=f"commands-{mission_id}")
            await self.publisher.status(mission_id, status, execution=run.summary())
        elif rec is not None:
            await self.publisher.status(mission_id, rec.status, error=rec.error,
                                        execution=run.summary())

    def known_vehicles(self, mission_id: str, vehicles: Sequence[str]) -> list[str]:
        """`vehicles` checked against the mission's (in memory, else its stored document)."""
        run = self.runs.get(mission_id)
        if run is not None:
            mission = run.mission
        else:
            rec = self.store.get(mission_id) if self.store is not None else None
            if rec is None:
                raise ServiceError(409, f"mission {mission_id} has never flown", "status")
            mission = parse_stored_mission(rec.document)
        return known_vehicles(mission_id, [v.id for v in mission.vehicles], vehicles)

    async def plan(self, run: MissionRun, what: str, ids: list[str],
                   launch: str) -> Callable[[], None]:
        """Check and plan the command for `ids` (ServiceError, nothing sent, if refused);
        reserves, and returns what carries it out (starts each vehicle's task)."""
        vs = [v for v in run.vehicles if v.id in ids]
        before = {v.id: run.solo.get(v.id) for v in vs}
        for v in vs:
            why_not = refusal(run, v, what)
            if why_not is not None:
                raise why_not
        now = self.clock.now()
        stops: dict[str, np.ndarray] = {}
        brake: dict[str, list[Reservation]] = {}
        for v in vs:
            stops[v.id], brake[v.id] = stop_and_brake(run, v, now, self.pilot_cfg.hold_brake_m_s2)
        if what == "land":
            for v in vs:
                check_column(run, v, stops[v.id])
        trajs: dict[str, PiecewisePolynomial] = {}
        if what == "return":
            targets = {v.id: v.takeoff_enu_m for v in vs}
            trajs = await plan_return(only(run.mission, stops), stops,
                                      targets, self.config.leg_margin_m)  # type: ignore[arg-type]
        brake_s = max((c.t_end_s - now for cs in brake.values() for c in cs
                       if c.t_end_s is not None), default=0.0)
        lead = self.config.start_lead_s + self.flight.mode_lead_s() + brake_s
        leg_t0 = [now + lead]  # the return legs' start (clock s), set when decided

        def claims(delay_s: float) -> dict[str, list[Reservation]]:
            return command_claims(run, vs, what, stops, brake, trajs, leg_t0[0] + delay_s, now,
                                  self.config.instance)

        async def decide() -> tuple[dict[str, list[Reservation]], float]:
            for v in vs:  # the flight went on while the leg was planned: check again
                if run.done or run.solo.get(v.id) != before[v.id] or (
                        before[v.id] is None and not fleet_streaming(run)):
                    raise ServiceError(409, f"{v.id}: the mission went on to {run.phase} while "
                                       f"its {what} was planned; command it again",
                                       f"vehicles.{v.id}")
            leg_t0[0] = max(leg_t0[0], self.clock.now() + lead)  # planning took its time
            others = claims_besides(run, set(ids), self.clock.now(), self.config.instance)
            others += self.ledger.others_on_clock(run)

            def why(delay_s: float) -> str | None:
                cs = [c for group in claims(delay_s).values() for c in group]
                return first_conflict(cs, others, same_mission=True) or \
                    first_conflict(cs, cs, same_mission=True)

            reason = await asyncio.to_thread(why, 0.0)
            delay = 0.0
            if reason is not None:
                if what != "return" or launch != "earliest":
                    hint = "; retry later or return it with \"launch\": \"earliest\"" \
                        if what == "return" else ""
                    raise ServiceError(409, f"cannot {what} {', '.join(ids)}: {reason}{hint}",
                                       f"vehicles.{ids[0]}")
                found = await asyncio.to_thread(
                    earliest, lambda d: [c for g in claims(d).values() for c in g], others,
                    self.config.earliest_step_s, self.config.earliest_horizon_s)
                if found is None or await asyncio.to_thread(why, found) is not None:
                    raise ServiceError(409, f"cannot return {', '.join(ids)} within "
                                       f"{self.config.earliest_horizon_s:g} s: {reason}",
                                       f"vehicles.{ids[0]}")
                delay = found
            chosen = claims(delay)
            self.ledger.replace_vehicles(run, chosen)
            return chosen, delay

        async with self.ledger.decision():
            chosen, delay = await decide()

        def apply() -> None:
            for v in vs:
                run.solo_claims[v.id] = chosen[v.id]
                task: Coroutine[Any, Any, None]
                if what == "hold":
                    run.solo[v.id] = "holding"
                    task = self.hold_at(v, stops[v.id])
                elif what == "land":
                    run.solo[v.id] = "landing"
                    task = self.solo_land(run, v, stops[v.id])
                else:
                    run.solo[v.id] = "returning"
                    tr = trajs[v.id]
                    run.legs.setdefault(v.id, {})["return"] = tr.to_json()
                    task = self.solo_return(run, v, tr, leg_t0[0] + delay)
                run.solo_tasks[v.id] = asyncio.create_task(self.solo(run, v, task),
                                                           name=f"{what}-{v.id}")
        return apply

    # ------------------------------------------------------------------ one vehicle's task
    async def solo(self, run: MissionRun, v: VehicleRun,
                   body: Coroutine[Any, Any, None]) -> None:
        """A vehicle's own command; its failure aborts the mission (every vehicle holds)."""
        try:
            await body
        except asyncio.CancelledError:
            raise
        except FencedError as exc:
            run.fenced(exc)
        except AbortError as exc:
            run.fail(exc)
        except CommandRefusedError as exc:
            run.fail(AbortError(f"refused command: {exc}", f"vehicles.{v.id}"))
        except (LinkError, TimeoutError) as exc:
            run.fail(AbortError(f"{v.id}: link failure: {str(exc) or 'timeout'}",
                                f"vehicles.{v.id}"))
        except Exception as exc:  # any bug in a command must still make the fleet hold
            log.exception("mission %s: %s's command failed", run.mission_id, v.id)
            run.fail(AbortError(f"internal error: {exc}", f"vehicles.{v.id}"))

    async def hold_at(self, v: VehicleRun, point_m: np.ndarray) -> None:
        """Stop streaming to the vehicle and hold it, pilotless, at `point_m` (its stopping
        point, certified and reserved)."""
        v.streaming = False
        assert v.frame is not None
        try:
            await asyncio.wait_for(v.link.hold(hold_setpoint(v.frame, point_m)),
                                   v.link.clock.to_wall(HOLD_CONFIRM_S))
        except (CommandRefusedError, LinkError, TimeoutError) as exc:
            log.warning("%s: hold not confirmed: %s", v.id, exc)

    async def solo_land(self, run: MissionRun, v: VehicleRun, point_m: np.ndarray) -> None:
        """Hold at `point_m`, come to rest, land down the column below."""
        await self.hold_at(v, point_m)
        tel = v.link.telemetry
        await pilot.until(v, "rest at its landing spot", lambda: tel.velocity_ned_m_s is not None
                          and math.hypot(*tel.velocity_ned_m_s[:2]) < 0.3,
                          self.pilot_cfg.step_timeout_s)
        await self.land_one(run, v)

    async def land_one(self, run: MissionRun, v: VehicleRun) -> None:
        """Land `v` where it is; its claims end."""
        run.solo[v.id] = "landing"
        await pilot.land(v, self.pilot_cfg)
        self.ledger.end(run, v.id)
        run.solo_claims[v.id] = []
        run.solo[v.id] = "landed"  # /v1/vehicles says so; the mission's record at its end

    async def solo_return(self, run: MissionRun, v: VehicleRun, traj: PiecewisePolynomial,
                          t0: float) -> None:
        """Stream the vehicle's own return leg from `t0` (clock s; its start before), then
        land it down its take-off column."""
        assert v.frame is not None
        v.sampler = SetpointSampler(traj, v.frame, self.config.yaw_mode)  # type: ignore[arg-type]
        v.hold_sp = v.sampler.at(0.0)
        v.last_pos_s = None
        streamer = asyncio.create_task(self.streamer.stream_one(run, v, t0, traj.end_time_s))
        try:
            await pilot.enter_setpoint_mode(v, self.pilot_cfg)
            if self.clock.now() > t0:
                raise AbortError(f"{v.id}: the setpoint mode took longer than its return's "
                                 "lead", f"vehicles.{v.id}")
            await streamer
        finally:
            streamer.cancel()
        await pilot.hold_at_end(v)
        await self.land_one(run, v)


async def _idle() -> None:
    """The fleet's part of a run whose vehicles are all commanded one by one: nothing."""
