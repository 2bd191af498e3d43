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

from pydantic import BaseModel, Field, SecretStr, field_validator, model_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

from mavlink_edge.heartbeat import HEARTBEAT_LOST_S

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


def read_secret_file(path: Path, what: str) -> str:
    """The first line of a secret file, stripped; ValueError naming `what` when unusable."""
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ValueError(f"{what}: cannot read {path}: {exc}") from None
    lines = text.splitlines()
    secret = lines[0].strip() if lines else ""
    if not secret:
        raise ValueError(f"{what}: {path} is empty")
    return secret


class ExecutionSettings(BaseModel):
    """The MAVLink execution's knobs a deployment sets (`GCS_*`, as part of `Settings`), declared
    once: `gcs_service.execution.ExecutionConfig` extends this model with the internal ones.
    Durations in vehicle seconds (the scaled clock), distances in metres."""

    mavlink_system_id: int = Field(255, ge=1, le=255, description="our MAVLink system id")
    setpoint_rate_hz: float = Field(20.0, ge=2.0, le=50.0)
    time_scale: float = Field(1.0, gt=0, description="vehicle clock / wall clock (simulation)")
    heartbeat_timeout_s: float = Field(HEARTBEAT_LOST_S, gt=0,
                                       description="vehicle lost after this")
    max_tracking_error_m: float = Field(3.0, gt=0, description="abort beyond this distance")
    land_at_end: bool = False
    tracking_params: bool = Field(True, description="set gcs_service.tuning's position-"
                                  "controller gains (PX4) before each take-off")
    max_approach_m: float = Field(100.0, gt=0, description="execute refuses a vehicle farther "
                                  "than this from its start (m)")
    leg_margin_m: float = Field(0.1, ge=0, le=2.0, description="the approach and return keep "
                                "radius + this from obstacles where the map allows (m)")
    yaw_mode: str = Field("none", pattern="^(none|travel|hold)$")
    global_setpoints: bool = Field(False, description="SET_POSITION_TARGET_GLOBAL_INT")
    mavlink_signing_key: SecretStr | None = None
    vehicle_offsets_ned_m: dict[str, tuple[float, float, float]] = Field(
        default_factory=dict, description="mission origin in each vehicle's local NED")


class Settings(BaseSettings, ExecutionSettings):
    """Everything the service needs; see docs/service.md for the meaning of each knob (the
    MAVLink execution's: `ExecutionSettings`)."""

    model_config = SettingsConfigDict(env_prefix="GCS_", extra="forbid")

    host: str = "127.0.0.1"
    port: int = Field(8080, ge=0, le=65535)
    data_dir: Path = Path("var")
    database_url: str = Field(
        "", description="the store: empty (SQLite in data_dir, the default), "
        "sqlite:///path (a relative path; sqlite:////abs/path) or postgresql://user@host/db "
        "(several instances on one database: a shared airspace, leases, takeover)")
    database_pool_size: int = Field(8, ge=2, description="PostgreSQL connections per instance")
    lease_s: float = Field(5.0, gt=0, description="an instance's lease on the missions it "
                           "flies (wall s): renewed every lease_s / 4; this long after its last "
                           "renewal another instance takes its flights over")

    zenoh_enabled: bool = True
    zenoh_listen: list[str] = Field(default_factory=lambda: ["tcp/127.0.0.1:7447"])
    zenoh_connect: list[str] = Field(default_factory=list)
    zenoh_prefix: str = "gcs"
    zenoh_mode: str = Field(
        "peer", pattern="^(peer|client)$", description="peer (the default: a listener of its "
        "own) or client (several stations on one Zenoh router: connect to it only, never "
        "listen; README \"Several stations\")")
    zenoh_tls_root_ca: Path | None = Field(
        None, description="PEM file of the CA that signed the Zenoh router's certificate "
        "(tls/ endpoints); with zenoh_tls_certificate too, mutual TLS: the router admits only "
        "certificates this CA signed")
    zenoh_tls_certificate: Path | None = Field(
        None, description="PEM certificate this process presents on tls/ endpoints (a "
        "router or listener: its server certificate; a client: its client certificate)")
    zenoh_tls_private_key: Path | None = Field(
        None, description="PEM private key of zenoh_tls_certificate")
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
    api_token_file: Path | None = Field(
        None, description="read api_token from this file (first line), instead of the "
        "command line, where `ps` shows it")
    planner_token: SecretStr | None = Field(
        None, description="the planner credential: remote planner nodes authenticate with it "
        "(Zenoh user 'planner'); never the API token")
    planner_token_file: Path | None = Field(None, description="read planner_token from a file")
    station_token: SecretStr | None = Field(
        None, description="the station credential on a Zenoh router (Zenoh user 'station'): "
        "the router admits stations with it; never the API or planner token")
    station_token_file: Path | None = Field(None, description="read station_token from a file")
    protect_reads: bool = Field(
        False, description="GET /v1/* need the token too (the stream also takes ?access_token=)")
    allow_remote_without_token: bool = False
    allowed_hosts: list[str] = Field(
        default_factory=list, description="Host header names accepted (DNS rebinding guard); "
        "empty: loopback names, the bind address and this machine's name; '*': any")

    max_body_bytes: int = Field(1_000_000, gt=0)
    max_queued_missions: int = Field(10_000, gt=0, description="queued missions before "
                                     "submissions are refused (503)")
    zenoh_max_inflight: int = Field(4, gt=0, description="Zenoh submissions and plan queries "
                                    "being read and validated at once; more are refused")
    max_plan_queries: int = Field(16, gt=0, description="gcs/plan queries waiting or planning "
                                  "at once; more are refused")
    plan_query_timeout_s: float = Field(
        60.0, gt=0, description="deadline of a gcs/plan query (a client's attachment "
        "`timeout_s` shortens it): past it the query is dropped, its plan stopped")
    max_vehicles: int = Field(16, gt=0)
    max_voxels: int = Field(20_000_000, gt=0)
    max_obstacles: int = Field(10_000, gt=0)

    sse_keepalive_s: float = Field(15.0, gt=0)
    sse_replay_events: int = Field(1000, ge=1, description="events kept for Last-Event-ID")
    idempotency_ttl_s: float | None = Field(
        86400.0, gt=0, description="an Idempotency-Key is reusable after this (None: never)")
    log_level: str = "info"

    execution_enabled: bool = Field(True, description="install the MAVLink execution backend")

    @field_validator("database_url")
    @classmethod
    def _check_database_url(cls, v: str) -> str:
        from gcs_service.store import parse_database_url

        parse_database_url(v, Path("var"))
        return v.strip()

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

    @model_validator(mode="after")
    def _read_token_files(self) -> Settings:
        names = ("api_token", "planner_token", "station_token")
        for name in names:
            path = getattr(self, f"{name}_file")
            if path is None:
                continue
            if getattr(self, name) is not None:
                raise ValueError(f"{name} and {name}_file are both set; choose one")
            setattr(self, name, SecretStr(read_secret_file(path, f"{name}_file")))
        for name in names:
            value = getattr(self, name)
            if value is not None and not re.fullmatch(r"[!-~]{8,}", value.get_secret_value()):
                raise ValueError(f"{name} must be at least 8 printable ASCII characters, "
                                 "without spaces")
        if self.planner_token is not None and self.api_token is not None and \
                self.planner_token.get_secret_value() == self.api_token.get_secret_value():
            raise ValueError("planner_token must differ from api_token: a planner node must "
                             "never hold the API token")
        if self.station_token is not None and self.station_secret in (self.token,
                                                                      self.planner_secret):
            raise ValueError("station_token must differ from api_token and planner_token: "
                             "who holds it may pose as a station on the router")
        return self

    @model_validator(mode="after")
    def _check_tls_files(self) -> Settings:
        if (self.zenoh_tls_certificate is None) != (self.zenoh_tls_private_key is None):
            raise ValueError("zenoh_tls_certificate and zenoh_tls_private_key go together")
        for name in ("zenoh_tls_root_ca", "zenoh_tls_certificate", "zenoh_tls_private_key"):
            path = getattr(self, name)
            if path is not None and not path.is_file():
                raise ValueError(f"{name}: {path} is not a readable file")
        return self

    @model_validator(mode="after")
    def _check_client_mode(self) -> Settings:
        if self.zenoh_mode != "client" or not self.zenoh_enabled:
            return self
        if not self.zenoh_connect:
            raise ValueError("zenoh_mode client needs zenoh_connect: the Zenoh router's "
                             "endpoint, e.g. tcp/router:7447")
        if "zenoh_listen" not in self.model_fields_set:
            self.zenoh_listen = []  # a client listens nowhere
        elif self.zenoh_listen:
            raise ValueError("zenoh_mode client does not listen (zenoh_listen "
                             f"{self.zenoh_listen}): clients and planner nodes connect to the "
                             "router")
        return self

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

    @property
    def planner_secret(self) -> str | None:
        """The planner credential in clear, or None."""
        return self.planner_token.get_secret_value() if self.planner_token else None

    @property
    def station_secret(self) -> str | None:
        """The station credential in clear, or None."""
        return self.station_token.get_secret_value() if self.station_token else None

    @property
    def zenoh_auth(self) -> bool:
        """True when the service's Zenoh listener admits only authenticated peers (user
        `client` with the API token, `planner` with the planner token): with protect_reads
        (publications are reads) or remote_planners (planners must prove who they are)."""
        return self.zenoh_enabled and (self.protect_reads or self.remote_planners)

    def host_names(self) -> list[str]:
        """Host header names the HTTP API answers to (see `allowed_hosts`)."""
        if self.allowed_hosts:
            return [h.lower() for h in self.allowed_hosts]
        names = ["localhost", "127.0.0.1", "::1", socket.gethostname().lower()]
        h = self.host.strip("[]").lower()
        if h not in ("0.0.0.0", "::", ""):
            names.append(h)
        return names

    def exposure_problem(self, role: str = "serve") -> str | None:
        """Why this configuration must not start (reachable beyond loopback without a token,
        or reads to protect without a token to protect them with). A planner node (`role`
        worker) with a planner token authenticates with it and counts as protected; a Zenoh
        router (`role` router) with any token authenticates everyone who connects."""
        if role == "router":
            if self.station_token or self.planner_token or self.token or \
                    self.allow_remote_without_token:
                return None
            exposed = [e for e in self.zenoh_listen
                       if not is_loopback_host(endpoint_host(e) or "")]
            if not exposed:
                return None
            return (f"refusing to start: the Zenoh router listens on {', '.join(exposed)} "
                    "beyond loopback and no token is set; set GCS_STATION_TOKEN, "
                    "GCS_PLANNER_TOKEN and GCS_API_TOKEN (or their --*-token-file)")
        if role == "worker":
            if self.planner_token or self.token or self.allow_remote_without_token:
                return None
            exposed = [e for e in self.zenoh_listen + self.zenoh_connect
                       if not is_loopback_host(endpoint_host(e) or "")]
            if not exposed:
                return None
            return (f"refusing to start: Zenoh {', '.join(exposed)} is beyond loopback and no "
                    "planner token is set; set GCS_PLANNER_TOKEN or --planner-token-file")
        if self.protect_reads and not self.token:
            return ("refusing to start: protect_reads (GCS_PROTECT_READS) needs an API token; "
                    "set GCS_API_TOKEN or --api-token-file")
        on_router = self.zenoh_enabled and self.zenoh_mode == "client"
        if on_router and self.zenoh_auth and not self.station_token:
            return ("refusing to start: with protect_reads or remote_planners on a Zenoh "
                    "router (zenoh_mode client) the router must know this station: set "
                    "GCS_STATION_TOKEN or --station-token-file, as on the router")
        if on_router and self.remote_planners and not self.token:
            return ("refusing to start: remote_planners needs an API token (the router "
                    "admits clients with it and planner nodes with the planner token)")
        if not on_router and self.zenoh_enabled and self.remote_planners and \
                not (self.token and self.planner_token):
            return ("refusing to start: remote_planners needs an API token and a planner "
                    "token (GCS_PLANNER_TOKEN or --planner-token-file): planner nodes prove "
                    "who they are with the planner token, never with the API token")
        if self.zenoh_auth and self.zenoh_connect and not on_router:
            return ("refusing to start: with protect_reads or remote_planners the service "
                    "authenticates the Zenoh peers that connect to its own listener, but peers "
                    f"behind {', '.join(self.zenoh_connect)} would not be; drop "
                    "--zenoh-connect and let clients and planners connect to --zenoh-listen, "
                    "or connect to an authenticating Zenoh router with --zenoh-mode client and "
                    "a station token (README \"Several stations\")")
        if self.token or self.allow_remote_without_token:
            return None
        exposed = [] if is_loopback_host(self.host) else [f"HTTP host {self.host}"]
        if self.zenoh_enabled:
            exposed += [f"Zenoh listen {e}" for e in self.zenoh_listen
                        if not is_loopback_host(endpoint_host(e) or "")]
            exposed += [f"Zenoh connect {e}" for e in self.zenoh_connect
                        if not is_loopback_host(endpoint_host(e) or "")]
        if not exposed:
            return None
        return (f"refusing to start: {', '.join(exposed)} is reachable beyond loopback and no API "
                "token is set; set GCS_API_TOKEN (or --api-token-file) or pass "
                "--allow-remote-without-token")
