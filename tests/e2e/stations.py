"""Pieces of the several-stations tests: service processes on one PostgreSQL database, small
crossing missions for a simulated fleet, and a MAVLink tap that tells who sent each setpoint."""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import httpx
from pymavlink.dialects.v20 import common as mav

from corridor_gcs.harness import free_port, homes_at

ROOT = Path(__file__).resolve().parents[2]
TIME_SCALE = 2.0
ORIGIN = {"lat_deg": 48.1351, "lon_deg": 11.582, "alt_m": 520.0}
RADIUS_M, MARGIN_M = 0.3, 0.2
SETPOINT_IDS = {mav.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED,
                mav.MAVLINK_MSG_ID_SET_POSITION_TARGET_GLOBAL_INT}


class Station:
    """`python -m gcs_service serve` on the shared database (real uvicorn, one worker)."""

    def __init__(self, db_url: str, name: str, tmp: Path, lease_s: float = 5.0) -> None:
        self.name = name
        self.log = tmp / f"{name}.log"
        port = free_port()
        env = {**os.environ, "PYTHONPATH": str(ROOT), "GCS_TIME_SCALE": str(TIME_SCALE)}
        for k in ("GCS_API_TOKEN", "GCS_PLANNER_TOKEN"):
            env.pop(k, None)
        with self.log.open("ab") as f:
            self.proc = subprocess.Popen(
                [sys.executable, "-m", "gcs_service", "serve", "--port", str(port),
                 "--data-dir", str(tmp / f"{name}-data"), "--database-url", db_url,
                 "--instance", name, "--workers", "1", "--lease", str(lease_s),
                 "--zenoh-listen", f"tcp/127.0.0.1:{free_port()}"],
                cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=f)
        self.url = f"http://127.0.0.1:{port}"

    def wait_ready(self, timeout_s: float = 120.0) -> Station:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise AssertionError(f"{self.name} exited: {self.log.read_text()[-2000:]}")
            try:
                if httpx.get(self.url + "/readyz", timeout=2).status_code == 200:
                    return self
            except httpx.HTTPError:
                pass
            time.sleep(0.2)
        raise AssertionError(f"{self.name} not ready: {self.log.read_text()[-2000:]}")

    def stop(self) -> None:
        if self.proc.poll() is None:
            with_signal(self.proc, signal.SIGCONT)
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(20)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)


def with_signal(proc: subprocess.Popen, sig: int) -> None:
    if proc.poll() is None:
        proc.send_signal(sig)


def crossing(name: str, vehicles: list[tuple[str, list[float], list[float]]]) -> dict:
    """An open 24 × 12 × 6 m site; each vehicle (id, start, goal) flies straight across."""
    return {
        "schema": "corridor-gcs/mission/v1", "name": name, "origin": ORIGIN,
        "map": {"bounds": {"min": [0, 0, 0], "max": [24, 12, 6]}, "resolution_m": 0.5,
                "obstacles": []},
        "vehicles": [{"id": vid, "start": s, "goal": g, "radius_m": RADIUS_M, "v_max": 2.0,
                      "a_max": 2.0} for vid, s, g in vehicles],
        "planner": {"safety_margin_m": MARGIN_M},
    }


def link(port: int, system_id: int, autopilot: str = "px4") -> dict:
    return {"url": f"udpout:127.0.0.1:{port}", "system_id": system_id, "autopilot": autopilot}


def homes(points_en_m: list[tuple[float, float]]) -> list:
    return homes_at({"origin": ORIGIN}, points_en_m)


class MavlinkTap:
    """A UDP relay in front of one simulated vehicle: every ground station that sends to
    `port` gets its own upstream socket to the vehicle (so the vehicle answers each), and
    every setpoint is recorded with its sender and the wall time it passed."""

    def __init__(self, vehicle_port: int) -> None:
        self.vehicle = ("127.0.0.1", vehicle_port)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.port = self.sock.getsockname()[1]
        self.upstream: dict[tuple[str, int], socket.socket] = {}
        self.setpoints: list[tuple[float, tuple[str, int]]] = []
        self._parsers: dict[tuple[str, int], mav.MAVLink] = {}
        self._stop = False
        self._lock = threading.Lock()
        self._threads = [threading.Thread(target=self._down, daemon=True)]
        self._threads[0].start()

    def _down(self) -> None:
        self.sock.settimeout(0.2)
        while not self._stop:
            try:
                data, client = self.sock.recvfrom(65535)
            except (TimeoutError, OSError):
                continue
            up = self.upstream.get(client)
            if up is None:
                up = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                up.bind(("127.0.0.1", 0))
                self.upstream[client] = up
                self._parsers[client] = mav.MAVLink(None)
                self._parsers[client].robust_parsing = True
                t = threading.Thread(target=self._up, args=(client, up), daemon=True)
                self._threads.append(t)
                t.start()
            try:
                msgs = self._parsers[client].parse_buffer(data) or []
            except Exception:
                msgs = []
            now = time.time()
            with self._lock:
                self.setpoints += [(now, client) for m in msgs if m.get_msgId() in SETPOINT_IDS]
            up.sendto(data, self.vehicle)

    def _up(self, client: tuple[str, int], up: socket.socket) -> None:
        up.settimeout(0.2)
        while not self._stop:
            try:
                data, _ = up.recvfrom(65535)
            except (TimeoutError, OSError):
                continue
            with contextlib.suppress(OSError):
                self.sock.sendto(data, client)

    def senders(self) -> list[tuple[str, int]]:
        """Ground-station addresses in the order of their first setpoint."""
        with self._lock:
            out: list[tuple[str, int]] = []
            for _, c in self.setpoints:
                if c not in out:
                    out.append(c)
            return out

    def last_from(self, client: tuple[str, int]) -> float | None:
        with self._lock:
            times = [t for t, c in self.setpoints if c == client]
        return max(times) if times else None

    def close(self) -> None:
        self._stop = True
        for t in self._threads:
            t.join(2)
        self.sock.close()
        for s in self.upstream.values():
            s.close()
