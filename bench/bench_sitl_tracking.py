"""Tracking on the real firmware: narrow_passage flown R times by the service on 3 SITL vehicles.

Starts a `FirmwareFleet` (homes under the mission's starts), then per run a fresh service
(uvicorn on 127.0.0.1) that plans and flies the mission; the vehicles are landed between runs.
Per vehicle and run it reports the service's RMS tracking error (its own measure, from the link's
LOCAL_POSITION_NED) and the firmware's (from a second MAVLink link, on our clock, against the
plan), the mean lag behind the plan along the direction of travel (s) and the minimum separation.
Progress on stderr; one JSON object per run on stdout, then a summary with medians.

Usage: .venv/bin/python bench/bench_sitl_tracking.py --firmware px4 [--client pymavlink]
       [--runs 3] [--param MPC_XY_VEL_D_ACC=0 ...] [--rate-hz 20]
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

from gcs_service.demo import Server, free_port, wait_status  # noqa: E402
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
from tests.e2e.test_real_firmware import (  # noqa: E402
    MISSION,
    land_all,
    mission_for,
    plan_and_execute,
)


def progress(msg: str) -> None:
    """One line on stderr."""
    print(f"[bench-sitl] {msg}", file=sys.stderr, flush=True)


def fly(fleet: FirmwareFleet, client: str, rate_hz: float, tmp: Path) -> dict:
    """One flight through a fresh service; the figures of every vehicle."""
    settings = Settings(port=free_port(), data_dir=tmp / f"data{free_port()}", workers=1,
                        zenoh_listen=[f"tcp/127.0.0.1:{free_port()}"], time_scale=1.0,
                        setpoint_rate_hz=rate_hz, instance=f"bench{free_port()}")
    mission = mission_for(fleet, client)
    with Server(settings).start() as srv, httpx.Client(base_url=srv.url, timeout=30) as c, \
            SetpointClock(settings.zenoh_listen) as clock:
        mid, plan = plan_and_execute(c, mission)
        body = wait_status(c, mid, ("completed", "aborted"), 300)
        t_done = time.monotonic()
        t0 = clock.t0_monotonic() if body["status"] == "completed" else None
    out: dict = {"status": body["status"], "error": body.get("error"),
                 "load_1min": os.getloadavg()[0]}
    if t0 is None:
        return out
    plans = {v["id"]: v for v in plan["vehicles"]}
    tracks = [enu_track(mission, obs, t0) for obs in fleet.observers]
    out["service_rms_m"] = body["metrics"]["execution"]["rms_tracking_error_m"]
    out["firmware_rms_m"], out["lag_s"] = {}, {}
    for mv, tr in zip(mission["vehicles"], tracks, strict=True):
        _, err = tracking_errors(tr, plans[mv["id"]])
        out["firmware_rms_m"][mv["id"]] = round(rms(err), 4)
        out["lag_s"][mv["id"]] = round(along_track_lag_s(tr, plans[mv["id"]]), 4)
    out["min_separation_m"] = round(min_separation(tracks, 0.0, t_done - t0), 4)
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
    args = ap.parse_args()
    params = {k: float(v) for k, _, v in (p.partition("=") for p in args.param)}
    tmp = Path(tempfile.mkdtemp(prefix="bench-sitl-"))
    runs = []
    for k in range(args.runs):  # a fresh fleet per run: every vehicle on the ground at its start
        with FirmwareFleet(args.firmware, homes_from_mission(MISSION), root=tmp / f"fleet{k}",
                           params=params) as fleet:
            progress(f"{args.firmware} fleet in {tmp / f'fleet{k}'}; waiting until ready")
            fleet.wait_ready(240)
            r = fly(fleet, args.client, args.rate_hz, tmp)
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
                      "rate_hz": args.rate_hz, "runs": len(runs), "completed": len(done),
                      "median_service_rms_m": med("service_rms_m"),
                      "median_firmware_rms_m": med("firmware_rms_m"),
                      "median_lag_s": med("lag_s"),
                      "min_separation_m": min((r["min_separation_m"] for r in done),
                                              default=None)}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
