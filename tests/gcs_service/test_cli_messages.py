"""Every command-line error is one clear line (what, where, what to do), never a traceback;
`--help` describes every argument; `corridor-gcs` dispatches to each package's command line.

Real processes: each command runs as a subprocess of this interpreter; busy ports are real
sockets held on 127.0.0.1."""

from __future__ import annotations

import json
import socket
import subprocess
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest

PY = sys.executable


def run(*args: str, timeout: float = 120.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run([PY, "-m", *args], capture_output=True, text=True, timeout=timeout,
                          stdin=subprocess.DEVNULL)


def one_clear_line(proc: subprocess.CompletedProcess[str], *words: str) -> str:
    """Exit status 2, no traceback, and an `error:` line containing `words`."""
    assert proc.returncode == 2, (proc.returncode, proc.stdout, proc.stderr)
    assert "Traceback" not in proc.stderr + proc.stdout, proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if "error:" in ln]
    assert lines, proc.stderr
    for w in words:
        assert w in lines[-1], (w, lines[-1])
    return lines[-1]


@contextmanager
def busy_tcp() -> Iterator[int]:
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    s.listen()
    try:
        yield s.getsockname()[1]
    finally:
        s.close()


@contextmanager
def busy_udp() -> Iterator[int]:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    try:
        yield s.getsockname()[1]
    finally:
        s.close()


@pytest.fixture(scope="module")
def missions(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("cli")
    out = {}
    for name in ("forest", "narrow_passage"):
        out[name] = d / f"{name}.json"
        assert run("planning_core", "scenario", name, "-o", str(out[name])).returncode == 0
    return out


def test_scenario_vehicle_count_only_where_it_exists() -> None:
    line = one_clear_line(run("planning_core", "scenario", "forest", "--vehicles", "3"),
                          "--vehicles", "wall_gap")
    assert "unexpected keyword" not in line
    one_clear_line(run("planning_core", "scenario", "wall_gap", "--vehicles", "0"),
                   "at least one vehicle")
    bad = run("planning_core", "scenario", "bogus")
    assert bad.returncode == 2 and "narrow_passage" in bad.stderr and "Traceback" not in bad.stderr


def test_report_names_a_missing_or_foreign_plan(missions: dict[str, Path],
                                                tmp_path: Path) -> None:
    line = one_clear_line(run("planning_core", "report", str(missions["forest"]),
                              str(tmp_path / "nope.json"), "--out", str(tmp_path / "f")),
                          "no such file", "nope.json")
    assert "Errno" not in line
    one_clear_line(run("planning_core", "report", str(tmp_path / "nothere.json"),
                       str(tmp_path / "nope.json"), "--out", str(tmp_path / "f")),
                   "cannot read mission file", "no such file")
    # a forest plan drawn on the narrow_passage map: refused, naming both missions
    traj = {"durations_s": [1.0], "coefficients": [[[2, 0], [2, 0], [1.5, 0]]]}
    plan = {"schema": "corridor-gcs/plan/v1", "mission": "forest",
            "vehicles": [{"id": "uav_0", "trajectory": traj}]}
    path = tmp_path / "forest-plan.json"
    path.write_text(json.dumps(plan))
    one_clear_line(run("planning_core", "report", str(missions["narrow_passage"]), str(path),
                       "-o", str(tmp_path / "f")), "'forest'", "narrow")
    path.write_text("{oops")
    one_clear_line(run("planning_core", "report", str(missions["forest"]), str(path),
                       "-o", str(tmp_path / "f")), "not JSON")
    assert not (tmp_path / "f").exists()  # nothing half-written


def test_planning_help_describes_every_argument() -> None:
    out = run("planning_core", "scenario", "--help").stdout
    from planning_core.scenarios import scenario_names

    assert all(name in out for name in scenario_names()) and "take one: " in out
    out = run("planning_core", "plan", "--help").stdout
    assert "mission file" in out and "corridor_penalty" in out and "MIQP" in out
    out = run("planning_core", "report", "--help").stdout
    assert "-o FOLDER, --out FOLDER" in out and "plan file" in out  # -o as in plan -o


def test_simulator_refuses_bad_flavours_and_busy_ports() -> None:
    one_clear_line(run("sim_bridge", "fleet", "--autopilot", "px5"), "--autopilot", "'px5'",
                   "px4")
    one_clear_line(run("sim_bridge", "fleet", "--vehicles", "2", "--autopilot", "px4,px4,px4"),
                   "3 flavours for 2 vehicles")
    with busy_udp() as port:
        one_clear_line(run("sim_bridge", "fleet", "--base-port", str(port)),
                       f"127.0.0.1:{port}", "in use", "--base-port")
    one_clear_line(run("sim_bridge", "fleet", "--homes-from", "atlantis"),
                   "--homes-from", "narrow_passage")
    out = run("sim_bridge", "fleet", "--help").stdout
    assert "(default: 14540)" in out and "(default: px4)" in out and "--homes-from" in out


def test_service_refuses_busy_ports_before_saying_it_started(tmp_path: Path) -> None:
    with busy_tcp() as port:
        proc = run("gcs_service", "serve", "--port", str(port), "--no-zenoh", "--data-dir",
                   str(tmp_path / "a"), "--workers", "1")
        one_clear_line(proc, f"127.0.0.1:{port}", "HTTP")
        assert "service started" not in proc.stderr
    with busy_tcp() as zport:
        proc = run("gcs_service", "serve", "--port", "0", "--zenoh-listen",
                   f"tcp/127.0.0.1:{zport}", "--data-dir", str(tmp_path / "b"), "--workers", "1")
        line = one_clear_line(proc, f"tcp/127.0.0.1:{zport}", "zenoh_listen")
        assert "service started" not in proc.stderr and line.startswith("error:")


def test_console_command_dispatches_to_each_part(tmp_path: Path) -> None:
    out = tmp_path / "wg.json"
    proc = run("corridor_gcs.cli", "scenario", "wall_gap", "--vehicles", "4", "-o", str(out))
    assert proc.returncode == 0, proc.stderr
    assert len(json.loads(out.read_text())["vehicles"]) == 4
    for cmd, word in (("serve", "--data-dir"), ("fleet", "--base-port"), ("plan", "--method")):
        h = run("corridor_gcs.cli", cmd, "--help")
        assert h.returncode == 0 and word in h.stdout, (cmd, h.stderr)
    top = run("corridor_gcs.cli")
    assert top.returncode == 2 and "serve" in top.stdout and "fleet" in top.stdout
    one_clear_line(run("corridor_gcs.cli", "fly-me-to-the-moon"), "unknown command")
    # and the installed script (pip install -e . puts it beside the interpreter)
    script = Path(PY).with_name("corridor-gcs")
    if script.exists():
        assert subprocess.run([str(script), "--help"], capture_output=True, text=True,
                              timeout=60).returncode == 0
