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
