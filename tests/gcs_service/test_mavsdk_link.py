"""The MAVSDK link flies the simulator's PX4 and ArduPilot over loopback UDP (the vehicle pushes
to MAVSDK's ``udpin://`` port): NAV_TAKEOFF with the flavour's param 7 (NaN fields as MavlinkDirect
wants them), PX4 OFFBOARD after a stream and its pilotless hold on a kept setpoint, ArduPilot
GUIDED entered by DO_SET_MODE before arming (MAVSDK's offboard start would refuse: no setpoint
yet), land. The real-firmware flights are in tests/e2e/test_real_firmware.py."""

from __future__ import annotations

import asyncio
import time

import pytest

from gcs_service.links import Clock
from gcs_service.setpoints import VehicleFrame, hold_setpoint
from sim_bridge import PX4_OFFBOARD, Fleet
from tests.gcs_service.conftest import SIM_SCALE as SCALE
from tests.gcs_service.conftest import one_vehicle, until

pytest.importorskip("mavsdk.asyncio")


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_mavsdk_link_takes_off_holds_and_lands(autopilot: str) -> None:
    from gcs_service.links.mavsdk import MavsdkLink

    async def run(fleet: Fleet, address: str) -> None:
        link = MavsdkLink("uav_1", address, 1, autopilot, Clock(SCALE))
        await link.connect(20)
        v = fleet.vehicles[0]
        tel = link.telemetry
        try:
            assert tel.origin is not None
            if autopilot == "ardupilot":
                await link.set_mode("guided")  # before arming, no setpoint yet
                assert await until(lambda: link.flavour.is_mode(tel.custom_mode, "guided"))
            await link.arm()
            await link.takeoff(tel.origin.alt_m + 3.0, 3.0)
            assert await until(lambda: abs(v.state.position_ned_m[2] + 3.0) < 0.15)
            sp = hold_setpoint(VehicleFrame(), [2.0, 1.0, 3.0])
            t_end = time.monotonic() + 1.5 / SCALE + 0.3
            while time.monotonic() < t_end:  # > 1 s of stream (MAVSDK repeats it anyway)
                link.send_setpoint_nowait(sp)
                await asyncio.sleep(0.05)
            if autopilot == "px4":
                await link.set_mode("offboard")
                assert v.state.custom_mode == PX4_OFFBOARD
                assert await until(lambda: link.flavour.is_mode(tel.custom_mode, "offboard"))
            await link.hold(sp)

            def there() -> bool:
                n, e, d = v.state.position_ned_m
                return abs(n - 1.0) < 0.2 and abs(e - 2.0) < 0.2 and abs(d + 3.0) < 0.2

            assert await until(there), (v.state.position_ned_m, v.state.custom_mode)
            await asyncio.sleep(3.0 / SCALE)  # still held (PX4: in OFFBOARD, on the kept target)
            assert there() and v.state.armed
            if autopilot == "px4":
                assert v.state.custom_mode == PX4_OFFBOARD
            await link.land()
            assert await until(lambda: not v.state.armed, 30)
        finally:
            await link.close()

    with one_vehicle(autopilot, mavsdk=True) as (fleet, address):
        asyncio.run(asyncio.wait_for(run(fleet, address), 120))
