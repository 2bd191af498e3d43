"""Service settings (pydantic-settings, environment prefix `GCS_`); every knob has a safe default.

Settings are built by the command line or by the caller of `create_app(settings)`, never at
import time. Lists (`zenoh_listen`, `zenoh_connect`) read from the environment as JSON arrays,
e.g. `GCS_ZENOH_CONNECT='["tcp/zenohd:7447"]'`.
"""

from __future__ import annotations

import ipaddress
import os
import re
import socket
from pathlib import Path

from pydantic import Field, SecretStr, field_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

_ENDPOINT_RE = re.compile(r"^(tcp|udp|tls|quic|ws)/(\[[^\]]+\]|[^:/]+):(\d+)$")


def _default_instance() -> str:
    """A name for this process on the Zenoh network: host name and process id."""
    host = re.sub(r"[^A-Za-z0-9_-]", "-", socket.gethostname()) or "host"
    return f"{host}-{os.getpid()}"


def is_loopback_host(host: str) -> bool:
    """True for `localhost`, 127.0.0.0/8 and ::1; False for anything else (0.0.0.0 included)."""
    h = host.strip("[]")
    if h == "localhost":
        return True
    try:
        return ipaddress.ip_address(h).is_loopback
    except ValueError:
        return False


def endpoint_host(endpoint: str) -> str | None:
    """The host part of a Zenoh locator such as `tcp/127.0.0.1:7447`, or None if unparseable."""
    m = _ENDPOINT_RE.match(endpoint)
    return m.group(2) if m else None


class Settings(BaseSettings):
    """Everything the service needs; see docs/service.md for the meaning of each knob."""

    model_config = SettingsConfigDict(env_prefix="GCS_", extra="forbid")

    host: str = "127.0.0.1"
    port: int = Field(8080, ge=0, le=65535)
    data_dir: Path = Path("var")

    zenoh_enabled: bool = True
    zenoh_listen: list[str] = Field(default_factory=lambda: ["tcp/127.0.0.1:7447"])
    zenoh_connect: list[str] = Field(default_factory=list)
    zenoh_prefix: str = "gcs"
    instance: str = Field(default_factory=_default_instance)

    workers: int = Field(0, ge=0, description="planner processes; 0 = one per CPU core")
    plan_timeout_s: float = Field(120.0, gt=0, description="wall-time limit of one plan")
    warmup: bool = Field(True, description="plan a tiny mission in each worker at start")
    planner_function: str = Field(
        "gcs_service.jobs:plan_job",
        description="`module:function` run in the workers (tests inject faults through it)",
    )
    max_attempts: int = Field(3, ge=1, description="interrupted plans before a mission fails")
    remote_planners: bool = Field(
        False, description="also send stored missions to the planner nodes seen over Zenoh")

    api_token: SecretStr | None = None
    protect_reads: bool = Field(
        False, description="GET /v1/* need the token too (the stream also takes ?access_token=)")
    allow_remote_without_token: bool = False

    max_body_bytes: int = Field(1_000_000, gt=0)
    max_vehicles: int = Field(16, gt=0)
    max_voxels: int = Field(20_000_000, gt=0)
    max_obstacles: int = Field(10_000, gt=0)

    sse_keepalive_s: float = Field(15.0, gt=0)
    sse_replay_events: int = Field(1000, ge=1, description="events kept for Last-Event-ID")
    idempotency_ttl_s: float | None = Field(
        86400.0, gt=0, description="an Idempotency-Key is reusable after this (None: never)")
    log_level: str = "info"

    # MAVLink execution (gcs_service/execution.py); durations in vehicle seconds
    execution_enabled: bool = Field(True, description="install the MAVLink execution backend")
    mavlink_system_id: int = Field(255, ge=1, le=255, description="our MAVLink system id")
    setpoint_rate_hz: float = Field(20.0, ge=2.0, le=50.0)
    time_scale: float = Field(1.0, gt=0, description="vehicle clock / wall clock (simulation)")
    heartbeat_timeout_s: float = Field(3.0, gt=0, description="vehicle lost after this")
    max_tracking_error_m: float = Field(3.0, gt=0, description="abort beyond this distance")
    land_at_end: bool = False
    max_approach_m: float = Field(100.0, gt=0, description="execute refuses a vehicle farther "
                                  "than this from its start (m)")
    yaw_mode: str = Field("none", pattern="^(none|travel|hold)$")
    global_setpoints: bool = Field(False, description="SET_POSITION_TARGET_GLOBAL_INT")
    mavlink_signing_key: SecretStr | None = None
    vehicle_offsets_ned_m: dict[str, tuple[float, float, float]] = Field(
        default_factory=dict, description="mission origin in each vehicle's local NED")

    @field_validator("zenoh_prefix")
    @classmethod
    def _check_prefix(cls, v: str) -> str:
        if not re.fullmatch(r"[A-Za-z0-9_-]+(/[A-Za-z0-9_-]+)*", v):
            raise ValueError("must be a plain key expression such as 'gcs' or 'site/gcs'")
        return v

    @field_validator("instance")
    @classmethod
    def _check_instance(cls, v: str) -> str:
        if not re.fullmatch(r"[A-Za-z0-9_-]+", v):
            raise ValueError("must contain only letters, digits, '_' and '-'")
        return v

    @field_validator("zenoh_listen", "zenoh_connect")
    @classmethod
    def _check_endpoints(cls, v: list[str]) -> list[str]:
        for e in v:
            if endpoint_host(e) is None:
                raise ValueError(f"{e!r} is not a locator like 'tcp/127.0.0.1:7447'")
        return v

    @property
    def worker_count(self) -> int:
        """Planner processes to run: `workers`, or the number of usable cores."""
        if self.workers:
            return self.workers
        try:
            return max(1, len(os.sched_getaffinity(0)))
        except AttributeError:  # pragma: no cover - non-Linux
            return max(1, os.cpu_count() or 1)

    @property
    def token(self) -> str | None:
        """The API token in clear, or None when auth is off."""
        return self.api_token.get_secret_value() if self.api_token else None

    def exposure_problem(self) -> str | None:
        """Why this configuration must not start (reachable beyond loopback without a token,
        or reads to protect without a token to protect them with)."""
        if self.protect_reads and not self.token:
            return ("refusing to start: protect_reads (GCS_PROTECT_READS) needs an API token; "
                    "set --api-token (GCS_API_TOKEN)")
        if self.token or self.allow_remote_without_token:
            return None
        exposed = [] if is_loopback_host(self.host) else [f"HTTP host {self.host}"]
        if self.zenoh_enabled:
            exposed += [f"Zenoh listen {e}" for e in self.zenoh_listen
                        if not is_loopback_host(endpoint_host(e) or "")]
        if not exposed:
            return None
        return (f"refusing to start: {', '.join(exposed)} is reachable beyond loopback and no API "
                "token is set; set --api-token (GCS_API_TOKEN) or pass "
                "--allow-remote-without-token")
