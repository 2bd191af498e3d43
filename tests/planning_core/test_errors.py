"""The error tree carries the field and the vehicle; they survive the worker processes."""

import pickle

from planning_core.errors import InternalPlanningError, NoPathError, PlanningError
from planning_core.legs import LegError
from planning_core.mission import MissionError


def test_field_and_vehicle_are_attributes_and_lead_the_message():
    exc = NoPathError("no collision-free path", field="vehicles[1]", vehicle="uav_1")
    assert (exc.field, exc.vehicle, exc.reason) == ("vehicles[1]", "uav_1",
                                                    "no collision-free path")
    assert str(exc) == "vehicles[1] (uav_1): no collision-free path"
    assert str(PlanningError("bare")) == "bare" and PlanningError("bare").field is None
    assert str(LegError("uav_2", "leg is not certified")) == "uav_2: leg is not certified"
    assert LegError("uav_2", "x").vehicle == "uav_2" and LegError(None, "x").field is None
    m = MissionError("map.resolution_m", "must be positive")
    assert m.field == "map.resolution_m" and m.reason == "must be positive"
    assert str(m) == "map.resolution_m: must be positive"
    assert MissionError("", "expected an object").field == ""  # the document itself
    assert str(MissionError("", "expected an object")) == "expected an object"


def test_located_keeps_the_class_and_wraps_the_text():
    inner = NoPathError("no collision-free path; try a finer resolution")
    outer = inner.located("vehicles[0]", "uav_0")
    assert type(outer) is NoPathError and outer is not inner
    assert outer.field == "vehicles[0]" and outer.vehicle == "uav_0"
    assert str(outer) == "vehicles[0] (uav_0): no collision-free path; try a finer resolution"
    nested = MissionError("map.bounds", "empty").located("vehicles[2]", "uav_2")
    assert type(nested) is MissionError and nested.field == "vehicles[2]"
    assert str(nested) == "vehicles[2] (uav_2): map.bounds: empty"


def test_every_planning_error_pickles_with_its_fields():
    for exc in (NoPathError("x", field="vehicles[3]", vehicle="v3"),
                MissionError("planner.method", "unknown"),
                LegError("uav_1", "too far"), InternalPlanningError("boom")):
        back = pickle.loads(pickle.dumps(exc))
        assert type(back) is type(exc)
        assert (str(back), back.field, back.vehicle) == (str(exc), exc.field, exc.vehicle)
