"""The setpoint stream and its watchdogs: every vehicle's timeline on absolute deadlines
``t0 + k / rate`` (missed ticks skipped, never burst; a stall beyond ``stall_grace_s`` pauses
the whole fleet's timeline by as much), one vehicle's own leg likewise, the tracking error
recorded against the timeline, and the aborts: a lost heartbeat, a vehicle too far from its
setpoint."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from gcs_service.execution.config import ExecutionConfig
from gcs_service.execution.run import MissionRun
from gcs_service.links import Clock
from gcs_service.pilot import AbortError, VehicleRun

Publish = Callable[[str, dict], None]  # (Zenoh key, payload), `Publisher.publish`


def heartbeat_lost(run: MissionRun, now_s: float, timeout_s: float) -> AbortError | None:
    """The abort for the first vehicle of `run` not heard for more than `timeout_s` at clock
    time `now_s` (or never heard), naming it; None while every one is heard."""
    for v in run.vehicles:
        age = v.link.telemetry.heartbeat_age_s(now_s)
        if age is None or age > timeout_s:
            return AbortError(f"{v.id}: heartbeat lost ({age or 0:.1f} s without one)",
                              f"vehicles.{v.id}")
    return None


def too_far(v: VehicleRun, err_m: float, limit_m: float) -> AbortError | None:
    """The abort for `v` `err_m` from its setpoint when that is beyond `limit_m`."""
    if err_m > limit_m:
        return AbortError(f"{v.id}: {err_m:.2f} m from its setpoint (limit {limit_m} m)",
                          f"vehicles.{v.id}")
    return None


class Streamer:
    """Streams timelines on `clock` at ``config.setpoint_rate_hz``; every
    ``setpoint_publish_hz`` a setpoint is also published (`publish`)."""

    def __init__(self, config: ExecutionConfig, clock: Clock, publish: Publish) -> None:
        self.config, self.clock, self.publish = config, clock, publish

    def _publish_every(self) -> int:
        return max(1, round(self.config.setpoint_rate_hz / self.config.setpoint_publish_hz))

    async def stream_timeline(self, run: MissionRun) -> None:
        """Stream every vehicle's timeline from ``run.t0_s`` until its end plus ``settle_s``
        (the hold setpoint before), one loop, absolute deadlines."""
        assert run.t0_s is not None
        for v in run.fleet():  # before t0 each streaming vehicle holds its timeline's start
            if v.sampler is not None:
                v.hold_sp = v.sampler.at(0.0)
        period = 1.0 / self.config.setpoint_rate_hz
        pub_every = self._publish_every()
        base = self.clock.now()
        k = 0
        while True:
            await self.clock.sleep_until(base + k * period)
            now, t0 = self.clock.now(), run.t0_s  # t0 may move until the fleet is ready
            started = run.timeline_ready and now >= t0
            late = int((now - base) / period) - k
            if late > 0:
                k += late  # skip missed deadlines rather than burst
                pause = late * period - self.config.stall_grace_s  # issue 17: the vehicles
                if started and pause > 0:  # coast a short stall on the velocity feed-forward;
                    run.t0_s = t0 = t0 + pause  # a longer one pauses the timeline
                    run.paused_s += pause
            if (started and now > t0 + run.t_end_s + self.config.settle_s) or not run.fleet():
                return
            if run.timeline_phase == "mission" and started:
                run.phase = "mission" if now - t0 >= run.mission_offset_s else "approach"
            for v in run.fleet():
                if not v.streaming or v.sampler is None:
                    continue
                sp = v.sampler.at(now - t0) if started else v.hold_sp
                if sp is None:
                    continue
                v.last_sp = sp
                v.link.send_setpoint_nowait(sp)
                if k % pub_every == 0:
                    self.publish(f"vehicles/{v.id}/setpoint", {"id": v.id, **sp.view()})
                if started:
                    self.track(run, v, t0)
            k += 1

    async def stream_one(self, run: MissionRun, v: VehicleRun, t0: float,
                         t_end_s: float) -> None:
        """One vehicle's leg on absolute deadlines (missed ticks skipped); the leg's start
        until `t0`, then the leg, until its end plus ``settle_s``."""
        period = 1.0 / self.config.setpoint_rate_hz
        pub_every = self._publish_every()
        base, k = self.clock.now(), 0
        v.streaming = True
        assert v.sampler is not None
        while True:
            await self.clock.sleep_until(base + k * period)
            now = self.clock.now()
            k = max(k, int((now - base) / period))
            if now > t0 + t_end_s + self.config.settle_s:
                return
            sp = v.sampler.at(now - t0) if now >= t0 else v.hold_sp
            if sp is not None:
                v.last_sp = sp
                v.link.send_setpoint_nowait(sp)
                if k % pub_every == 0:
                    self.publish(f"vehicles/{v.id}/setpoint", {"id": v.id, **sp.view()})
            if now >= t0:
                self.track(run, v, t0, t_end_s, "return")
            k += 1

    def track(self, run: MissionRun, v: VehicleRun, t0: float,
              t_end_s: float | None = None, leg: str | None = None) -> None:
        """Record the vehicle's error against its timeline (the fleet's, or `t_end_s` long
        for its own `leg`); too far → abort."""
        tel = v.link.telemetry
        if tel.position_s is None or tel.position_s == v.last_pos_s or tel.position_ned_m is None:
            return
        v.last_pos_s = tel.position_s
        t_m = tel.vehicle_to_clock(tel.position_s) - t0
        end = run.t_end_s if t_end_s is None else t_end_s
        if not 0.0 <= t_m <= end or v.frame is None or v.sampler is None:
            return
        pos = v.frame.to_enu(tel.position_ned_m)
        ref = v.sampler.trajectory.evaluate(t_m, 0)[0]
        err = float(np.linalg.norm(pos - ref))
        if leg is not None:
            phase = leg
        elif run.timeline_phase == "return":
            phase = "return"
        else:
            phase = "mission" if t_m >= run.mission_offset_s else "approach"
        v.errors_m[phase].append(err)
        v.track.append((t_m, float(pos[0]), float(pos[1]), float(pos[2])))
        abort = too_far(v, err, self.config.max_tracking_error_m)
        if abort is not None:
            run.fail(abort)

    async def watchdog(self, run: MissionRun) -> None:
        """Abort the run when a vehicle's heartbeat is lost (checked every 0.1 clock s)."""
        while True:
            abort = heartbeat_lost(run, self.clock.now(), self.config.heartbeat_timeout_s)
            if abort is not None:
                run.fail(abort)
                return
            await self.clock.sleep(0.1)
