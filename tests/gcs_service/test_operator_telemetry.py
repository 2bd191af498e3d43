"""What an operator watches, end to end over loopback UDP: the simulator publishes SYS_STATUS
(battery), GPS_RAW_INT, GLOBAL_POSITION_INT and its firmware's estimator report (PX4:
ESTIMATOR_STATUS; ArduPilot: EKF_STATUS_REPORT, asked for since ArduPilot streams nothing), the
pymavlink link parses them, and `telemetry_fields` turns them into the registry's columns."""

from __future__ import annotations

import asyncio

import pytest

from gcs_service.links import Clock
from gcs_service.links.base import Telemetry
from gcs_service.links.mavlink import MavlinkLink
from gcs_service.schemas import VehicleView
from gcs_service.vehicles import VehicleState, telemetry_fields
from sim_bridge import Fleet
from tests.gcs_service.conftest import SIM_SCALE as SCALE
from tests.gcs_service.conftest import one_vehicle, until


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_health_columns_come_from_the_simulated_firmware(autopilot: str) -> None:
    async def run(fleet: Fleet, address: str) -> dict:
        link = MavlinkLink("v", address, 1, autopilot, Clock(SCALE))
        await link.open()
        try:
            t = link.telemetry
            # the estimator reports not ready first (flags 0 / EKF_UNINITIALIZED), then ready
            assert await until(lambda: telemetry_fields(t)["ekf_ok"] and t.battery_remaining_pct
                               is not None and t.global_position is not None
                               and t.heading_deg is not None and t.link_quality is not None, 20)
            fields = telemetry_fields(t, link.autopilot)
            with fleet.lock:  # the simulator's thread owns the autopilot
                fleet.vehicles[0].autopilot.statustext(4, "Battery test warning")
            assert await until(lambda: any("Battery test" in x[2] for x in t.statustext_log),
                               20)
            return telemetry_fields(t, link.autopilot) | {"first": fields}
        finally:
            await link.close()

    with one_vehicle(autopilot) as (fleet, address):
        f = asyncio.run(asyncio.wait_for(run(fleet, address), 60))
    assert f["autopilot"] == autopilot
    assert 95 <= f["battery_pct"] <= 100 and 16.0 < f["battery_voltage_v"] <= 16.8
    assert f["gps_fix"] == "3D" and f["satellites"] == 14
    assert f["ekf_ok"] is True and f["ekf_flags"] & 51 == 51
    assert f["ground_speed_mps"] == pytest.approx(0.0, abs=0.05)  # on the ground
    assert 0.0 <= f["heading_deg"] < 360.0
    assert f["alt_above_home_m"] == pytest.approx(0.0, abs=0.2)
    assert 40 < f["lat_deg"] < 60 and -10 < f["lon_deg"] < 30  # the simulator's default home
    assert f["link_quality_pct"] > 95.0  # nothing lost on loopback
    warn = [s for s in f["statustext"] if "Battery test" in s["text"]]
    assert warn and warn[0]["severity"] == 4 and warn[0]["time_s"] > 1e9
    # the wire form keeps every column (the route's response model filters nothing out)
    view = VehicleView(**VehicleState("v", "connected", **f["first"]).view())
    assert view.gps_fix == "3D" and view.ekf_ok is True and view.battery_pct is not None


def test_estimator_flags_and_bad_values_read_as_an_operator_expects() -> None:
    t = Telemetry()
    assert telemetry_fields(t)["ekf_ok"] is None and telemetry_fields(t)["gps_fix"] is None
    t.ekf_flags = 1 | 2 | 4 | 8 | 16 | 32
    assert telemetry_fields(t)["ekf_ok"] is True
    t.ekf_flags |= 1024  # ArduPilot: EKF uninitialised / PX4: GPS glitch
    assert telemetry_fields(t)["ekf_ok"] is False
    t.ekf_flags = 1 | 2  # no absolute position
    assert telemetry_fields(t)["ekf_ok"] is False
    t.battery_remaining_pct, t.gps_fix_type, t.satellites = -1, 6, 255  # unknown / RTK fixed
    f = telemetry_fields(t)
    assert f["battery_pct"] is None and f["gps_fix"] == "RTK fixed" and f["satellites"] is None
    # sequence gaps: 1 frame in 10 lost brings the quality well under 100 %
    for k in range(2000):
        if k % 10 != 5:
            t.note_seq(k % 256)
    assert 85.0 < telemetry_fields(t)["link_quality_pct"] < 95.0
