"""How still PX4 SITL (SIH) hovers in a pilotless hold: OFFBOARD on a kept target with PX4's
default position-controller gains, then with `gcs_service.tuning`'s, then PX4's own Hold.

One vehicle (a `FirmwareFleet` of one, home 48.1351, 11.582, 520 m), a pymavlink link: take-off
to 2.5 m, OFFBOARD on a target kept at 10 Hz (`VehicleLink.keep_setpoint`); for each setting 5 s
to settle and a 20 s window of the firmware's own positions (the observer link): largest 3-D and
vertical distance from the window's first sample, vertical peak-to-peak, largest horizontal
distance from the window's mean (m). One JSON object on stdout, with the machine and the load.

Usage: .venv/bin/python bench/bench_px4_hold.py
"""

from __future__ import annotations

import asyncio
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from _machine import machine  # noqa: E402

from gcs_service.links import Clock  # noqa: E402
from gcs_service.links.mavlink import MavlinkLink  # noqa: E402
from gcs_service.setpoints import VehicleFrame, hold_setpoint  # noqa: E402
from gcs_service.tuning import TRACKING_PARAMS  # noqa: E402
from sim_bridge.firmware import FirmwareFleet, Home  # noqa: E402
from sim_bridge.observer import FirmwareObserver  # noqa: E402

PX4_DEFAULTS = {"MPC_XY_P": 0.95, "MPC_XY_VEL_P_ACC": 1.8, "MPC_XY_VEL_I_ACC": 0.4,
                "MPC_Z_P": 1.0, "MPC_Z_VEL_P_ACC": 4.0, "MPC_Z_VEL_I_ACC": 2.0}
WINDOW_S = 20.0


def spread(obs: FirmwareObserver, t0: float, t1: float) -> dict:
    """Hold figures of the positions received in [t0, t1] (m)."""
    a = obs.track_array(t0)
    p = a[a[:, 0] <= t1, 2:5]
    return {"d3_from_first_m": round(float(np.linalg.norm(p - p[0], axis=1).max()), 3),
            "dz_from_first_m": round(float(np.abs(p[:, 2] - p[0, 2]).max()), 3),
            "z_peak_to_peak_m": round(float(p[:, 2].max() - p[:, 2].min()), 3),
            "xy_from_mean_m": round(float(np.linalg.norm(p[:, :2] - p[:, :2].mean(0),
                                                         axis=1).max()), 3)}


async def measure(fleet: FirmwareFleet) -> dict:
    """Take off, hold in OFFBOARD with both gain sets, then in Hold; land."""
    obs = fleet.observers[0]
    link = MavlinkLink("uav", fleet.vehicles[0].link_url(), 1, "px4", Clock())
    await link.connect(30)
    tel = link.telemetry
    assert tel.origin is not None
    sp = hold_setpoint(VehicleFrame(), [0.0, 0.0, 2.5])
    out: dict = {}
    try:
        await link.arm()
        await link.takeoff(tel.origin.alt_m + 2.5, 2.5)
        await asyncio.sleep(8)
        for _ in range(30):
            link.send_setpoint_nowait(sp)
            await asyncio.sleep(0.05)
        await link.set_mode("offboard")
        link.keep_setpoint(sp)
        for name, gains in (("offboard_px4_defaults", PX4_DEFAULTS),
                            ("offboard_tracking_params", TRACKING_PARAMS["px4"])):
            for k, v in gains.items():
                await link.set_param(k, v)
            await asyncio.sleep(5)
            t0 = time.monotonic()
            await asyncio.sleep(WINDOW_S)
            out[name] = spread(obs, t0, time.monotonic())
            print(f"[bench-px4-hold] {name}: {out[name]}", file=sys.stderr, flush=True)
        await link.set_mode("hold")
        await asyncio.sleep(5)
        t0 = time.monotonic()
        await asyncio.sleep(WINDOW_S)
        out["px4_hold_tracking_params"] = spread(obs, t0, time.monotonic())
    finally:
        await link.set_mode("land")
        await asyncio.sleep(8)
        await link.close()
    return out


def main() -> int:
    with FirmwareFleet("px4", [Home(48.1351, 11.582, 520.0)]) as fleet:
        fleet.wait_ready(120)
        out = asyncio.run(measure(fleet))
    print(json.dumps({**out, "window_s": WINDOW_S, "machine": machine(),
                      "load_1min": round(os.getloadavg()[0], 2)}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
