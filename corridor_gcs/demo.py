"""`python -m corridor_gcs.demo`: the main job end to end (what `make demo` runs).

Starts the service (real uvicorn on 127.0.0.1, free ports) and a simulated fleet (sim_bridge,
loopback UDP: vehicle 0 PX4 via pymavlink, vehicle 1 PX4 via MAVSDK, vehicle 2 ArduPilot via
pymavlink), submits narrow_passage with each vehicle's link pointing at its simulated autopilot,
plans, executes, flies, then prints each vehicle's RMS tracking error (measured by the ground
station from the vehicles' LOCAL_POSITION_NED against the plan) and the minimum separation
measured in flight (from the simulator's flight logs, converted to the mission ENU frame), writes
the figures, and prints the CONTRACTS §3 summary as the last stdout line. Progress on stderr.

Each simulated vehicle powers up ``HOME_OFFSET_ENU_M`` from its start on the ground, so its
LOCAL_NED origin differs from the mission origin and from the others' (the per-vehicle offset is
exercised). The whole sequence flies: take-off up each certified column, the planned approach to
the starts, the mission, the planned return to the take-off points, landing; the summary adds the
approach's and the return's tracking errors, and the separation is measured over all of it.
"""

from __future__ import annotations

import argparse
import itertools
import json
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import httpx

from corridor_gcs.harness import (
    Server,
    flight_separation,
    free_port,
    make_fleet,
    wait_status,
    with_links,
)
from gcs_service.settings import Settings
from planning_core.scenarios import load_scenario


def progress(msg: str) -> None:
    """One progress line on stderr."""
    print(f"[demo] {msg}", file=sys.stderr, flush=True)


def run(time_scale: float = 1.0, out_dir: Path | None = None, workers: int = 1) -> dict:
    """The whole demo; returns the CONTRACTS §3 summary."""
    t_start = time.monotonic()
    out = Path(out_dir) if out_dir else Path("var/demo")
    out.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix="corridor-demo-"))
    mission0 = load_scenario("narrow_passage")
    progress(f"starting a simulated fleet of {len(mission0['vehicles'])} (time scale "
             f"{time_scale})")
    fleet = make_fleet(mission0, time_scale, out / "flight_logs").start()
    mission = with_links(mission0, fleet.ports)
    (out / "narrow_passage.json").write_text(json.dumps(mission, indent=1))
    settings = Settings(port=0, data_dir=tmp / "data", workers=workers,
                        zenoh_listen=[f"tcp/127.0.0.1:{free_port()}"], time_scale=time_scale,
                        instance=f"demo{free_port()}")
    progress("starting the service")
    server = Server(settings).start()
    try:
        with httpx.Client(base_url=server.url, timeout=30) as c:
            r = c.post("/v1/missions", json=mission)
            r.raise_for_status()
            mid = r.json()["id"]
            progress(f"submitted mission {mid}; planning")
            body = wait_status(c, mid, ("planned", "failed"), 300)
            if body["status"] != "planned":
                raise RuntimeError(f"planning failed: {body['error']}")
            plan = c.get(f"/v1/missions/{mid}/plan").json()
            (out / "narrow_passage-plan.json").write_text(json.dumps(plan))
            progress(f"planned (feasible={plan['certificate']['feasible']}, conflict_free="
                     f"{plan['deconfliction']['conflict_free']}); executing")
            c.post(f"/v1/missions/{mid}/execute", json={"after": "return"}).raise_for_status()
            last = [0.0]

            def show(_: dict) -> None:
                if time.monotonic() - last[0] > 3.0:
                    last[0] = time.monotonic()
                    vs = c.get("/v1/vehicles").json()["vehicles"]
                    progress("  " + "; ".join(
                        f"{v['id']} {v['mode']} "
                        f"{[round(x, 1) for x in v['position_enu_m'] or []]}" for v in vs))
            body = wait_status(c, mid, ("landed", "aborted"), 900, show)
        if body["status"] != "landed":
            raise RuntimeError(f"execution {body['status']}: {body['error']}")
    finally:
        server.stop()
        fleet.stop()
    execution = body["metrics"]["execution"]
    sep, _ = flight_separation(out / "flight_logs", mission)
    margin = float(mission.get("planner", {}).get("safety_margin_m", 0.2))
    radii = [float(v["radius_m"]) for v in mission["vehicles"]]
    required = min(a + b + margin for a, b in itertools.combinations(radii, 2))
    for vid, rms in execution["rms_tracking_error_m"].items():
        progress(f"{vid}: RMS tracking error {rms:.3f} m over {execution['samples'][vid]} "
                 f"samples (approach {execution['approach_rms_tracking_error_m'][vid]:.3f} m, "
                 f"return {execution['return_rms_tracking_error_m'][vid]:.3f} m)")
    progress(f"minimum separation in flight {sep:.3f} m (required {required:.2f} m)")
    from planning_core.figures import write_report
    from planning_core.mission import parse_mission
    figs = write_report(parse_mission(mission), plan, out / "figs", progress)
    progress(f"wrote {len(figs)} figures to {out / 'figs'}; total {time.monotonic() - t_start:.0f}"
             " s")
    return {"mission": mission["name"], "feasible": bool(plan["certificate"]["feasible"]),
            "conflict_free": bool(plan["deconfliction"]["conflict_free"]),
            "rms_tracking_error_m": execution["rms_tracking_error_m"],
            "approach_rms_tracking_error_m": execution["approach_rms_tracking_error_m"],
            "return_rms_tracking_error_m": execution["return_rms_tracking_error_m"],
            "approach_s": execution["approach_s"],
            "min_separation_in_flight_m": sep, "required_separation_m": required,
            "final_status": body["status"]}


def main(argv: list[str] | None = None) -> int:
    """Command line: ``python -m corridor_gcs.demo [--time-scale S] [--out DIR]``."""
    ap = argparse.ArgumentParser(prog="python -m corridor_gcs.demo", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--time-scale", type=float, default=1.0,
                    help="simulated seconds per wall second (every clock honours it)")
    ap.add_argument("--out", type=Path, default=Path("var/demo"))
    args = ap.parse_args(argv)
    summary: dict[str, Any] = run(args.time_scale, args.out)
    print(json.dumps(summary), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
