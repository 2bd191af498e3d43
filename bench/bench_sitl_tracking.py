"""Tracking on the real firmware: narrow_passage flown R times by the service on 3 SITL vehicles.

Starts a `FirmwareFleet` (homes under the mission's starts), then per run a fresh service
(uvicorn on 127.0.0.1) that plans and flies the mission; the vehicles are landed between runs.
Per vehicle and run it reports the service's RMS tracking error (its own measure, from the link's
LOCAL_POSITION_NED) and the firmware's (from a second MAVLink link, on our clock, against the
plan, following the stream's pauses), the mean lag behind the plan along the direction of travel
(s) and the minimum separation. The service sets `gcs_service.tuning`'s gains itself unless
``--no-tracking-params``. Progress on stderr; one JSON object per run on stdout, then a summary
with medians and the machine.

Usage: .venv/bin/python bench/bench_sitl_tracking.py --firmware px4 [--client pymavlink]
       [--runs 3] [--param MPC_XY_VEL_D_ACC=0 ...] [--rate-hz 20] [--no-tracking-params]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import httpx
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from _machine import machine  # noqa: E402

from corridor_gcs.harness import Server, free_port, wait_status  # noqa: E402
from gcs_service.settings import Settings  # noqa: E402
from sim_bridge.firmware import FirmwareFleet, homes_from_mission  # noqa: E402
from sim_bridge.tracks import (  # noqa: E402
    SetpointClock,
    along_track_lag_s,
    enu_track,
    min_separation,
    offset_ned,
    rms,
    tracking_errors,
)
from tests.e2e.test_flight import wait_until  # noqa: E402
from tests.e2e.test_real_firmware import MISSION, linked, plan_and_execute  # noqa: E402


def progress(msg: str) -> None:
    """One line on stderr."""
    print(f"[bench-sitl] {msg}", file=sys.stderr, flush=True)


def land_all(fleet: FirmwareFleet, timeout_s: float = 90.0) -> None:
    """LAND every armed vehicle (the observer's link), wait until all are down, disarmed."""
    for obs in fleet.observers:
        if obs.armed:
            obs.land()
    wait_until(lambda: all(not o.armed and o.landed_state == 1 for o in fleet.observers),
               timeout_s)


def fly(fleet: FirmwareFleet, client: str, rate_hz: float, tmp: Path,
        tracking_params: bool) -> dict:
    """One flight through a fresh service; the figures of every vehicle."""
    settings = Settings(port=free_port(), data_dir=tmp / f"data{free_port()}", workers=1,
                        zenoh_listen=[f"tcp/127.0.0.1:{free_port()}"], time_scale=1.0,
                        setpoint_rate_hz=rate_hz, instance=f"bench{free_port()}",
                        tracking_params=tracking_params)
    mission = linked(fleet, MISSION, client)
    with Server(settings).start() as srv, httpx.Client(base_url=srv.url, timeout=30) as c, \
            SetpointClock(settings.zenoh_listen) as clock:
        mid, plan = plan_and_execute(c, mission)
        body = wait_status(c, mid, ("completed", "aborted"), 300)
        t_done = time.monotonic()
    out: dict = {"status": body["status"], "error": body.get("error"),
                 "load_1min": os.getloadavg()[0]}
    if body["status"] != "completed":
        return out
    execution = body["metrics"]["execution"]
    approach_s = execution["approach_s"]
    out["stream_paused_s"] = execution.get("stream_paused_s")
    t0 = clock.t0_monotonic() + approach_s
    plans = {v["id"]: v for v in plan["vehicles"]}
    tracks = [enu_track(mission, obs, clock, approach_s) for obs in fleet.observers]
    out["service_rms_m"] = body["metrics"]["execution"]["rms_tracking_error_m"]
    out["firmware_rms_m"], out["lag_s"] = {}, {}
    for mv, tr in zip(mission["vehicles"], tracks, strict=True):
        _, err = tracking_errors(tr, plans[mv["id"]])
        out["firmware_rms_m"][mv["id"]] = round(rms(err), 4)
        out["lag_s"][mv["id"]] = round(along_track_lag_s(tr, plans[mv["id"]]), 4)
    t_done_m = float(clock.timeline_s(t_done)) - approach_s
    out["min_separation_m"] = round(min_separation(tracks, 0.0, t_done_m), 4)
    dump = tmp / f"flight_{free_port()}"
    dump.mkdir()
    (dump / "plan.json").write_text(json.dumps(plan))
    np.savez(dump / "tracks.npz", *tracks)  # per vehicle: t, east, north, up, armed
    np.savez(dump / "raw.npz", *(o.track_array() for o in fleet.observers), t0=t0,
             origins=np.array([o.origin for o in fleet.observers]),
             offsets=np.array([offset_ned(mission, o) for o in fleet.observers]),
             **{f"target_{k}": np.array(o.targets) for k, o in enumerate(fleet.observers)})
    out["dump"] = str(dump)
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--firmware", choices=["px4", "ardupilot"], default="px4")
    ap.add_argument("--client", choices=["pymavlink", "mavsdk"], default="pymavlink")
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--rate-hz", type=float, default=20.0, help="setpoint stream rate")
    ap.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                    help="firmware parameter set at boot (repeatable)")
    ap.add_argument("--no-tracking-params", action="store_true",
                    help="the service leaves the firmware's gains alone")
    args = ap.parse_args()
    params = {k: float(v) for k, _, v in (p.partition("=") for p in args.param)}
    tmp = Path(tempfile.mkdtemp(prefix="bench-sitl-"))
    runs = []
    for k in range(args.runs):  # a fresh fleet per run: every vehicle on the ground at its start
        with FirmwareFleet(args.firmware, homes_from_mission(MISSION), root=tmp / f"fleet{k}",
                           params=params) as fleet:
            progress(f"{args.firmware} fleet in {tmp / f'fleet{k}'}; waiting until ready")
            fleet.wait_ready(240)
            r = fly(fleet, args.client, args.rate_hz, tmp, not args.no_tracking_params)
            r["run"] = k
            runs.append(r)
            print(json.dumps(r), flush=True)
            progress(f"run {k}: {r['status']} {r.get('firmware_rms_m')}")
            land_all(fleet)
    done = [r for r in runs if r["status"] == "completed"]

    def med(key: str) -> float | None:
        vals = [v for r in done for v in r[key].values()]
        return round(statistics.median(vals), 4) if vals else None
    print(json.dumps({"firmware": args.firmware, "client": args.client, "params": params,
                      "service_sets_tracking_params": not args.no_tracking_params,
                      "machine": machine(), "load_1min": round(os.getloadavg()[0], 2),
                      "rate_hz": args.rate_hz, "runs": len(runs), "completed": len(done),
                      "median_service_rms_m": med("service_rms_m"),
                      "median_firmware_rms_m": med("firmware_rms_m"),
                      "median_lag_s": med("lag_s"),
                      "min_separation_m": min((r["min_separation_m"] for r in done),
                                              default=None)}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
