"""``python -m sim_bridge``: fleet subprocess (answer + push ports, logs, SIGTERM), bench, help."""

from __future__ import annotations

import csv
import signal
import socket
import subprocess
import sys
import time

from sim_bridge.__main__ import bench, main

from .conftest import Gcs, mavlink


def _consecutive_free_ports(n: int) -> tuple[int, list[socket.socket]]:
    """n consecutive UDP ports, held bound (caller closes or hands them over)."""
    for _ in range(50):
        probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        probe.bind(("127.0.0.1", 0))
        base = probe.getsockname()[1]
        socks = [probe]
        try:
            for k in range(1, n):
                s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                socks.append(s)
                s.bind(("127.0.0.1", base + k))
            return base, socks
        except OSError:
            for s in socks:
                s.close()
    raise RuntimeError("no consecutive free UDP ports")


def test_fleet_subprocess_answers_pushes_logs_and_stops_on_sigterm(tmp_path) -> None:
    base, held = _consecutive_free_ports(2)
    for s in held:
        s.close()  # the simulator binds these
    gcs_base, listeners = _consecutive_free_ports(2)  # we listen on the push ports
    proc = subprocess.Popen(
        [sys.executable, "-m", "sim_bridge", "fleet", "--vehicles", "2", "--base-port", str(base),
         "--gcs-base-port", str(gcs_base), "--autopilot", "px4,ardupilot", "--time-scale", "4",
         "--log-dir", str(tmp_path), "--status-every-s", "0.5"],
        stderr=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        # Push mode: heartbeats arrive on our bound ports without us sending anything.
        dec = mavlink.MAVLink(None)
        for k, sock in enumerate(listeners):
            sock.settimeout(10.0)
            seen = None
            while seen is None:
                data, addr = sock.recvfrom(65535)
                for m in dec.parse_buffer(data) or []:
                    if m.get_type() == "HEARTBEAT":
                        seen = m
            assert seen.get_srcSystem() == k + 1 and addr[1] == base + k
        assert seen.autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
        # Answer mode: a udpout ground station on vehicle 1's bound port.
        gcs = Gcs(base, target_sysid=1)
        try:
            assert gcs.wait("HEARTBEAT", 5) is not None
            assert gcs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0
        finally:
            gcs.close()
        time.sleep(1.0)
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
        for s in listeners:
            s.close()
    assert proc.returncode == 0, err
    assert "stopped" in err and f"127.0.0.1:{base + 1}" in err and "rtf" in err
    for sysid in (1, 2):
        with (tmp_path / f"vehicle_{sysid}.csv").open() as f:
            rows = list(csv.DictReader(f))
        assert len(rows) > 50 and "north_m" in rows[0]
    assert (tmp_path / "fleet.json").exists()


def test_help_documents_ports(capsys) -> None:
    try:
        main(["fleet", "--help"])
    except SystemExit as e:
        assert e.code == 0
    out = capsys.readouterr().out
    for word in ("--base-port", "--gcs-base-port", "--time-scale", "--log-dir", "udpin",
                 "--home-spacing-m", "--autopilot"):
        assert word in out


def test_twenty_vehicles_faster_than_real_time() -> None:
    r = bench(20, 4.0)
    # All 20 flying, 200 Hz physics, 50 Hz autopilots, full telemetry encoded and sent.
    assert r["rtf_cpu"] > 2.0, r
    assert r["frames_sent"] > 20 * 4.0 * 60
