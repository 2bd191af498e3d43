"""PX4 SIH's own estimate against SIH's ground truth, from the firmware's ULog files.

PX4 SITL logs every flight (``vehicle_<n>/log/<date>/<time>.ulg`` in each vehicle's working
directory, kept under ``$CORRIDOR_SITL_LOGS`` by the real-firmware tests and under the bench's
temporary folder by `bench_sitl_tracking.py`). SIH logs its true state beside the estimate
(``vehicle_local_position_groundtruth``, ``vehicle_attitude_groundtruth``), so the estimator's
error can be measured in the firmware's own time, with no clock mapping:

- ``est_pos_xy_m`` / ``est_pos_z_m`` / ``est_vel_xy_mps``: RMS of estimate − truth over the log
  (a constant offset between the two local frames is removed first: SIH's home is a float32);
- ``roll_deg`` / ``pitch_deg``: mean and RMS of the attitude estimate's error;
- ``track_along_m`` / ``track_cross_m`` / ``track_z_m``: the firmware's own tracking of its
  setpoints in OFFBOARD at speed (> 0.5 m/s): estimate − ``trajectory_setpoint`` (logged at
  5 Hz, interpolated), mean along track (negative: behind) and RMS;
- ``origin_alt_m``: the EKF origin's altitude (``ref_alt``), to compare between vehicles.

Needs ``pyulog`` (in the ``dev`` extra). One JSON object per log on stdout.

Usage: .venv/bin/python bench/bench_px4_estimator.py DIR [DIR ...]   (fleet or vehicle folders)
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

TOPICS = ["vehicle_local_position", "vehicle_local_position_groundtruth", "vehicle_attitude",
          "vehicle_attitude_groundtruth", "trajectory_setpoint", "vehicle_control_mode"]


def _roll_pitch_deg(d: dict) -> tuple[np.ndarray, np.ndarray]:
    w, x, y, z = (d[f"q[{i}]"] for i in range(4))
    roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2 * (w * y - z * x), -1, 1))
    return np.degrees(roll), np.degrees(pitch)


def _rms(a: np.ndarray) -> float:
    return round(float(np.sqrt(np.mean(np.square(a)))), 3) if len(a) else float("nan")


def analyse(path: Path) -> dict:
    """The figures of one ULog (see the module docstring)."""
    from pyulog import ULog

    log = ULog(str(path), message_name_filter_list=TOPICS)
    d = {x.name: x.data for x in log.data_list if x.multi_id == 0}
    lp, gt = d["vehicle_local_position"], d["vehicle_local_position_groundtruth"]
    t, tg = lp["timestamp"] / 1e6, gt["timestamp"] / 1e6
    err = {k: lp[k] - np.interp(t, tg, gt[k]) for k in ("x", "y", "z", "vx", "vy", "vz")}
    for k in ("x", "y", "z"):  # the two frames' origins differ by a constant
        err[k] = err[k] - np.median(err[k])
    out: dict = {"log": str(path), "duration_s": round(float(t[-1] - t[0]), 1),
                 "est_pos_xy_m": _rms(np.hypot(err["x"], err["y"])),
                 "est_pos_z_m": _rms(err["z"]),
                 "est_vel_xy_mps": _rms(np.hypot(err["vx"], err["vy"])),
                 "origin_alt_m": round(float(lp["ref_alt"][-1]), 3)}
    att, atg = d["vehicle_attitude"], d["vehicle_attitude_groundtruth"]
    ta, tag = att["timestamp"] / 1e6, atg["timestamp"] / 1e6
    (r, p), (rg, pg) = _roll_pitch_deg(att), _roll_pitch_deg(atg)
    for name, e in (("roll_deg", r - np.interp(ta, tag, rg)),
                    ("pitch_deg", p - np.interp(ta, tag, pg))):
        out[name] = {"mean": round(float(e.mean()), 2), "rms": _rms(e)}
    sp, cm = d.get("trajectory_setpoint"), d.get("vehicle_control_mode")
    if sp is not None and cm is not None:
        ts = sp["timestamp"] / 1e6
        offboard = np.interp(t, cm["timestamp"] / 1e6, cm["flag_control_offboard_enabled"]) > 0.5
        s = {k: np.interp(t, ts, sp[k]) for k in ("position[0]", "position[1]", "position[2]",
                                                  "velocity[0]", "velocity[1]")}
        ex, ey = lp["x"] - s["position[0]"], lp["y"] - s["position[1]"]
        speed = np.hypot(s["velocity[0]"], s["velocity[1]"])
        moving = offboard & (speed > 0.5) & np.isfinite(ex) & np.isfinite(ey)
        ux, uy = s["velocity[0]"] / np.maximum(speed, 1e-6), s["velocity[1]"] / np.maximum(
            speed, 1e-6)
        along, cross = (ex * ux + ey * uy)[moving], (-ex * uy + ey * ux)[moving]
        out["track_along_m"] = {"mean": round(float(along.mean()), 3) if len(along) else None,
                                "rms": _rms(along)}
        out["track_cross_m"] = _rms(cross)
        out["track_z_m"] = _rms((lp["z"] - s["position[2]"])[moving])
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("dirs", nargs="+", type=Path)
    args = ap.parse_args()
    try:
        import pyulog  # noqa: F401
    except ImportError:
        print("bench_px4_estimator: needs pyulog (pip install -e '.[dev]')", file=sys.stderr)
        return 2
    logs = sorted(p for d in args.dirs for p in d.rglob("*.ulg"))
    if not logs:
        print(f"no .ulg under {', '.join(map(str, args.dirs))}", file=sys.stderr)
        return 1
    for p in logs:
        print(json.dumps(analyse(p)), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
