"""The firmware's own positions against a plan: tracks on our clock, in the mission frame.

A `FirmwareObserver` records each vehicle's LOCAL_POSITION_NED with its own timestamps; these
helpers put the samples on ``time.monotonic()`` (`FirmwareObserver.to_monotonic`), in mission
ENU (through the vehicle's EKF origin and the mission's geodetic origin) and in mission time
(`SetpointClock.timeline_s`, from the service's published setpoints, pauses included), then
measure tracking error, separation and holds. Distances in metres, times in seconds.
"""

from __future__ import annotations

import itertools
import json
import threading
import time
from dataclasses import dataclass, field

import numpy as np
import zenoh

from planning_core.geodesy import ned_from_geodetic
from planning_core.trajectory import PiecewisePolynomial
from sim_bridge.observer import FirmwareObserver


@dataclass
class SetpointClock:
    """Subscribes to the service's ``{prefix}/vehicles/*/setpoint`` samples and maps our
    ``time.monotonic()`` to the stream's timeline time ``t_s``.

    The service pauses its timeline when its loop runs late (``stream_paused_s``: missed ticks
    are skipped, not burst), so timeline 0 moves later with every pause; one offset for the
    whole flight would count the pauses as tracking lag. `timeline_s` follows them: at each
    instant, the least ``received − t_s`` among the samples received from then on (offsets
    only grow, by whole stream periods, while the delivery jitter only adds to them). Only the
    first sample of each ``t_s`` counts (a timeline clamped at its end repeats it)."""

    connect: list[str]
    prefix: str = "gcs"
    offsets: list[float] = field(default_factory=list)
    received: list[float] = field(default_factory=list)
    lock: threading.Lock = field(default_factory=threading.Lock)
    _seen: set[float] = field(default_factory=set)

    def __enter__(self) -> SetpointClock:
        c = zenoh.Config()
        c.insert_json5("mode", '"peer"')
        c.insert_json5("scouting/multicast/enabled", "false")
        c.insert_json5("connect/endpoints", json.dumps(self.connect))
        self._session = zenoh.open(c)
        self._sub = self._session.declare_subscriber(f"{self.prefix}/vehicles/*/setpoint",
                                                     self._on_sample)
        time.sleep(0.3)
        return self

    def _on_sample(self, sample: zenoh.Sample) -> None:
        now = time.monotonic()
        t_s = float(json.loads(sample.payload.to_bytes()).get("t_s") or 0.0)
        self.add(now, t_s)

    def add(self, received_mono_s: float, t_s: float) -> None:
        """One published setpoint of timeline time ``t_s`` received at ``received_mono_s``."""
        if t_s <= 0:
            return
        with self.lock:
            if t_s in self._seen:
                return
            self._seen.add(t_s)
            self.received.append(received_mono_s)
            self.offsets.append(received_mono_s - t_s)

    def t0_monotonic(self) -> float:
        """Monotonic time of timeline time 0 before any pause (s); AssertionError before any
        plan setpoint."""
        with self.lock:
            assert self.offsets, "no setpoint of the plan was published"
            return min(self.offsets)

    def timeline_s(self, mono_s: float | np.ndarray) -> np.ndarray:
        """Timeline time (s) of monotonic instants, following the service's pauses."""
        with self.lock:
            assert self.offsets, "no setpoint of the plan was published"
            recv, off = np.array(self.received), np.array(self.offsets)
        order = np.argsort(recv, kind="stable")
        recv, off = recv[order], off[order]
        floor = np.minimum.accumulate(off[::-1])[::-1]  # least offset from each sample on
        m = np.asarray(mono_s, dtype=float)
        k = np.clip(np.searchsorted(recv, m, side="left"), 0, len(recv) - 1)
        return m - floor[k]

    def paused_s(self) -> float:
        """How far timeline 0 moved over the flight (s): the service's stream pauses."""
        with self.lock:
            assert self.offsets, "no setpoint of the plan was published"
            return float(np.min(self.offsets[-20:]) - np.min(self.offsets))

    def __exit__(self, *_exc: object) -> None:
        self._sub.undeclare()
        self._session.close()


def offset_ned(mission: dict, obs: FirmwareObserver) -> np.ndarray:
    """Where the mission origin lies in the vehicle's local NED (m), from its EKF origin."""
    o = mission["origin"]
    assert obs.origin is not None, f"vehicle {obs.sysid}: no EKF origin heard"
    lat, lon, alt = obs.origin
    n, e = ned_from_geodetic(o["lat_deg"], o["lon_deg"], lat, lon)
    return np.array([n, e, -(o["alt_m"] - alt)])


def enu_track(mission: dict, obs: FirmwareObserver, clock: SetpointClock,
              offset_s: float = 0.0) -> np.ndarray:
    """(M, 5) rows: plan time (s; the stream's timeline time − ``offset_s``, e.g. the approach's
    duration for the mission plan), east, north, up (m, mission ENU), armed (0/1)."""
    a = obs.track_array()
    t = clock.timeline_s(obs.to_monotonic(a[:, 1])) - offset_s
    ned = a[:, 2:5] - offset_ned(mission, obs)
    return np.column_stack([t, ned[:, 1], ned[:, 0], -ned[:, 2], a[:, 9]])


def tracking_errors(track: np.ndarray, plan_vehicle: dict) -> tuple[np.ndarray, np.ndarray]:
    """Position error against the plan over the plan's time span: (times, errors) in s, m."""
    traj = PiecewisePolynomial.from_json(plan_vehicle["trajectory"])
    sel = (track[:, 0] >= 0.0) & (track[:, 0] <= traj.end_time_s)
    t = track[sel, 0]
    ref = np.array([traj.evaluate(float(x), 0)[0] for x in t]).reshape(-1, 3)
    return t, np.linalg.norm(track[sel, 1:4] - ref, axis=1)


def rms(x: np.ndarray) -> float:
    """Root mean square (NaN when empty)."""
    return float(np.sqrt(np.mean(np.square(x)))) if len(x) else float("nan")


def along_track_lag_s(track: np.ndarray, plan_vehicle: dict) -> float:
    """Mean time (s) by which the vehicle trails the plan (error projected on the plan's velocity
    divided by its speed, where faster than 0.5 m/s); positive = behind."""
    traj = PiecewisePolynomial.from_json(plan_vehicle["trajectory"])
    sel = (track[:, 0] >= 0.0) & (track[:, 0] <= traj.end_time_s)
    lags = []
    for row in track[sel]:
        p, v = traj.evaluate(float(row[0]), 0)[0], traj.evaluate(float(row[0]), 1)[0]
        speed = float(np.linalg.norm(v))
        if speed > 0.5:
            lags.append(-float(np.dot(row[1:4] - p, v)) / speed ** 2)
    return float(np.mean(lags)) if lags else float("nan")


def min_separation(tracks: list[np.ndarray], t_from: float, t_to: float,
                   step_s: float = 0.02) -> float:
    """Minimum pairwise centre distance (m) between tracks over [t_from, t_to] (mission time),
    each interpolated on a common grid."""
    grid = np.arange(t_from, t_to, step_s)
    pos = [np.column_stack([np.interp(grid, tr[:, 0], tr[:, k]) for k in (1, 2, 3)])
           for tr in tracks]
    return min(float(np.linalg.norm(a - b, axis=1).min())
               for a, b in itertools.combinations(pos, 2))


def required_separation(mission: dict) -> float:
    """Smallest radius_a + radius_b + safety margin over vehicle pairs (m)."""
    margin = float(mission["planner"]["safety_margin_m"])
    return min(a["radius_m"] + b["radius_m"] + margin
               for a, b in itertools.combinations(mission["vehicles"], 2))


def window(obs: FirmwareObserver, since_mono: float) -> np.ndarray:
    """Local NED positions (M, 3) received at or after ``since_mono``."""
    return obs.track_array(since_mono)[:, 2:5]
