"""Fleet deconfliction: prioritised planning in space and time (the default, `delay_rule =
"spacetime"`), the clearing schedule, and the seed's local temporal strategy (§3.6, §4.5,
Algorithm 1). This module chooses the rule and certifies the result; the parts live beside it:

- `deconflict_report.py`: the report, its rows (`DeconflictionRound`) and conflicts;
- `conflicts.py`: sampled conflict windows and the exact (incremental) separation certificate;
- `clearing.py`: departure delays that clear a vehicle, the priority order, the clearing rule;
- `prioritised.py`: the space-time rule's list schedule and its re-routes;
- `seed_rule.py`: the seed's loop.

Space and time (`schedule_spacetime`): list scheduling over the vehicles; each one placed keeps
its plan, departs later by its clearing delay, or flies a space-time route (`spacetime.py`
search, `separation.py` corridors that separate by construction, the fixed-assignment SOCP)
around the certified trajectories of those placed before it; every choice is checked with
the exact certificate, and those checks (each pair solved when the later of the two was
placed) are the fleet's certificate at the end, for every pair the schedule placed.

The seed's loop. Each round: detect pairwise conflicts by sampling at Δt_cd over the whole
mission (a vehicle waits at its start before t0 and hovers at its goal after landing), keep
the earliest event per unordered pair, sort by start time; for each event pick winner and
loser (kept per pair across rounds), inject Δt = max(α (t_e − t_s), Δt_min) into the
loser's pieces 0..k* in proportion to their durations (4.18), and re-optimise only the loser
with τ_{0..k*} frozen, waypoints from k* on frozen and a smaller time weight λ'_T
(frozen-segment STO, 4.37-4.38), then certify it.

Beyond the seed: the loop's stopping test and the reported `conflict_free` come from the exact
separation certificate (`certify.min_separation`), never from the coarse samples; a pair that
the samples miss but the certificate catches becomes an event around its closest approach.
With `delay_rule = "clearing"` the loser departs later by the smallest shift that clears it
(sampled) from every vehicle it has lost to, its certified trajectory unchanged; when no shift
can (the winner hovers on its path), the pair swaps roles. The seed's proportional delay
stalls on head-on encounters in a gap, whose conflict windows are a fraction of a second.
"""

from __future__ import annotations

import time
from collections.abc import Sequence

from planning_core.clearing import (
    CLEARING_BUFFER_M,
    MAX_CLEARING_DELAY_S,
    _ClearanceTable,
    choose_winner,
    clearing_delay,
    schedule_departures,
)
from planning_core.conflicts import detect_conflicts, exact_conflicts, pair_min_separation
from planning_core.deconflict_report import (
    Conflict,
    ConflictEvent,
    DeconflictionReport,
    DeconflictionRound,
)
from planning_core.mission import PlannerParams
from planning_core.occupancy import VoxelGrid
from planning_core.prioritised import _RerouteContext, reroute, schedule_spacetime
from planning_core.seed_rule import seed_rounds
from planning_core.vehicle_plan import VehiclePlan

__all__ = ["CLEARING_BUFFER_M", "MAX_CLEARING_DELAY_S", "Conflict", "ConflictEvent",
           "DeconflictionReport", "DeconflictionRound", "_ClearanceTable", "choose_winner",
           "clearing_delay", "deconflict", "detect_conflicts", "exact_conflicts",
           "pair_min_separation", "reroute", "schedule_departures", "schedule_spacetime"]


def deconflict(plans: Sequence[VehiclePlan], params: PlannerParams,
               grids: dict[float, VoxelGrid] | None = None
               ) -> tuple[tuple[VehiclePlan, ...], DeconflictionReport, tuple[VehiclePlan, ...]]:
    """Algorithm 1, the clearing schedule or prioritised space-time planning (`delay_rule`
    "seed", "clearing", "spacetime"), with the exact separation certificate. `grids`: the
    occupancy grid of each vehicle radius (needed for "spacetime" re-routes; without them it
    falls back to delays).

    Returns (plans, report, initial plans).
    """
    t_start = time.perf_counter()
    checked = None
    if params.delay_rule == "spacetime":
        if params.max_rounds == 0:  # R_max = 0: no deconfliction, only the certificate
            current, rows = list(plans), list[DeconflictionRound]()
        else:
            ctx = _RerouteContext(dict(grids or {}), {},
                                  min(p.trajectory.t0_s for p in plans))
            current, rows = schedule_spacetime(plans, params, ctx)
            # incremental: each pair was solved exactly when the later of the two was placed
            checked = ctx.checked
    elif params.delay_rule == "clearing":
        current, rows = schedule_departures(plans, params)
    else:
        current, rows = seed_rounds(plans, params)
    conflicts, min_sep, _ = exact_conflicts(current, params.safety_margin_m, checked)
    report = DeconflictionReport(tuple(rows), min_sep, not conflicts, tuple(conflicts),
                                 runtime_s=time.perf_counter() - t_start)
    return tuple(current), report, tuple(plans)
