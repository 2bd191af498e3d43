"""50 vehicles × 20 Hz setpoint streams from one process: send-time jitter and CPU.

The ground-station side is the real one: `MavlinkExecution.streamer.stream_timeline`
(`gcs_service.execution.stream`: one loop, absolute deadlines on the monotonic clock) over 50
`MavlinkLink`s (pymavlink encoder, asyncio UDP), each sampling a trajectory. The far ends are 50
plain UDP sockets drained by a child process, so the measured process does only the GCS work.
Jitter = send time − its deadline (base + k / rate), for every message. CPU = process CPU time /
wall time of the measured process. JSON on the last line.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import resource
import subprocess
import sys
import time

import numpy as np

from gcs_service.execution import ExecutionConfig, MavlinkExecution, MissionRun, VehicleRun
from gcs_service.links.mavlink import MavlinkLink
from gcs_service.setpoints import SetpointSampler, VehicleFrame, hold_setpoint
from planning_core.mission import parse_mission
from planning_core.trajectory import PiecewisePolynomial

SINK = r"""
import selectors, socket, sys
n = int(sys.argv[1]); sel = selectors.DefaultSelector(); ports = []
for _ in range(n):
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM); s.bind(("127.0.0.1", 0))
    s.setblocking(False); sel.register(s, selectors.EVENT_READ); ports.append(s.getsockname()[1])
print(" ".join(map(str, ports)), flush=True)
while True:
    for key, _ in sel.select(1.0):
        try:
            while True: key.fileobj.recv(65535)
        except BlockingIOError:
            pass
"""


class TimedLink(MavlinkLink):
    """Records the monotonic time of every setpoint it sends."""

    def __init__(self, *a, **kw) -> None:
        super().__init__(*a, **kw)
        self.sent_at: list[float] = []

    def send_setpoint_nowait(self, sp) -> None:  # type: ignore[override]
        self.sent_at.append(time.monotonic())
        super().send_setpoint_nowait(sp)


def trajectory(duration_s: float) -> PiecewisePolynomial:
    c = np.zeros((1, 3, 6))
    c[0, 0, 1] = 1.0
    c[0, 2, 0] = 2.0
    return PiecewisePolynomial(np.array([duration_s]), c, 0.0)


def mission(n: int, seconds: float):
    """A mission document's worth of `n` vehicles, 2 m apart, for the run's bookkeeping."""
    return parse_mission({
        "schema": "corridor-gcs/mission/v1", "name": "bench",
        "map": {"bounds": {"min": [-1, -1, 0], "max": [seconds + 2, 2 * n + 1, 4]},
                "resolution_m": 0.5, "obstacles": []},
        "vehicles": [{"id": f"v{i}", "start": [0, 2 * i, 2], "goal": [seconds, 2 * i, 2],
                      "radius_m": 0.3, "v_max": 2.0, "a_max": 2.0} for i in range(n)]})


async def bench(n: int, rate: float, seconds: float, ports: list[int]) -> dict:
    ex = MavlinkExecution(ExecutionConfig(setpoint_rate_hz=rate, settle_s=0.0))
    m = mission(n, seconds)
    vehicles = []
    for i, p in enumerate(ports):
        link = TimedLink(f"v{i}", f"udpout:127.0.0.1:{p}", i + 1, "px4", ex.clock)
        await link.open()
        s = SetpointSampler(trajectory(seconds), VehicleFrame((i * 2.0, 0.0, 0.0)))
        vehicles.append(VehicleRun(f"v{i}", link, m.vehicles[i], frame=s.frame, sampler=s,
                                   hold_sp=hold_setpoint(s.frame, s.start_enu_m),
                                   streaming=True))
    run = MissionRun("bench", m, vehicles, t_end_s=seconds, timeline_ready=True)
    run.t0_s = ex.clock.now()
    r0, w0 = resource.getrusage(resource.RUSAGE_SELF), time.monotonic()
    await ex.streamer.stream_timeline(run)
    r1, w1 = resource.getrusage(resource.RUSAGE_SELF), time.monotonic()
    for v in vehicles:
        await v.link.close()
    period = 1.0 / rate
    # deadlines: base + k / rate, base = the stream's start (t0, clock = monotonic at scale 1);
    # a send belongs to the last deadline before it (sends never precede their deadline)
    base = float(run.t0_s)
    lateness = []
    for v in vehicles:
        t = np.array(v.link.sent_at)  # type: ignore[attr-defined]
        kk = np.floor((t - base) / period + 1e-9)
        lateness.append(t - (base + kk * period))
    lat = np.concatenate(lateness) * 1e3
    cpu = (r1.ru_utime + r1.ru_stime - r0.ru_utime - r0.ru_stime) / (w1 - w0)
    msgs = int(sum(len(v.link.sent_at) for v in vehicles))  # type: ignore[attr-defined]
    return {"vehicles": n, "rate_hz": rate, "seconds": round(w1 - w0, 2), "messages": msgs,
            "messages_per_s": round(msgs / (w1 - w0), 1),
            "expected_messages": int(n * rate * seconds),
            "jitter_ms_p50": round(float(np.percentile(lat, 50)), 3),
            "jitter_ms_p99": round(float(np.percentile(lat, 99)), 3),
            "jitter_ms_max": round(float(lat.max()), 3),
            "cpu_fraction_of_one_core": round(cpu, 3)}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--vehicles", type=int, default=50)
    ap.add_argument("--rate", type=float, default=20.0)
    ap.add_argument("--seconds", type=float, default=30.0)
    a = ap.parse_args()
    sink = subprocess.Popen([sys.executable, "-c", SINK, str(a.vehicles)],
                            stdout=subprocess.PIPE, text=True)
    try:
        assert sink.stdout is not None
        ports = [int(p) for p in sink.stdout.readline().split()]
        print(f"streaming {a.vehicles} × {a.rate} Hz for {a.seconds} s", file=sys.stderr)
        res = asyncio.run(bench(a.vehicles, a.rate, a.seconds, ports))
    finally:
        sink.kill()
        sink.wait()
    print(json.dumps(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
