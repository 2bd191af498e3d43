"""The heartbeat timing both ends of a link agree on (MAVLink's own convention): a HEARTBEAT
every `HEARTBEAT_PERIOD_S`, the peer taken for lost after `HEARTBEAT_LOST_S` without one
(seconds of the side's own clock: vehicle seconds on the ground station's scaled clock)."""

from __future__ import annotations

HEARTBEAT_PERIOD_S = 1.0
HEARTBEAT_LOST_S = 3.0  # three missed heartbeats
