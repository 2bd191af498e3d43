"""sim_bridge.firmware and .observer without the firmware: binaries, homes, command lines, the
PX4 link directory, process stop, and the vehicle-clock mapping of a slow clock."""

from __future__ import annotations

import os
import socket
import stat
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from planning_core.geodesy import ned_from_geodetic
from planning_core.scenarios import load_scenario
from sim_bridge.firmware import (
    ENV_VARS,
    FirmwareProcess,
    Home,
    find_firmware,
    homes_from_mission,
    homes_in_a_row,
    missing_reason,
    px4_bin_dir,
)
from sim_bridge.observer import FirmwareObserver


def _executable(path: Path, text: str = "#!/bin/sh\nexit 0\n") -> Path:
    path.write_text(text)
    path.chmod(path.stat().st_mode | stat.S_IXUSR)
    return path


def test_find_firmware_prefers_the_argument_then_the_environment(tmp_path: Path,
                                                                 monkeypatch) -> None:
    exe = _executable(tmp_path / "arducopter")
    monkeypatch.setenv(ENV_VARS["ardupilot"], str(exe))
    assert find_firmware("ardupilot") == exe
    monkeypatch.setenv(ENV_VARS["ardupilot"], str(tmp_path / "absent"))
    assert find_firmware("ardupilot") is None
    assert "CORRIDOR_ARDUPILOT_SITL" in missing_reason("ardupilot")
    (tmp_path / "plain").write_text("not executable")
    assert find_firmware("px4", tmp_path / "plain") is None
    with pytest.raises(ValueError):
        find_firmware("inav")


def test_homes_sit_under_the_mission_starts() -> None:
    mission = load_scenario("narrow_passage")
    o = mission["origin"]
    homes = homes_from_mission(mission, (-1.0, 0.5))
    for h, v in zip(homes, mission["vehicles"], strict=True):
        n, e = ned_from_geodetic(h.lat_deg, h.lon_deg, o["lat_deg"], o["lon_deg"])
        assert (e, n) == pytest.approx((v["start"][0] - 1.0, v["start"][1] + 0.5), abs=1e-6)
        assert h.alt_m == o["alt_m"]
    row = homes_in_a_row(Home.parse("48.1,11.5,520,90"), 3, 4.0)
    n, e = ned_from_geodetic(row[2].lat_deg, row[2].lon_deg, 48.1, 11.5)
    assert (n, e) == pytest.approx((0.0, 8.0), abs=1e-6) and row[2].yaw_deg == 90
    with pytest.raises(ValueError):
        homes_from_mission({"vehicles": []})
    with pytest.raises(ValueError):
        Home.parse("48.1,11.5")


def test_command_lines_follow_the_readmes(tmp_path: Path) -> None:
    ap = FirmwareProcess("ardupilot", 2, Path("/fw/arducopter"), Home(48.0, 11.0, 500.0),
                         tmp_path / "v3", 14542, 14642, {"SR0_POSITION": 10})
    ap.workdir.mkdir()
    argv, _ = ap.command()
    assert argv[:6] == ["/fw/arducopter", "-w", "--model", "+", "--speedup", "1"]
    assert "-I2" in argv and argv[argv.index("--sysid") + 1] == "3"
    assert argv[argv.index("--serial0") + 1] == "udpclient:127.0.0.1:14542"
    assert argv[argv.index("--defaults") + 1].endswith("copter.parm," + str(ap.workdir /
                                                                              "extra.parm"))
    assert ap.link("mavsdk")["url"] == "udpin://127.0.0.1:14542"
    assert ap.observer_url == "udpin:127.0.0.1:14642"
    fw = tmp_path / "px4" / "bin"
    fw.mkdir(parents=True)
    binary = _executable(fw / "px4")
    (fw / "px4-param").write_text("px4")  # a link that became a plain file
    px4 = FirmwareProcess("px4", 1, binary, Home(48.0, 11.0, 500.0), tmp_path / "p2", 14541,
                          18571)
    argv, env = px4.command()
    assert argv[1:] == ["-d", "-i", "1", str(tmp_path / "px4" / "etc")]
    assert env["PX4_SYS_AUTOSTART"] == "10040" and env["PX4_HOME_ALT"] == "500.00"
    links = px4_bin_dir(binary, tmp_path)
    assert (links / "px4-param").resolve() == binary.resolve()
    assert px4.link()["url"] == "udpin:127.0.0.1:14541" and px4.link()["system_id"] == 2


def test_stop_escalates_to_sigkill(tmp_path: Path) -> None:
    stubborn = _executable(tmp_path / "stubborn", "#!/bin/sh\ntrap '' TERM\nsleep 60\n")
    p = FirmwareProcess("px4", 0, stubborn, Home(0, 0, 0), tmp_path / "w", 1, 2)
    p.command = lambda: ([str(stubborn)], dict(os.environ))  # type: ignore[method-assign]
    p.start()
    time.sleep(0.3)
    assert p.alive()
    t0 = time.monotonic()
    code = p.stop(grace_s=0.5)
    assert not p.alive() and code == -9 and time.monotonic() - t0 < 10
    assert p.console_log.exists()


def test_observer_maps_a_slow_vehicle_clock_continuously() -> None:
    obs = FirmwareObserver("udpin:127.0.0.1:0", 1, "px4")
    try:
        rng = np.random.default_rng(1)
        mono = np.arange(0.0, 30.0, 0.02)
        boot = 5.0 + 0.98 * mono  # the vehicle's clock runs 2 % slow
        lat = rng.exponential(0.004, len(mono)) + 0.001  # reception latency
        obs.track = [(m + a, b, 0, 0, 0, 0, 0, 0, 0, 0) for m, b, a in
                     zip(mono, boot, lat, strict=True)]
        got = obs.to_monotonic(boot)
        assert np.abs(got - mono).max() < 0.01  # a fixed offset would be 0.6 s off at the end
    finally:
        obs.sock.close()


def test_observer_answers_the_vehicle_it_hears(tmp_path: Path) -> None:
    """udpin: the observer learns the vehicle's address from its first frame and answers."""
    from pymavlink.dialects.v20 import common as mav

    port_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    port_sock.bind(("127.0.0.1", 0))
    port = port_sock.getsockname()[1]
    port_sock.close()
    obs = FirmwareObserver(f"udpin:127.0.0.1:{port}", 7, "ardupilot").start()
    vehicle = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    vehicle.settimeout(3.0)
    try:
        enc = mav.MAVLink(None, srcSystem=7, srcComponent=1)
        vehicle.sendto(enc.heartbeat_encode(2, 3, 0, 4, 3).pack(enc), ("127.0.0.1", port))
        data, _ = vehicle.recvfrom(4096)  # its heartbeat or a stream request, to us
        assert data[0] == 0xFD
        deadline = time.monotonic() + 3
        while obs.custom_mode != 4 and time.monotonic() < deadline:
            time.sleep(0.02)
        assert obs.custom_mode == 4 and obs.why_not_ready().startswith("GPS")
    finally:
        vehicle.close()
        obs.stop()


if sys.platform != "linux":  # process groups and /proc semantics
    pytestmark = pytest.mark.skip(reason="firmware process management is Linux-only")
