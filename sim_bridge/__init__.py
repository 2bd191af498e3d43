"""sim_bridge: simulated MAVLink 2 autopilots (PX4 and ArduPilot flavours) on loopback UDP.

In-process use (tests, end-to-end runs)::

    from sim_bridge import Fleet
    with Fleet(3, base_port=0, autopilot=["px4", "px4", "ardupilot"], time_scale=2.0) as fleet:
        port = fleet.ports[0]             # pymavlink: udpout:127.0.0.1:<port>
        fleet.vehicles[0].state.mode      # thread-safe snapshot

Command line: ``python -m sim_bridge fleet --vehicles N`` (see ``--help``). It speaks only
MAVLink; it imports nothing from the ground-station packages.

Real firmware: `sim_bridge.firmware.FirmwareFleet` (``python -m sim_bridge fleet --firmware
ardupilot|px4``) runs real ArduCopter / PX4 SITL processes instead, each watched over a second
MAVLink link by `sim_bridge.observer.FirmwareObserver`; `sim_bridge.tracks` compares their own
positions with a plan.
"""

from .autopilot import AutopilotOptions, AutopilotSnapshot, Geodetic, signing_key
from .dynamics import FleetDynamics, QuadParams
from .flavours import (
    COPTER_GUIDED,
    COPTER_LAND,
    PX4_HOLD,
    PX4_LAND,
    PX4_OFFBOARD,
    PX4_TAKEOFF,
    px4_custom_mode,
)
from .fleet import DEFAULT_REF, Fleet, Vehicle

__all__ = [
    "COPTER_GUIDED",
    "COPTER_LAND",
    "DEFAULT_REF",
    "PX4_HOLD",
    "PX4_LAND",
    "PX4_OFFBOARD",
    "PX4_TAKEOFF",
    "AutopilotOptions",
    "AutopilotSnapshot",
    "Fleet",
    "FleetDynamics",
    "Geodetic",
    "QuadParams",
    "Vehicle",
    "px4_custom_mode",
    "signing_key",
]
