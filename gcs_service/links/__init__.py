"""Vehicle links: the `VehicleLink` interface and its pymavlink and MAVSDK implementations.

`make_link` picks the implementation from the mission's link url (CONTRACTS §1 ``link``):
pymavlink syntax (``udpout:H:P``, ``udpin:H:P``) → `MavlinkLink`; MAVSDK syntax with ``://``
(``udpout://H:P``, ``udpin://H:P``) → `MavsdkLink`.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from gcs_service.links.base import (
    Clock,
    CommandRefusedError,
    LinkError,
    ParamError,
    Telemetry,
    VehicleLink,
)
from gcs_service.links.flavours import ArduPilotFlavour, Flavour, Px4Flavour, flavour_for
from planning_core.mission import LinkSpec

__all__ = ["ArduPilotFlavour", "Clock", "CommandRefusedError", "Flavour", "LinkError",
           "ParamError", "Px4Flavour", "Telemetry", "VehicleLink", "flavour_for", "make_link"]


def make_link(vehicle_id: str, link: LinkSpec | Mapping[str, Any], clock: Clock, *,
              gcs_system_id: int = 255, signing_secret: str | None = None,
              accept_unsigned: bool = False) -> VehicleLink:
    """A link for one mission vehicle's parsed `LinkSpec` (or its document form
    ``{"url", "system_id", "autopilot"}``).

    With a ``signing_secret``, incoming frames must carry a valid signature (unsigned ones only
    with ``accept_unsigned``)."""
    if not isinstance(link, LinkSpec):
        link = LinkSpec(str(link["url"]), int(link.get("system_id", 1)),
                        str(link.get("autopilot", "px4")))
    url, sysid = link.url, link.system_id
    autopilot = flavour_for(link.autopilot)
    if "://" in url:
        from gcs_service.links.mavsdk import MavsdkLink
        if signing_secret:
            raise ValueError(f"{vehicle_id}: MAVLink signing is only supported on pymavlink links")
        return MavsdkLink(vehicle_id, url, sysid, autopilot, clock, gcs_system_id=gcs_system_id)
    from gcs_service.links.mavlink import MavlinkLink
    return MavlinkLink(vehicle_id, url, sysid, autopilot, clock, gcs_system_id=gcs_system_id,
                       signing_secret=signing_secret, accept_unsigned=accept_unsigned)
