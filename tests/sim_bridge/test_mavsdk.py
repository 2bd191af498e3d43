"""MAVSDK 4.x (ctypes binding, ``mavsdk.asyncio``) flies the PX4 flavour: connect, arm, take off,
refused OFFBOARD without a stream, OFFBOARD with one, follow, stop → HOLD.

The vehicle pushes to MAVSDK's ``udpin://`` port (PX4 SITL style, ``gcs_ports``)."""

from __future__ import annotations

import asyncio
import time

import pytest

from sim_bridge import PX4_HOLD, PX4_OFFBOARD, AutopilotOptions, Fleet

from .conftest import free_udp_port

mavsdk_asyncio = pytest.importorskip("mavsdk.asyncio")
from mavsdk.asyncio.plugins.action import ActionAsync  # noqa: E402
from mavsdk.asyncio.plugins.offboard import OffboardAsync  # noqa: E402
from mavsdk.plugins.offboard import OffboardError, PositionNedYaw, VelocityNedYaw  # noqa: E402

TIME_SCALE = 2.0


async def _until(pred, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if pred():
            return True
        await asyncio.sleep(0.05)
    return pred()


async def _fly(fleet: Fleet, gcs_port: int) -> None:
    Mavsdk, Configuration = mavsdk_asyncio.Mavsdk, mavsdk_asyncio.Configuration
    cfg = Configuration.create_with_component_type(mavsdk_asyncio.ComponentType.GROUND_STATION)
    v = fleet.vehicles[0]
    async with Mavsdk(cfg) as mavsdk:
        await mavsdk.add_any_connection(f"udpin://127.0.0.1:{gcs_port}")
        system = await mavsdk.first_autopilot(timeout_s=10.0)
        assert system is not None
        assert await system.is_connected()
        action, offboard = ActionAsync(system), OffboardAsync(system)
        try:
            assert await _until(lambda: v.state.sim_time_s > 0.8, 5)  # EKF has a position
            await action.arm()
            await action.takeoff()
            assert await _until(lambda: v.state.position_ned_m[2] < -2.3, 10)
            assert await _until(lambda: v.state.custom_mode == PX4_HOLD, 5)
            await offboard.set_position_ned(PositionNedYaw(0.0, 0.0, -3.0, 0.0))
            with pytest.raises(OffboardError):
                await offboard.start()  # MAVSDK streams at 20 Hz, but not for 1 s yet
            await asyncio.sleep(1.3 / TIME_SCALE)
            await offboard.start()
            assert v.state.custom_mode == PX4_OFFBOARD
            assert await offboard.is_active()
            await offboard.set_position_velocity_ned(PositionNedYaw(4.0, 2.0, -3.0, 0.0),
                                                     VelocityNedYaw(0.0, 0.0, 0.0, 0.0))

            def arrived() -> bool:
                n, e, d = v.state.position_ned_m
                return abs(n - 4.0) < 0.2 and abs(e - 2.0) < 0.2 and abs(d + 3.0) < 0.2

            assert await _until(arrived, 12)
            await offboard.stop()  # asks for Hold
            assert v.state.custom_mode == PX4_HOLD
            assert v.state.armed
        finally:
            offboard.destroy()
            action.destroy()


def test_mavsdk_flies_px4_flavour() -> None:
    gcs_port = free_udp_port()
    with Fleet(1, 0, autopilot="px4", time_scale=TIME_SCALE, gcs_ports=[gcs_port],
               options=AutopilotOptions(ekf_init_s=0.5)) as fleet:
        asyncio.run(asyncio.wait_for(_fly(fleet, gcs_port), 60))
