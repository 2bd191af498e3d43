"""The command line (CONTRACTS.md §3), run as a user would: `python -m planning_core ...`.

Errors print one `error: ...` line on stderr naming the field at fault, exit with status 2,
never show a traceback and never write the output file.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from planning_core.mission import Mission, load_mission

PLAN_SCHEMA = "corridor-gcs/plan/v1"


def run(cwd: Path, *args: str, timeout: float = 120) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "planning_core", *args],
        cwd=cwd, capture_output=True, text=True, timeout=timeout, check=False,
    )


def assert_clean_error(proc: subprocess.CompletedProcess[str], *needles: str) -> None:
    assert proc.returncode == 2, (proc.returncode, proc.stderr)
    assert "Traceback" not in proc.stderr, proc.stderr
    assert proc.stdout == ""
    lines = proc.stderr.strip().splitlines()
    assert lines, "an error must say something"
    assert lines[-1].startswith("error: "), proc.stderr
    for needle in needles:
        assert needle in lines[-1], (needle, proc.stderr)


def tiny_mission() -> dict:
    """12 × 6 × 3 m, one box across most of the width, resolution 0.2, one vehicle."""
    return {
        "schema": "corridor-gcs/mission/v1",
        "name": "tiny",
        "map": {"bounds": {"min": [0, 0, 0], "max": [12, 6, 3]}, "resolution_m": 0.2,
                "obstacles": [{"type": "box", "min": [5, 0, 0], "max": [7, 4, 3]}]},
        "vehicles": [{"id": "uav_0", "start": [1, 1, 1.5], "goal": [11, 1, 1.5],
                      "radius_m": 0.3, "v_max": 2.0, "a_max": 2.0}],
    }


# ---------------------------------------------------------------- scenario


def test_scenario_forest_is_valid_and_deterministic(tmp_path: Path) -> None:
    first = run(tmp_path, "scenario", "forest", "-o", "f.json")
    assert first.returncode == 0, first.stderr
    second = run(tmp_path, "scenario", "forest", "-o", "g.json")
    assert second.returncode == 0, second.stderr
    a, b = (tmp_path / "f.json").read_bytes(), (tmp_path / "g.json").read_bytes()
    assert a == b, "scenario output must be byte-identical run to run"
    m = load_mission(tmp_path / "f.json")
    assert isinstance(m, Mission)
    # the seed's §5.1.1 forest: 50 × 50 × 5 m, 60-120 trees of radius 0.3-0.6 m
    assert m.map.bounds.min_m == (0.0, 0.0, 0.0) and m.map.bounds.max_m == (50.0, 50.0, 5.0)
    assert 60 <= len(m.map.obstacles) <= 120
    assert all(0.3 <= ob.radius_m <= 0.6 for ob in m.map.obstacles)  # type: ignore[union-attr]
    (v,) = m.vehicles
    assert (v.radius_m, v.v_max, v.a_max) == (0.3, 2.0, 2.0)
    assert np.linalg.norm(np.subtract(v.goal_m, v.start_m)[:2]) > 60  # opposite corners


def test_scenario_to_stdout_matches_the_file(tmp_path: Path) -> None:
    out = run(tmp_path, "scenario", "narrow_passage")
    assert out.returncode == 0, out.stderr
    written = run(tmp_path, "scenario", "narrow_passage", "-o", "sub/n.json")
    assert written.returncode == 0, written.stderr
    assert json.loads(out.stdout) == json.loads((tmp_path / "sub" / "n.json").read_text())
    m = load_mission(tmp_path / "sub" / "n.json")
    assert len(m.vehicles) == 3


def test_scenario_wall_gap_with_vehicle_count(tmp_path: Path) -> None:
    proc = run(tmp_path, "scenario", "wall_gap", "--vehicles", "8", "-o", "w.json")
    assert proc.returncode == 0, proc.stderr
    m = load_mission(tmp_path / "w.json")
    assert len(m.vehicles) == 8
    assert len({v.id for v in m.vehicles}) == 8


def test_unknown_scenario_is_a_clear_error(tmp_path: Path) -> None:
    proc = run(tmp_path, "scenario", "moon_base", "-o", "x.json")
    assert_clean_error(proc, "moon_base", "forest", "narrow_passage")
    assert not (tmp_path / "x.json").exists()


def test_bad_vehicle_count_is_a_clear_error(tmp_path: Path) -> None:
    proc = run(tmp_path, "scenario", "wall_gap", "--vehicles", "0", "-o", "x.json")
    assert_clean_error(proc, "at least one vehicle")
    assert not (tmp_path / "x.json").exists()


# ---------------------------------------------------------------- plan: errors


def test_plan_rejects_goal_inside_an_obstacle(tmp_path: Path) -> None:
    doc = tiny_mission()
    doc["vehicles"][0]["goal"] = [6, 2, 1.5]
    (tmp_path / "bad.json").write_text(json.dumps(doc), encoding="utf-8")
    proc = run(tmp_path, "plan", "bad.json", "-o", "p.json")
    assert_clean_error(proc, "vehicles[0].goal", "inside obstacle 0 (box)")
    assert not (tmp_path / "p.json").exists()


@pytest.mark.parametrize(
    ("content", "needles"),
    [
        (None, ("cannot read mission file", "m.json")),
        ("{not json", ("not valid JSON",)),
        ('{"schema": "corridor-gcs/mission/v1", "map": {}, "vehicles": []}',
         ("map.bounds", "missing required field")),
        ("NaN-token", ("vehicles[0].start[0]", "must be finite")),
    ],
    ids=["missing-file", "malformed-json", "missing-field", "nan-token"],
)
def test_plan_on_a_bad_file_exits_2(tmp_path: Path, content: str | None,
                                    needles: tuple[str, ...]) -> None:
    if content == "NaN-token":
        content = json.dumps(tiny_mission()).replace("[1, 1, 1.5]", "[NaN, 1, 1.5]")
    if content is not None:
        (tmp_path / "m.json").write_text(content, encoding="utf-8")
    proc = run(tmp_path, "plan", "m.json", "-o", "p.json")
    assert_clean_error(proc, *needles)
    assert not (tmp_path / "p.json").exists()


# ---------------------------------------------------------------- plan: success


def test_plan_small_mission(tmp_path: Path) -> None:
    (tmp_path / "m.json").write_text(json.dumps(tiny_mission()), encoding="utf-8")
    proc = run(tmp_path, "plan", "m.json", "-o", "out/p.json")
    assert proc.returncode == 0, proc.stderr
    assert "Traceback" not in proc.stderr
    summary = json.loads(proc.stdout.strip().splitlines()[-1])
    assert {"vehicles", "runtime_s", "feasible", "conflict_free", "metrics"} <= set(summary)
    assert summary["vehicles"] == 1
    assert summary["feasible"] is True and summary["conflict_free"] is True
    assert summary["runtime_s"] > 0
    assert set(summary["metrics"]) == {"uav_0"}
    metrics = summary["metrics"]["uav_0"]
    for key in ("runtime_s", "jerk_cost", "total_time_s", "max_speed", "max_acceleration",
                "max_velocity_violation", "max_acceleration_violation",
                "max_corridor_violation_m"):
        assert isinstance(metrics[key], float | int), key
    assert metrics["max_speed"] <= 2.0 + 1e-6 and metrics["max_acceleration"] <= 2.0 + 1e-6

    plan = json.loads((tmp_path / "out" / "p.json").read_text(encoding="utf-8"))
    assert plan["schema"] == PLAN_SCHEMA
    assert plan["mission"] == "tiny"
    assert plan["certificate"]["feasible"] is True
    assert plan["deconfliction"]["conflict_free"] is True
    (veh,) = plan["vehicles"]
    assert veh["id"] == "uav_0"
    traj = veh["trajectory"]
    coeffs = np.asarray(traj["coefficients"], dtype=float)
    n = len(traj["durations_s"])
    assert n >= 1
    assert coeffs.shape == (n, 3, 6)
    assert all(d > 0 for d in traj["durations_s"])
    assert traj["t0_s"] == 0.0
    assert len(veh["segment_corridor"]) == n
    assert all(0 <= k < len(veh["corridor"]) for k in veh["segment_corridor"])
    for poly in veh["corridor"]:
        a, b = np.asarray(poly["A"], dtype=float), np.asarray(poly["b"], dtype=float)
        assert a.ndim == 2 and a.shape[1] == 3 and b.shape == (a.shape[0],)
    # ascending powers: c0 of the first piece is the start, p(T) of the last is the goal
    np.testing.assert_allclose(coeffs[0, :, 0], [1, 1, 1.5], atol=1e-6)
    t_last = traj["durations_s"][-1]
    end = coeffs[-1] @ (t_last ** np.arange(6))
    np.testing.assert_allclose(end, [11, 1, 1.5], atol=1e-6)
    np.testing.assert_allclose(veh["path"][0], [1, 1, 1.5], atol=1e-9)
    np.testing.assert_allclose(veh["path"][-1], [11, 1, 1.5], atol=1e-9)
