"""Firmware parameters a ground station sets before flying a plan, for tight tracking.

**PX4.** In OFFBOARD with position + velocity + acceleration targets (type_mask 0x0C00, see
`gcs_service.setpoints`) PX4's multicopter position controller uses all three: velocity target
= feed-forward + ``MPC_XY_P`` · position error; acceleration = feed-forward +
``MPC_XY_VEL_P_ACC`` · velocity error + integral (``MPC_XY_VEL_I_ACC``) − ``MPC_XY_VEL_D_ACC`` ·
measured acceleration. Nothing in the feed-forward pays for drag: at cruise the acceleration
that holds the speed against drag must come from the velocity error and the slow integral
(default gains 0.95 / 1.8 / 0.4), so the vehicle trails the plan by 0.1–0.3 s and catches up
only after seconds of constant speed. Altitude, likewise, wanders 0.2–0.3 m from the vehicle's
own target while it tilts at cruise (``MPC_Z_P`` 1, ``MPC_Z_VEL_P_ACC`` 4, ``MPC_Z_VEL_I_ACC``
2). Measured on PX4 SITL (SIH quadrotor, three vehicles, narrow_passage, the firmware's own
positions; BENCHMARKS.md, issue 17): RMS tracking error 0.44–0.66 m with the defaults,
0.16–0.24 m with `TRACKING_PARAMS["px4"]`. The D term is not the cause (``MPC_XY_VEL_D_ACC`` = 0
changed nothing measurable); neither is the setpoint timing (20 Hz, a few ms of latency on
loopback; sending each target half a period ahead, against PX4 holding it until the next,
measured no better) nor the SIH clock running 1.5–2 % slow (≈ 3 cm). What is
left, 0.15–0.25 m, is PX4 SIH's own estimate (velocity 0.2–0.4 m/s off SIH's truth, the same with
the default gains; `bench/bench_px4_estimator.py`).

**ArduPilot** (GUIDED, position + velocity + acceleration) tracks within 0.1 m with its
defaults: nothing to set.

`apply_tracking_params(link)` sets them through the link's ``set_param(name, value)`` (PARAM_SET,
confirmed by the PARAM_VALUE echo); `gcs_service.pilot.climb_to_takeoff_point` calls it before
every take-off (setting ``tracking_params`` / ``GCS_TRACKING_PARAMS=false`` turns that off, and
the vehicle flies with its operator's gains). Parameters persist on the vehicle; the
values are within PX4's documented ranges (MPC_XY_P 0–2, MPC_XY_VEL_P_ACC 1.2–5,
MPC_XY_VEL_I_ACC 0–60, MPC_Z_P 0–1.5, MPC_Z_VEL_P_ACC 2–15, MPC_Z_VEL_I_ACC 0.2–3).
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from typing import Protocol, runtime_checkable

log = logging.getLogger("gcs_service.tuning")

#: per autopilot flavour: parameter name → value (PX4 units: 1/s, (m/s²)/(m/s), 1/s²·…).
TRACKING_PARAMS: dict[str, dict[str, float]] = {
    "px4": {"MPC_XY_P": 1.8, "MPC_XY_VEL_P_ACC": 4.0, "MPC_XY_VEL_I_ACC": 3.0,
            "MPC_Z_P": 1.5, "MPC_Z_VEL_P_ACC": 8.0, "MPC_Z_VEL_I_ACC": 3.0},
    "ardupilot": {},
}


@runtime_checkable
class ParamLink(Protocol):
    """A link that can set a firmware parameter (PARAM_SET until PARAM_VALUE echoes it)."""

    vehicle_id: str
    autopilot: str

    async def set_param(self, name: str, value: float) -> None:
        """Set ``name`` to ``value`` (REAL32); raise on refusal or no echo."""
        ...


def tracking_params(autopilot: str,
                    overrides: Mapping[str, float] | None = None) -> dict[str, float]:
    """The parameters for ``autopilot`` ("px4" or "ardupilot"), with ``overrides`` applied."""
    params = dict(TRACKING_PARAMS.get(autopilot, {}))
    params.update(overrides or {})
    return params


async def apply_tracking_params(link: object,
                                overrides: Mapping[str, float] | None = None) -> list[str]:
    """Set `tracking_params` on the vehicle behind ``link``; returns the names set.

    A link without ``set_param`` is left alone (logged): the vehicle then flies with its own
    parameters, as configured by its operator.
    """
    autopilot = str(getattr(link, "autopilot", ""))
    params = tracking_params(autopilot, overrides)
    if not params:
        return []
    if not isinstance(link, ParamLink):
        log.warning("%s: link cannot set parameters; %s not applied",
                    getattr(link, "vehicle_id", "?"), ", ".join(params))
        return []
    for name, value in params.items():
        await link.set_param(name, value)
    log.info("%s: set %s", link.vehicle_id, ", ".join(f"{k}={v:g}" for k, v in params.items()))
    return list(params)
