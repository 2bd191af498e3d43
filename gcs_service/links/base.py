"""The `VehicleLink` interface (with the clock, the telemetry record and the errors it uses,
re-exported from `telemetry` and `errors`).

Mode numbers and names, hold/take-off/land semantics and frames are the flavour's
(`gcs_service.links.flavours`); `streams.wait_ready` waits for what a link needs.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Protocol, runtime_checkable

from gcs_service.links.errors import CommandRefusedError, LinkError, ParamError
from gcs_service.links.telemetry import Clock, Telemetry
from gcs_service.setpoints import Setpoint
from mavlink_edge import heartbeat
from planning_core.geodesy import Geodetic

if TYPE_CHECKING:
    from gcs_service.links.flavours import Flavour

HEARTBEAT_PERIOD_S = heartbeat.HEARTBEAT_PERIOD_S  # both ends' (mavlink_edge.heartbeat)
LOST_AFTER_S = heartbeat.HEARTBEAT_LOST_S
KEEP_SETPOINT_HZ = 10.0  # a held target's re-send rate (PX4 OFFBOARD needs > 2 Hz)

__all__ = ["HEARTBEAT_PERIOD_S", "KEEP_SETPOINT_HZ", "LOST_AFTER_S", "Clock",
           "CommandRefusedError", "LinkError", "ParamError", "Telemetry", "VehicleLink"]


@runtime_checkable
class VehicleLink(Protocol):
    """One vehicle endpoint: every method the execution calls. Commands retry until
    acknowledged and raise `CommandRefusedError`; modes, hold and frames follow ``flavour``.

    Setpoints are in the vehicle's local NED (`gcs_service.setpoints.Setpoint`); the link may
    send them as SET_POSITION_TARGET_LOCAL_NED or GLOBAL_INT (`use_global_setpoints`).
    """

    vehicle_id: str
    autopilot: str  # the flavour's name, "px4" or "ardupilot"
    flavour: Flavour
    system_id: int
    telemetry: Telemetry
    clock: Clock

    async def open(self) -> None:
        """Open the endpoint, start the GCS heartbeat and the telemetry requests."""
        ...

    async def connect(self, timeout_s: float) -> None:
        """`open`, then wait (clock seconds) for a heartbeat and every required message
        (LOCAL_POSITION_NED, GPS_GLOBAL_ORIGIN); `LinkError` naming what never came."""
        ...

    async def close(self) -> None:
        """Stop everything and release the endpoint; idempotent."""
        ...

    def connected(self) -> bool:
        """True while a heartbeat was heard within the loss timeout (3 s)."""
        ...

    def missing_streams(self) -> list[str]:
        """Requested messages that have not come or stopped coming, with how they were asked."""
        ...

    def link_report(self) -> dict:
        """Counters for the registry: frames, dropped frames (signatures), stream requests."""
        ...

    async def request_message(self, msg_id: int) -> None:
        """MAV_CMD_REQUEST_MESSAGE (e.g. 49 GPS_GLOBAL_ORIGIN)."""
        ...

    async def get_param(self, name: str) -> float:
        """A firmware parameter's value (PARAM_REQUEST_READ → PARAM_VALUE; integers as their
        value); `ParamError` naming it when the vehicle does not answer."""
        ...

    async def set_param(self, name: str, value: float) -> None:
        """Set a firmware parameter (PARAM_SET in its own type) and confirm it by the
        PARAM_VALUE echo; `ParamError` naming it when unknown, unanswered or not taken."""
        ...

    async def arm(self) -> None:
        """Arm the motors."""
        ...

    async def takeoff(self, alt_amsl_m: float, alt_rel_home_m: float) -> None:
        """NAV_TAKEOFF to the altitude (param 7 as the flavour wants it)."""
        ...

    async def set_mode(self, mode: str) -> None:
        """A flavour mode key ("offboard", "hold", "guided", "brake", "land", "rtl", …)."""
        ...

    async def hold(self, sp: Setpoint | None) -> str | None:
        """Hold position without a pilot at ``sp`` (None: where it is), the flavour's way;
        the mode key it holds in (`Flavour.hold`)."""
        ...

    async def land(self) -> None:
        """Land where it is."""
        ...

    async def return_home(self) -> None:
        """The autopilot's own return to launch (RTL); the service's planned return leg is the
        execution's, this is the firmware's fallback."""
        ...

    async def send_setpoint(self, sp: Setpoint) -> None:
        """Send one position/velocity/acceleration target."""
        ...

    def send_setpoint_nowait(self, sp: Setpoint) -> None:
        """Queue one target without waiting (the streaming loop's path)."""
        ...

    def use_global_setpoints(self, mission_origin: Geodetic | None) -> None:
        """Send setpoints as GLOBAL_INT from ``mission_origin`` (None: LOCAL_NED)."""
        ...

    def keep_setpoint(self, sp: Setpoint) -> None:
        """Keep re-sending ``sp`` (`KEEP_SETPOINT_HZ`, clock) until the next setpoint sent,
        mode change or close: the PX4 flavour's hold in OFFBOARD."""
        ...
