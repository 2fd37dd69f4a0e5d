"""Timing stage of the decomposed planner: visit steps and the path for a fixed route.

For one UAV and its node order, the thesis MILP with every binary fixed — the visit step of
each node, the home step, the speed sector of each step — is a linear program over the
positions and velocities (5.5, 5.10-5.13, 5.18-5.20, 5.14-5.16, 5.25, 5.44). The sectors
come from a grid reference flown through the chosen visit steps (straight or dog-leg legs,
:mod:`kinematics`). One model per UAV is built once; each candidate timing only changes
column bounds and is re-solved from the previous basis in milliseconds. A local search over
the visit steps (shift one by +-1) minimises the acceleration cost per finish step; the
fleet's finish step is then chosen to minimise ``gamma * max finish + sum acceleration``.
"""

from __future__ import annotations

import heapq
import itertools
import math
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, replace

import highspy
import numpy as np

from ground_station.planning.kinematics import VISIT_BOX_USE, fit_leg
from ground_station.planning.milp import Corridor, MilpModel, MilpParts, corridor_around
from ground_station.planning.problem import PlanningProblem
from ground_station.planning.schedule import BASE, Schedule, UavSchedule, deliveries_after, objective_terms


@dataclass(frozen=True, kw_only=True)
class TimedUav:
    """A UAV's best path for one timing: acceleration cost, finish step, the schedule."""

    acceleration: float
    finish_step: int
    schedule: UavSchedule
    steps: tuple[int, ...]


LATER_STEPS = 12  # how much later than its grounded finish a UAV's timing may finish


class UavTimingModel:
    """The thesis MILP for one UAV and its nodes, as an LP re-solved per candidate timing."""

    def __init__(
        self,
        problem: PlanningProblem,
        uav_id: str,
        nodes: tuple[str, ...],
        ref_steps: tuple[int, ...],
        ref_finish: int,
        *,
        ref_pos: np.ndarray | None = None,
        slack_steps: int = 3,
        later_steps: int = LATER_STEPS,
    ) -> None:
        spec = next(u for u in problem.uavs if u.uav_id == uav_id)
        # Horizon cut one step after the latest finish considered: beyond it the UAV holds
        # station at the base (v = -w, no cost), and the step after a finish carries the
        # deceleration to it, so the cut changes no objective value.
        n_steps = min(problem.params.horizon_steps, ref_finish + later_steps + 1)
        self.max_finish = min(problem.params.horizon_steps, ref_finish + later_steps)
        self.problem = replace(
            problem,
            uavs=(spec,),
            nodes=tuple(problem.node(n) for n in nodes),
            params=replace(problem.params, horizon_steps=n_steps),
        )
        self.uav_id = uav_id
        self.nodes = nodes
        windows = {
            (uav_id, nid): (max(1, s - slack_steps), min(n_steps, s + slack_steps + later_steps))
            for nid, s in zip(nodes, ref_steps, strict=True)
        }
        corridor = Corridor(visit_windows=windows, finish_lo={uav_id: max(1, ref_finish - slack_steps)})
        self.model = MilpModel(
            self.problem, parts=MilpParts(anti_collision=False, data_flow=False), corridor=corridor
        )
        lp = self.model.lp.highs_lp()
        lp.integrality_ = [highspy.HighsVarType.kContinuous] * lp.num_col_
        self.h = highspy.Highs()
        self.h.silent()
        self.h.setOptionValue("threads", 1)
        self.h.passModel(lp)
        self._lb = np.asarray(self.model.lp.lb)
        self._ub = np.asarray(self.model.lp.ub)
        self._int_cols = np.flatnonzero(np.asarray(self.model.lp.integer))
        ix = self.model.ix
        self._sector_cols = np.asarray([c for i in range(n_steps) for c in ix.bvel[(0, i)].values()])
        self.cache: dict[tuple[tuple[int, ...], int], tuple[float, TimedUav | None] | None] = {}
        # the grounded path itself is the reference for the grounded timing
        self._ref_key = (tuple(ref_steps), ref_finish)
        self._ref_pos = ref_pos

    def _reference(self, steps: tuple[int, ...], finish: int) -> np.ndarray | None:
        if self._ref_pos is not None and (steps, finish) == self._ref_key:
            return self._ref_pos
        pr = self.problem
        x = pr.project(pr.uavs[0].pos_ned_m)
        pts = [x]
        prev = 0
        base = pr.project(pr.base_pos_ned_m)
        targets = [pr.project(nd.pos_at(pr.step_time_s(s))) for nd, s in zip(pr.nodes, steps, strict=True)]
        for tgt, s in zip([*targets, base], [*steps, finish], strict=True):
            if s < prev:
                return None
            # the node itself, else (a tight leg) the nearest point of its visit box, as the
            # fast planner may have flown it
            seg = fit_leg(pr, x, tgt, s - prev)
            if seg is None:
                half = VISIT_BOX_USE * pr.params.d_wp_m
                seg = fit_leg(pr, x, np.clip(x, tgt - half, tgt + half), s - prev)
            if seg is None:
                return None
            pts.extend(seg)
            x = pts[-1]
            prev = s
        return np.asarray(pts)

    def evaluate(self, steps: tuple[int, ...], finish: int) -> TimedUav | None:
        """The best path found with these visit steps and first home step (None: none)."""
        got = self.evaluate_bound(steps, finish)
        return None if got is None else got[1]

    def evaluate_bound(self, steps: tuple[int, ...], finish: int) -> tuple[float, TimedUav | None] | None:
        """A lower bound on the acceleration of every path with these visit steps and first
        home step (None: there is no such path) and the best path found."""
        key = (steps, finish)
        if key not in self.cache:
            self.cache[key] = self._evaluate(steps, finish)
        return self.cache[key]

    def _evaluate(self, steps: tuple[int, ...], finish: int) -> tuple[float, TimedUav | None] | None:
        pr = self.problem
        ix = self.model.ix
        n_steps = pr.params.horizon_steps
        if finish > n_steps or any(not (1 <= s <= n_steps) for s in steps):
            return None
        for k, s in enumerate(steps):
            win = ix.bwp.get((0, s, k))
            if win is None:
                return None
        if (0, finish, len(pr.nodes)) not in ix.bwp:
            return None
        lb, ub = self._fixed_bounds(steps, finish)
        # the sectors relaxed: a lower bound on every path with these visit and home steps,
        # and velocities whose sectors usually give the best such path
        ub_relaxed = ub.copy()
        ub_relaxed[self._sector_cols] = 1.0
        relaxed = self._run(lb, ub_relaxed)
        if relaxed is None:
            return None
        bound = relaxed[1] - pr.params.gamma_finish * finish
        candidates = [self._velocities(relaxed[0])]
        ref = self._reference(steps, finish)
        if ref is not None:
            v_ref = np.tile(-pr.wind, (n_steps, 1))
            v_ref[:finish] = np.diff(ref, axis=0) / pr.params.dt_s - pr.wind
            candidates.append(v_ref)
        best: TimedUav | None = None
        xi = pr.xi_vel
        for v in candidates:
            lb_k, ub_k = lb.copy(), ub.copy()
            for i in range(n_steps):
                c = ix.bvel[(0, i)][int(np.argmax(xi @ v[i]))]
                lb_k[c] = ub_k[c] = 1.0
            got = self._run(lb_k, ub_k)
            if got is None:
                continue
            acc = got[1] - pr.params.gamma_finish * finish
            if best is None or acc < best.acceleration:
                u = self.model.schedule_from_solution(np.round(got[0], 9)).uavs[0]
                best = TimedUav(acceleration=acc, finish_step=finish, schedule=u, steps=steps)
        return bound, best

    def leg_ranges(self, steps: tuple[int, ...], finish: int) -> list[tuple[int, int]]:
        """Per leg (start -> first node -> ... -> home) its first step and its number of steps."""
        stops = [0, *steps, finish]
        return [(a, b - a) for a, b in itertools.pairwise(stops)]

    def holds_after(self, finish: int) -> bool:
        """Whether a UAV home at ``finish`` pays the deceleration to holding station (the
        horizon goes on after it), as the home leg of :class:`~ground_station.planning.legs.LegBounds`."""
        return (0, finish - 1) in self.model.ix.wacc

    def _leg_rows(
        self, steps: tuple[int, ...], finish: int, leg_costs: list[float]
    ) -> list[tuple[list[int], list[float], float]]:
        """Per leg: the acceleration between its own velocities is at least its leg cost."""
        wacc = self.model.ix.wacc
        r = [float(c) for c in self.problem.params.r_acc[: self.problem.dims]]
        rows = []
        for (first, n), cost in zip(self.leg_ranges(steps, finish), leg_costs, strict=True):
            last = first + n - 1  # the leg's last velocity
            pairs = list(range(first, last))  # (v_i, v_i+1) inside the leg
            if last == finish - 1 and self.holds_after(finish):
                pairs.append(last)  # and the deceleration to holding station at home
            cols = [c for i in pairs for c in wacc[(0, i)]]
            if cols and cost > 0.0:
                rows.append((cols, r * len(pairs), cost))
        return rows

    def bound_with_legs(self, steps: tuple[int, ...], finish: int, leg_costs: list[float]) -> float | None:
        """The relaxed LP bound of :meth:`evaluate_bound` with each leg's within-leg
        acceleration at least its leg cost (:class:`~ground_station.planning.legs.LegBounds`)
        — valid cuts, as no plan turns less within a leg. None: no such path."""
        if self.evaluate_bound(steps, finish) is None:
            return None
        lb, ub = self._fixed_bounds(steps, finish)
        ub[self._sector_cols] = 1.0
        rows = self._leg_rows(steps, finish, leg_costs)
        first_row = self.h.getNumRow()
        _add_rows(self.h, rows)
        try:
            got = self._run(lb, ub)
        finally:
            n_added = self.h.getNumRow() - first_row
            if n_added:
                self.h.deleteRows(n_added, np.arange(first_row, first_row + n_added, dtype=np.int32))
        if got is None:
            return None
        return got[1] - self.problem.params.gamma_finish * finish

    def _fixed_bounds(self, steps: tuple[int, ...], finish: int) -> tuple[np.ndarray, np.ndarray]:
        """Column bounds with every binary fixed: these visit steps, home from ``finish``, no sector."""
        ix = self.model.ix
        lb = self._lb.copy()
        ub = self._ub.copy()
        ub[self._int_cols] = 0.0
        lb[self._int_cols] = 0.0
        for k, s in enumerate(steps):
            c = ix.bwp[(0, s, k)]
            lb[c] = ub[c] = 1.0
        for i in range(finish, self.problem.params.horizon_steps + 1):
            c = ix.bwp[(0, i, len(self.problem.nodes))]
            lb[c] = ub[c] = 1.0
        return lb, ub

    def solve_exact(
        self,
        steps: tuple[int, ...],
        finish: int,
        time_limit_s: float,
        leg_costs: list[float] | None = None,
    ) -> tuple[float, TimedUav | None, bool] | None:
        """The single-UAV MILP with these visit steps and first home step, sectors integer.

        Returns a lower bound on the acceleration of every such path (HiGHS' dual bound), the
        best path found, and whether it is proven optimal; None when HiGHS proves there is none.
        ``leg_costs`` adds the leg cuts of :meth:`bound_with_legs` (a stronger root bound).
        """
        if self.evaluate_bound(steps, finish) is None:
            return None
        lb, ub = self._fixed_bounds(steps, finish)
        ub[self._sector_cols] = 1.0
        lp = self.model.lp.highs_lp()
        lp.col_lower_ = lb
        lp.col_upper_ = ub
        h = highspy.Highs()
        h.silent()
        h.setOptionValue("threads", 1)
        h.setOptionValue("time_limit", max(0.01, time_limit_s))
        h.setOptionValue("mip_rel_gap", 1e-6)
        h.passModel(lp)
        if leg_costs is not None:
            _add_rows(h, self._leg_rows(steps, finish, leg_costs))
        h.run()
        status = h.getModelStatus()
        if status == highspy.HighsModelStatus.kInfeasible:
            return None
        info = h.getInfo()
        gamma_f = self.problem.params.gamma_finish * finish
        bound = float(info.mip_dual_bound) - gamma_f
        best: TimedUav | None = None
        if info.primal_solution_status == highspy.SolutionStatus.kSolutionStatusFeasible:
            col = np.round(np.asarray(h.getSolution().col_value), 9)
            u = self.model.schedule_from_solution(col).uavs[0]
            acc = float(info.objective_function_value) - gamma_f
            best = TimedUav(acceleration=acc, finish_step=finish, schedule=u, steps=steps)
        return bound, best, status == highspy.HighsModelStatus.kOptimal

    def turn_bound(
        self, steps: tuple[int, ...], finish: int, time_limit_s: float, leg_costs: list[float] | None
    ) -> float | None:
        """A lower bound on the acceleration of every path with these visit and home steps:
        the single-UAV MILP (with the leg cuts when given) with the speed sectors integer only
        at the stops (the velocities arriving at and leaving each visit step, and arriving
        home), relaxed elsewhere. At a stop the UAV so flies at least v_min on both sides of
        its turn, which the relaxed LP avoids by turning slowly; within the legs the leg cuts
        bound the turning. Close to the exact leaf's optimum (0.1-1.8 % below it on four
        leaves of the thesis mission) in a small fraction of its time: a best-first branching
        on those few steps' sectors over the relaxed LP, each node re-solved from the last
        basis in milliseconds (HiGHS' MILP on the same model spends about half a second in
        its root alone). Stopped at ``time_limit_s`` it returns the least open node's LP
        value, still a valid bound; None: no such path."""
        if self.evaluate_bound(steps, finish) is None:
            return None
        lb, ub = self._fixed_bounds(steps, finish)
        ub[self._sector_cols] = 1.0
        n_steps = self.problem.params.horizon_steps
        stops = sorted({i for s in steps for i in (s - 1, s)} | {finish - 1})
        stops = [i for i in stops if 0 <= i < min(finish, n_steps)]
        first_row = self.h.getNumRow()
        if leg_costs is not None:
            _add_rows(self.h, self._leg_rows(steps, finish, leg_costs))
        try:
            got = self._branch_sectors(lb, ub, stops, time.perf_counter() + time_limit_s)
        finally:
            n_added = self.h.getNumRow() - first_row
            if n_added:
                self.h.deleteRows(n_added, np.arange(first_row, first_row + n_added, dtype=np.int32))
        return None if math.isinf(got) else got - self.problem.params.gamma_finish * finish

    def _branch_sectors(self, lb: np.ndarray, ub: np.ndarray, stops: list[int], deadline: float) -> float:
        """Best-first branch and bound over the speed sector of each step in ``stops`` (one
        child per sector, its binary fixed to 1 and the others to 0), the rest relaxed: the
        least LP value with those sectors integer (inf: none), or at ``deadline`` the least
        LP value of the open nodes."""
        bvel = self.model.ix.bvel
        count = itertools.count()
        root = self._run(lb, ub)
        if root is None:
            return math.inf
        heap = [(root[1], next(count), lb, ub, root[0])]
        while heap:
            value, _, lo, hi, col = heapq.heappop(heap)
            frac = {  # per stop whose sector is not fixed yet: how far from integer
                i: 1.0 - max(col[c] for c in bvel[(0, i)].values())
                for i in stops
                if not any(lo[c] >= 1.0 for c in bvel[(0, i)].values())
            }
            step = max(frac, key=lambda i: frac[i], default=None)
            if step is None or frac[step] <= 1e-6:
                return value  # the least open node has its stops' sectors integer
            if time.perf_counter() >= deadline:
                return value  # every open node is at least the least one
            for k in bvel[(0, step)]:
                lo_k, hi_k = lo.copy(), hi.copy()
                for kk, c in bvel[(0, step)].items():
                    lo_k[c] = hi_k[c] = 1.0 if kk == k else 0.0
                got = self._run(lo_k, hi_k)
                if got is not None:
                    heapq.heappush(heap, (got[1], next(count), lo_k, hi_k, got[0]))
        return math.inf

    def _velocities(self, col: np.ndarray) -> np.ndarray:
        ix = self.model.ix
        return np.asarray([[col[c] for c in ix.v[(0, i)]] for i in range(self.problem.params.horizon_steps)])

    def _run(self, lb: np.ndarray, ub: np.ndarray) -> tuple[np.ndarray, float] | None:
        """Solve with these column bounds (from the previous basis): solution and objective."""
        idx = np.arange(len(lb), dtype=np.int32)
        self.h.changeColsBounds(len(lb), idx, lb, ub)
        self.h.run()
        if self.h.getModelStatus() != highspy.HighsModelStatus.kOptimal:
            return None
        return np.asarray(self.h.getSolution().col_value), float(self.h.getInfo().objective_function_value)


def _add_rows(h: highspy.Highs, rows: list[tuple[list[int], list[float], float]]) -> None:
    """Add rows ``sum(coefs * cols) >= lo`` to a HiGHS model."""
    for cols, coefs, lo in rows:
        h.addRow(lo, highspy.kHighsInf, len(cols), np.asarray(cols, dtype=np.int32), np.asarray(coefs))


def _local_search(model: UavTimingModel, steps: tuple[int, ...], finish: int, budget: int) -> TimedUav | None:
    """Best timing with the given finish step: +-1 moves of visit steps, first improvement."""
    best = model.evaluate(steps, finish)
    if best is None:
        # try shifting everything one step later, then earlier
        for shift in (1, -1, 2):
            cand = tuple(s + shift for s in steps)
            best = model.evaluate(cand, finish)
            if best is not None:
                break
        if best is None:
            return None
    evals = 0
    improved = True
    while improved and evals < budget:
        improved = False
        n = len(best.steps)
        moves = [(k, k + 1, d) for k in range(n) for d in (-1, 1)] + [
            (k, n, d) for k in range(n) for d in (-1, 1)
        ]
        for lo, hi, d in moves:
            shifted = list(best.steps)
            for k in range(lo, hi):
                shifted[k] += d
            if any(b < a for a, b in itertools.pairwise(shifted)) or (shifted and shifted[-1] > finish):
                continue
            got = model.evaluate(tuple(shifted), finish)
            evals += 1
            if got is not None and got.acceleration < best.acceleration - 1e-6:
                best = got
                improved = True
    return best


TimingCache = dict[tuple[str, tuple[str, ...], tuple[int, ...], int], dict[int, TimedUav] | None]


def _as_timed(problem: PlanningProblem, u: UavSchedule) -> TimedUav:
    """A grounded path as a timing option (its own acceleration cost)."""
    acc = objective_terms(problem, Schedule(uavs=(u,), transfers=()))["acceleration"]
    steps = tuple(s for s, t in u.visits if t != BASE)
    return TimedUav(acceleration=acc, finish_step=u.finish_step, schedule=u, steps=steps)


def _uav_options(
    problem: PlanningProblem,
    u: UavSchedule,
    extra_finish_steps: int,
    budget_per_finish: int,
    deadline: float | None = None,
) -> dict[int, TimedUav] | None:
    """Per finish step, the least-acceleration timing of one UAV's grounded route."""
    steps = tuple(s for s, t in u.visits if t != BASE)
    model = UavTimingModel(problem, u.uav_id, u.node_order, steps, u.finish_step, ref_pos=u.pos)
    options: dict[int, TimedUav] = {}
    start = steps
    worse = 0
    for finish in range(max(1, u.finish_step - 1), model.max_finish + 1):
        got = _local_search(model, start, finish, budget_per_finish)
        if got is None:
            worse += 1
        else:
            prev = min((t.acceleration for t in options.values()), default=math.inf)
            worse = 0 if got.acceleration < prev - 1e-6 else worse + 1
            options[finish] = got
            start = got.steps
        if worse >= extra_finish_steps or (deadline is not None and time.perf_counter() >= deadline):
            break
    return options or None


def time_routing(
    problem: PlanningProblem,
    ref: Schedule,
    *,
    extra_finish_steps: int = 2,
    budget_per_finish: int = 60,
    cache: TimingCache | None = None,
    deadline: float | None = None,
) -> Schedule | None:
    """Optimal-in-corridor timing of a grounded routing: per UAV LPs, then the fleet finish step.

    UAVs are timed independently (anti-collision is checked on the result by the caller), so
    ``cache`` can share one UAV's timings between routings that give it the same route.
    UAVs not reached by ``deadline`` (a ``time.perf_counter()`` value) keep their grounded
    path, which is valid on its own.
    """
    per_uav: dict[str, dict[int, TimedUav]] = {}
    for u in ref.uavs:
        if any(t == BASE for s, t in u.visits if s != u.finish_step):
            return None  # mid-mission delivery passes: left to the corridor MILP
        key = (u.uav_id, u.node_order, tuple(s for s, _ in u.visits), u.finish_step)
        if cache is not None and key in cache:
            options = cache[key]
        elif deadline is not None and time.perf_counter() >= deadline:
            options = {u.finish_step: _as_timed(problem, u)}
        else:
            options = _uav_options(problem, u, extra_finish_steps, budget_per_finish, deadline)
            if cache is not None:
                cache[key] = options
        if options is None:
            return None
        per_uav[u.uav_id] = options
    return _fleet_pick(problem, ref, per_uav)


def _fleet_pick(
    problem: PlanningProblem, ref: Schedule, per_uav: dict[str, dict[int, TimedUav]]
) -> Schedule | None:
    """The per-UAV options that minimise ``gamma * max finish + sum acceleration``."""
    best_total = math.inf
    best_pick: dict[str, TimedUav] | None = None
    finishes = sorted({f for opts in per_uav.values() for f in opts})
    for cap in finishes:
        pick: dict[str, TimedUav] = {}
        for uid, opts in per_uav.items():
            ok = [t for f, t in opts.items() if f <= cap]
            if not ok:
                break
            pick[uid] = min(ok, key=lambda t: t.acceleration)
        else:
            total = _fleet_cost(problem, pick.values())
            if total < best_total - 1e-9:
                best_total, best_pick = total, pick
    if best_pick is None:
        return None
    return _fleet_schedule(problem, [best_pick[u.uav_id] for u in ref.uavs])


def _fleet_cost(problem: PlanningProblem, paths: Iterable[TimedUav]) -> float:
    """``gamma * max finish + sum acceleration`` of one path per UAV."""
    chosen = list(paths)
    return problem.params.gamma_finish * max(t.finish_step for t in chosen) + sum(
        t.acceleration for t in chosen
    )


def _fleet_schedule(problem: PlanningProblem, paths: Sequence[TimedUav]) -> Schedule:
    uavs = tuple(t.schedule for t in paths)
    return Schedule(uavs=uavs, transfers=deliveries_after(problem, uavs))


SEARCH_STEPS = 6  # how far from its LP timing a visit step of the exact timing may move
EXACT_FINISHES = 2  # how far from its LP timing's finish step the exact timing searches a UAV's
EXACT_MIN_GAP = 0.02  # a leaf is solved exactly only when its bound is this share below the LP path


LeafBounds = dict[tuple[tuple[int, ...], int], float]  # (visit steps, finish step) -> relaxed LP bound


def _bound_descent(model: UavTimingModel, steps: tuple[int, ...], finish: int, bounds: LeafBounds) -> None:
    """From ``steps``, +-1 moves of one visit step while the relaxed LP bound decreases; every
    leaf evaluated lands in ``bounds`` (visit steps, finish) -> bound."""

    def bound(cand: tuple[int, ...]) -> float:
        key = (cand, finish)
        if key not in bounds:
            got = model.evaluate_bound(cand, finish)
            bounds[key] = math.inf if got is None else got[0]
        return bounds[key]

    cur, cur_b = steps, bound(steps)
    improved = True
    while improved and math.isfinite(cur_b):
        improved = False
        for k, d in itertools.product(range(len(cur)), (-1, 1)):
            cand = tuple(s + d if j == k else s for j, s in enumerate(cur))
            ordered = all(a <= b for a, b in itertools.pairwise(cand))
            if not ordered or (cand and not 1 <= cand[0] <= cand[-1] <= finish):
                continue
            if bound(cand) < cur_b - 1e-6:
                cur, cur_b = cand, bound(cand)
                improved = True
                break


@dataclass
class _ExactSearch:
    """One UAV's leaves (visit steps, finish) near its LP timing, with their relaxed bounds."""

    model: UavTimingModel
    own: TimedUav
    bounds: LeafBounds


def _exact_finishes(u: UavSchedule, cap: int) -> range:
    """The finish steps searched for a UAV: up to ``EXACT_FINISHES`` earlier when it sets the
    fleet's finish step ``cap``, else within ``EXACT_FINISHES`` of its own but before ``cap``
    (two UAVs cannot reach the base at the same step: the step they get home counts)."""
    if u.finish_step >= cap:
        return range(cap, max(1, cap - EXACT_FINISHES) - 1, -1)
    return range(min(cap - 1, u.finish_step + EXACT_FINISHES), max(1, u.finish_step - EXACT_FINISHES) - 1, -1)


def _exact_search(problem: PlanningProblem, u: UavSchedule, cap: int, deadline: float) -> _ExactSearch:
    """The relaxed LP bound (sectors free, continuous) descended from ``u``'s visit steps for
    each finish step of :func:`_exact_finishes` (visit steps within ``SEARCH_STEPS``)."""
    steps = tuple(s for s, t in u.visits if t != BASE)
    model = UavTimingModel(
        problem,
        u.uav_id,
        u.node_order,
        steps,
        u.finish_step,
        slack_steps=SEARCH_STEPS,
        later_steps=max(0, max(_exact_finishes(u, cap)) - u.finish_step),
    )
    bounds: LeafBounds = {}
    for finish in _exact_finishes(u, cap):
        if time.perf_counter() >= deadline:
            break
        _bound_descent(model, tuple(min(s, finish) for s in steps), finish, bounds)
    return _ExactSearch(model=model, own=_as_timed(problem, u), bounds=bounds)


def _promising_leaves(search: _ExactSearch) -> list[tuple[float, tuple[int, ...], int]]:
    """Per finish step its leaf of least bound, when that bound leaves room for a path more
    than ``EXACT_MIN_GAP`` cheaper than the LP one: (room, visit steps, finish)."""
    best: dict[int, tuple[float, tuple[int, ...]]] = {}
    for (cand, finish), b in search.bounds.items():
        if math.isfinite(b) and (finish not in best or b < best[finish][0]):
            best[finish] = (b, cand)
    limit = (1.0 - EXACT_MIN_GAP) * search.own.acceleration
    return [(search.own.acceleration - b, cand, f) for f, (b, cand) in best.items() if b < limit]


ExactCache = dict[tuple[str, tuple[str, ...], int, int], dict[int, TimedUav]]  # (UAV, order, cap, finish)


def time_routing_exact(
    problem: PlanningProblem,
    timed: Schedule,
    deadline: float,
    *,
    cache: ExactCache | None = None,
    leaf_time_s: float = 3.0,
) -> list[Schedule]:
    """A routing's LP timing (:func:`time_routing`) improved with exact single-UAV timings.

    The LP timing fixes each step's speed sector by rounding a velocity; where a leg has spare
    time (the UAV must turn to waste distance, never below v_min) that rounding is far from
    the best sectors (measured 10-40 % on the thesis mission) and leads the visit-step search
    astray. Here the relaxed LP bound guides the visit steps instead (a descent per finish
    step near the UAV's own, :func:`_exact_search`), and the leaves whose bound
    leaves the most room below the LP path are solved as single-UAV MILPs (sectors integer,
    each at most ``leaf_time_s``, until ``deadline``, a perf_counter value).

    Returns every combination of the UAVs' options (LP path and exact ones) better than
    ``timed``, best first. The UAVs are timed alone: the caller checks anti-collision (two
    UAVs home at the same step may meet there). ``cache`` shares a UAV's exact timings
    between routings that give it the same route.
    """
    cap = max(u.finish_step for u in timed.uavs)
    if any(t == BASE for u in timed.uavs for s, t in u.visits if s != u.finish_step):
        return []  # mid-mission delivery passes: left to the corridor MILP
    per_uav: dict[str, dict[int, TimedUav]] = {}
    searches: dict[str, _ExactSearch] = {}
    for u in timed.uavs:
        key = (u.uav_id, u.node_order, cap, u.finish_step)
        own = _as_timed(problem, u)
        per_uav[u.uav_id] = {own.finish_step: own}
        if cache is not None and key in cache:
            _merge_options(per_uav[u.uav_id], cache[key])
        elif time.perf_counter() < deadline:
            searches[u.uav_id] = _exact_search(problem, u, cap, deadline)
    # the leaves with the most room first, whichever UAV they belong to
    todo = sorted(
        ((room, uid, cand, f) for uid, srch in searches.items() for room, cand, f in _promising_leaves(srch)),
        key=lambda e: -e[0],
    )
    found: dict[str, dict[int, TimedUav]] = {uid: {} for uid in searches}
    complete = True
    for _room, uid, cand, finish in todo:
        remaining = deadline - time.perf_counter()
        if remaining <= 0.05:
            complete = False
            break
        got = searches[uid].model.solve_exact(cand, finish, min(leaf_time_s, remaining))
        if got is not None and got[1] is not None:
            _merge_options(found[uid], {finish: got[1]})
    for uid, opts in found.items():
        _merge_options(per_uav[uid], opts)
        if cache is not None and complete:
            u = timed.uav(uid)
            cache[(uid, u.node_order, cap, u.finish_step)] = opts
    return _better_combinations(problem, timed, per_uav)


def _merge_options(into: dict[int, TimedUav], new: dict[int, TimedUav]) -> None:
    """Keep per finish step the cheaper path."""
    for f, t in new.items():
        if f not in into or t.acceleration < into[f].acceleration:
            into[f] = t


def _better_combinations(
    problem: PlanningProblem, timed: Schedule, per_uav: dict[str, dict[int, TimedUav]]
) -> list[Schedule]:
    """Every combination of the per-UAV options cheaper than ``timed``, best first."""
    old = float(sum(objective_terms(problem, timed).values()))
    picks = []
    for combo in itertools.product(*(per_uav[u.uav_id].values() for u in timed.uavs)):
        total = _fleet_cost(problem, combo)
        if total < old - 1e-6:
            picks.append((total, combo))
    picks.sort(key=lambda p: p[0])
    return [_fleet_schedule(problem, combo) for _total, combo in picks]


def time_jointly(problem: PlanningProblem, timed: Schedule) -> Schedule | None:
    """The fleet's paths re-timed in one LP with the MILP's anti-collision boxes (5.21-5.24).

    Every binary of the thesis MILP is fixed from ``timed`` (independently timed UAVs, which
    may come too close): visit and home steps, each step's speed sector, and per UAV pair and
    step up to the first of the two reaching home (that step counts, as in the MILP and the
    validator) the separating axis and side — the one with the most room in
    ``timed``, so a pair that is too close is pushed apart along it. What is left is an LP
    over all UAVs' positions and velocities: the least-acceleration separated paths for these
    routes and sides, or None when they cannot be separated so.
    """
    ref = corridor_around(
        problem, timed, window_steps=0, sector_spread=0, sector_steps=0, collision_margin_m=-math.inf
    )
    finish = {u.uav_id: u.finish_step for u in timed.uavs}
    sides = {
        key: side
        for key, side in (ref.collision_sides or {}).items()
        if key[2] <= min(finish[key[0]], finish[key[1]])
    }
    corridor = replace(ref, con_steps=None, collision_sides=sides, finish_lo=finish)
    model = MilpModel(problem, parts=MilpParts(data_flow=False), corridor=corridor)
    lp = model.lp.highs_lp()
    lp.integrality_ = [highspy.HighsVarType.kContinuous] * lp.num_col_
    lower = np.asarray(lp.col_lower_)
    home_w = len(problem.nodes)
    for (_p, _i, w), col in model.ix.bwp.items():
        if w == home_w:
            lower[col] = 1.0  # home from the finish step on, as in ``timed``
    lp.col_lower_ = lower
    h = highspy.Highs()
    h.silent()
    h.setOptionValue("threads", 1)
    h.passModel(lp)
    h.run()
    if h.getModelStatus() != highspy.HighsModelStatus.kOptimal:
        return None
    sched = model.schedule_from_solution(np.round(np.asarray(h.getSolution().col_value), 9))
    return Schedule(uavs=sched.uavs, transfers=deliveries_after(problem, sched.uavs))
