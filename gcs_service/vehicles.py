"""Extension points for vehicle execution: the link registry and the `ExecutionBackend` protocol.

The MAVLink side (gcs_service/links/, execution.py, setpoints.py) plugs in here: it registers
vehicles in `VehicleRegistry` (shown by `GET /v1/vehicles`, and its changes are pushed on the
live stream) and provides an `ExecutionBackend` that the execute/abort routes call. Until one is
installed on `app.state.execution`, those routes answer 409.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import TYPE_CHECKING, Protocol, runtime_checkable

if TYPE_CHECKING:
    from gcs_service.authority import CertifiedPlan


@dataclass(frozen=True)
class VehicleState:
    """What the service knows of one vehicle; positions in metres, local ENU."""

    id: str
    link_state: str = "unknown"  # "connected", "lost", "unknown"
    last_heartbeat_monotonic: float | None = None
    mode: str | None = None
    armed: bool | None = None
    position_enu_m: tuple[float, float, float] | None = None
    #: with a MAVLink signing key: incoming frames dropped for no or a wrong signature
    #: ``{"unsigned_dropped": n, "bad_signature_dropped": m}``; None when the link is unsigned
    signing: dict[str, int] | None = None
    #: requested telemetry that has not come (or stopped), e.g. ("EXTENDED_SYS_STATE",)
    missing_streams: tuple[str, ...] = ()

    def view(self, now_monotonic: float | None = None) -> dict:
        """The wire form, with the heartbeat age in seconds."""
        now = time.monotonic() if now_monotonic is None else now_monotonic
        d = asdict(self)
        last = d.pop("last_heartbeat_monotonic")
        d["heartbeat_age_s"] = None if last is None else max(0.0, now - last)
        d["position_enu_m"] = list(self.position_enu_m) if self.position_enu_m else None
        d["signing"] = dict(self.signing) if self.signing is not None else None
        d["missing_streams"] = list(self.missing_streams)
        return d


@dataclass
class VehicleRegistry:
    """Vehicles by id; `listeners` are called with each updated state (e.g. the live stream)."""

    vehicles: dict[str, VehicleState] = field(default_factory=dict)
    listeners: list[Callable[[VehicleState], None]] = field(default_factory=list)

    def update(self, state: VehicleState) -> None:
        """Insert or replace a vehicle's state and notify the listeners."""
        self.vehicles[state.id] = state
        for fn in list(self.listeners):
            fn(state)

    def remove(self, vehicle_id: str) -> None:
        """Forget a vehicle."""
        self.vehicles.pop(vehicle_id, None)

    def views(self) -> list[dict]:
        """Every vehicle's wire form, sorted by id."""
        now = time.monotonic()
        return [self.vehicles[k].view(now) for k in sorted(self.vehicles)]


@runtime_checkable
class ExecutionBackend(Protocol):
    """Streams a planned mission to its vehicles. Implementations raise ServiceError to refuse.

    `execute` returns once the whole flight is certified and reserved (status `executing`);
    `abort` returns once every vehicle was told to hold position; `land` and `return_home`
    once the leg is certified (and, for the return, reserved).
    """

    async def execute(self, plan: CertifiedPlan, *, launch: str = "now",
                      after: str | None = None) -> None:
        """Certify take-off, approach and mission of a plan the gate certified, from where the
        vehicles are; fly them."""
        ...

    async def abort(self, mission_id: str) -> None:
        """Make every vehicle of the mission hold position now."""
        ...

    async def land(self, mission_id: str) -> None:
        """Land every vehicle of a mission that is not flying, where it is."""
        ...

    async def return_home(self, mission_id: str, *, launch: str = "now") -> None:
        """Fly every vehicle back to its take-off point on a certified leg, then land it."""
        ...

    async def recover(self) -> list[str]:
        """At start: hold every vehicle of a mission left executing; mark it interrupted."""
        ...
