"""Wire models (what the HTTP API and Zenoh carry) and their converters to planning_core types.

Mission documents are validated by `planning_core.mission.parse_mission`, the authority on the
mission schema (it names the field at fault); this module adds what only the service cares about:
the JSON decoding, the size limits, and refusing server-side file paths.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from gcs_service.errors import ServiceError
from gcs_service.settings import Settings
from planning_core.mission import Mission, parse_mission

MissionStatusName = Literal[
    "queued", "planning", "planned", "failed", "executing", "completed", "aborted",
    "interrupted", "returning", "landing", "landed"
]
ACTIVE_STATUSES = ("queued", "planning")


class ErrorDetail(BaseModel):
    """What went wrong and where."""

    field: str | None = Field(None, description="the field at fault, e.g. vehicles[1].goal")
    message: str


class ErrorResponse(BaseModel):
    """The one error shape of the service."""

    error: ErrorDetail


class MissionAccepted(BaseModel):
    """Answer to a submission: the mission id and its current status."""

    id: str
    status: MissionStatusName


class MissionView(BaseModel):
    """A mission's state as `GET /v1/missions/{id}` shows it."""

    id: str
    name: str
    status: MissionStatusName
    source: str = Field(description="http or zenoh")
    created_at: float = Field(description="UNIX time, seconds")
    updated_at: float = Field(description="UNIX time, seconds")
    attempts: int = Field(description="planning attempts started (restarts re-queue)")
    error: ErrorDetail | None = None
    metrics: dict | None = Field(None, description="plan summary: feasible, conflict_free, "
                                 "runtime_s, per-vehicle metrics")


class MissionList(BaseModel):
    """Missions, newest first."""

    missions: list[MissionView]


class VehicleView(BaseModel):
    """A vehicle known to the service's link registry."""

    id: str
    link_state: str
    heartbeat_age_s: float | None = None
    mode: str | None = None
    armed: bool | None = None
    position_enu_m: list[float] | None = None
    signing: dict[str, int] | None = Field(
        None, description="with a MAVLink signing key: incoming frames dropped, "
        "{unsigned_dropped, bad_signature_dropped}")
    missing_streams: list[str] = Field(
        default_factory=list, description="requested telemetry that has not come (or stopped)")


class VehicleList(BaseModel):
    """Every vehicle the service has a link to (empty until links are configured)."""

    vehicles: list[VehicleView]


class ExecuteRequest(BaseModel):
    """Optional body of `POST /v1/missions/{id}/execute`."""

    model_config = ConfigDict(extra="forbid")

    launch: Literal["now", "earliest"] = Field(
        "now", description="now: refused (409) if the airspace is reserved; earliest: delayed "
        "to the earliest start at which every leg is separated from every reservation")
    after: Literal["hold", "land", "return"] | None = Field(
        None, description="after the mission: hold at the goals (default), land there, or "
        "return to the take-off points on a planned leg and land")


class ReturnRequest(BaseModel):
    """Optional body of `POST /v1/missions/{id}/return`."""

    model_config = ConfigDict(extra="forbid")

    launch: Literal["now", "earliest"] = "now"


class Health(BaseModel):
    """Liveness or readiness, with the state of each component."""

    status: Literal["ok", "unavailable"]
    checks: dict[str, bool] = Field(default_factory=dict)
    workers: int = 0


# ----------------------------------------------------------------- converters


@dataclass(frozen=True)
class ValidatedMission:
    """A submission that passed validation: the document, its digest and the parsed mission."""

    document: dict
    digest: str
    mission: Mission


def _no_duplicate_keys(pairs: list[tuple[str, Any]]) -> dict:
    out: dict[str, Any] = {}
    for k, v in pairs:
        if k in out:
            raise ServiceError(422, f"duplicate key {k!r} in a JSON object", k)
        out[k] = v
    return out


def decode_json_object(raw: bytes, what: str = "body") -> dict:
    """Decode UTF-8 JSON holding an object; malformed input raises ServiceError(400).

    NaN and Infinity tokens decode to floats so that validation can name the field they sit in.
    """
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        msg = f"not UTF-8 text ({exc.reason} at byte {exc.start})"
        raise ServiceError(400, msg, what) from None
    if not text.strip():
        raise ServiceError(400, "empty; expected a JSON object (a mission document)", what)
    try:
        doc = json.loads(text, object_pairs_hook=_no_duplicate_keys)
    except json.JSONDecodeError as exc:
        raise ServiceError(400, f"malformed JSON: {exc.msg} at line {exc.lineno} column "
                           f"{exc.colno}", what) from None
    except RecursionError:
        raise ServiceError(400, "malformed JSON: nested too deeply", what) from None
    if not isinstance(doc, dict):
        raise ServiceError(422, f"expected a JSON object, got {type(doc).__name__}", what)
    return doc


def canonical_digest(doc: dict) -> str:
    """SHA-256 of the canonical JSON form (sorted keys): the identity of a submission body."""
    text = json.dumps(doc, sort_keys=True, separators=(",", ":"), allow_nan=True)
    return hashlib.sha256(text.encode()).hexdigest()


def _check_limits_before_parse(doc: dict, settings: Settings) -> None:
    vehicles = doc.get("vehicles")
    if isinstance(vehicles, list) and len(vehicles) > settings.max_vehicles:
        raise ServiceError(422, f"{len(vehicles)} vehicles exceed the limit of "
                           f"{settings.max_vehicles} (setting max_vehicles)", "vehicles")
    mp = doc.get("map")
    if not isinstance(mp, dict):
        return
    obstacles = mp.get("obstacles")
    if isinstance(obstacles, list) and len(obstacles) > settings.max_obstacles:
        raise ServiceError(422, f"{len(obstacles)} obstacles exceed the limit of "
                           f"{settings.max_obstacles} (setting max_obstacles)", "map.obstacles")
    pc = mp.get("point_cloud")
    if isinstance(pc, dict) and "path" in pc:
        raise ServiceError(422, "file paths are not accepted by the service; send the points "
                           "inline as map.point_cloud.points", "map.point_cloud.path")


def voxel_count(mission: Mission) -> int:
    """Voxels of the occupancy grid: prod(ceil((max - min) / resolution_m)) over x, y, z."""
    b = mission.map.bounds
    n = 1
    for lo, hi in zip(b.min_m, b.max_m, strict=True):
        n *= max(1, math.ceil((hi - lo) / mission.map.resolution_m - 1e-9))
    return n


def validate_mission_document(doc: dict, settings: Settings) -> ValidatedMission:
    """Validate a mission document against the schema and the service limits.

    Raises ServiceError(422) naming the field (planning_core's MissionError becomes one).
    """
    from gcs_service.errors import to_service_error
    from planning_core.errors import PlanningError

    _check_limits_before_parse(doc, settings)
    try:
        mission = parse_mission(doc, base_dir=None)
    except PlanningError as exc:
        raise to_service_error(exc) from None
    voxels = voxel_count(mission)
    if voxels > settings.max_voxels:
        raise ServiceError(422, f"map.bounds at map.resolution_m = {mission.map.resolution_m:g} "
                           f"give {voxels} voxels, above the limit of {settings.max_voxels} "
                           "(setting max_voxels); coarsen the resolution or shrink the bounds",
                           "map.resolution_m")
    return ValidatedMission(doc, canonical_digest(doc), mission)
