"""Command line: ``python -m sim_bridge fleet ...`` runs simulated autopilots on loopback UDP;
``python -m sim_bridge fleet --firmware ardupilot|px4 ...`` runs real SITL firmware processes
instead (`sim_bridge.firmware`); ``python -m sim_bridge bench ...`` measures how fast a fleet
steps (real-time factor).

Ports: vehicle i binds 127.0.0.1:(base-port + i) and answers whoever sends it valid MAVLink
(pymavlink ``udpout:127.0.0.1:14540``, MAVSDK ``udpout://127.0.0.1:14540``). With
``--gcs-base-port G`` it also pushes its stream to 127.0.0.1:(G + i) from boot on, like PX4 SITL,
for ground stations that listen (pymavlink ``udpin:127.0.0.1:G``, MAVSDK ``udpin://127.0.0.1:G``).
Homes: ``--homes-from narrow_passage`` (a built-in scenario or a mission file with a geodetic
``origin``) powers each vehicle up on the ground under its mission start (``--home-offset``
away), so that the service flies that mission as it is; without it vehicle i powers up
i * ``--home-spacing-m`` east of ``--ref-lat/--ref-lon``.
Progress goes to stderr; Ctrl-C or SIGTERM stops cleanly (flight logs are flushed). Bad options
and busy ports are one ``sim_bridge: error: ...`` line and exit status 2.
"""

from __future__ import annotations

import argparse
import logging
import os
import signal
import socket
import sys
import threading
import time
from collections.abc import Sequence

from .autopilot import AutopilotOptions, Geodetic, signing_key
from .fleet import DEFAULT_REF, Fleet


class _Help(argparse.RawDescriptionHelpFormatter):
    """Keeps the module docstring's layout and shows every option's default (when it has one)."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        if (action.option_strings and action.default not in (None, False, argparse.SUPPRESS)
                and action.default != [] and "%(default)" not in text):
            text += " (default: %(default)s)"
        return text


FLAVOUR_NAMES = ("px4", "ardupilot")


class CliError(Exception):
    """A bad option or an unusable resource: one line on stderr, exit status 2."""


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m sim_bridge", description=__doc__,
                                formatter_class=_Help)
    sub = p.add_subparsers(dest="cmd", required=True, metavar="COMMAND")
    for name, helptext in (("fleet", "run N simulated autopilots until Ctrl-C / SIGTERM"),
                           ("bench", "step a fleet unpaced and report the real-time factor")):
        s = sub.add_parser(name, help=helptext, description=f"{helptext}\n\n{__doc__}",
                           formatter_class=_Help)
        s.add_argument("--vehicles", type=int, default=1 if name == "fleet" else 20,
                       help="number of vehicles N")
        s.add_argument("--autopilot", default="px4",
                       help="px4 | ardupilot, or a comma list with one flavour per vehicle")
        s.add_argument("--home-spacing-m", type=float, default=5.0,
                       help="vehicle i powers up i*S metres east of the reference point")
        s.add_argument("--ref-lat", type=float, default=DEFAULT_REF.lat_deg, help="degrees")
        s.add_argument("--ref-lon", type=float, default=DEFAULT_REF.lon_deg, help="degrees")
        s.add_argument("--ref-alt", type=float, default=DEFAULT_REF.alt_m, help="m AMSL")
        s.add_argument("--sysid-base", type=int, default=1, help="vehicle i has sysid base+i")
        s.add_argument("--physics-rate-hz", type=float, default=200.0)
        if name == "fleet":
            s.add_argument("--base-port", type=int, default=14540,
                           help="vehicle i binds HOST:(P+i) and answers its peers")
            s.add_argument("--host", default="127.0.0.1",
                           help="address the vehicles bind (0.0.0.0 inside a container)")
            s.add_argument("--gcs-base-port", type=int, default=None,
                           help="also push vehicle i's stream to 127.0.0.1:(G+i) (PX4 SITL "
                                "style; for MAVSDK udpin://)")
            s.add_argument("--time-scale", type=float, default=1.0,
                           help="simulated seconds per wall second (every clock honours it)")
            s.add_argument("--log-dir", default=None, help="write per-vehicle CSV flight logs")
            s.add_argument("--health-file", default=None, metavar="FILE",
                           help="touch FILE every few seconds while simulated time advances "
                                "(a container healthcheck)")
            s.add_argument("--homes-from", default=None, metavar="MISSION",
                           help="each vehicle's home on the ground under its start in this "
                                "mission file or built-in scenario (needs its geodetic origin)")
            s.add_argument("--home-offset", default="0,0", metavar="E,N",
                           help="with --homes-from: homes this far (m, east,north) from the "
                                "starts")
            s.add_argument("--status-every-s", type=float, default=10.0,
                           help="wall seconds between status lines on stderr (0: never)")
            s.add_argument("--signing-secret", default=None,
                           help="MAVLink 2 signing: sign every frame, drop frames not signed "
                                "with this secret (the ground station's mavlink_signing_key)")
            _firmware_args(s)
        else:
            s.add_argument("--sim-seconds", type=float, default=20.0)
    return p


def _flavours(spec: str, n: int) -> list[str]:
    parts = [x.strip() for x in spec.split(",") if x.strip()]
    bad = [x for x in parts if x not in FLAVOUR_NAMES]
    if bad or not parts:
        raise CliError(f"--autopilot: {bad[0] if bad else spec!r} is not one of "
                       f"{', '.join(FLAVOUR_NAMES)} (or a comma list of them, one per vehicle)")
    if len(parts) == 1:
        return parts * n
    if len(parts) != n:
        raise CliError(f"--autopilot lists {len(parts)} flavours for {n} vehicles")
    return parts


def _mission_doc(spec: str) -> dict:
    """--homes-from: a mission file, or the name of a built-in scenario."""
    import json
    from pathlib import Path

    path = Path(spec)
    if path.is_file():
        try:
            return json.loads(path.read_text(encoding="utf-8"))
        except (OSError, ValueError) as exc:
            raise CliError(f"--homes-from: cannot read {spec} ({exc})") from None
    from planning_core.scenarios import load_scenario, scenario_names

    if spec in scenario_names():
        return load_scenario(spec)
    raise CliError(f"--homes-from: {spec} is neither a file nor a built-in scenario "
                   f"({', '.join(scenario_names())})")


def _homes_from(args: argparse.Namespace) -> list[Geodetic]:
    from .firmware import homes_from_mission

    try:
        east, north = (float(x) for x in args.home_offset.split(","))
    except ValueError:
        raise CliError(f"--home-offset: {args.home_offset!r} is not E,N in metres") from None
    mission = _mission_doc(args.homes_from)
    try:
        homes = homes_from_mission(mission, (east, north))
    except (ValueError, KeyError, TypeError) as exc:
        raise CliError(f"--homes-from {args.homes_from}: {exc}") from None
    return [Geodetic(h.lat_deg, h.lon_deg, h.alt_m) for h in homes]


def _firmware_args(s: argparse.ArgumentParser) -> None:
    g = s.add_argument_group("real firmware (SITL processes instead of the simulator)")
    g.add_argument("--firmware", choices=["ardupilot", "px4"], default=None,
                   help="run real ArduCopter or PX4 SITL processes, one per vehicle")
    g.add_argument("--firmware-path", default=None,
                   help="the SITL binary (default: $CORRIDOR_ARDUPILOT_SITL / $CORRIDOR_PX4_SITL,"
                        " then ../shared/sitl/ beside the repository)")
    g.add_argument("--home", default=None,
                   help="LAT,LON,ALT[,YAW] of vehicle 0; vehicle i is i*--home-spacing-m east")
    g.add_argument("--work-dir", default=None,
                   help="parent of the per-vehicle working directories (kept; default: a "
                        "temporary directory removed at exit)")
    g.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                   help="a firmware parameter set at boot on every vehicle (repeatable)")
    g.add_argument("--ready-timeout-s", type=float, default=180.0,
                   help="wait this long for every vehicle to be ready to arm")


def _firmware_fleet(args: argparse.Namespace) -> int:
    from pathlib import Path

    from .firmware import FirmwareFleet, Home, homes_from_mission, homes_in_a_row

    if args.homes_from:
        mission = _mission_doc(args.homes_from)
        east, north = (float(x) for x in args.home_offset.split(","))
        homes = homes_from_mission(mission, (east, north))
        if args.vehicles not in (1, len(homes)):
            raise CliError(f"--vehicles {args.vehicles} but the mission has {len(homes)}")
    else:
        first = Home.parse(args.home) if args.home else Home(args.ref_lat, args.ref_lon,
                                                             args.ref_alt)
        homes = homes_in_a_row(first, args.vehicles, args.home_spacing_m)
    params = {}
    for item in args.param:
        name, _, value = item.partition("=")
        params[name.strip()] = float(value)
    done = threading.Event()
    signal.signal(signal.SIGINT, lambda *_: done.set())
    signal.signal(signal.SIGTERM, lambda *_: done.set())
    fleet = FirmwareFleet(args.firmware, homes, binary=args.firmware_path,
                          root=Path(args.work_dir) if args.work_dir else None,
                          gcs_base_port=args.gcs_base_port or 14540, params=params)
    with fleet:
        for line in fleet.describe():
            print(f"sim_bridge: {line}", file=sys.stderr)
        try:
            fleet.wait_ready(args.ready_timeout_s)
        except RuntimeError as exc:
            print(f"sim_bridge: {exc}", file=sys.stderr)
            return 1
        print(f"sim_bridge: {fleet.n} {args.firmware} vehicle(s) ready to arm; Ctrl-C to stop",
              file=sys.stderr, flush=True)
        period = args.status_every_s if args.status_every_s > 0 else None
        while not done.wait(period):
            if not all(v.alive() for v in fleet.vehicles):
                print("sim_bridge: a firmware process exited", file=sys.stderr)
                return 1
            states = [(o.sysid, o.custom_mode, o.armed, o.position()) for o in fleet.observers]
            print("sim_bridge: " + "; ".join(
                f"sys {s} mode {m} armed {int(a)} ned {[round(x, 2) for x in p or ()]}"
                for s, m, a, p in states), file=sys.stderr, flush=True)
    print("sim_bridge: stopped", file=sys.stderr)
    return 0


def _fleet(args: argparse.Namespace) -> int:
    if args.firmware:
        return _firmware_fleet(args)
    homes = _homes_from(args) if args.homes_from else None
    if homes is not None and args.vehicles not in (1, len(homes)):
        raise CliError(f"--vehicles {args.vehicles} but {args.homes_from} has {len(homes)}")
    n = len(homes) if homes is not None else args.vehicles
    if n < 1:
        raise CliError(f"--vehicles: {n} (at least 1)")
    gcs = [args.gcs_base_port + i for i in range(n)] if args.gcs_base_port else None
    flavours = _flavours(args.autopilot, n)
    try:
        fleet = Fleet(n, args.base_port, autopilot=flavours,
                      time_scale=args.time_scale, gcs_ports=gcs, host=args.host,
                      ref=Geodetic(args.ref_lat, args.ref_lon, args.ref_alt), homes=homes,
                      home_spacing_m=args.home_spacing_m, sysid_base=args.sysid_base,
                      log_dir=args.log_dir, physics_rate_hz=args.physics_rate_hz,
                      options=(AutopilotOptions(signing_key=signing_key(args.signing_secret))
                               if args.signing_secret else None))
    except OSError as exc:
        last = args.base_port + n - 1
        ports = f"{args.base_port}" if n == 1 else f"{args.base_port}..{last}"
        raise CliError(f"cannot bind UDP {args.host}:{ports} ({exc.strerror or exc}): another "
                       "fleet or SITL may be running there; choose --base-port") from None
    except ValueError as exc:
        raise CliError(str(exc)) from None
    done = threading.Event()

    def on_signal(signum: int, _frame: object) -> None:
        done.set()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    for v in fleet.vehicles:
        o = v.origin
        push = f" push->127.0.0.1:{v.endpoint.push[1]}" if v.endpoint.push else ""
        print(f"sim_bridge: sys {v.sysid} {v.flavour:9s} udp {args.host}:{v.port}{push} "
              f"home {o.lat_deg:.7f},{o.lon_deg:.7f},{o.alt_m:.1f}", file=sys.stderr)
    print(f"sim_bridge: {fleet.n} vehicle(s) running, time scale {fleet.time_scale:g}; "
          "Ctrl-C to stop", file=sys.stderr, flush=True)
    fleet.start()
    wall0 = time.monotonic()
    period = args.status_every_s if args.status_every_s > 0 else None
    if args.health_file:  # a healthcheck needs a shorter beat than the status lines
        period = min(period or 5.0, 5.0)
    last_status, last_sim = wall0, -1.0
    while not done.wait(period):
        if args.health_file and fleet.sim_time_s > last_sim:
            last_sim = fleet.sim_time_s
            with open(args.health_file, "a"):
                os.utime(args.health_file)
        if args.status_every_s <= 0 or time.monotonic() - last_status < args.status_every_s - 0.01:
            continue
        last_status = time.monotonic()
        wall = time.monotonic() - wall0
        states = [v.state for v in fleet.vehicles]
        armed = sum(s.armed for s in states)
        air = sum(s.in_air for s in states)
        print(f"sim_bridge: t_sim {fleet.sim_time_s:8.1f} s  rtf {fleet.sim_time_s / wall:5.2f}"
              f"  armed {armed}/{fleet.n}  in air {air}  peers "
              f"{sum(len(v.endpoint.peers) for v in fleet.vehicles)}", file=sys.stderr,
              flush=True)
    fleet.stop()
    print("sim_bridge: stopped", file=sys.stderr)
    return 0


def bench(n_vehicles: int, sim_seconds: float, physics_rate_hz: float = 200.0,
          autopilot: str | Sequence[str] = "px4") -> dict[str, float]:
    """Step ``n_vehicles`` unpaced for ``sim_seconds``, all streaming telemetry to a sink socket
    and flying (armed, hovering in HOLD). Returns sim time, CPU time and real-time factor."""
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.bind(("127.0.0.1", 0))
    port = sink.getsockname()[1]
    try:
        fleet = Fleet(n_vehicles, 0, autopilot=autopilot, gcs_ports=[port] * n_vehicles,
                      physics_rate_hz=physics_rate_hz)
        with fleet.lock:
            fleet.run(sim_seconds=1.5, paced=False)
            for v in fleet.vehicles:
                v.autopilot.arm()
                v.autopilot.takeoff(v.origin.alt_m + 5.0 if v.flavour == "px4" else 5.0)
        cpu0, wall0, t0 = time.process_time(), time.perf_counter(), fleet.sim_time_s
        fleet.run(sim_seconds=sim_seconds, paced=False)
        cpu, wall = time.process_time() - cpu0, time.perf_counter() - wall0
        sent = sum(v.endpoint.sent for v in fleet.vehicles)
        fleet.stop()
    finally:
        sink.close()
    sim = fleet.sim_time_s - t0
    return {"vehicles": n_vehicles, "sim_s": sim, "cpu_s": cpu, "wall_s": wall,
            "rtf_cpu": sim / cpu, "rtf_wall": sim / wall, "frames_sent": sent}


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    level = logging.INFO if args.cmd == "fleet" else logging.WARNING
    logging.basicConfig(level=level, stream=sys.stderr, format="%(asctime)s %(name)s %(message)s")
    try:
        if args.cmd == "fleet":
            return _fleet(args)
        flavours = _flavours(args.autopilot, args.vehicles)
    except CliError as exc:
        print(f"sim_bridge: error: {exc}", file=sys.stderr)
        return 2
    r = bench(args.vehicles, args.sim_seconds, args.physics_rate_hz, flavours)
    print(f"{r['vehicles']} vehicles, {r['sim_s']:.1f} s simulated in {r['cpu_s']:.2f} s CPU "
          f"({r['wall_s']:.2f} s wall): real-time factor {r['rtf_cpu']:.1f} per core, "
          f"{r['frames_sent']} frames sent")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
