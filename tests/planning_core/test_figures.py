"""Report figures: the expected PNG set, each a readable non-blank image, and the CLI."""

from __future__ import annotations

import copy
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from planning_core.document import plan_document
from planning_core.figures import write_report
from planning_core.figures.fleet import critical_instant
from planning_core.figures.scene import plotted_vehicles, polytope_edges
from planning_core.mission import Mission, parse_mission
from planning_core.pipeline import plan_mission

REPO = Path(__file__).resolve().parents[2]
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
SINGLE = [
    "fig5_1_map_path_corridor.png",
    "fig5_2_velocity_acceleration.png",
    "fig5_3_trajectory_3d.png",
    "fig5_4_orthogonal_views.png",
]
MULTI_AFTER = [
    "fig5_5_environment.png",
    "fig5_6_initial_paths.png",
    "fig5_7_corridors.png",
    "fig5_8_trajectories.png",
    "fig5_11_snapshot_after.png",
    "fig5_12_separation_after.png",
]
MULTI_BEFORE = ["fig5_9_separation_before.png", "fig5_10_snapshot_before.png"]


def mission_doc(vehicles: int) -> dict:
    """10 x 6 x 3 m map with one box; with 2 vehicles their straight lines cross mid-map."""
    specs = [
        {"id": "uav_0", "start": [1, 1, 1.5], "goal": [9, 5, 1.5]},
        {"id": "uav_1", "start": [1, 5, 1.5], "goal": [9, 1, 1.5]},
    ]
    return {
        "schema": "corridor-gcs/mission/v1",
        "name": f"tiny-{vehicles}",
        "map": {
            "bounds": {"min": [0, 0, 0], "max": [10, 6, 3]},
            "resolution_m": 0.2,
            "obstacles": [{"type": "box", "min": [4.5, 0, 0], "max": [5.5, 2.5, 3]}],
        },
        "vehicles": [dict(s, radius_m=0.2, v_max=2.0, a_max=2.0) for s in specs[:vehicles]],
    }


@pytest.fixture(scope="module")
def single() -> tuple[dict, Mission, dict]:
    doc = mission_doc(1)
    mission = parse_mission(doc)
    return doc, mission, plan_document(plan_mission(mission))


@pytest.fixture(scope="module")
def double() -> tuple[dict, Mission, dict]:
    doc = mission_doc(2)
    mission = parse_mission(doc)
    return doc, mission, plan_document(plan_mission(mission))


def assert_pngs(paths: list[Path], names: list[str]) -> None:
    """Exactly `names` were written, each a valid PNG that is not blank."""
    from matplotlib.image import imread

    assert sorted(p.name for p in paths) == sorted(names)
    for p in paths:
        assert p.read_bytes()[:8] == PNG_MAGIC, p.name
        img = imread(p)
        assert img.ndim == 3 and img.shape[0] > 200 and img.shape[1] > 200, p.name
        assert float(np.var(img[..., :3])) > 0.0, f"{p.name} is blank"


def test_single_vehicle_report(single: tuple[dict, Mission, dict], tmp_path: Path,
                               capsys: pytest.CaptureFixture[str]) -> None:
    _, mission, plan = single
    messages: list[str] = []
    out = tmp_path / "new" / "dir"
    files = write_report(mission, plan, out, progress=messages.append)
    assert_pngs(files, SINGLE)
    assert all(f.parent == out for f in files)
    assert any("fig5_3_trajectory_3d.png" in m for m in messages)
    captured = capsys.readouterr()
    assert captured.out == "" and captured.err == ""  # progress only through the callback


def test_two_vehicles_without_initial_trajectory_skip_before(
        double: tuple[dict, Mission, dict], tmp_path: Path) -> None:
    _, mission, plan = double
    plan = copy.deepcopy(plan)
    for v in plan["vehicles"]:
        v.pop("initial_trajectory", None)
    messages: list[str] = []
    files = write_report(mission, plan, tmp_path, progress=messages.append)
    assert_pngs(files, SINGLE + MULTI_AFTER)
    assert any("5.9" in m and "skipped" in m for m in messages)


def test_two_vehicles_pipeline_document(double: tuple[dict, Mission, dict],
                                        tmp_path: Path) -> None:
    """The document as the pipeline writes it: 'before' figures iff it keeps initial ones."""
    _, mission, plan = double
    has_initial = any("initial_trajectory" in v for v in plan["vehicles"])
    files = write_report(mission, plan, tmp_path)
    assert_pngs(files, SINGLE + MULTI_AFTER + (MULTI_BEFORE if has_initial else []))


def test_two_vehicles_with_initial_trajectory_and_comparison(
        double: tuple[dict, Mission, dict], tmp_path: Path) -> None:
    _, mission, plan = double
    plan = copy.deepcopy(plan)
    for k, v in enumerate(plan["vehicles"]):
        v["initial_trajectory"] = copy.deepcopy(v["trajectory"])
        v["trajectory"]["t0_s"] += 4.0 * k  # a deconfliction delay for the second vehicle
    tr = plan["vehicles"][0]["initial_trajectory"]
    plan["comparison"] = [{"method": "miqp", "trajectory": tr}]
    files = write_report(mission, plan, tmp_path)
    assert_pngs(files, SINGLE + MULTI_AFTER + MULTI_BEFORE)
    names = [f.name for f in files]
    assert names.index("fig5_9_separation_before.png") < names.index("fig5_12_separation_after.png")


def test_critical_instant_is_the_conflict_time(double: tuple[dict, Mission, dict]) -> None:
    """The snapshot instant is the exact time of the (pre-deconfliction) conflict."""
    _, mission, plan = double
    before = any("initial_trajectory" in v for v in plan["vehicles"])
    dec = plan["deconfliction"]
    conflicts = (dec.get("initial_conflicts") if before else dec["conflicts"]) or []
    assert conflicts, "the crossing mission should conflict before deconfliction"
    vehicles = plotted_vehicles(mission, plan, lambda _m: None)
    t = critical_instant(vehicles, mission.planner.safety_margin_m, before=before)
    assert t == pytest.approx(conflicts[0]["time_s"], abs=1e-6)


def test_polytope_edges_general_polytope() -> None:
    cube = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], float)
    assert len(polytope_edges(cube)) == 12
    # a cube with one corner cut off: 7 old vertices + 3 new, 12 - 3 + 3 + 3 = 15 edges
    cut = np.vstack([cube[:-1], [[1, 1, 0.5], [1, 0.5, 1], [0.5, 1, 1]]])
    assert len(polytope_edges(cut)) == 15


def test_cli_report_prints_files(single: tuple[dict, Mission, dict], tmp_path: Path) -> None:
    doc, _, plan = single
    m_path, p_path = tmp_path / "M.json", tmp_path / "P.json"
    m_path.write_text(json.dumps(doc), encoding="utf-8")
    p_path.write_text(json.dumps(plan), encoding="utf-8")
    out = tmp_path / "figs"
    res = subprocess.run(
        [sys.executable, "-m", "planning_core", "report", str(m_path), str(p_path),
         "--out", str(out)],
        capture_output=True, text=True, cwd=REPO, timeout=120, check=False,
    )
    assert res.returncode == 0, res.stderr
    last = json.loads(res.stdout.strip().splitlines()[-1])
    assert isinstance(last, dict)
    assert_pngs([Path(f) for f in last["files"]], SINGLE)
    assert "fig5_1_map_path_corridor.png" in res.stderr


def test_malformed_plan_names_the_vehicle(single: tuple[dict, Mission, dict],
                                          tmp_path: Path) -> None:
    from planning_core.errors import PlanningError

    _, mission, plan = single
    bad = copy.deepcopy(plan)
    bad["vehicles"][0]["trajectory"]["durations_s"] = [-1.0]
    with pytest.raises(PlanningError, match=r"vehicles\[0\] \(uav_0\)"):
        write_report(mission, bad, tmp_path)
    with pytest.raises(PlanningError, match=r"plan\.vehicles"):
        write_report(mission, {"vehicles": []}, tmp_path)


def _texts(fig) -> list[str]:
    """Every legend entry, title and text box of a figure."""
    out = []
    for ax in fig.axes:
        out.append(ax.get_title())
        out += [t.get_text() for t in ax.texts]
        leg = ax.get_legend()
        if leg is not None:
            out += [t.get_text() for t in leg.get_texts()]
    return out


def test_compare_figures_name_each_method_once_and_never_in_red(
        single: tuple[dict, Mission, dict]) -> None:
    """5.2-5.4 in compare mode: the plan's own method is drawn once (not again as "sto-l2"),
    legends say what each method is (not its key), MIQP's time allocation is named, 5.3
    overlays the methods, and no curve takes the limit lines' red."""
    from matplotlib.colors import to_hex

    from planning_core.figures.single import fig_3d, fig_orthogonal, fig_profiles

    _, mission, plan = single
    doc = copy.deepcopy(plan)
    own = doc["vehicles"][0]["trajectory"]
    other = copy.deepcopy(own)
    other["durations_s"] = [1.1 * d for d in other["durations_s"]]
    doc["comparison"] = [{"method": "sto-l2", "trajectory": own},
                         {"method": "sto-l2+qp", "trajectory": other},
                         {"method": "miqp-sto-times", "trajectory": other}]
    vehicles = plotted_vehicles(mission, doc, lambda _m: None)
    fig = fig_profiles(mission, doc, vehicles)
    labels = _texts(fig)
    assert not any(lb.startswith(("sto-l2", "miqp-sto")) for lb in labels), labels
    assert sum("STO (L2 corridor penalty)" in lb for lb in labels) == 2  # once per panel
    assert any("STO + QP" in lb for lb in labels)
    assert any("MIQP (STO's time allocation)" in lb for lb in labels)
    red = to_hex("tab:red")
    for ax in fig.axes:
        for line in ax.get_lines():
            if not line.get_label().startswith("$"):  # the limit lines are v_max / a_max
                assert to_hex(line.get_color()) != red, line.get_label()
    labels3d = _texts(fig_3d(mission, vehicles, doc))
    assert any("STO + QP" in lb for lb in labels3d) and any("other methods" in lb
                                                             for lb in labels3d)
    assert any("STO + QP" in lb for lb in _texts(fig_orthogonal(mission, doc, vehicles)))


def test_side_views_fade_far_obstacles_and_stay_readable() -> None:
    """5.4 on a flat forest: the XZ/YZ strips are at least a third of the XY view's height, and
    trees far from the trajectory are faint (not one solid wall)."""
    from planning_core.figures.single import fig_orthogonal
    from planning_core.scenarios import load_scenario

    doc = load_scenario("forest")
    mission = parse_mission(doc)
    tr = {"t0_s": 0.0, "durations_s": [10.0],
          "coefficients": [[[2, 4.6, 0, 0, 0, 0], [2, 4.6, 0, 0, 0, 0], [1.5, 0, 0, 0, 0, 0]]]}
    plan = {"vehicles": [{"id": "uav_0", "trajectory": tr}]}
    fig = fig_orthogonal(mission, plan, plotted_vehicles(mission, plan, lambda _m: None))
    xy, xz, _yz = fig.axes[:3]
    h = [ax.get_position().height for ax in (xy, xz)]
    assert h[1] > h[0] / 3.5, h
    alphas = [p.get_alpha() for p in xz.patches if p.get_alpha() is not None]
    assert any(a < 0.2 for a in alphas) and any(a > 0.5 for a in alphas)
    assert "exaggerated" in xz.get_title()


def test_snapshot_after_states_the_separation_achieved(
        double: tuple[dict, Mission, dict]) -> None:
    from planning_core.figures.fleet import fig_snapshot

    _, mission, plan = double
    vehicles = plotted_vehicles(mission, plan, lambda _m: None)
    t = critical_instant(vehicles, mission.planner.safety_margin_m, before=False)
    texts = _texts(fig_snapshot(mission, vehicles, mission.planner.safety_margin_m, t, False))
    box = [x for x in texts if "separation kept" in x]
    assert box and "uav_0 – uav_1" in box[0] and "required" in box[0], texts
