"""The ledger's box prefilter: a certified lower bound, never a changed answer."""

from __future__ import annotations

import numpy as np

from gcs_service import airspace
from gcs_service.airspace import Reservation, first_conflict
from gcs_service.setpoints import GeoPoint
from planning_core.trajectory import PiecewisePolynomial


def _random_claim(rng: np.random.Generator, mission: str, vid: str, spread_m: float,
                  origin: GeoPoint | None = None) -> Reservation:
    n = int(rng.integers(1, 4))
    c = rng.normal(0.0, 1.0, (n, 3, 6)) * np.array([1.0, 1.0, 0.3, 0.05, 0.01, 0.002])
    c[:, :, 0] += rng.uniform(-spread_m, spread_m, 3)
    tr = PiecewisePolynomial(rng.uniform(0.5, 3.0, n), c, float(rng.uniform(0, 5)))
    return Reservation(mission, vid, 0.3, 0.2, origin, tr, None, "i")


def test_the_box_holds_every_point_of_the_claim() -> None:
    rng = np.random.default_rng(7)
    for _ in range(200):
        r = _random_claim(rng, "m", "v", 5.0)
        lo, hi = airspace._bernstein_box(r)
        t = np.linspace(r.t_start_s - 1.0, r.trajectory.end_time_s + 1.0, 400)
        p = r.trajectory.evaluate(t)
        assert np.all(p >= lo - 1e-9) and np.all(p <= hi + 1e-9)


def test_the_prefilter_never_changes_the_answer(monkeypatch) -> None:
    rng = np.random.default_rng(11)
    o1, o2 = GeoPoint(48.0, 11.0, 500.0), GeoPoint(48.00005, 11.00003, 501.0)
    cases = []
    for _ in range(60):
        cand = [_random_claim(rng, "new", f"c{j}", 6.0, o1) for j in range(2)]
        act = [_random_claim(rng, f"m{j}", f"a{j}", 6.0, o2 if j % 2 else None)
               for j in range(3)]
        cases.append((cand, act))
    with_boxes = [first_conflict(c, a) for c, a in cases]
    monkeypatch.setattr(airspace, "_boxes_apart_m", lambda a, b, cache: 0.0)
    without = [first_conflict(c, a) for c, a in cases]
    assert with_boxes == without
    assert any(w is None for w in without) and any(w is not None for w in without)
