"""An in-memory `VehicleLink`: no sockets, a kinematic vehicle that keeps its flavour's rules.

For fast unit tests of the pilot sequence (connect, take-off, hold, abort, land) beside the real
UDP ones. The vehicle steps on the link's clock (vehicle seconds) at ``rate_hz``: it moves
towards its target at up to ``speed_m_s``; the ground is its origin's altitude (local down 0).

Rules kept (both as the real firmware, see `gcs_service.links.flavours`):

- PX4: boots in Hold; OFFBOARD only after setpoints streamed > 1 s (else TEMPORARILY_REJECTED,
  result 1) and Hold when they stop for 1 s (`keep_setpoint` keeps them coming); NAV_TAKEOFF
  (armed, landed) climbs to param 7 (AMSL), then Hold; Land descends and disarms.
- ArduPilot: boots in STABILIZE; NAV_TAKEOFF only in GUIDED, armed and landed, param 7 above
  home; GUIDED follows position targets (forever); BRAKE holds; **LOITER, POSHOLD and ALT_HOLD
  descend at 2.5 m/s** (no RC throttle) and land; LAND descends and disarms.
- Both: RTL flies back over the point where it was armed, then lands.

``log`` records every command and mode change, e.g. ``["set_mode guided", "arm", "takeoff
3.0", "set_param MPC_XY_P 1.8", ...]``; ``setpoints`` counts targets received; ``params`` holds
the vehicle's parameters (`DEFAULT_PARAMS` of its flavour unless given: an unknown name is a
`ParamError`, as the firmware answers nothing for it).
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import time

import numpy as np

from gcs_service.links.base import (
    LOST_AFTER_S,
    Clock,
    CommandRefusedError,
    LinkError,
    ParamError,
    Telemetry,
)
from gcs_service.links.flavours import IN_AIR, LANDING, ON_GROUND, TAKEOFF, Flavour, flavour_for
from gcs_service.setpoints import Setpoint
from planning_core.geodesy import Geodetic

DEFAULT_ORIGIN = Geodetic(47.397742, 8.545594, 488.0)
ARDUPILOT_THROTTLE_MODES = ("LOITER", "POSHOLD", "ALT_HOLD")
DENIED, TEMPORARILY_REJECTED, FAILED = 2, 1, 4
#: a few parameters each firmware has, at its defaults (PX4 main 2026-03, ArduCopter 4.8)
DEFAULT_PARAMS: dict[str, dict[str, float]] = {
    "px4": {"MPC_XY_P": 0.95, "MPC_XY_VEL_P_ACC": 1.8, "MPC_XY_VEL_I_ACC": 0.4,
            "MPC_XY_VEL_D_ACC": 0.2, "MPC_Z_P": 1.0, "MPC_Z_VEL_P_ACC": 4.0,
            "MPC_Z_VEL_I_ACC": 2.0, "COM_OF_LOSS_T": 1.0, "MIS_TAKEOFF_ALT": 2.5,
            "GF_ACTION": 1.0, "COM_RC_IN_MODE": 3.0},
    "ardupilot": {"ARMING_CHECK": 1.0, "FENCE_ENABLE": 0.0, "FS_GCS_ENABLE": 0.0,
                  "WPNAV_SPEED": 1000.0, "PSC_POSXY_P": 1.0},
}


class MemoryLink:
    """A `VehicleLink` to an in-memory vehicle (see the module docstring)."""

    def __init__(self, vehicle_id: str, autopilot: str | Flavour = "px4",
                 clock: Clock | None = None, *, system_id: int = 1,
                 origin: Geodetic = DEFAULT_ORIGIN,
                 start_ned_m: tuple[float, float, float] = (0.0, 0.0, 0.0),
                 extended_sys_state: bool = True, speed_m_s: float = 4.0,
                 rate_hz: float = 50.0, params: dict[str, float] | None = None) -> None:
        self.flavour = flavour_for(autopilot)
        self.vehicle_id, self.system_id, self.autopilot = vehicle_id, system_id, \
            self.flavour.name
        self.clock = clock or Clock()
        self.telemetry = Telemetry()
        self.origin, self.speed_m_s, self.rate_hz = origin, speed_m_s, rate_hz
        self.extended_sys_state = extended_sys_state
        self.pos = np.array(start_ned_m, dtype=float)
        self.vel = np.zeros(3)
        self.target = self.pos.copy()
        self.launch_ned_m = self.pos.copy()  # where it was armed: RTL comes back here
        self.descend_m_s: float | None = None
        self.armed = False
        self.mode = "HOLD" if self.flavour.name == "px4" else "STABILIZE"
        self.radio = True  # False: the vehicle goes silent (heartbeat loss)
        self.log: list[str] = []
        self.setpoints = 0
        self.params = dict(DEFAULT_PARAMS.get(self.flavour.name, {}) if params is None
                           else params)
        self.global_origin: Geodetic | None = None
        self._stream_start: float | None = None
        self._last_sp_s = -math.inf
        self._last_sp: Setpoint | None = None
        self.kept: Setpoint | None = None  # `keep_setpoint`: re-sent every step
        self._task: asyncio.Task | None = None
        self._t0 = self.clock.now()

    # ------------------------------------------------------------------ lifecycle
    async def open(self) -> None:
        """Start the vehicle's clock task."""
        if self._task is None:
            self._task = asyncio.create_task(self._run(), name=f"memory-{self.vehicle_id}")

    async def connect(self, timeout_s: float) -> None:
        """`open`, then wait for the first heartbeat and position (one step)."""
        await self.open()
        deadline = self.clock.now() + timeout_s
        while not (self.connected() and self.telemetry.position_ned_m is not None):
            if self.clock.now() > deadline:
                raise LinkError(f"{self.vehicle_id}: no HEARTBEAT within {timeout_s:.0f} s "
                                "on memory")
            await self.clock.sleep(0.02)

    async def close(self) -> None:
        """Stop the vehicle's task; idempotent."""
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task
            self._task = None

    def connected(self) -> bool:
        """True while a heartbeat was heard within the last 3 s (clock)."""
        age = self.telemetry.heartbeat_age_s(self.clock.now())
        return age is not None and age <= LOST_AFTER_S

    def missing_streams(self) -> list[str]:
        """Nothing is ever missing in memory."""
        return []

    def link_report(self) -> dict:
        """No frames, no signing, no stream requests."""
        return {"frames": 0, "bad_frames": 0, "signing": None,
                "streams": {"missing": [], "asked": {}, "requests": 0, "rounds": 0,
                            "reboots": 0}}

    # ------------------------------------------------------------------ commands
    def _refuse(self, what: str, result: int) -> None:
        self.log.append(f"{what} refused")
        raise CommandRefusedError(self.vehicle_id, what, result)

    async def request_message(self, msg_id: int) -> None:
        """Answered at once (the origin is always known)."""
        self.log.append(f"request {msg_id}")

    async def get_param(self, name: str) -> float:
        """The parameter's value; ParamError for a name the vehicle lacks."""
        if name not in self.params:
            raise ParamError(self.vehicle_id, name, "no PARAM_VALUE (unknown to the firmware?)")
        return self.params[name]

    async def set_param(self, name: str, value: float) -> None:
        """Set an existing parameter (logged); ParamError for a name the vehicle lacks."""
        await self.get_param(name)
        self.log.append(f"set_param {name} {value:g}")
        self.params[name] = float(value)

    async def arm(self) -> None:
        """Arm (PX4: not in Land; ArduPilot: not in LAND/BRAKE)."""
        self.log.append("arm")
        if self.mode in ("LAND", "BRAKE"):
            self._refuse("arm", DENIED if self.flavour.name == "px4" else FAILED)
        self.armed = True
        self.launch_ned_m = self.pos.copy()
        self.telemetry.home = Geodetic(self.origin.lat_deg, self.origin.lon_deg,
                                       self.origin.alt_m - float(self.pos[2]))

    async def takeoff(self, alt_amsl_m: float, alt_rel_home_m: float) -> None:
        """NAV_TAKEOFF with the flavour's param 7."""
        p7 = self.flavour.takeoff_param7(alt_amsl_m, alt_rel_home_m)
        self.log.append(f"takeoff {p7:.1f}")
        home = self.telemetry.home or self.origin
        if self.flavour.name == "px4":
            if not self.armed:
                self._refuse("takeoff", DENIED)
            down = self.origin.alt_m - p7
            self.mode = "TAKEOFF"
        else:
            if self.mode != "GUIDED" or not self.armed or not self._on_ground():
                self._refuse("takeoff", FAILED)
            down = self.origin.alt_m - (home.alt_m + p7)
        self.descend_m_s = None
        self.target = np.array([self.pos[0], self.pos[1], down])

    async def set_mode(self, mode: str) -> None:
        """Mode change with the flavour's rules (see the module docstring)."""
        self.flavour.mode_params(mode)  # ValueError for a mode the flavour lacks
        name = self.flavour.mode_name(self.flavour.custom_mode(mode))
        self.log.append(f"set_mode {mode}")
        self.kept = None
        if name == "OFFBOARD" and not self._stream_ok():
            self._refuse(f"set mode {mode}", TEMPORARILY_REJECTED)
        self.mode = name
        self.descend_m_s = None
        if name in ("HOLD", "BRAKE", "GUIDED"):
            self.target = self.pos.copy()
        elif name == "LAND":
            self.descend_m_s = 0.7 if self.flavour.name == "px4" else 0.5
        elif name in ARDUPILOT_THROTTLE_MODES and self.armed and not self._on_ground():
            self.descend_m_s = 2.5
        elif name == "OFFBOARD" and self._last_sp is not None:
            self.target = np.array(self._last_sp.pos_ned_m)
        elif name == "RTL":
            self.target = np.array([*self.launch_ned_m[:2], self.pos[2]])

    async def hold(self, sp: Setpoint | None) -> str | None:
        """The flavour's pilotless hold; the mode it holds in."""
        self.log.append("hold")
        return await self.flavour.hold(self, sp)

    async def land(self) -> None:
        """The flavour's landing."""
        await self.flavour.land(self)

    async def return_home(self) -> None:
        """The firmware's return to launch (`Flavour.return_home`, RTL)."""
        await self.flavour.return_home(self)

    async def send_setpoint(self, sp: Setpoint) -> None:
        """Receive one target (followed in OFFBOARD / airborne GUIDED)."""
        self.send_setpoint_nowait(sp)

    def keep_setpoint(self, sp: Setpoint) -> None:
        """Re-sent at every step until the next setpoint or mode change (logged "keep")."""
        self.log.append("keep")
        self.send_setpoint_nowait(sp)
        self.kept = sp

    def send_setpoint_nowait(self, sp: Setpoint) -> None:
        self.kept = None
        self._receive(sp)

    def _receive(self, sp: Setpoint) -> None:
        now = self.clock.now()
        if now - self._last_sp_s > 0.5:
            self._stream_start = now
        self._last_sp_s, self._last_sp = now, sp
        self.setpoints += 1
        follows = self.mode == "OFFBOARD" or (self.mode == "GUIDED" and self.armed
                                              and not self._takeoff_pending())
        if follows:
            self.target = np.array(sp.pos_ned_m)
            self.descend_m_s = None

    def use_global_setpoints(self, mission_origin: Geodetic | None) -> None:
        """Recorded; in memory the local position is used either way."""
        self.global_origin = mission_origin

    # ------------------------------------------------------------------ the vehicle
    def _stream_ok(self) -> bool:
        now = self.clock.now()
        return (self._stream_start is not None and now - self._last_sp_s < 0.5
                and now - self._stream_start >= 1.0)

    def _on_ground(self) -> bool:
        return bool(self.pos[2] >= -0.05 and abs(self.vel[2]) < 0.2)

    def _takeoff_pending(self) -> bool:
        return self._on_ground() and float(self.target[2]) >= -0.05

    def landed_state(self) -> int:
        """MAV_LANDED_STATE of the vehicle."""
        if self._on_ground():
            return ON_GROUND
        if self.descend_m_s is not None and self.mode == "LAND":
            return LANDING
        if self.mode == "TAKEOFF":
            return TAKEOFF
        return IN_AIR

    def step(self, dt_s: float) -> None:
        """Advance the vehicle by ``dt_s`` vehicle seconds."""
        now = self.clock.now()
        if self.kept is not None:
            self._receive(self.kept)
        if self.mode == "OFFBOARD" and now - self._last_sp_s > 1.0:
            self.mode, self.target = "HOLD", self.pos.copy()  # COM_OF_LOSS_T
        if not self.armed:
            self.vel[:] = 0.0
        elif self.descend_m_s is not None:
            self.vel = np.array([0.0, 0.0, self.descend_m_s])
            self.pos = self.pos + self.vel * dt_s
            if self.pos[2] >= 0.0:
                self.pos[2], self.vel[:] = 0.0, 0.0
                self.descend_m_s, self.target, self.armed = None, self.pos.copy(), False
        else:
            err = self.target - self.pos
            dist = float(np.linalg.norm(err))
            step = min(dist, self.speed_m_s * dt_s)
            move = err / dist * step if dist > 1e-9 else np.zeros(3)
            self.vel = move / dt_s
            self.pos = self.pos + move
            if self.mode == "TAKEOFF" and dist < 0.05:
                self.mode = "HOLD"
            elif self.mode == "RTL" and dist < 0.05:
                self.descend_m_s = 0.7 if self.flavour.name == "px4" else 0.5  # then lands
        self._report(now)

    def _report(self, now: float) -> None:
        t = self.telemetry
        if not self.radio:
            return
        t.heartbeat_s, t.heartbeat_wall = now, time.monotonic()
        modes = self.flavour.modes
        key = next((k for k in modes if self.flavour.mode_name(self.flavour.custom_mode(k))
                    == self.mode), None)
        t.custom_mode = self.flavour.custom_mode(key) if key else None
        t.mode, t.armed = self.mode, self.armed
        t.position_ned_m = (float(self.pos[0]), float(self.pos[1]), float(self.pos[2]))
        t.velocity_ned_m_s = (float(self.vel[0]), float(self.vel[1]), float(self.vel[2]))
        t.note_position(now - self._t0, now)
        t.origin = self.origin
        t.home = t.home or self.origin
        t.landed_state = self.landed_state() if self.extended_sys_state else None

    async def _run(self) -> None:
        dt = 1.0 / self.rate_hz
        t_next = self.clock.now()
        while True:
            self.step(dt)
            t_next += dt
            await self.clock.sleep_until(t_next)
