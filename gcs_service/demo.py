"""`python -m gcs_service.demo`: the main job end to end (what `make demo` runs).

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
import copy
import csv
import itertools
import json
import math
import socket
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import httpx
import numpy as np

from gcs_service.embedded import EmbeddedServer
from gcs_service.links.flavours import flavour_for
from gcs_service.settings import Settings
from planning_core.geodesy import geodetic_from_ned
from planning_core.scenarios import load_scenario
from sim_bridge import AutopilotOptions, Fleet, Geodetic

HOME_OFFSET_ENU_M = (-1.0, 0.5)
FLAVOURS = ("px4", "px4", "ardupilot")
CLIENTS = ("pymavlink", "mavsdk", "pymavlink")


def progress(msg: str) -> None:
    """One progress line on stderr."""
    print(f"[demo] {msg}", file=sys.stderr, flush=True)


def free_port(kind: int = socket.SOCK_STREAM) -> int:
    """A port on 127.0.0.1 that was free a moment ago."""
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


Server = EmbeddedServer  # the name the tests and scripts import


def homes_at(mission: dict, points_en_m: list[tuple[float, float]]) -> list[Geodetic]:
    """Power-up homes on the ground at mission-ENU (east, north) points, metres."""
    o = mission["origin"]
    homes = []
    for e, n in points_en_m:
        lat, lon = geodetic_from_ned(n, e, o["lat_deg"], o["lon_deg"])
        homes.append(Geodetic(lat, lon, o["alt_m"]))
    return homes


def homes_for(mission: dict) -> list[Geodetic]:
    """Each vehicle's power-up home: on the ground, HOME_OFFSET_ENU_M from its start."""
    return homes_at(mission, [(v["start"][0] + HOME_OFFSET_ENU_M[0],
                               v["start"][1] + HOME_OFFSET_ENU_M[1])
                              for v in mission["vehicles"]])


def with_links(mission: dict, ports: list[int], clients: tuple[str, ...] = CLIENTS,
               flavours: tuple[str, ...] = FLAVOURS) -> dict:
    """A copy of ``mission`` whose vehicles link to the fleet's ports (CONTRACTS §1 link)."""
    doc = copy.deepcopy(mission)
    for i, v in enumerate(doc["vehicles"]):
        sep = "://" if clients[i] == "mavsdk" else ":"
        v["link"] = {"url": f"udpout{sep}127.0.0.1:{ports[i]}", "system_id": i + 1,
                     "autopilot": flavours[i]}
    return doc


def make_fleet(mission: dict, time_scale: float, log_dir: Path,
               flavours: tuple[str, ...] = FLAVOURS,
               homes: list[Geodetic] | None = None) -> Fleet:
    """The simulated fleet for ``mission`` (ephemeral ports, flight logs in ``log_dir``);
    homes default to `homes_for` (next to each start)."""
    homes = homes if homes is not None else homes_for(mission)
    n = len(homes)
    kinds = [flavours[i % len(flavours)] for i in range(n)]
    return Fleet(n, 0, autopilot=kinds, time_scale=time_scale, homes=homes, log_dir=log_dir,
                 options=AutopilotOptions(ekf_init_s=0.5))


def flight_separation(log_dir: Path, mission: dict) -> tuple[float, list[np.ndarray]]:
    """Minimum pairwise centre distance over the simulator's flight logs (m), mission ENU.

    Rows of all vehicles share the simulated time stamps; each vehicle's local NED is taken to
    the mission frame through its logged origin, with its firmware's projection (as the ground
    station placed it). Returns (min distance, ENU tracks).
    """
    meta = json.loads((log_dir / "fleet.json").read_text())
    origin = Geodetic.from_json(mission["origin"])
    tracks = []
    for vm in meta["vehicles"]:
        frame = flavour_for(vm.get("autopilot", "px4")).frame(origin,
                                                              Geodetic.from_json(vm["origin"]))
        with (log_dir / vm["log"]).open() as f:
            rows = [(float(r["north_m"]), float(r["east_m"]), float(r["down_m"]),
                     int(r["armed"])) for r in csv.DictReader(f)]
        arr = np.array(rows)
        enu = frame.to_enu(arr[:, :3])
        tracks.append(np.column_stack([enu, arr[:, 3]]))
    m = min(len(t) for t in tracks)
    best = math.inf
    for a, b in itertools.combinations(tracks, 2):
        both = (a[:m, 3] > 0) | (b[:m, 3] > 0)
        if both.any():
            d = np.linalg.norm(a[:m, :3] - b[:m, :3], axis=1)[both]
            best = min(best, float(d.min()))
    return best, tracks


def wait_status(client: httpx.Client, mission_id: str, want: tuple[str, ...],
                timeout_s: float, on_poll: Callable[[dict], None] | None = None) -> dict:
    """Poll the mission until its status is one of ``want``."""
    deadline = time.monotonic() + timeout_s
    body: dict = {}
    while time.monotonic() < deadline:
        body = client.get(f"/v1/missions/{mission_id}").json()
        if on_poll:
            on_poll(body)
        if body["status"] in want:
            return body
        time.sleep(0.25)
    raise TimeoutError(f"mission {mission_id} still {body.get('status')} after {timeout_s} s")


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
    settings = Settings(port=free_port(), data_dir=tmp / "data", workers=workers,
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
    """Command line: ``python -m gcs_service.demo [--time-scale S] [--out DIR]``."""
    ap = argparse.ArgumentParser(prog="python -m gcs_service.demo", description=__doc__,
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
