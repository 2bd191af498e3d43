"""STO's sampled penalties: the control-point skip changes nothing, and its bound holds."""

import numpy as np
import pytest

from planning_core import sto_penalty
from planning_core.minco import solve_coefficients
from planning_core.mission import parse_mission
from planning_core.pipeline import plan_mission
from planning_core.scenarios import load_scenario


def _interpreted(fn):
    return getattr(fn, "py_func", fn)  # numba's plain function (or the AOT build's)


@pytest.fixture(scope="module")
def forest_problem():
    plan = plan_mission(parse_mission(load_scenario("forest")))
    vp = plan.vehicles[0]
    return vp.problem, vp.sto


def _penalty_args(problem, q, T, v_scale=1.0):
    head = np.zeros((3, 3))
    head[0] = problem.start_m
    tail = np.zeros((3, 3))
    tail[0] = problem.goal_m
    c, _ = solve_coefficients(head, tail, np.ascontiguousarray(q), np.ascontiguousarray(T))
    A = np.ascontiguousarray(problem.polytope_A, float)
    b = np.ascontiguousarray(problem.polytope_b, float)
    sigma = np.ascontiguousarray(problem.segment_corridor, np.int64)
    return (c, T, A, b, sigma, 10, 1e4, 1e4, 1e4, problem.v_max * 0.995 * v_scale,
            problem.a_max * 0.995 * v_scale, 0, 0.03)


def _run(fn, args, n, integral):
    c = args[0]
    gc = np.zeros_like(c)
    gT = np.zeros(n)
    viol = np.zeros(3)
    total = fn(*args, gc, gT, viol, integral)
    return total, gc, gT, viol


@pytest.mark.parametrize("noise_m", [0.0, 0.3, 1.5])
@pytest.mark.parametrize("integral", [0, 1])
def test_skipping_by_control_points_is_bit_identical_to_sampling_everything(
        forest_problem, monkeypatch, noise_m, integral):
    """With the skip disabled (an infinite slack: no bound is ever inside its limit) the
    interpreted kernel samples every face and limit of every piece; with it, the penalty, the
    gradients and the violations are the same to the last bit, near the optimum (most terms
    skipped) and off it (violations on many pieces)."""
    problem, result = forest_problem
    rng = np.random.default_rng(7)
    q = result.waypoints_m + rng.normal(0.0, noise_m, result.waypoints_m.shape)
    T = result.durations_s * (1.0 - 0.2 * (noise_m > 0))
    args = _penalty_args(problem, q, T)
    fn = _interpreted(sto_penalty.penalties)
    skipped = _run(fn, args, T.shape[0], integral)
    monkeypatch.setattr(sto_penalty, "_SLACK", np.inf)
    full = _run(fn, args, T.shape[0], integral)
    assert skipped[0] == full[0]
    for got, want in zip(skipped[1:], full[1:], strict=True):
        np.testing.assert_array_equal(got, want)
    if noise_m > 0:
        assert full[0] > 0.0 and full[3].max() > 0.0  # the comparison saw active terms


def test_compiled_penalties_equal_the_interpreted_ones(forest_problem):
    problem, result = forest_problem
    q = result.waypoints_m + 0.5
    T = result.durations_s * 0.7
    args = _penalty_args(problem, q, T)
    compiled = _run(sto_penalty.penalties, args, T.shape[0], 0)
    interpreted = _run(_interpreted(sto_penalty.penalties), args, T.shape[0], 0)
    assert compiled[0] == interpreted[0]
    for got, want in zip(compiled[1:], interpreted[1:], strict=True):
        np.testing.assert_array_equal(got, want)


def test_control_points_bound_position_speed_and_acceleration_on_the_whole_piece():
    """The convex-hull bounds the skip relies on: for random quintics, every dense sample of
    n·p, ‖v‖ and ‖a‖ is at most its control-point bound."""
    rng = np.random.default_rng(3)
    control = _interpreted(sto_penalty._control_points)
    max_norm = _interpreted(sto_penalty._max_norm_diff)
    t_frac = np.linspace(0.0, 1.0, 401)
    for _ in range(50):
        Ti = float(rng.uniform(0.2, 4.0))
        c = rng.normal(0.0, 1.0, (6, 3)) / Ti ** np.arange(6)[:, None]
        P = np.empty((6, 3))
        control(c, 0, Ti, P)
        t = t_frac * Ti
        powers = t[:, None] ** np.arange(6)
        pos = powers @ c
        vel = (powers[:, :5] * np.arange(1, 6)) @ c[1:]
        acc = (powers[:, :4] * np.array([2.0, 6.0, 12.0, 20.0])) @ c[2:]
        np.testing.assert_allclose(P[0], c[0], atol=1e-12)  # the ends interpolate
        np.testing.assert_allclose(P[5], pos[-1], atol=1e-9)
        n = rng.normal(size=3)
        n /= np.linalg.norm(n)
        assert (pos @ n).max() <= (P @ n).max() + 1e-9
        assert np.linalg.norm(vel, axis=1).max() <= max_norm(P, 1, 5.0 / Ti) + 1e-9
        assert np.linalg.norm(acc, axis=1).max() <= max_norm(P, 2, 20.0 / Ti**2) + 1e-9
