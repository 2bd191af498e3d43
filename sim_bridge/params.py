"""The parameter protocol of the emulated autopilot (a mixin of ``autopilot.Autopilot``).

PARAM_REQUEST_READ by name or index, PARAM_REQUEST_LIST and PARAM_SET, each answered with
PARAM_VALUE as both firmwares do; an unknown name gets no answer. Integers travel as PX4 sends
them (their bytes inside the float) or as ArduPilot does (cast to float).
"""

from __future__ import annotations

import dataclasses
import math
import os
import struct
from typing import TYPE_CHECKING

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mav

if TYPE_CHECKING:
    from .options import AutopilotOptions

#: MAV_PARAM_TYPE INT8 / INT32 / REAL32
PARAM_INT8, PARAM_INT32, PARAM_REAL32 = 2, 6, 9
#: a few parameters of each firmware at its defaults (name → value, MAV_PARAM_TYPE); stored,
#: echoed and listed — the simulated controllers do not read them
PARAM_DEFAULTS: dict[str, dict[str, tuple[float, int]]] = {
    "px4": {"MPC_XY_P": (0.95, PARAM_REAL32), "MPC_XY_VEL_P_ACC": (1.8, PARAM_REAL32),
            "MPC_XY_VEL_I_ACC": (0.4, PARAM_REAL32), "MPC_XY_VEL_D_ACC": (0.2, PARAM_REAL32),
            "MPC_Z_P": (1.0, PARAM_REAL32), "MPC_Z_VEL_P_ACC": (4.0, PARAM_REAL32),
            "MPC_Z_VEL_I_ACC": (2.0, PARAM_REAL32), "COM_OF_LOSS_T": (1.0, PARAM_REAL32),
            "MIS_TAKEOFF_ALT": (2.5, PARAM_REAL32), "COM_RC_IN_MODE": (3, PARAM_INT32),
            "GF_ACTION": (1, PARAM_INT32)},
    "ardupilot": {"ARMING_CHECK": (1, PARAM_INT32), "FENCE_ENABLE": (0, PARAM_INT8),
                  "FS_GCS_ENABLE": (0, PARAM_INT8), "WPNAV_SPEED": (1000.0, PARAM_REAL32),
                  "PSC_POSXY_P": (1.0, PARAM_REAL32)},
}
_INT_FORMATS = {1: "<B", 2: "<b", 3: "<H", 4: "<h", 5: "<I", 6: "<i"}


class ParamsMixin:
    """Stores, echoes and lists ``params`` (name → (value, MAV_PARAM_TYPE))."""

    _enc: mav.MAVLink
    flavour: str
    opt: AutopilotOptions
    params: dict[str, tuple[float, int]]

    def _emit(self, msg: mav.MAVLink_message) -> None:
        raise NotImplementedError

    def _param_wire(self, value: float, ptype: int) -> float:
        """PX4 puts an integer's bytes in the float; ArduPilot casts it."""
        fmt = _INT_FORMATS.get(ptype)
        if fmt is None or self.flavour != "px4":
            return float(value)
        return float(struct.unpack("<f", struct.pack(fmt, int(value)).ljust(4, b"\0"))[0])

    def _param_unwire(self, wire: float, ptype: int) -> float:
        fmt = _INT_FORMATS.get(ptype)
        if fmt is None:
            return float(wire)
        if self.flavour != "px4":
            return float(int(wire)) if math.isfinite(wire) else 0.0
        return float(struct.unpack(fmt, struct.pack("<f", wire)[:struct.calcsize(fmt)])[0])

    def _param_value(self, name: str) -> None:
        value, ptype = self.params[name]
        index = list(self.params).index(name)
        self._emit(self._enc.param_value_encode(name.encode(), self._param_wire(value, ptype),
                                                ptype, len(self.params), index))

    def handle_param(self, m: mav.MAVLink_message) -> None:
        """PARAM_REQUEST_READ / PARAM_SET / PARAM_REQUEST_LIST → PARAM_VALUE (the current
        value; for PARAM_SET after storing it, in the parameter's own type). Names the vehicle
        lacks get no answer (both firmwares); a PARAM_SET of another type is ignored by PX4 and
        cast by ArduPilot."""
        names = list(self.params)
        if m.get_msgId() == mav.MAVLINK_MSG_ID_PARAM_REQUEST_LIST:
            for name in names:
                self._param_value(name)
            return
        pid = m.param_id if isinstance(m.param_id, str) else bytes(m.param_id).decode(
            "ascii", "replace")
        name = pid.rstrip("\x00")
        if m.get_msgId() == mav.MAVLINK_MSG_ID_PARAM_REQUEST_READ:
            if m.param_index >= 0:
                if m.param_index < len(names):
                    self._param_value(names[m.param_index])
                return
            if name in self.params:
                self._param_value(name)
            return
        if name not in self.params:
            return
        _, ptype = self.params[name]
        if not math.isfinite(m.param_value) or (self.flavour == "px4"
                                                and int(m.param_type) != ptype):
            return
        value = self._param_unwire(float(m.param_value), ptype) if self.flavour == "px4" else (
            float(round(m.param_value)) if ptype in _INT_FORMATS else float(m.param_value))
        self.params[name] = (value, ptype)  # ArduPilot casts whatever type came
        if name == "MIS_TAKEOFF_ALT":
            self.opt = dataclasses.replace(self.opt, takeoff_alt_m=value)
        self._param_value(name)
