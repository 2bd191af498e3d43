"""gcs_service.tuning: which parameters go to which firmware, and only through a capable link."""

from __future__ import annotations

import asyncio

from gcs_service.tuning import TRACKING_PARAMS, apply_tracking_params, tracking_params


class FakeLink:
    """Records set_param calls, like a link that got PARAM_VALUE echoes."""

    def __init__(self, autopilot: str) -> None:
        self.vehicle_id, self.autopilot = "uav_0", autopilot
        self.set: dict[str, float] = {}

    async def set_param(self, name: str, value: float) -> None:
        self.set[name] = value


class NoParamsLink:
    vehicle_id, autopilot = "uav_1", "px4"


def test_px4_gets_the_position_controller_gains_and_ardupilot_nothing() -> None:
    px4, ap = FakeLink("px4"), FakeLink("ardupilot")
    assert asyncio.run(apply_tracking_params(px4)) == list(TRACKING_PARAMS["px4"])
    assert px4.set == TRACKING_PARAMS["px4"]
    assert {"MPC_XY_P", "MPC_XY_VEL_P_ACC", "MPC_XY_VEL_I_ACC", "MPC_Z_P"} <= set(px4.set)
    assert asyncio.run(apply_tracking_params(ap)) == [] and ap.set == {}


def test_overrides_and_a_link_without_set_param() -> None:
    assert tracking_params("px4", {"MPC_XY_P": 1.2})["MPC_XY_P"] == 1.2
    assert asyncio.run(apply_tracking_params(NoParamsLink())) == []
