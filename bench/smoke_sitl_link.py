"""Smoke test of one ground-station link against one real SITL vehicle (default parameters).

    .venv/bin/python bench/smoke_sitl_link.py --firmware ardupilot --client pymavlink
    .venv/bin/python bench/smoke_sitl_link.py --firmware px4 --client mavsdk

Starts ArduCopter (``-I 5``) or PX4 SIH (``-i 5``) from ``../shared/sitl`` in a temporary
directory, connects with `MavlinkLink` / `MavsdkLink` (which must ask for every message itself:
no vehicle parameter is changed), arms, takes off to 3 m, commands the flavour's pilotless hold
at the current position and measures the altitude over 10 s, lands, and prints one JSON line:
connect time, how each message was asked for, what is missing, the altitude drift in the hold.
Instance 5 keeps clear of instances 0–2 used elsewhere.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import shutil
import signal
import socket
import subprocess
import tempfile
import time
from pathlib import Path

from gcs_service.links import Clock, make_link
from gcs_service.setpoints import VehicleFrame, hold_setpoint, ned_to_enu

SITL = Path(__file__).resolve().parents[2] / "shared" / "sitl"
HOME = (47.397742, 8.545594, 488.0)
INSTANCE = 5


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start_vehicle(firmware: str, workdir: Path, port: int) -> tuple[subprocess.Popen, int]:
    """Launch the SITL process; returns it and the port the ground station listens on."""
    if firmware == "ardupilot":
        exe = SITL / "ardupilot" / "arducopter"
        cmd = [str(exe), "-w", "--model", "+", "--speedup", "1", f"-I{INSTANCE}", "--sysid", "1",
               "--home", ",".join(map(str, (*HOME, 0))), "--defaults",
               str(SITL / "ardupilot" / "copter.parm"),
               "--serial0", f"udpclient:127.0.0.1:{port}"]
        env = None
    else:
        port = 14540 + INSTANCE
        bin_dir = workdir / "bin"  # the shared px4-* clients are stored as plain files:
        bin_dir.mkdir()  # make them the symlinks they stand for, next to a copy of px4
        shutil.copy2(SITL / "px4" / "bin" / "px4", bin_dir / "px4")
        for f in (SITL / "px4" / "bin").glob("px4-*"):
            if f.read_bytes().strip() == b"px4":
                (bin_dir / f.name).symlink_to("px4")
            else:
                shutil.copy2(f, bin_dir / f.name)
        run_dir = workdir / "run"
        run_dir.mkdir()
        workdir = run_dir
        cmd = [str(bin_dir / "px4"), "-d", "-i", str(INSTANCE), str(SITL / "px4" / "etc")]
        env = {**os.environ, "PATH": f"{bin_dir}:{os.environ.get('PATH', '')}",
               "PX4_SYS_AUTOSTART": "10040", "PX4_SIM_MODEL": "sihsim_quadx",
               "PX4_SIMULATOR": "sihsim", "PX4_HOME_LAT": str(HOME[0]),
               "PX4_HOME_LON": str(HOME[1]), "PX4_HOME_ALT": str(HOME[2])}
    proc = subprocess.Popen(cmd, cwd=workdir, env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, start_new_session=True)
    return proc, port


async def fly(firmware: str, client: str, port: int) -> dict:
    """Connect, arm, take off, hold, land; the measurements."""
    sysid = 1 if firmware == "ardupilot" else INSTANCE + 1
    url = f"udpin{'://' if client == 'mavsdk' else ':'}127.0.0.1:{port}"
    link = make_link("sitl", {"url": url, "system_id": sysid, "autopilot": firmware}, Clock())
    out: dict = {"firmware": firmware, "client": client}
    t0 = time.monotonic()
    try:
        await link.connect(120.0)
        out["connect_s"] = round(time.monotonic() - t0, 1)
        await asyncio.sleep(3.0)
        out["requests"] = link.link_report()["streams"]["asked"]
        out["missing_after_3_s"] = link.missing_streams()
        tel, fl = link.telemetry, link.flavour
        deadline = time.monotonic() + 120.0
        while True:
            try:
                if fl.setpoint_mode_before_arming:
                    await link.set_mode(fl.setpoint_mode)
                await link.arm()
                break
            except Exception as exc:  # arming checks not passed yet
                if time.monotonic() > deadline:
                    raise
                out["last_refusal"] = str(exc)
                await asyncio.sleep(3.0)
        home = tel.home or tel.origin
        assert home is not None and tel.origin is not None
        await link.takeoff(home.alt_m + 3.0, 3.0)
        settled_since = None  # the climb is over: above 2.3 m and |vz| < 0.1 m/s for 2 s
        while settled_since is None or time.monotonic() - settled_since < 2.0:
            h, v = tel.height_above_home_m(), tel.velocity_ned_m_s
            ok = h is not None and h > 2.3 and v is not None and abs(v[2]) < 0.1
            settled_since = (settled_since or time.monotonic()) if ok else None
            await asyncio.sleep(0.1)
        assert tel.position_ned_m is not None
        sp = hold_setpoint(VehicleFrame(), ned_to_enu(tel.position_ned_m))
        await link.hold(sp)
        zs = []
        t_end = time.monotonic() + 10.0
        while time.monotonic() < t_end:
            zs.append(tel.position_ned_m[2])
            await asyncio.sleep(0.1)
        out.update(hold_mode=tel.mode, hold_alt_drift_m=round(max(zs) - min(zs), 3),
                   hold_down_m_each_s=[round(z, 2) for z in zs[::10]],
                   hold_height_m=round(-zs[-1] + tel.origin.alt_m - home.alt_m, 2),
                   landed_state_in_air=tel.landed_state)
        await link.land()
        t_end = time.monotonic() + 40.0
        while time.monotonic() < t_end and tel.armed:
            await asyncio.sleep(0.5)
        out["disarmed_after_land"] = tel.armed is False
        out["link_report"] = link.link_report()
    finally:
        await link.close()
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--firmware", choices=("ardupilot", "px4"), default="ardupilot")
    ap.add_argument("--client", choices=("pymavlink", "mavsdk"), default="pymavlink")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="smoke-sitl-") as tmp:
        proc, port = start_vehicle(args.firmware, Path(tmp), _free_udp_port())
        try:
            result = asyncio.run(fly(args.firmware, args.client, port))
        finally:
            os.killpg(proc.pid, signal.SIGTERM)
            proc.wait(timeout=10)
    print(json.dumps(result))


if __name__ == "__main__":
    main()
