"""What the fleet's deconfliction reports: conflicts, the rounds (Table 5.5's rows), the
exact certificate's verdict and the delay against its lower bound (`bounds.py`)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from planning_core.bounds import DelayBound


@dataclass(frozen=True)
class Conflict:
    """Two vehicles closer than required: minimum distance and when it happens."""

    vehicle_a: str
    vehicle_b: str
    min_distance_m: float
    required_m: float
    time_s: float


@dataclass(frozen=True)
class DeconflictionRound:
    """One row of the rounds table (the seed's Table 5.5): in round `round`, the pair (ids),
    its winner and loser, the conflict window [t_s, t_e] (s), the loser's injected delay (s),
    its new arrival (s) and whether it is certified; the space-time rule adds how the loser
    was resolved ("delay", "route" or "none") and, when unresolved, the spot (m) and why."""

    round: int
    pair: tuple[str, str]
    winner: str
    loser: str
    window_s: tuple[float, float]
    delay_s: float
    loser_final_time_s: float
    loser_feasible: bool
    resolution: str | None = None
    spot_m: tuple[float, float, float] | None = None
    reason: str | None = None

    def to_json(self) -> dict[str, Any]:
        """The plan document's row (contract: corridor-gcs/plan/v1 `deconfliction.rounds`)."""
        out: dict[str, Any] = {"round": int(self.round), "pair": list(self.pair),
                               "winner": self.winner, "loser": self.loser,
                               "window_s": [float(t) for t in self.window_s],
                               "delay_s": float(self.delay_s)}
        if self.resolution is not None:
            out["resolution"] = self.resolution
        if self.spot_m is not None:
            out["spot_m"] = [float(x) for x in self.spot_m]
        out["loser_final_time_s"] = float(self.loser_final_time_s)
        out["loser_feasible"] = bool(self.loser_feasible)
        if self.reason is not None:
            out["reason"] = self.reason
        return out


@dataclass(frozen=True)
class DeconflictionReport:
    """Rounds of the deconfliction loop and the exact separation certificate after it."""

    rounds: tuple[DeconflictionRound, ...] = ()
    min_separation_m: float = float("inf")
    conflict_free: bool = True
    conflicts: tuple[Conflict, ...] = ()
    runtime_s: float = 0.0
    initial_min_separation_m: float = float("inf")
    initial_conflicts: tuple[Conflict, ...] = ()
    total_added_delay_s: float = 0.0  # Σ (arrival − free-flight arrival) over the vehicles
    delay_bound: DelayBound | None = None  # for a wall with one gap (bounds.py), else None


@dataclass(frozen=True)
class ConflictEvent:
    """Vehicles i, j (indices) closer than required over [t_start_s, t_end_s]."""

    i: int
    j: int
    t_start_s: float
    t_end_s: float
