"""What the demo, the end-to-end tests and the benchmarks share to run the whole system.

free ports on 127.0.0.1, a simulated fleet powered up next to a mission's starts (`make_fleet`,
`homes_at`, `homes_for`), a mission whose links point at it (`with_links`), the service in a
thread (`Server`), polling a mission's status (`wait_status`), and the minimum separation
measured in flight from the simulator's logs (`flight_separation`).
"""

from __future__ import annotations

import copy
import csv
import itertools
import json
import math
import socket
import time
from collections.abc import Callable
from pathlib import Path

import httpx
import numpy as np

from gcs_service.embedded import EmbeddedServer
from gcs_service.links.flavours import flavour_for
from planning_core.geodesy import geodetic_from_ned
from sim_bridge import AutopilotOptions, Fleet, Geodetic

__all__ = ["CLIENTS", "FLAVOURS", "HOME_OFFSET_ENU_M", "Server", "flight_separation",
           "free_port", "homes_at", "homes_for", "make_fleet", "wait_status", "with_links"]

#: each simulated vehicle powers up this far (east, north; metres) from its start
HOME_OFFSET_ENU_M = (-1.0, 0.5)
#: the demo fleet's autopilots and link clients, vehicle by vehicle
FLAVOURS = ("px4", "px4", "ardupilot")
CLIENTS = ("pymavlink", "mavsdk", "pymavlink")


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


def wait_status(client: httpx.Client, mission_id: str,
                want: tuple[str, ...] = ("planned", "failed"), timeout_s: float = 60.0,
                on_poll: Callable[[dict], None] | None = None, poll_s: float = 0.1) -> dict:
    """Poll GET /v1/missions/{id} every `poll_s` until its status is one of ``want``
    (RuntimeError on an error answer, TimeoutError after `timeout_s`)."""
    deadline = time.monotonic() + timeout_s
    body: dict = {}
    while time.monotonic() < deadline:
        r = client.get(f"/v1/missions/{mission_id}")
        if r.status_code != 200:
            raise RuntimeError(f"GET /v1/missions/{mission_id}: {r.status_code} {r.text}")
        body = r.json()
        if on_poll:
            on_poll(body)
        if body["status"] in want:
            return body
        time.sleep(poll_s)
    raise TimeoutError(f"mission {mission_id} still {body.get('status')} after {timeout_s} s")
