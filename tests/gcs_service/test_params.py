"""Firmware parameters over the real links against the simulator on loopback UDP: PARAM_SET in
the parameter's own type, confirmed by the PARAM_VALUE echo (pymavlink and MAVSDK), integers
bytewise on PX4 and cast on ArduPilot, an unknown name a `ParamError` naming it, and the
service's tracking gains (`gcs_service.tuning`) applied through them."""

from __future__ import annotations

import asyncio

import pytest

from gcs_service.links import Clock, ParamError
from gcs_service.links.flavours import flavour_for
from gcs_service.links.mavlink import MavlinkLink
from gcs_service.tuning import TRACKING_PARAMS, apply_tracking_params
from sim_bridge import Fleet
from sim_bridge.params import PARAM_INT32, PARAM_REAL32
from tests.gcs_service.conftest import SIM_SCALE as SCALE
from tests.gcs_service.conftest import one_vehicle


def test_integer_parameters_travel_as_each_firmware_encodes_them() -> None:
    px4, ap = flavour_for("px4"), flavour_for("ardupilot")
    wire = px4.param_to_wire(3, PARAM_INT32)
    assert wire != 3.0 and px4.param_from_wire(wire, PARAM_INT32) == 3.0  # bytes in a float
    assert ap.param_to_wire(3, PARAM_INT32) == 3.0  # ArduPilot casts
    assert px4.param_to_wire(1.8, PARAM_REAL32) == 1.8
    for bad in (2.5, 2**40):
        with pytest.raises(ValueError):
            px4.param_to_wire(bad, PARAM_INT32)


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_pymavlink_sets_and_reads_parameters(autopilot: str) -> None:
    async def run(fleet: Fleet, address: str) -> None:
        link = MavlinkLink("uav_1", address, 1, autopilot, Clock(SCALE))
        await link.open()
        try:
            sim = fleet.vehicles[0].autopilot
            if autopilot == "px4":
                assert await link.get_param("MPC_XY_P") == pytest.approx(0.95)
                await link.set_param("MPC_XY_P", 1.8)
                assert sim.params["MPC_XY_P"][0] == pytest.approx(1.8)
                assert await link.get_param("MPC_XY_P") == pytest.approx(1.8)
                await link.set_param("COM_RC_IN_MODE", 4)  # INT32, bytewise
                assert sim.params["COM_RC_IN_MODE"] == (4.0, PARAM_INT32)
                assert await link.get_param("COM_RC_IN_MODE") == 4.0
            else:
                await link.set_param("FENCE_ENABLE", 1)  # INT8, cast
                assert sim.params["FENCE_ENABLE"][0] == 1.0
                await link.set_param("WPNAV_SPEED", 500.0)
                assert await link.get_param("WPNAV_SPEED") == 500.0
                with pytest.raises(ParamError, match="integer"):
                    await link.set_param("ARMING_CHECK", 0.5)
            with pytest.raises(ParamError, match=r"NO_SUCH_GAIN.*no PARAM_VALUE") as err:
                await link.set_param("NO_SUCH_GAIN", 1.0, timeout_s=1.0)
            assert err.value.vehicle == "uav_1" and err.value.name == "NO_SUCH_GAIN"
            assert "NO_SUCH_GAIN" not in sim.params  # nothing half-written
            names = await apply_tracking_params(link)
            assert names == list(TRACKING_PARAMS[autopilot])
            for k, v in TRACKING_PARAMS[autopilot].items():
                assert sim.params[k][0] == pytest.approx(v, rel=1e-6)
        finally:
            await link.close()

    with one_vehicle(autopilot) as (fleet, address):
        asyncio.run(asyncio.wait_for(run(fleet, address), 60))


def test_mavsdk_sets_and_reads_parameters() -> None:
    pytest.importorskip("mavsdk.asyncio")
    from gcs_service.links.mavsdk import MavsdkLink

    async def run(fleet: Fleet, address: str) -> None:
        link = MavsdkLink("uav_1", address, 1, "px4", Clock(SCALE))
        await link.open()
        try:
            sim = fleet.vehicles[0].autopilot
            assert await link.get_param("MPC_Z_P") == pytest.approx(1.0)
            await link.set_param("MPC_Z_P", 1.5)
            assert sim.params["MPC_Z_P"][0] == pytest.approx(1.5)
            await link.set_param("COM_RC_IN_MODE", 4)  # an INT32: set_param_int
            assert sim.params["COM_RC_IN_MODE"] == (4.0, PARAM_INT32)
            assert await link.get_param("COM_RC_IN_MODE") == 4.0
            with pytest.raises(ParamError, match="NO_SUCH_GAIN"):
                await link.set_param("NO_SUCH_GAIN", 1.0)
            assert await apply_tracking_params(link) == list(TRACKING_PARAMS["px4"])
            assert sim.params["MPC_XY_VEL_P_ACC"][0] == pytest.approx(4.0)
        finally:
            await link.close()

    with one_vehicle("px4", mavsdk=True) as (fleet, address):
        asyncio.run(asyncio.wait_for(run(fleet, address), 90))
