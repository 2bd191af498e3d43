"""Asking a vehicle for the telemetry the ground station reads, and checking that it comes.

`StreamKeeper` (one per link) asks for every message of the flavour's `StreamRequest` list once
the vehicle's first heartbeat is heard: MAV_CMD_SET_MESSAGE_INTERVAL (511) per message, with
REQUEST_DATA_STREAM (66) for its stream group as the fallback when SET_MESSAGE_INTERVAL is refused
or never acknowledged (old firmware), and MAV_CMD_REQUEST_MESSAGE (512) for one-shot messages
(GPS_GLOBAL_ORIGIN: the real PX4 sends it once at boot, then only when asked). It then watches
arrivals: a message silent for three of its periods (at least 2 s) is asked for again (every 5 s
at most; one-shots every 3 s until they come), and everything is asked for again after a reboot
(``time_boot_ms`` going backwards) or a link loss (no heartbeat for `LOST_AFTER_S`). `missing`
names what has not come, and how it was asked for, for the connect timeout's message.

All times are clock seconds (the vehicles' seconds, see `base.Clock`).
"""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Awaitable, Callable, Sequence
from typing import TYPE_CHECKING

from gcs_service.links.errors import LinkError
from gcs_service.links.flavours import StreamRequest
from mavlink_edge.heartbeat import HEARTBEAT_LOST_S

if TYPE_CHECKING:
    from gcs_service.links.base import VehicleLink

log = logging.getLogger("gcs_service.links.streams")

LOST_AFTER_S = HEARTBEAT_LOST_S  # mavlink_edge.heartbeat
MAV_CMD_SET_MESSAGE_INTERVAL = 511
MAV_CMD_REQUEST_MESSAGE = 512
MAV_RESULT_ACCEPTED = 0
RETRY_STREAM_S = 5.0
RETRY_ONESHOT_S = 3.0
REBOOT_BACKSTEP_MS = 1000

#: (MAV_CMD, params 1..7) → MAV_RESULT, or None when no COMMAND_ACK came
CommandFn = Callable[[int, tuple[float, ...]], Awaitable[int | None]]
#: (MAV_DATA_STREAM id, rate Hz) → sends REQUEST_DATA_STREAM (no acknowledgement exists)
DataStreamFn = Callable[[int, float], None]


class StreamKeeper:
    """Requests ``streams`` from one vehicle and watches them (see the module docstring)."""

    def __init__(self, vehicle_id: str, streams: Sequence[StreamRequest],
                 now: Callable[[], float], command: CommandFn,
                 data_stream: DataStreamFn | None = None,
                 on_reboot: Callable[[], None] | None = None) -> None:
        self.vehicle_id, self.streams = vehicle_id, tuple(streams)
        self._now, self._command, self._data_stream = now, command, data_stream
        self._on_reboot = on_reboot
        self.last_seen: dict[str, float] = {}
        self.asked_at: dict[str, float] = {}
        self.method: dict[str, str] = {}  # how each was last asked for
        self.requests = 0  # commands and REQUEST_DATA_STREAMs sent
        self.rounds = 0  # complete request rounds (first connect, reboots, link losses)
        self.reboots = 0
        self._redo: str | None = None  # reason to ask for everything again
        self._last_boot_ms: int | None = None
        self._last_heartbeat: float | None = None
        self._first_heartbeat = asyncio.Event()

    # ------------------------------------------------------------------ fed by the link
    def heartbeat(self) -> None:
        """An autopilot heartbeat arrived; a gap longer than the loss timeout means the link was
        lost (or the vehicle restarted): everything is asked for again."""
        now = self._now()
        if self._last_heartbeat is not None and now - self._last_heartbeat > LOST_AFTER_S:
            self._redo = f"heartbeat back after {now - self._last_heartbeat:.1f} s"
        self._last_heartbeat = now
        self._first_heartbeat.set()

    def seen(self, name: str, boot_ms: int | None = None) -> None:
        """Message ``name`` arrived (``boot_ms``: its ``time_boot_ms``, if it has one)."""
        self.last_seen[name] = self._now()
        if boot_ms is None:
            return
        if self._last_boot_ms is not None and boot_ms + REBOOT_BACKSTEP_MS < self._last_boot_ms:
            self.reboots += 1
            self._redo = f"reboot (time_boot_ms {self._last_boot_ms} → {boot_ms})"
            self.last_seen = {name: self._now()}
            if self._on_reboot is not None:
                self._on_reboot()
        self._last_boot_ms = boot_ms

    # ------------------------------------------------------------------ state
    def stale(self, s: StreamRequest, now: float) -> bool:
        """True if ``s`` has not come (one-shot) or not within three periods (≥ 2 s)."""
        last = self.last_seen.get(s.name)
        if last is None:
            return True
        return s.rate_hz > 0 and now - last > max(3.0 / s.rate_hz, 2.0)

    def missing(self, required_only: bool = False) -> list[str]:
        """Messages that have not come (or stopped), each with how it was asked for."""
        return [f"{s.name} ({self.describe(s)})" for s in self.missing_requests(required_only)]

    def missing_requests(self, required_only: bool = False) -> list[StreamRequest]:
        """The requests whose message has not come (or stopped)."""
        now = self._now()
        return [s for s in self.streams if (s.required or not required_only)
                and self.stale(s, now)]

    def describe(self, s: StreamRequest) -> str:
        """How ``s`` was asked for and what the vehicle answered."""
        how = self.method.get(s.name)
        return s.how() + (f", {how}" if how else ", not yet asked: no heartbeat")

    def has(self, name: str) -> bool:
        """True if ``name`` is fresh."""
        s = next((x for x in self.streams if x.name == name), None)
        return name in self.last_seen if s is None else not self.stale(s, self._now())

    def report(self) -> dict:
        """For telemetry: what is missing, how each message was asked for and answered, how
        often, reboots seen."""
        return {"missing": [s.name for s in self.missing_requests()], "asked": dict(self.method),
                "requests": self.requests, "rounds": self.rounds, "reboots": self.reboots}

    # ------------------------------------------------------------------ asking
    async def request(self, s: StreamRequest) -> None:
        """Ask for one message (the fallback when SET_MESSAGE_INTERVAL is not accepted)."""
        self.asked_at[s.name] = self._now()
        self.requests += 1
        if s.rate_hz <= 0:
            result = await self._command(MAV_CMD_REQUEST_MESSAGE, (float(s.msg_id),))
            self.method[s.name] = "REQUEST_MESSAGE " + _result(result)
            return
        result = await self._command(MAV_CMD_SET_MESSAGE_INTERVAL,
                                     (float(s.msg_id), 1e6 / s.rate_hz))
        if result == MAV_RESULT_ACCEPTED:
            self.method[s.name] = "SET_MESSAGE_INTERVAL accepted"
            return
        if s.data_stream is not None and self._data_stream is not None:
            self._data_stream(s.data_stream, s.rate_hz)
            self.requests += 1
            self.method[s.name] = (f"SET_MESSAGE_INTERVAL {_result(result)}, "
                                   f"REQUEST_DATA_STREAM {s.data_stream} sent")
        else:
            self.method[s.name] = f"SET_MESSAGE_INTERVAL {_result(result)}"
        log.info("%s: %s: %s", self.vehicle_id, s.name, self.method[s.name])

    async def request_all(self, reason: str) -> None:
        """Ask for every message."""
        log.info("%s: requesting telemetry (%s)", self.vehicle_id, reason)
        for s in self.streams:
            await self.request(s)
        self.rounds += 1

    async def run(self) -> None:
        """The keeper's task: first round after the first heartbeat, then watch and re-ask."""
        await self._first_heartbeat.wait()
        await self.request_all("connect")
        while True:
            await asyncio.sleep(0.1)
            if self._redo is not None:
                reason, self._redo = self._redo, None
                await self.request_all(reason)
                continue
            now = self._now()
            if self._last_heartbeat is None or now - self._last_heartbeat > LOST_AFTER_S:
                continue  # nobody to ask; the heartbeat's return triggers a round
            for s in self.streams:
                retry = RETRY_STREAM_S if s.rate_hz > 0 else RETRY_ONESHOT_S
                if self.stale(s, now) and now - self.asked_at.get(s.name, -1e9) > retry:
                    await self.request(s)


def _result(result: int | None) -> str:
    names = {0: "accepted", 1: "temporarily rejected", 2: "denied", 3: "unsupported",
             4: "failed", 5: "in progress"}
    return "unacknowledged" if result is None else names.get(result, f"result {result}")


async def wait_ready(link: VehicleLink, keeper: StreamKeeper, timeout_s: float, url: str
                     ) -> None:
    """Wait (clock seconds) for a heartbeat and the keeper's required messages; raise
    `LinkError` naming each one that never came, e.g. "uav_1: no LOCAL_POSITION_NED within
    30 s (requested at 30 Hz, SET_MESSAGE_INTERVAL accepted)"."""
    deadline = link.clock.now() + timeout_s
    while True:
        if link.connected() and not keeper.missing(required_only=True):
            return
        if link.clock.now() > deadline:
            break
        await link.clock.sleep(0.05)
    if link.telemetry.heartbeat_s is None:
        raise LinkError(f"{link.vehicle_id}: no HEARTBEAT within {timeout_s:.0f} s on {url}")
    if not link.connected():
        raise LinkError(f"{link.vehicle_id}: heartbeat lost on {url}")
    raise LinkError("; ".join(f"{link.vehicle_id}: no {s.name} within {timeout_s:.0f} s "
                              f"({keeper.describe(s)})"
                              for s in keeper.missing_requests(required_only=True)))
