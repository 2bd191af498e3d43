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
#: statuses in which DELETE /v1/missions/{id} is refused (409)
UNDELETABLE_STATUSES = ("planning", "executing", "returning", "landing")
#: integers longer than this (digits) are refused at decoding, naming their field; Python's own
#: limit (4300 digits) would raise a bare ValueError, and anything past ~308 digits is no float
MAX_INT_DIGITS = 300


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
    owner: str | None = Field(None, description="the service instance planning or flying it "
                              "(several instances on one database)")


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
    autopilot: str | None = Field(None, description="the link's flavour: px4 or ardupilot")
    battery_pct: int | None = Field(None, description="SYS_STATUS battery remaining (%)")
    battery_voltage_v: float | None = None
    gps_fix: str | None = Field(None, description="GPS_RAW_INT fix type, e.g. 3D, RTK fixed")
    satellites: int | None = None
    ekf_ok: bool | None = Field(
        None, description="the estimator (EKF_STATUS_REPORT / ESTIMATOR_STATUS) reports "
        "attitude, velocity and absolute position valid, and no glitch")
    ekf_flags: int | None = None
    ground_speed_mps: float | None = None
    heading_deg: float | None = Field(None, description="0 = north, clockwise")
    alt_above_home_m: float | None = None
    lat_deg: float | None = None
    lon_deg: float | None = None
    link_quality_pct: float | None = Field(
        None, description="share of the autopilot's frames received (MAVLink sequence gaps)")
    statustext: list[dict] = Field(
        default_factory=list, description="latest STATUSTEXT: {time_s (unix), severity "
        "(MAV_SEVERITY, 0 = emergency … 7 = debug), text}, oldest first")
    mission_id: str | None = Field(None, description="the mission that flies it (its latest)")
    task: str | None = Field(
        None, description="what it does in that mission: the fleet's phase (take-off, "
        "approach, mission, return, landing, holding, landed) or, after a command for it "
        "alone, holding, returning, landing or landed")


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


VEHICLES_FIELD = Field(
    None, min_length=1, max_length=256,
    description="only these vehicles of the mission (the others go on); absent: the whole fleet")


class ReturnRequest(BaseModel):
    """Optional body of `POST /v1/missions/{id}/return`."""

    model_config = ConfigDict(extra="forbid")

    launch: Literal["now", "earliest"] = Field(
        "now", description="now: refused (409) if the way back is not separated now; "
        "earliest: delayed until it is")
    vehicles: list[str] | None = VEHICLES_FIELD


class VehiclesRequest(BaseModel):
    """Optional body of `POST /v1/missions/{id}/abort` and `/land`."""

    model_config = ConfigDict(extra="forbid")

    vehicles: list[str] | None = VEHICLES_FIELD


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


class _HugeInt:
    """Stands in for an integer literal of more than MAX_INT_DIGITS digits until it is named."""

    def __init__(self, text: str) -> None:
        self.digits = len(text.lstrip("-"))


def _parse_int(text: str) -> int | _HugeInt:
    return _HugeInt(text) if len(text.lstrip("-")) > MAX_INT_DIGITS else int(text)


def is_unicode(text: str) -> bool:
    """False for a str holding a lone surrogate (JSON's "\\ud800"), which UTF-8 cannot carry."""
    try:
        text.encode("utf-8")
    except UnicodeEncodeError:
        return False
    return True


def _join(path: str, key: str | int) -> str:
    if isinstance(key, int):
        return f"{path}[{key}]"
    return f"{path}.{key}" if path else key


def find_bad_value(obj: Any, root: str = "body") -> tuple[str, str] | None:
    """The first (field, reason) in a decoded document that cannot be stored and served: a
    string or key with a lone surrogate, or an integer beyond MAX_INT_DIGITS digits."""
    stack: list[tuple[Any, str]] = [(obj, "")]
    while stack:
        node, path = stack.pop()
        if isinstance(node, dict):
            for k, v in node.items():
                if not is_unicode(k):
                    return (path or root, f"a key ({k.encode('utf-8', 'backslashreplace')!r}) "
                            "holds a lone surrogate (\\ud800-\\udfff); it is not valid Unicode")
                stack.append((v, _join(path, k)))
        elif isinstance(node, list):
            stack.extend((v, _join(path, i)) for i, v in enumerate(node))
        elif isinstance(node, str) and not is_unicode(node):
            return (path or root, "holds a lone surrogate (\\ud800-\\udfff); it is not valid "
                    "Unicode text")
        elif isinstance(node, _HugeInt):
            return (path or root, f"an integer of {node.digits} digits is out of range (at most "
                    f"{MAX_INT_DIGITS} digits)")
    return None


def decode_json_object(raw: bytes, what: str = "body") -> dict:
    """Decode UTF-8 JSON holding an object; malformed input raises ServiceError(400), a value
    that cannot be stored (lone surrogate, a huge integer) ServiceError(422) naming its field.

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
        doc = json.loads(text, object_pairs_hook=_no_duplicate_keys, parse_int=_parse_int)
    except json.JSONDecodeError as exc:
        raise ServiceError(400, f"malformed JSON: {exc.msg} at line {exc.lineno} column "
                           f"{exc.colno}", what) from None
    except RecursionError:
        raise ServiceError(400, "malformed JSON: nested too deeply", what) from None
    bad = find_bad_value(doc, what)
    if bad is not None:
        raise ServiceError(422, bad[1], bad[0])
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
    for k, v in enumerate(mission.vehicles):
        if v.link is not None and not 1 <= v.link.system_id <= 255:
            raise ServiceError(422, f"must be a MAVLink system id, 1 to 255; got "
                               f"{v.link.system_id}", f"vehicles[{k}].link.system_id")
    voxels = voxel_count(mission)
    if voxels > settings.max_voxels:
        raise ServiceError(422, f"map.bounds at map.resolution_m = {mission.map.resolution_m:g} "
                           f"give {voxels} voxels, above the limit of {settings.max_voxels} "
                           "(setting max_voxels); coarsen the resolution or shrink the bounds",
                           "map.resolution_m")
    return ValidatedMission(doc, canonical_digest(doc), mission)
