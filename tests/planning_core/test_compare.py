"""The comparison table (seed Tables 5.1-5.3): every method's row, honest about MIQP."""

from planning_core.compare import COLUMNS, compare_methods, format_table
from planning_core.mission import parse_mission


def _mission():
    return parse_mission({
        "schema": "corridor-gcs/mission/v1",
        "map": {"bounds": {"min": [0, 0, 0], "max": [14, 6, 3]}, "resolution_m": 0.2,
                "obstacles": [{"type": "box", "min": [6, 0, 0], "max": [8, 3.5, 3]}]},
        "vehicles": [{"id": "a", "start": [1, 1, 1.5], "goal": [13, 1, 1.5], "radius_m": 0.3,
                      "v_max": 2.0, "a_max": 2.0}],
    })


def test_rows_for_every_method():
    found: dict = {}
    rows = compare_methods(_mission(), miqp_time_limit_s=5.0, trajectories=found)
    methods = [r["method"] for r in rows]
    assert methods == ["sto-l2", "sto-l1", "sto-log", "sto-l2+socp", "sto-l2+qp", "miqp",
                       "miqp-sto-times"]
    for r in rows:
        assert set(COLUMNS) <= set(r)
    socp, qp = rows[3], rows[4]
    for hard in (socp, qp):
        assert hard["certified_after_repair"]
        assert hard["max_corridor_violation_m"] == 0.0 and hard["max_velocity_violation"] == 0.0
        assert hard["total_time_s"] >= rows[0]["total_time_s"] - 1e-9
    # the exact cones admit STO's own times; the SOCP is never worse than the QP at them
    assert socp["total_time_s"] == rows[0]["total_time_s"]
    if qp["time_factor"] == 1.0:
        assert socp["jerk_cost"] <= qp["jerk_cost"] * (1 + 1e-6)
    for r in rows[5:]:
        assert isinstance(r["status"], str)
        if r["certified_after_repair"]:
            assert r["max_corridor_violation_m"] == 0.0
            # the same total time as STO
            assert abs(r["total_time_s"] - rows[0]["total_time_s"]) < 1e-6
        else:
            assert r["jerk_cost"] is None  # no plan: no numbers, not zeros
    assert "sto-l2+socp" in found and "sto-l2+qp" in found and "plan" in found
    table = format_table(rows)
    assert "sto-log" in table and "certified" in table


def test_plan_with_method_miqp_is_certified():
    from dataclasses import replace

    from planning_core.pipeline import plan_mission

    mission = _mission()
    mission = replace(mission, planner=replace(mission.planner, method="miqp"))
    plan = plan_mission(mission)
    vp = plan.vehicles[0]
    assert vp.certificate.feasible
    assert any(r.startswith("miqp (") for r in vp.repairs)
    assert vp.metrics.max_corridor_violation_m == 0.0


def test_miqp_times_sto_skips_the_uniform_attempt():
    from dataclasses import replace

    import numpy as np

    from planning_core.pipeline import plan_mission

    mission = _mission()
    mission = replace(mission, planner=replace(mission.planner, method="miqp",
                                               miqp_times="sto"))
    vp = plan_mission(mission).vehicles[0]
    assert vp.certificate.feasible
    note = next(r for r in vp.repairs if r.startswith("miqp ("))
    assert "uniform" not in note and "x1 STO times" in note
    assert np.ptp(vp.trajectory.durations_s) > 1e-6  # STO's own (non-uniform) allocation
