"""A feasible piece → polytope assignment at fixed times, found by alternation.

The MIQP's hard part at the seed's uniform time allocation is finding any feasible assignment:
pieces of equal duration must fit boxes of very different sizes, and SCIP's relaxation says
little about which. This heuristic alternates two convex/combinatorial steps, in the spirit of
the alternation of Marcucci et al. ("Fast path planning through large collections of safe
boxes", 2024) between a box sequence and a continuous problem:

1. With σ fixed, the soft-corridor SOCP (`solve_fixed_assignment_socp`, exact dynamics, an L1
   penalty on each piece's corridor slack) gives the minimum-jerk curve and its violations.
2. With the curve fixed, σ is re-chosen for all pieces at once by dynamic programming: each
   piece costs the worst violation of its six control points in the candidate polytope,
   consecutive pieces must use intersecting polytopes (they share a control point), the first
   piece's polytope must hold the start and the last's the goal.

The slack weight is raised in steps (a light penalty lets the curve find its way, a heavy one
pushes it inside). When the alternation cycles, a local search takes over: from σ it tries
every one-move neighbour near the pieces that still need slack — a piece changes polytope,
or a polytope gains a piece that another run loses, the pieces between shifting by one (at
equal durations this is the move that gives a box more time) — and keeps the best.

It stops with a hard-feasible, certified curve once a σ needs no slack, or reports failure
when no move helps, after its rounds, or when its budget of SOCP solves (`max_solves`) is
spent. Deterministic: the budget is a count, so the answer is a function of the input alone;
the wall-clock `time_budget_s` is only an outer safety net, and when it is what stopped the
search the result says so (`stop == "wall_clock"`).

Measured on the forest at the seed's uniform times (31 pieces, 24 boxes): the alternation
alone stalls with 0.83 m of slack at one corner; with the local search it finds a certified
assignment in 3.7 s (bench/bench_miqp.py), where SCIP alone finds none in 10 s.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.optimize import linprog

from planning_core.fixed_time import FixedTimeProblem
from planning_core.polytope import Polytopes, axis_bounds, unit_rows
from planning_core.socp import SocpResult, solve_fixed_assignment_socp
from planning_core.trajectory import PiecewisePolynomial

__all__ = [
    "AssignmentSearch",
    "SearchOptions",
    "covering_assignment",
    "meets_matrix",
    "resample_assignment",
    "search_assignment",
]

SLACK_TOL_M = 1e-7


@dataclass(frozen=True, eq=False)
class AssignmentSearch:
    """Outcome of `search_assignment`.

    success: `result` is a certified hard SOCP solution on `sigma`. sigma (N,) the last
    assignment tried; rounds: soft solves done; max_slack_m per round (metres); runtime_s.
    solves: SOCP solves made (soft and hard); stop: why it ended — "found", "exhausted" (no
    move helps, or the rounds are done), "solve_budget" (`max_solves` spent) or
    "wall_clock" (the outer time net fired: the only machine-dependent ending).
    """

    success: bool
    sigma: np.ndarray
    result: SocpResult | None
    rounds: int
    max_slack_m: tuple[float, ...]
    runtime_s: float
    solves: int = 0
    stop: str = "exhausted"


def resample_assignment(durations_from_s: np.ndarray, sigma_from: np.ndarray,
                        durations_to_s: np.ndarray) -> np.ndarray:
    """σ for a new time grid: each new piece takes the polytope of the old piece holding its
    midpoint time (both grids are scaled to the same total). Returns (N_to,) int."""
    b_from = np.concatenate(([0.0], np.cumsum(durations_from_s)))
    b_to = np.concatenate(([0.0], np.cumsum(durations_to_s)))
    mids = 0.5 * (b_to[:-1] + b_to[1:]) * b_from[-1] / b_to[-1]
    idx = np.clip(np.searchsorted(b_from, mids, side="right") - 1, 0, len(sigma_from) - 1)
    return np.asarray(np.asarray(sigma_from, dtype=np.int64)[idx])


def covering_assignment(traj: PiecewisePolynomial, T: np.ndarray, guess: np.ndarray,
                        polys: list[tuple[np.ndarray, np.ndarray]],
                        samples: int = 16) -> np.ndarray:
    """Per new piece, the polytope near `guess` (±2) that best contains STO's sub-arc.

    Midpoint resampling can give consecutive pieces polytopes that do not meet; choosing the
    polytope with the smallest sampled violation of the piece's stretch of the STO curve keeps
    the reference (and the incumbent SOCP on it) feasible far more often. T (N,) the new
    durations (scaled to the trajectory's total), guess (N,) int; returns (N,) int.
    """
    b = np.concatenate(([0.0], np.cumsum(T))) * traj.total_time_s / float(np.sum(T))
    out = np.array(guess, dtype=np.int64)
    for i in range(T.size):
        pts = traj.evaluate(np.linspace(b[i], b[i + 1], samples))
        cands = range(max(0, int(guess[i]) - 2), min(len(polys), int(guess[i]) + 3))
        out[i] = min(cands, key=lambda p: (float(np.max(pts @ polys[p][0].T - polys[p][1])),
                                           abs(p - int(guess[i]))))
    return out


def meets_matrix(polytopes: Polytopes, margin_m: float = 0.0) -> np.ndarray:
    """(P, P) bool: polytopes p and q, each shrunk by `margin_m`, share a point strictly
    inside (a piece in p may then be followed by one in q; boxes that only touch do not)."""
    polys = [(A, b - margin_m - 1e-9) for A, b in unit_rows(polytopes)]
    P = len(polys)
    is_box = [bool(np.all(np.count_nonzero(p[0], axis=1) == 1)) for p in polys]
    boxes = [axis_bounds(p) if is_box[k] else None for k, p in enumerate(polys)]
    out = np.eye(P, dtype=bool)
    for p in range(P):
        for q in range(p + 1, P):
            bp, bq = boxes[p], boxes[q]
            if bp is not None and bq is not None:  # boxes: the overlap box is non-empty
                out[p, q] = out[q, p] = bool(np.all(np.maximum(bp[0], bq[0])
                                                    < np.minimum(bp[1], bq[1])))
                continue
            res = linprog(np.zeros(3), A_ub=np.vstack((polys[p][0], polys[q][0])),
                          b_ub=np.concatenate((polys[p][1], polys[q][1])),
                          bounds=[(None, None)] * 3, method="highs")
            out[p, q] = out[q, p] = res.status == 0
    return out


def _violations(ctrl: np.ndarray, polys: Polytopes, allowed: list[list[int]]) -> np.ndarray:
    """(N, P) worst violation (m, ≥ 0) of each piece's control points (N, 6, 3) per polytope;
    +inf where the polytope is not allowed for the piece."""
    n = ctrl.shape[0]
    out = np.full((n, len(polys)), np.inf)
    for i in range(n):
        for p in allowed[i]:
            A, b = polys[p]
            out[i, p] = max(0.0, float(np.max(ctrl[i] @ np.asarray(A).T - np.asarray(b))))
    return out


def _best_sequence(cost: np.ndarray, meets: np.ndarray, previous: np.ndarray) -> np.ndarray:
    """Viterbi: σ minimising Σ_i cost[i, σ_i] (ties: fewer changes from `previous`) with
    meets[σ_i, σ_{i+1}] for every i. cost (N, P) may hold inf. Returns (N,) int."""
    n, P = cost.shape
    change = 1e-9 * (np.arange(P)[None, :] != previous[:, None])
    c = cost + change
    value = c[0].copy()
    back = np.zeros((n, P), dtype=np.int64)
    penalty = np.where(meets, 0.0, np.inf)
    for i in range(1, n):
        total = value[:, None] + penalty  # (from, to)
        back[i] = np.argmin(total, axis=0)
        value = total[back[i], np.arange(P)] + c[i]
    seq = np.empty(n, dtype=np.int64)
    seq[-1] = int(np.argmin(value))
    for i in range(n - 1, 0, -1):
        seq[i - 1] = back[i, seq[i]]
    return seq


class _Budget:
    """Counts SOCP solves against `max_solves`; the wall clock is the outer net."""

    def __init__(self, max_solves: int | None, time_budget_s: float) -> None:
        self.max_solves, self.time_budget_s = max_solves, time_budget_s
        self.t0 = time.perf_counter()
        self.solves = 0

    def spent(self) -> str | None:
        """"solve_budget" or "wall_clock" once either is used up, else None."""
        if self.max_solves is not None and self.solves >= self.max_solves:
            return "solve_budget"
        if time.perf_counter() - self.t0 > self.time_budget_s:
            return "wall_clock"
        return None

    def elapsed_s(self) -> float:
        return time.perf_counter() - self.t0


@dataclass(frozen=True)
class SearchOptions:
    """The search's knobs (see `search_assignment`)."""

    window: int | None = 3
    max_rounds: int = 10
    weights: Sequence[float] = (1.0, 10.0, 100.0, 1e3)
    max_moves: int = 12
    max_solves: int | None = 400
    time_budget_s: float = float("inf")
    accept_ratio: float = 0.5


class _Search:
    """One search's state: the problem, the allowed polytopes, the budget, the slack history."""

    def __init__(self, problem: FixedTimeProblem, meets: np.ndarray,
                 opts: SearchOptions) -> None:
        self.problem, self.meets, self.opts = problem, meets, opts
        self.budget = _Budget(opts.max_solves, opts.time_budget_s)
        self.history: list[float] = []
        polytopes = problem.polytopes
        n, P = np.size(problem.durations_s), len(polytopes)
        ref = np.asarray(problem.segment_corridor, dtype=np.int64)
        self.allowed = [[p for p in range(P)
                         if opts.window is None or abs(p - int(ref[i])) <= opts.window]
                        for i in range(n)]
        for i, point in ((0, problem.start_m), (n - 1, problem.goal_m)):
            self.allowed[i] = [p for p in self.allowed[i] if np.all(
                np.asarray(polytopes[p][0]) @ np.asarray(point, float)
                <= polytopes[p][1] + 1e-9)]

    def solve(self, sig: np.ndarray, weight: float | None) -> SocpResult:
        """The hard SOCP on σ (weight None), or the soft one with that slack weight."""
        self.budget.solves += 1
        p = self.problem
        return solve_fixed_assignment_socp(p.start_m, p.goal_m, p.polytopes, sig,
                                           p.durations_s, p.v_max_mps, p.a_max_mps2,
                                           margin_m=p.margin_m, limit_margin=p.limit_margin,
                                           soft_corridor_weight=weight,
                                           certify=weight is None)

    def soft_slack(self, sig: np.ndarray, weight: float) -> tuple[float, np.ndarray] | None:
        """(Σ slack, slack (N,)) of the soft SOCP on σ, or None if it does not solve."""
        soft = self.solve(sig, weight)
        if not soft.success or soft.slack_m is None:
            return None
        return float(np.sum(soft.slack_m)), soft.slack_m

    def done(self, success: bool, sig: np.ndarray, result: SocpResult | None,
             stop: str) -> AssignmentSearch:
        return AssignmentSearch(success, sig, result, len(self.history), tuple(self.history),
                                self.budget.elapsed_s(), self.budget.solves, stop)

    def alternate(self, sigma: np.ndarray) -> tuple[np.ndarray, AssignmentSearch | None]:
        """Soft SOCP ↔ DP re-assignment at each weight in turn; (σ, a final answer or None
        when the alternation cycles and the local search should take over)."""
        T = np.asarray(self.problem.durations_s, float)
        for weight in self.opts.weights:
            seen: set[bytes] = set()
            for _ in range(self.opts.max_rounds):
                if (why := self.budget.spent()) is not None:
                    return sigma, self.done(False, sigma, None, why)
                seen.add(sigma.tobytes())
                soft = self.solve(sigma, weight)
                if not soft.success or soft.coefficients is None or soft.slack_m is None:
                    break
                self.history.append(float(np.max(soft.slack_m)))
                if self.history[-1] <= SLACK_TOL_M:
                    hard = self.solve(sigma, None)
                    if hard.success:
                        return sigma, self.done(True, sigma, hard, "found")
                ctrl = PiecewisePolynomial(T, soft.coefficients).bezier_control_points()
                new = _best_sequence(_violations(ctrl, self.problem.polytopes, self.allowed),
                                     self.meets, sigma)
                if new.tobytes() in seen:
                    break
                sigma = new
        return sigma, None

    def local_search(self, sigma: np.ndarray) -> AssignmentSearch:
        """One-move neighbours of σ near the pieces that still need slack, the best kept."""
        last_weight = self.opts.weights[-1]
        if (why := self.budget.spent()) is not None:
            return self.done(False, sigma, None, why)
        best = self.soft_slack(sigma, last_weight)
        for _ in range(self.opts.max_moves):
            if best is None:
                break
            total, slack = best
            self.history.append(float(np.max(slack)))
            if self.history[-1] <= SLACK_TOL_M:
                hard = self.solve(sigma, None)
                if hard.success:
                    return self.done(True, sigma, hard, "found")
                break
            move = None
            for cand in _neighbours(sigma, np.flatnonzero(slack > SLACK_TOL_M), self.allowed,
                                    self.meets):
                if (why := self.budget.spent()) is not None:
                    return self.done(False, sigma, None, why)
                got = self.soft_slack(cand, last_weight)
                if got is not None and got[0] < total - 1e-9 and (
                        move is None or got[0] < move[1][0]):
                    move = (cand, got)
                    if got[0] <= self.opts.accept_ratio * total:
                        break  # good enough: take it without trying the rest
            if move is None:
                break
            sigma, best = move
        return self.done(False, sigma, None, "exhausted")


def search_assignment(problem: FixedTimeProblem, meets: np.ndarray,
                      options: SearchOptions = SearchOptions()) -> AssignmentSearch:
    """Alternate soft SOCP and DP re-assignment from the problem's σ until no slack is left.

    Args:
        problem: the fixed-time problem; its polytopes with unit-norm rows (metres), its
            `segment_corridor` (N,) the initial σ, its margins passed to every SOCP (the
            MIQP's tightening).
        meets: (P, P) bool, polytopes p, q intersect (a piece may follow p with q).
        options.window: piece i may use polytopes within ±window of the initial σ(i) (None:
            any). options.weights: L1 slack weights of the alternation, in order (a
            continuation: a light penalty lets the curve find its way, a heavy one pushes it
            inside). options.max_rounds: alternation rounds per weight; options.max_moves:
            local-search steps after it (each tries every one-move neighbour of σ near the
            pieces with slack, keeps the best: a piece changes polytope, or a polytope gains a
            piece that another run loses, shifting the pieces between — the move that
            redistributes time). options.max_solves: the budget, in SOCP solves (None:
            unbounded; deterministic). options.time_budget_s: the outer wall-clock net; when
            it ends the search, `stop` says "wall_clock". options.accept_ratio: a local-search
            step takes the first move that cuts the total slack to this fraction, else the
            best of all moves.
    """
    if problem.segment_corridor is None:
        raise ValueError("segment_corridor: the search starts from an assignment")
    search = _Search(problem, meets, options)
    sigma, answer = search.alternate(np.asarray(problem.segment_corridor, dtype=np.int64).copy())
    return answer if answer is not None else search.local_search(sigma)


def _neighbours(sigma: np.ndarray, bad: np.ndarray, allowed: list[list[int]],
                meets: np.ndarray, reach: int = 2,
                shift_reach: int | None = None) -> list[np.ndarray]:
    """Assignments one move from σ near the pieces `bad`: one piece within ±reach of a bad
    one takes another allowed polytope; or a bad piece's polytope gains a piece that a run
    within ±shift_reach (None: anywhere) loses. Only sequences of allowed polytopes whose
    consecutive polytopes meet."""
    n = sigma.size
    out: list[np.ndarray] = []
    seen: set[bytes] = {sigma.tobytes()}
    for i in bad.tolist():
        for j in range(max(0, i - reach), min(n, i + reach + 1)):
            for p in allowed[j]:
                if p == sigma[j]:
                    continue
                if (j > 0 and not meets[sigma[j - 1], p]) or (j < n - 1
                                                              and not meets[p, sigma[j + 1]]):
                    continue
                cand = sigma.copy()
                cand[j] = p
                key = cand.tobytes()
                if key not in seen:
                    seen.add(key)
                    out.append(cand)
    # time moves: one more piece for the polytope of a bad piece, one fewer for another run
    # within ±shift_reach pieces (the pieces between shift by one)
    far = n if shift_reach is None else shift_reach
    for i in bad.tolist():
        for k in range(max(0, i - far), min(n, i + far + 1)):
            if k == i or (0 < k < n - 1 and sigma[k] not in (sigma[k - 1], sigma[k + 1])
                          and not meets[sigma[k - 1], sigma[k + 1]]):
                continue
            seq = list(sigma.tolist())
            del seq[k]
            seq.insert(i if k > i else i - 1, int(sigma[i]))
            cand = np.asarray(seq, dtype=np.int64)
            key = cand.tobytes()
            if key in seen or any(int(cand[j]) not in allowed[j] for j in range(n)):
                continue
            if not all(meets[cand[j], cand[j + 1]] for j in range(n - 1)):
                continue
            seen.add(key)
            out.append(cand)
    return out
