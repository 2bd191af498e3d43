"""The execution's configuration: `ExecutionConfig` — the knobs a deployment sets
(`gcs_service.settings.ExecutionSettings`, declared once there) and the internal ones; and
the words a request may use (`AFTER`, `LAUNCH`)."""

from __future__ import annotations

from pydantic import ConfigDict, SecretStr

from gcs_service.pilot import PilotConfig
from gcs_service.settings import ExecutionSettings, Settings

AFTER = ("hold", "land", "return")
LAUNCH = ("now", "earliest")


class ExecutionConfig(ExecutionSettings):
    """Execution knobs; durations in vehicle seconds (the scaled clock), distances in metres.
    The settable ones come from `ExecutionSettings` (same names, same defaults)."""

    model_config = ConfigDict(extra="forbid")

    start_tolerance_m: float = 0.3
    start_lead_s: float = 1.0
    prestream_s: float = 1.5
    settle_s: float = 1.0
    connect_timeout_s: float = 30.0
    step_timeout_s: float = 40.0
    land_timeout_s: float = 120.0
    stall_grace_s: float = 0.3  # a stream stall up to this long does not pause the timeline
    climb_budget_s: float = 45.0  # reserved for arming and take-off before the approach
    earliest_step_s: float = 1.0
    earliest_horizon_s: float = 600.0
    instance: str = ""  # this service instance (its reservations' owner)
    telemetry_rate_hz: float = 5.0
    setpoint_publish_hz: float = 5.0

    @classmethod
    def from_settings(cls, s: Settings) -> ExecutionConfig:
        """From the service's settings: every `ExecutionSettings` field, and the instance."""
        return cls(**{name: getattr(s, name) for name in ExecutionSettings.model_fields},
                   instance=s.instance)

    @property
    def signing_secret(self) -> str | None:
        """The MAVLink 2 signing secret in clear (None: unsigned links)."""
        key: SecretStr | None = self.mavlink_signing_key
        return None if key is None else key.get_secret_value()

    def pilot(self) -> PilotConfig:
        """The pilot steps' share of the knobs (`gcs_service.pilot`)."""
        return PilotConfig(self.start_tolerance_m, self.prestream_s, self.connect_timeout_s,
                           self.step_timeout_s, self.land_timeout_s, self.tracking_params)
