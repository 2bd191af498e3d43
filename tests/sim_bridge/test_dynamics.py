"""Quadrotor model and cascaded controller: tracking, limits, ground, speed."""

from __future__ import annotations

import math

import numpy as np

from sim_bridge.dynamics import G_M_S2, FleetDynamics, QuadParams

DT_S = 0.005  # 200 Hz, the fleet's default physics rate


def min_jerk(t_s: float, duration_s: float, dist_m: float) -> tuple[float, float, float]:
    """Rest-to-rest minimum-jerk profile: position, velocity, acceleration along a line."""
    s = min(max(t_s / duration_s, 0.0), 1.0)
    p = dist_m * (10 * s**3 - 15 * s**4 + 6 * s**5)
    v = dist_m / duration_s * (30 * s**2 - 60 * s**3 + 30 * s**4)
    a = dist_m / duration_s**2 * (60 * s - 180 * s**2 + 120 * s**3)
    return p, v, a


# Peak speed 1.875 d/T = 2 m/s and peak acceleration 5.774 d/T² = 2 m/s².
MJ_T_S = 5.7735 / 1.875
MJ_D_M = 2.0 * MJ_T_S / 1.875


def hover(n: int = 1, alt_m: float = 5.0, params: QuadParams | None = None) -> FleetDynamics:
    dyn = FleetDynamics(n, params)
    dyn.armed[:] = True
    for i in range(n):
        dyn.set_target(i, np.array([0.0, 0.0, -alt_m]), np.zeros(3))
    for _ in range(int(10.0 / DT_S)):
        dyn.step(DT_S)
    return dyn


def test_hover_settles_at_target() -> None:
    dyn = hover()
    assert np.allclose(dyn.pos_ned_m[0], [0, 0, -5], atol=0.02)
    assert abs(dyn.thrust_m_s2[0] - G_M_S2) < 0.05
    assert not dyn.landed[0]


def _fly_min_jerk(direction: np.ndarray, send_acc: bool = True) -> np.ndarray:
    """Feed a min-jerk line as 20 Hz zero-order-hold p/v/a setpoints; errors (m) at 200 Hz."""
    dyn = hover()
    start = dyn.pos_ned_m[0].copy()
    u = direction / np.linalg.norm(direction)
    errs, t = [], 0.0
    for k in range(int((MJ_T_S + 2.0) / DT_S)):
        if k % 10 == 0:  # 20 Hz
            p, v, a = min_jerk(t, MJ_T_S, MJ_D_M)
            dyn.set_target(0, start + u * p, u * v, u * a if send_acc else None)
        dyn.step(DT_S)
        t += DT_S
        errs.append(np.linalg.norm(dyn.pos_ned_m[0] - (start + u * min_jerk(t, MJ_T_S, MJ_D_M)[0])))
    return np.array(errs)


def test_min_jerk_tracking_rms_well_under_limit() -> None:
    for direction in (np.array([1.0, 0.0, 0.0]), np.array([0.6, 0.8, 0.0]),
                      np.array([0.7, 0.0, -0.7])):
        err = _fly_min_jerk(direction)
        rms = float(np.sqrt(np.mean(err**2)))
        assert rms < 0.1, (direction, rms)
        assert err.max() < 0.2


def test_acceleration_feed_forward_helps() -> None:
    with_ff = np.sqrt(np.mean(_fly_min_jerk(np.array([1.0, 0, 0]))**2))
    without = np.sqrt(np.mean(_fly_min_jerk(np.array([1.0, 0, 0]), send_acc=False)**2))
    assert with_ff < without


def test_tilt_thrust_and_rate_limits_hold_on_a_big_step() -> None:
    p = QuadParams()
    dyn = hover(params=p)
    dyn.set_target(0, np.array([100.0, 0.0, -5.0]), np.zeros(3))
    tilts, thrusts, rates = [], [], []
    for _ in range(int(3.0 / DT_S)):
        dyn.step(DT_S)
        tilts.append(math.acos(math.cos(dyn.roll_rad[0]) * math.cos(dyn.pitch_rad[0])))
        thrusts.append(dyn.thrust_m_s2[0])
        rates.append(max(abs(dyn.roll_rate_rad_s[0]), abs(dyn.pitch_rate_rad_s[0])))
    assert max(tilts) <= p.tilt_max_rad + 1e-6
    assert max(thrusts) <= p.thrust_max_m_s2 + 1e-6
    assert max(rates) <= p.rate_max_rad_s + 1e-9
    assert np.hypot(*dyn.vel_ned_m_s[0, :2]) <= p.vel_max_xy_m_s + 0.5
    assert abs(dyn.pos_ned_m[0, 2] + 5.0) < 0.5  # altitude kept while accelerating hard


def test_velocity_and_acceleration_only_targets() -> None:
    dyn = hover()
    dyn.set_target(0, None, np.array([1.0, -1.0, 0.0]))
    for _ in range(int(4.0 / DT_S)):
        dyn.step(DT_S)
    assert np.allclose(dyn.vel_ned_m_s[0], [1.0, -1.0, 0.0], atol=0.05)
    nan3 = np.full(3, np.nan)
    dyn.set_target(0, np.array([np.nan, np.nan, -5.0]), np.array([np.nan, np.nan, 0.0]),
                   np.array([0.5, 0.0, np.nan]))
    v0 = dyn.vel_ned_m_s[0, 0]
    for _ in range(int(1.0 / DT_S)):
        dyn.step(DT_S)
    assert dyn.vel_ned_m_s[0, 0] - v0 > 0.3  # open-loop acceleration on x
    assert np.isnan(nan3).all()


def test_yaw_target_and_rate() -> None:
    dyn = hover()
    dyn.set_target(0, dyn.pos_ned_m[0].copy(), np.zeros(3), None, yaw_rad=1.0)
    for _ in range(int(3.0 / DT_S)):
        dyn.step(DT_S)
    assert abs(dyn.yaw_rad[0] - 1.0) < 0.01
    dyn.set_target(0, dyn.pos_ned_m[0].copy(), np.zeros(3), None, yaw_rate_rad_s=0.5)
    y0 = dyn.yaw_rad[0]
    for _ in range(int(1.0 / DT_S)):
        dyn.step(DT_S)
    assert 0.35 < dyn.yaw_rad[0] - y0 < 0.55


def test_ground_disarmed_and_landing() -> None:
    dyn = FleetDynamics(2)
    for _ in range(100):
        dyn.step(DT_S)
    assert dyn.landed.all() and np.allclose(dyn.pos_ned_m, 0.0)
    dyn.armed[:] = True
    dyn.set_target(0, np.array([0.0, 0.0, 0.0]), np.zeros(3))  # armed, target on the ground
    dyn.set_target(1, np.array([0.0, 0.0, -3.0]), np.zeros(3))
    for _ in range(int(5.0 / DT_S)):
        dyn.step(DT_S)
    assert dyn.landed[0] and not dyn.landed[1]
    dyn.set_target(1, np.array([0.0, 0.0, np.nan]), np.array([0.0, 0.0, 0.7]))  # descend
    for _ in range(int(8.0 / DT_S)):
        dyn.step(DT_S)
    assert dyn.landed[1] and dyn.pos_ned_m[1, 2] == 0.0


def test_twenty_vehicles_step_together() -> None:
    """20 vehicles in one vectorised step stay where they hover (its speed is a benchmark's
    business: `bench/bench_setpoint_stream.py`, not a test's)."""
    dyn = hover(20)
    start = dyn.pos_ned_m.copy()
    for _ in range(400):
        dyn.step(DT_S)
    assert np.all(np.isfinite(dyn.pos_ned_m))
    assert np.max(np.linalg.norm(dyn.pos_ned_m - start, axis=1)) < 0.05
