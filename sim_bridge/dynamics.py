"""Vectorised quadrotor dynamics with a PX4-style cascaded position controller.

Model (one row per vehicle, all arrays shaped ``(n,)`` or ``(n, 3)``, frame local NED, SI units):

State
    ``pos_ned_m`` (n, 3)      position north/east/down of the vehicle's local origin, m
    ``vel_ned_m_s`` (n, 3)    velocity, m/s
    ``roll_rad``, ``pitch_rad``, ``yaw_rad`` (n,)  ZYX Euler attitude, rad
    ``thrust_m_s2`` (n,)      collective specific thrust along body -z, m/s² (hover = g)
    ``vel_int_m_s2`` (n, 3)   velocity-loop integrator, m/s²

Point mass with attitude: ``a = -T · R(roll, pitch, yaw) e_z + g e_down - drag · v``, integrated
with semi-implicit Euler at the fleet's physics rate (default 200 Hz). The ground is the plane
``down = 0`` (the vehicle's home altitude): contact clamps position and vertical speed, and a
vehicle resting on it with no climb demand sits at idle thrust (``landed``).

Limits (``QuadParams``): thrust ``[thrust_min_m_s2, thrust_max_m_s2]`` (default 0.1 g .. 2 g, a
thrust-to-weight ratio of 2), tilt ``tilt_max_rad`` (35°), roll/pitch respond to their demand as a
first-order lag ``tau_att_s`` (0.08 s) with the Euler-angle rate clamped to ``rate_max_rad_s``
(220 °/s, ≈ body rates at these tilts), yaw likewise with ``tau_yaw_s`` / ``yaw_rate_max_rad_s``,
thrust as a first-order lag ``tau_thrust_s`` (motor spool, 0.03 s). Velocity demand is limited to
``vel_max_xy_m_s`` horizontally, ``vel_max_up_m_s`` / ``vel_max_down_m_s`` vertically (per-vehicle
overrides exist for autopilot modes such as takeoff or landing).

Controller, per axis, from a target whose unused fields are NaN (as in PX4 trajectory setpoints):
position P (``kp_pos``) + velocity feed-forward → velocity demand (saturated) → velocity PI
(``kp_vel``, ``ki_vel``; clamped integrator fed a clipped error against windup) + acceleration
feed-forward → specific-force vector ``f = a - g`` → vertical-first thrust and tilt limiting →
desired roll/pitch for the target yaw → first-order attitude response. An axis with only
acceleration is open-loop in velocity; an axis with nothing is held at zero velocity.

Why not rotorpy: it integrates a full rotor model through ``solve_ivp`` at ~1.7 ms a step for one
vehicle; this model costs ~0.1 ms a step for the whole fleet (numpy over all rows), so 20+
vehicles run at 200 Hz on a fraction of one core, and it captures what a planner cares about —
bounded thrust, tilt and attitude rate, and the lag of a cascaded controller.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

G_M_S2 = 9.80665


@dataclass(frozen=True)
class QuadParams:
    """Physical and controller parameters shared by every vehicle of a fleet (SI units)."""

    thrust_max_m_s2: float = 2.0 * G_M_S2
    thrust_min_m_s2: float = 0.1 * G_M_S2
    idle_thrust_m_s2: float = 0.0
    tilt_max_rad: float = math.radians(35.0)
    tau_att_s: float = 0.08
    rate_max_rad_s: float = math.radians(220.0)
    tau_yaw_s: float = 0.25
    yaw_rate_max_rad_s: float = math.radians(120.0)
    tau_thrust_s: float = 0.03
    drag_1_s: float = 0.05
    kp_pos_xy: float = 1.0
    kp_pos_z: float = 1.0
    kp_vel_xy: float = 2.0
    kp_vel_z: float = 4.0
    ki_vel_xy: float = 0.4
    ki_vel_z: float = 2.0
    vel_int_max_m_s2: float = 3.0
    vel_max_xy_m_s: float = 12.0
    vel_max_up_m_s: float = 3.0
    vel_max_down_m_s: float = 1.5


class FleetDynamics:
    """State, targets and controller of ``n`` quadrotors, stepped together.

    Targets (set by the autopilot, NaN = field not commanded): ``target_pos_ned_m`` (n, 3),
    ``target_vel_ned_m_s`` (n, 3), ``target_acc_ned_m_s2`` (n, 3), ``target_yaw_rad`` (n,; NaN
    holds the current heading) and ``target_yaw_rate_rad_s`` (n,). ``armed`` (n,) bool gates the
    motors. Per-vehicle velocity limits ``vel_max_*`` (n,) default to the params' values.
    """

    def __init__(self, n: int, params: QuadParams | None = None) -> None:
        self.n = int(n)
        self.p = params or QuadParams()
        shape3 = (self.n, 3)
        self.pos_ned_m = np.zeros(shape3)
        self.vel_ned_m_s = np.zeros(shape3)
        self.acc_ned_m_s2 = np.zeros(shape3)
        self.roll_rad = np.zeros(self.n)
        self.pitch_rad = np.zeros(self.n)
        self.yaw_rad = np.zeros(self.n)
        self.roll_rate_rad_s = np.zeros(self.n)
        self.pitch_rate_rad_s = np.zeros(self.n)
        self.yaw_rate_rad_s = np.zeros(self.n)
        self.thrust_m_s2 = np.zeros(self.n)
        self.vel_int_m_s2 = np.zeros(shape3)
        self.armed = np.zeros(self.n, dtype=bool)
        self.landed = np.ones(self.n, dtype=bool)
        self.target_pos_ned_m = np.full(shape3, np.nan)
        self.target_vel_ned_m_s = np.full(shape3, np.nan)
        self.target_acc_ned_m_s2 = np.full(shape3, np.nan)
        self.target_yaw_rad = np.full(self.n, np.nan)
        self.target_yaw_rate_rad_s = np.full(self.n, np.nan)
        self.vel_max_xy_m_s = np.full(self.n, self.p.vel_max_xy_m_s)
        self.vel_max_up_m_s = np.full(self.n, self.p.vel_max_up_m_s)
        self.vel_max_down_m_s = np.full(self.n, self.p.vel_max_down_m_s)
        self._g = np.array([0.0, 0.0, G_M_S2])
        self._kp = np.array([self.p.kp_pos_xy, self.p.kp_pos_xy, self.p.kp_pos_z])
        self._kv = np.array([self.p.kp_vel_xy, self.p.kp_vel_xy, self.p.kp_vel_z])
        self._ki = np.array([self.p.ki_vel_xy, self.p.ki_vel_xy, self.p.ki_vel_z])

    # ------------------------------------------------------------------ targets
    def set_target(
        self,
        i: int,
        pos_ned_m: np.ndarray | None = None,
        vel_ned_m_s: np.ndarray | None = None,
        acc_ned_m_s2: np.ndarray | None = None,
        yaw_rad: float = math.nan,
        yaw_rate_rad_s: float = math.nan,
    ) -> None:
        """Replace vehicle ``i``'s target; ``None`` or NaN entries are not commanded."""
        self.target_pos_ned_m[i] = np.nan if pos_ned_m is None else pos_ned_m
        self.target_vel_ned_m_s[i] = np.nan if vel_ned_m_s is None else vel_ned_m_s
        self.target_acc_ned_m_s2[i] = np.nan if acc_ned_m_s2 is None else acc_ned_m_s2
        self.target_yaw_rad[i] = yaw_rad
        self.target_yaw_rate_rad_s[i] = yaw_rate_rad_s

    def hold_here(self, i: int) -> None:
        """Target vehicle ``i``'s current position with zero velocity, keeping its heading."""
        self.set_target(i, self.pos_ned_m[i].copy(), np.zeros(3), None, float(self.yaw_rad[i]))

    def reset_limits(self, i: int) -> None:
        """Restore vehicle ``i``'s velocity limits to the params' values."""
        self.vel_max_xy_m_s[i] = self.p.vel_max_xy_m_s
        self.vel_max_up_m_s[i] = self.p.vel_max_up_m_s
        self.vel_max_down_m_s[i] = self.p.vel_max_down_m_s

    # ------------------------------------------------------------------ stepping
    def step(self, dt_s: float) -> None:
        """Advance every vehicle by ``dt_s`` seconds (controller + plant)."""
        p = self.p
        pos, vel = self.pos_ned_m, self.vel_ned_m_s
        tp, tv, ta = self.target_pos_ned_m, self.target_vel_ned_m_s, self.target_acc_ned_m_s2
        pos_ok = np.isfinite(tp)
        vel_ok = np.isfinite(tv)
        acc_ok = np.isfinite(ta)
        v_ff = np.where(vel_ok, tv, 0.0)
        a_ff = np.where(acc_ok, ta, 0.0)
        # Position P + velocity feed-forward; velocity only; accel only (NaN); nothing → 0.
        v_cmd = np.where(pos_ok, self._kp * (np.where(pos_ok, tp, 0.0) - pos) + v_ff, v_ff)
        open_loop = ~pos_ok & ~vel_ok & acc_ok
        # Saturate the velocity demand: horizontal norm, then vertical.
        h = np.hypot(v_cmd[:, 0], v_cmd[:, 1])
        scale = np.minimum(1.0, self.vel_max_xy_m_s / np.maximum(h, 1e-9))
        v_cmd[:, 0] *= scale
        v_cmd[:, 1] *= scale
        v_cmd[:, 2] = np.clip(v_cmd[:, 2], -self.vel_max_up_m_s, self.vel_max_down_m_s)
        vel_err = np.where(open_loop, 0.0, v_cmd - vel)
        airborne = ~self.landed & self.armed
        # Anti-windup: a large velocity error (saturated acceleration) integrates as 1 m/s.
        int_err = np.clip(vel_err, -1.0, 1.0)
        self.vel_int_m_s2 += np.where(airborne[:, None], self._ki * int_err * dt_s, 0.0)
        np.clip(self.vel_int_m_s2, -p.vel_int_max_m_s2, p.vel_int_max_m_s2, out=self.vel_int_m_s2)
        self.vel_int_m_s2[~self.armed] = 0.0
        a_cmd = np.where(open_loop, a_ff, self._kv * vel_err + self.vel_int_m_s2 + a_ff)
        # Desired specific force (NED, "up" is negative z); vertical has priority.
        f = a_cmd - self._g
        fz = np.clip(f[:, 2], -p.thrust_max_m_s2, -p.thrust_min_m_s2)
        fh = np.hypot(f[:, 0], f[:, 1])
        fh_max = np.minimum(-fz * math.tan(p.tilt_max_rad),
                            np.sqrt(np.maximum(p.thrust_max_m_s2**2 - fz**2, 0.0)))
        hs = np.minimum(1.0, fh_max / np.maximum(fh, 1e-9))
        fx, fy = f[:, 0] * hs, f[:, 1] * hs
        t_cmd = np.sqrt(fx * fx + fy * fy + fz * fz)
        # Desired roll/pitch: body z = -f/|f| expressed in the heading frame.
        yaw_sp = self._yaw_setpoint()
        cy, sy = np.cos(yaw_sp), np.sin(yaw_sp)
        zx, zy, zz = -fx / t_cmd, -fy / t_cmd, -fz / t_cmd
        zx_h = cy * zx + sy * zy
        zy_h = -sy * zx + cy * zy
        roll_sp = np.arcsin(np.clip(-zy_h, -1.0, 1.0))
        pitch_sp = np.arctan2(zx_h, zz)
        # On the ground without a climb demand (or disarmed): idle, level, no integrator.
        resting = (pos[:, 2] >= -1e-3) & (-fz <= 1.02 * G_M_S2)
        idle = ~self.armed | resting
        t_cmd = np.where(idle, np.where(self.armed, p.idle_thrust_m_s2, 0.0), t_cmd)
        roll_sp = np.where(idle, 0.0, roll_sp)
        pitch_sp = np.where(idle, 0.0, pitch_sp)
        self.vel_int_m_s2[idle] = 0.0
        # First-order attitude/thrust response with rate limits.
        self.roll_rate_rad_s = np.clip((roll_sp - self.roll_rad) / p.tau_att_s,
                                       -p.rate_max_rad_s, p.rate_max_rad_s)
        self.pitch_rate_rad_s = np.clip((pitch_sp - self.pitch_rad) / p.tau_att_s,
                                        -p.rate_max_rad_s, p.rate_max_rad_s)
        dyaw = np.angle(np.exp(1j * (yaw_sp - self.yaw_rad)))
        self.yaw_rate_rad_s = np.clip(dyaw / p.tau_yaw_s, -p.yaw_rate_max_rad_s,
                                      p.yaw_rate_max_rad_s)
        self.roll_rad += self.roll_rate_rad_s * dt_s
        self.pitch_rad += self.pitch_rate_rad_s * dt_s
        self.yaw_rad = np.angle(np.exp(1j * (self.yaw_rad + self.yaw_rate_rad_s * dt_s)))
        alpha = min(1.0, dt_s / p.tau_thrust_s)
        self.thrust_m_s2 += alpha * (t_cmd - self.thrust_m_s2)
        # Plant.
        self.acc_ned_m_s2 = self._thrust_accel() + self._g - p.drag_1_s * vel
        vel += self.acc_ned_m_s2 * dt_s
        pos += vel * dt_s
        self._ground_contact(idle)

    def _yaw_setpoint(self) -> np.ndarray:
        """Heading demand (rad, (n,)): the yaw target, else a lead of the yaw-rate target, else
        the current heading (held)."""
        lead = self.yaw_rad + np.where(np.isfinite(self.target_yaw_rate_rad_s),
                                       self.target_yaw_rate_rad_s * self.p.tau_yaw_s, 0.0)
        return np.where(np.isfinite(self.target_yaw_rad), self.target_yaw_rad, lead)

    def _thrust_accel(self) -> np.ndarray:
        """Thrust acceleration ``-T R e_z`` in NED, shape (n, 3)."""
        cr, sr = np.cos(self.roll_rad), np.sin(self.roll_rad)
        cp, sp = np.cos(self.pitch_rad), np.sin(self.pitch_rad)
        cy, sy = np.cos(self.yaw_rad), np.sin(self.yaw_rad)
        bz = np.stack([cy * sp * cr + sy * sr, sy * sp * cr - cy * sr, cp * cr], axis=1)
        return -self.thrust_m_s2[:, None] * bz

    def _ground_contact(self, idle: np.ndarray) -> None:
        """Clamp vehicles to ``down <= 0``; resting ones stop and count as landed."""
        below = self.pos_ned_m[:, 2] >= 0.0
        self.pos_ned_m[below, 2] = 0.0
        vz = self.vel_ned_m_s[:, 2]
        self.vel_ned_m_s[below, 2] = np.minimum(vz[below], 0.0)
        rest = below & idle
        self.vel_ned_m_s[rest] = 0.0
        self.roll_rad[rest] = 0.0
        self.pitch_rad[rest] = 0.0
        self.landed = rest

    # ------------------------------------------------------------------ helpers
    def quaternion(self, i: int) -> tuple[float, float, float, float]:
        """Attitude of vehicle ``i`` as a (w, x, y, z) quaternion, body FRD to NED."""
        hr, hp, hy = self.roll_rad[i] / 2, self.pitch_rad[i] / 2, self.yaw_rad[i] / 2
        cr, sr, cp, sp, cy, sy = (math.cos(hr), math.sin(hr), math.cos(hp), math.sin(hp),
                                  math.cos(hy), math.sin(hy))
        return (cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
                cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy)
