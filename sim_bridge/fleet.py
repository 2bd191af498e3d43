"""A fleet of simulated autopilots on loopback UDP, stepped together in one thread.

Connection design (per vehicle ``i``; one UDP socket bound to ``host:ports[i]``):

* **Answer mode (always on).** The socket binds ``base_port + i`` (``base_port=0``: an ephemeral
  port each, see ``Fleet.ports``) and streams to every peer that has sent it at least one valid
  MAVLink frame (CRC-checked; garbage does not register a peer). Peers silent for
  ``peer_timeout_s`` wall seconds are forgotten, at most ``MAX_PEERS`` are kept. This is what a
  ground station with ``udpout:127.0.0.1:PORT`` (pymavlink) or ``udpout://127.0.0.1:PORT``
  (MAVSDK) expects.
* **Push mode (optional, per vehicle).** ``gcs_ports[i]`` (CLI: ``--gcs-base-port G`` → G+i)
  makes the vehicle also stream, from the same socket, to ``host:gcs_ports[i]`` from boot on, as
  PX4 SITL does with its remote port. A ground station listening there (pymavlink
  ``udpin:127.0.0.1:G``, MAVSDK ``udpin://127.0.0.1:G``) hears the vehicle and answers to the
  datagrams' source address, i.e. the vehicle's bound port. (PX4 SITL's own layout is local
  14580+i → remote 14540+i: ``--base-port 14580 --gcs-base-port 14540``.)

Clock: simulated time runs ``time_scale`` times wall time (MAVLink ``time_boot_ms`` is simulated
milliseconds since the fleet started); physics steps at ``physics_rate_hz``
(simulated), the autopilots (modes, failsafes, telemetry, flight logs) every
``physics_rate_hz / autopilot_rate_hz`` steps. Everything an autopilot times — heartbeat rate,
OFFBOARD stream and loss timeouts, auto-disarm — is in simulated seconds. If the host falls
behind by more than 0.25 s of wall time, simulated time slips instead of bursting.

Flight logs (``log_dir``): ``vehicle_<sysid>.csv`` per vehicle, rows at the autopilot rate:
``time_s`` (simulated, since fleet start), position and velocity in the vehicle's **local NED**
(origin = its power-up home / EKF origin; ``fleet.json`` gives each origin), the controller target
it is tracking (``sp_*``, NaN = not commanded), ``mode`` and ``armed``.
"""

from __future__ import annotations

import contextlib
import csv
import json
import logging
import math
import selectors
import socket
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import IO, Any

from planning_core.geodesy import geodetic_from_ned

from .autopilot import Autopilot, AutopilotOptions, AutopilotSnapshot, Geodetic
from .dynamics import FleetDynamics, QuadParams
from .flavours import ArduPilotAutopilot, Px4Autopilot

log = logging.getLogger("sim_bridge")

DEFAULT_REF = Geodetic(47.397742, 8.545594, 488.0)  # PX4 SITL's default home (Zurich)
MAX_PEERS = 8
RECV_BUDGET = 64  # datagrams read per socket per loop pass
FLAVOURS: dict[str, type[Autopilot]] = {"px4": Px4Autopilot, "ardupilot": ArduPilotAutopilot}
LOG_COLUMNS = ["time_s", "north_m", "east_m", "down_m", "vn_m_s", "ve_m_s", "vd_m_s", "yaw_rad",
               "sp_north_m", "sp_east_m", "sp_down_m", "sp_vn_m_s", "sp_ve_m_s", "sp_vd_m_s",
               "sp_an_m_s2", "sp_ae_m_s2", "sp_ad_m_s2", "mode", "armed"]


class Endpoint:
    """One vehicle's UDP socket, its learned peers and its optional push target."""

    def __init__(self, host: str, port: int, push_port: int | None, peer_timeout_s: float):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        self.sock.bind((host, port))
        self.sock.setblocking(False)
        self.port: int = self.sock.getsockname()[1]
        self.push = (host, push_port) if push_port else None
        self.peers: dict[tuple[str, int], float] = {}
        self.peer_timeout_s = peer_timeout_s
        self.sent = self.send_errors = 0

    def has_peer(self) -> bool:
        return bool(self.peers) or self.push is not None

    def send(self, buf: bytes) -> None:
        targets = list(self.peers)
        if self.push is not None and self.push not in self.peers:
            targets.append(self.push)
        for addr in targets:
            try:
                self.sock.sendto(buf, addr)
                self.sent += 1
            except OSError:
                self.send_errors += 1

    def learn(self, addr: tuple[str, int]) -> None:
        self.peers[addr] = time.monotonic()
        if len(self.peers) > MAX_PEERS:
            del self.peers[min(self.peers, key=self.peers.__getitem__)]

    def expire(self, now_wall: float) -> None:
        for addr, seen in list(self.peers.items()):
            if now_wall - seen > self.peer_timeout_s:
                del self.peers[addr]

    def close(self) -> None:
        self.sock.close()


class Vehicle:
    """Handle on one simulated vehicle, safe to read from any thread."""

    def __init__(self, fleet: Fleet, autopilot: Autopilot, endpoint: Endpoint):
        self._fleet, self.autopilot, self.endpoint = fleet, autopilot, endpoint

    @property
    def sysid(self) -> int:
        return self.autopilot.sysid

    @property
    def port(self) -> int:
        return self.endpoint.port

    @property
    def flavour(self) -> str:
        return self.autopilot.flavour

    @property
    def origin(self) -> Geodetic:
        return self.autopilot.origin

    @property
    def state(self) -> AutopilotSnapshot:
        with self._fleet.lock:
            return self.autopilot.snapshot()


class Fleet:
    """N simulated autopilots on loopback UDP (see the module docstring for the design).

    ``autopilot`` is one flavour for all ("px4" / "ardupilot") or one per vehicle. Vehicle ``i``
    has MAVLink system id ``sysid_base + i`` and powers up ``home_spacing_m * i`` east of ``ref``
    (or at ``homes[i]``). Use ``start()``/``stop()`` (background thread) or ``with Fleet(...)``.
    """

    def __init__(self, n_vehicles: int, base_port: int = 14540, *,
                 autopilot: str | Sequence[str] = "px4", time_scale: float = 1.0,
                 host: str = "127.0.0.1", gcs_ports: Sequence[int | None] | None = None,
                 ref: Geodetic = DEFAULT_REF, home_spacing_m: float = 5.0,
                 homes: Sequence[Geodetic] | None = None, sysid_base: int = 1,
                 log_dir: str | Path | None = None, physics_rate_hz: float = 200.0,
                 autopilot_rate_hz: float = 50.0, params: QuadParams | None = None,
                 options: AutopilotOptions | None = None, peer_timeout_s: float = 30.0):
        if n_vehicles < 1 or time_scale <= 0:
            raise ValueError("need n_vehicles >= 1 and time_scale > 0")
        flavours = [autopilot] * n_vehicles if isinstance(autopilot, str) else list(autopilot)
        if len(flavours) != n_vehicles or any(f not in FLAVOURS for f in flavours):
            raise ValueError(f"autopilot must be one of {sorted(FLAVOURS)} or one per vehicle")
        pushes = list(gcs_ports) if gcs_ports is not None else [None] * n_vehicles
        if len(pushes) != n_vehicles:
            raise ValueError("gcs_ports needs one entry (or None) per vehicle")
        self.n, self.time_scale = n_vehicles, float(time_scale)
        self.dt_s = 1.0 / physics_rate_hz
        self.ap_every = max(1, round(physics_rate_hz / autopilot_rate_hz))
        self.dyn = FleetDynamics(n_vehicles, params)
        self.lock = threading.RLock()
        self.sim_time_s = 0.0
        self.steps = 0
        self.slipped_s = 0.0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._sel = selectors.DefaultSelector()
        self.vehicles: list[Vehicle] = []
        try:
            for i in range(n_vehicles):
                port = base_port + i if base_port else 0
                ep = Endpoint(host, port, pushes[i], peer_timeout_s)
                if homes is not None:
                    home = homes[i]
                else:
                    lat, lon = geodetic_from_ned(0.0, home_spacing_m * i, ref.lat_deg,
                                                 ref.lon_deg)
                    home = Geodetic(lat, lon, ref.alt_m)
                ap = FLAVOURS[flavours[i]](i, sysid_base + i, self.dyn, home, ep.send,
                                           ep.has_peer, options, 0.0)
                self.vehicles.append(Vehicle(self, ap, ep))
                self._sel.register(ep.sock, selectors.EVENT_READ, self.vehicles[-1])
        except BaseException:
            self.close()
            raise
        self._logs: list[tuple[IO[str], Any]] = []  # (file, csv writer)
        self.log_dir = Path(log_dir) if log_dir else None
        if self.log_dir:
            self._open_logs()

    # ------------------------------------------------------------------ public API
    @property
    def ports(self) -> list[int]:
        """Bound UDP port of each vehicle."""
        return [v.port for v in self.vehicles]

    def start(self) -> Fleet:
        """Run the fleet in a daemon thread until ``stop()``."""
        if self._thread is None:
            self._thread = threading.Thread(target=self.run, name="sim_bridge-fleet", daemon=True)
            self._thread.start()
        return self

    def stop(self) -> None:
        """Stop the loop, close sockets and flush the flight logs."""
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=5.0)
        self.close()

    def __enter__(self) -> Fleet:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def wait_for(self, predicate: Callable[[Fleet], bool], timeout_s: float,
                 poll_s: float = 0.02) -> bool:
        """Poll ``predicate(fleet)`` until true or ``timeout_s`` wall seconds pass."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if predicate(self):
                return True
            time.sleep(poll_s)
        return predicate(self)

    def close(self) -> None:
        for v in getattr(self, "vehicles", []):
            with contextlib.suppress(Exception):
                self._sel.unregister(v.endpoint.sock)
            v.endpoint.close()
        for f, _ in getattr(self, "_logs", []):
            with contextlib.suppress(Exception):
                f.close()
        self._logs = []

    # ------------------------------------------------------------------ loop
    def run(self, sim_seconds: float | None = None, paced: bool = True) -> None:
        """Run the loop in the calling thread until ``stop()`` (or ``sim_seconds`` elapse).
        ``paced=False`` steps as fast as the CPU allows (benchmarks)."""
        wall0, sim0 = time.monotonic(), self.sim_time_s
        end = None if sim_seconds is None else sim0 + sim_seconds
        last_expire = wall0
        try:
            while not self._stop.is_set():
                now = time.monotonic()
                if paced:
                    target = sim0 + (now - wall0) * self.time_scale
                    if target - self.sim_time_s > 0.25 * self.time_scale:  # fell behind: slip
                        slip = target - self.sim_time_s - self.dt_s
                        self.slipped_s += slip
                        sim0 -= slip
                        target -= slip
                else:
                    target = self.sim_time_s + 50 * self.dt_s
                if end is not None:
                    target = min(target, end)
                with self.lock:
                    n_steps = 0
                    while self.sim_time_s + self.dt_s <= target + 1e-12 and n_steps < 50:
                        self._step()
                        n_steps += 1
                if end is not None and self.sim_time_s + self.dt_s > end + 1e-12:
                    self._poll_network(0.0)
                    break
                timeout = 0.0
                if paced:
                    ahead = self.sim_time_s + self.dt_s - (sim0 + (time.monotonic() - wall0)
                                                           * self.time_scale)
                    timeout = max(0.0, min(ahead / self.time_scale, 0.05))
                self._poll_network(timeout)
                if now - last_expire > 1.0:
                    last_expire = now
                    for v in self.vehicles:
                        v.endpoint.expire(now)
        finally:
            for f, _ in self._logs:
                with contextlib.suppress(Exception):
                    f.flush()

    def _step(self) -> None:
        self.dyn.step(self.dt_s)
        self.steps += 1
        self.sim_time_s = self.steps * self.dt_s
        if self.steps % self.ap_every == 0:
            for v in self.vehicles:
                try:
                    v.autopilot.tick(self.sim_time_s)
                except Exception:  # one faulty vehicle must not stop the fleet
                    log.exception("sys %d: autopilot tick failed", v.sysid)
            if self._logs:
                self._write_logs()

    def _poll_network(self, timeout_s: float) -> None:
        try:
            events = self._sel.select(timeout_s)
        except (OSError, ValueError):
            return
        for key, _ in events:
            vehicle: Vehicle = key.data
            ep = vehicle.endpoint
            for _ in range(RECV_BUDGET):
                try:
                    data, addr = ep.sock.recvfrom(65535)
                except (BlockingIOError, InterruptedError):
                    break
                except OSError:  # e.g. ICMP errors surfacing on the socket
                    continue
                with self.lock:
                    vehicle.autopilot.now_s = self.sim_time_s
                    if vehicle.autopilot.receive(data):
                        ep.learn(addr)

    # ------------------------------------------------------------------ logs
    def _open_logs(self) -> None:
        assert self.log_dir is not None
        self.log_dir.mkdir(parents=True, exist_ok=True)
        meta: dict[str, Any] = {
            "frame": "local NED (north, east, down) about each vehicle's origin, metres",
            "time": "simulated seconds since fleet start", "time_scale": self.time_scale,
            "vehicles": []}
        for v in self.vehicles:
            f = (self.log_dir / f"vehicle_{v.sysid}.csv").open("w", newline="")
            w = csv.writer(f)
            w.writerow(LOG_COLUMNS)
            self._logs.append((f, w))
            o = v.origin
            meta["vehicles"].append({"sysid": v.sysid, "autopilot": v.flavour, "port": v.port,
                                     "push_port": v.endpoint.push[1] if v.endpoint.push else None,
                                     "origin": {"lat_deg": o.lat_deg, "lon_deg": o.lon_deg,
                                                "alt_m": o.alt_m},
                                     "log": f"vehicle_{v.sysid}.csv"})
        (self.log_dir / "fleet.json").write_text(json.dumps(meta, indent=2))

    def _write_logs(self) -> None:
        d = self.dyn
        t = round(self.sim_time_s, 4)
        for i, (_, w) in enumerate(self._logs):
            ap = self.vehicles[i].autopilot
            vals = [*d.pos_ned_m[i], *d.vel_ned_m_s[i], d.yaw_rad[i], *d.target_pos_ned_m[i],
                    *d.target_vel_ned_m_s[i], *d.target_acc_ned_m_s2[i]]
            w.writerow([t, *(f"{x:.4f}" if math.isfinite(x) else "nan" for x in vals),
                        ap.mode_name(), int(ap.armed)])
