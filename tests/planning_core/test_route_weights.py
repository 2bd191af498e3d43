"""STO's time weight from the route's shape, and what it buys on the bench maps (issue 14)."""

from __future__ import annotations

import numpy as np
import pytest

from planning_core.mission import parse_mission
from planning_core.pipeline import plan_vehicle
from planning_core.scenarios import load_scenario
from planning_core.sto import StoParams
from planning_core.timing import (
    PIECE_LENGTH_STRAIGHT_M,
    TIME_WEIGHT_STRAIGHT,
    TIME_WEIGHT_WINDING,
    route_bend_per_m,
    route_sto_weights,
)


def test_a_right_angle_adds_one_per_route_length():
    route = np.array([[0.0, 0, 0], [10, 0, 0], [10, 10, 0]])
    assert route_bend_per_m(route) == pytest.approx(1.0 / 20.0)
    assert route_bend_per_m(route[:2]) == 0.0
    # repeated points (zero-length segments) do not count as turns
    assert route_bend_per_m(np.vstack((route[:2], route[1:]))) == pytest.approx(0.05)


def test_straight_routes_keep_the_seed_weight_and_winding_ones_get_the_larger():
    straight = np.array([[0.0, 0, 0], [30, 0, 0], [60, 1, 0]])
    assert route_sto_weights(straight) == (TIME_WEIGHT_STRAIGHT, PIECE_LENGTH_STRAIGHT_M)
    zigzag = np.array([[0.0, 0, 0], [5, 0, 0], [5, 5, 0], [10, 5, 0], [10, 10, 0]])
    w, piece = route_sto_weights(zigzag)
    assert w == TIME_WEIGHT_WINDING and piece > 100.0
    theta = np.arccos(0.72)  # 1 - cos = 0.28 over 10 m: 0.028 per metre, part way
    between = np.array([[0.0, 0, 0], [5, 0, 0], [5 + 5 * np.cos(theta), 5 * np.sin(theta), 0]])
    assert route_bend_per_m(between) == pytest.approx(0.028)
    w, _ = route_sto_weights(between)
    assert TIME_WEIGHT_STRAIGHT < w < TIME_WEIGHT_WINDING


def test_the_window_is_flown_faster_than_with_the_seed_sto_and_still_certified():
    m = parse_mission(load_scenario("window"))
    v = m.vehicles[0]
    ours = plan_vehicle(m.map, v, m.planner)
    seed = plan_vehicle(m.map, v, m.planner, StoParams(penalty=m.planner.corridor_penalty))
    assert ours.certificate.feasible and seed.certificate.feasible
    assert ours.metrics.total_time_s < 0.9 * seed.metrics.total_time_s
    assert ours.metrics.max_speed <= v.v_max and ours.metrics.max_speed > 0.99 * v.v_max


def test_forest_dense2_within_two_percent_of_gcopters_flight_time_at_its_jerk():
    """Issue 14's quality goal on the hardest bench map, against GCOPTER's certified plan on
    it (`bench/bench_gcopter.py`, --limit-scale 0.995: T 22.96 s, jerk 32.2 in BENCHMARKS.md):
    flight time within +2 %, jerk within 1.2x, and the exact certificate."""
    gcopter_time_s, gcopter_jerk = 22.96, 32.2
    m = parse_mission(load_scenario("forest_dense2"))
    vp = plan_vehicle(m.map, m.vehicles[0], m.planner)
    assert vp.certificate.feasible and not vp.repairs
    assert vp.metrics.total_time_s <= 1.02 * gcopter_time_s
    assert vp.metrics.jerk_cost <= 1.2 * gcopter_jerk
