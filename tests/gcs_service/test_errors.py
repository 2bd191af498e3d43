"""The service maps planning errors by their attributes, never by parsing their text."""

from gcs_service.errors import planning_error_info, to_service_error
from planning_core.errors import NoPathError, PlanningError
from planning_core.mission import MissionError


def test_the_field_comes_from_the_error_not_from_its_text():
    exc = NoPathError("no path", field="vehicles[4]", vehicle="uav_4")
    info = planning_error_info(exc)
    assert info.field == "vehicles[4]" and info.message == "vehicles[4] (uav_4): no path"
    # a message that merely looks like "field: ..." names no field
    assert planning_error_info(PlanningError("planner.method: looks like a field")).field is None
    err = to_service_error(MissionError("map.resolution_m", "must be positive"))
    assert (err.status, err.field) == (422, "map.resolution_m")


def test_an_unexpected_exception_leaks_nothing():
    info = planning_error_info(KeyError("secret"))
    assert info.field is None and "secret" not in info.message
    assert to_service_error(RuntimeError("secret")).status == 500


def test_the_service_errors_share_one_root_and_one_status_table():
    from gcs_service.errors import GcsError
    from gcs_service.lease import FencedError
    from gcs_service.links import CommandRefusedError, LinkError
    from gcs_service.pilot import AbortError
    from gcs_service.store import StoreError

    cases = [(StoreError("database is locked"), 503, None),
             (LinkError("udp port in use"), 502, None),
             (CommandRefusedError("uav_1", "ARM", 4), 502, None),
             (FencedError("lease lost"), 409, None),
             (AbortError("uav_2: no heartbeat", "vehicles.uav_2"), 409, "vehicles.uav_2")]
    for exc, status, field in cases:
        assert isinstance(exc, GcsError)
        err = to_service_error(exc)
        assert (err.status, err.field) == (status, field), exc
        assert err.message == str(exc)
