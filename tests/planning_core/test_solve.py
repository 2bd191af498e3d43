"""The fixed-time seam: one problem type, one `solve(problem, method=...)`, one result type."""

import numpy as np
import pytest

from planning_core.fixed_time import STATUS_MESSAGES, FixedTimeProblem, FixedTimeResult
from planning_core.miqp import uniform_durations
from planning_core.miqp_model import MiqpResult
from planning_core.qp import solve_fixed_assignment_qp
from planning_core.socp import SocpResult, solve_fixed_assignment_socp
from planning_core.solve import METHODS, solve
from tests.planning_core.corridors import GOAL, START, WIDE

SIGMA = np.array([0, 0, 1, 1])
T = uniform_durations(10.0, 4)


def _problem(**kw) -> FixedTimeProblem:
    args = dict(start_m=START, goal_m=GOAL, polytopes=WIDE, durations_s=T, v_max_mps=4.0,
                a_max_mps2=4.0, segment_corridor=SIGMA)
    args.update(kw)
    return FixedTimeProblem(**args)


@pytest.mark.parametrize("method", ["socp", "qp"])
def test_solve_answers_as_the_backend_does(method):
    res = solve(_problem(), method)
    direct = (solve_fixed_assignment_socp(START, GOAL, WIDE, SIGMA, T, 4.0, 4.0)
              if method == "socp" else
              solve_fixed_assignment_qp(START, GOAL, WIDE, SIGMA, T, 4.0, 4.0, None))
    assert isinstance(res, FixedTimeResult)
    assert res.success and res.status == direct.status
    assert res.method == method
    np.testing.assert_allclose(res.coefficients, direct.coefficients, atol=1e-9)
    assert res.jerk_cost == pytest.approx(direct.jerk_cost, rel=1e-9)
    np.testing.assert_array_equal(res.segment_corridor, SIGMA)
    assert res.message == STATUS_MESSAGES[res.status]
    assert res.trajectory() is not None


def test_the_miqp_chooses_the_assignment_and_reports_its_backend():
    res = solve(_problem(segment_corridor=None), "miqp", time_limit_s=20.0)
    assert isinstance(res, MiqpResult)
    assert res.success and res.optimal and res.method == "miqp-scip"
    assert res.segment_corridor[0] == 0 and res.segment_corridor[-1] == 1
    assert res.iterations == res.nodes


def test_an_infeasible_problem_says_so_in_words():
    res = solve(_problem(v_max_mps=0.5), "socp")  # 0.5 m/s cannot cover 18 m in 10 s
    assert isinstance(res, SocpResult)
    assert not res.success and res.coefficients is None and res.trajectory() is None
    assert res.status == "infeasible" and "no plan" in res.message


def test_bad_calls_name_what_is_wrong():
    with pytest.raises(ValueError, match="method: one of 'socp', 'qp', 'miqp'"):
        solve(_problem(), "lp")
    with pytest.raises(ValueError, match="segment_corridor: method 'qp' needs"):
        solve(_problem(segment_corridor=None), "qp")
    with pytest.raises(ValueError, match="margin_m and limit_margin"):
        solve(_problem(segment_corridor=None, margin_m=0.1), "miqp")
    with pytest.raises(ValueError, match=r"segment_corridor: expected shape \(4,\)"):
        _problem(segment_corridor=np.array([0, 1]))
    with pytest.raises(ValueError, match="durations_s"):
        _problem(durations_s=np.array([1.0, -1.0]))
    with pytest.raises(ValueError, match="start_m"):
        _problem(start_m=np.zeros(2))
    assert set(METHODS) == {"socp", "qp", "miqp"}
