"""The emulated autopilot's options (timing in simulated seconds, signing): one frozen record
shared by the autopilot and its seams (parameters, setpoints, telemetry)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class AutopilotOptions:
    """Timing behaviour (simulated seconds) of the emulated autopilot."""

    ekf_init_s: float = 1.0  # no position, no arming, no position modes before this
    offboard_min_stream_s: float = 1.0  # PX4: setpoints must stream this long before OFFBOARD
    offboard_min_rate_hz: float = 2.0  # PX4: ... with no gap longer than 1 / this
    offboard_loss_s: float = 1.0  # PX4 COM_OF_LOSS_T: then HOLD
    guided_timeout_s: float = 3.0  # ArduPilot GUID_TIMEOUT (velocity/acceleration targets only)
    disarm_preflight_s: float | None = 10.0  # armed on the ground, never took off
    disarm_land_s: float = 2.0  # landed after a flight
    takeoff_alt_m: float = 2.5  # PX4 MIS_TAKEOFF_ALT when NAV_TAKEOFF gives no altitude
    #: MAVLink 2 signing (32-byte key, `signing_key`): outgoing frames signed, incoming ones
    #: verified — an unsigned or wrongly signed frame is dropped (counted in stats
    #: "rejected_signature") unless `accept_unsigned` lets unsigned ones through
    signing_key: bytes | None = None
    accept_unsigned: bool = False
