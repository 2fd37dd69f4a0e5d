"""The combined planner of thesis 10.6: a plan at once, improved by the MILP, anytime.

1. The fast planner gives a plan at once (with the last MILP node order as rejectable
   goals, so fresh node positions are planned without waiting for the MILP).
2. Decomposition: routing candidates (exact for small problems, LNS for large), each
   grounded, then timed by the per-UAV LPs of :mod:`timing` (the thesis MILP with its
   binaries fixed around the route), re-timed in one LP with the anti-collision boxes when
   the UAVs so timed come too close; with the time left, the best LP-timed routings are
   then re-timed with single-UAV MILPs (speed sectors free, visit steps chosen by the
   relaxed LP bound, :func:`~ground_station.planning.timing.time_routing_exact`); with data
   flow the custody comes from the greedy ferry schedule when it satisfies 5.34-5.43, else
   from the corridor MILP with data flow.
3. For small problems, when the time limit leaves room for it, the enumeration of
   :mod:`optimality`: a proven lower bound by decomposition and the best plan it meets.
4. The monolithic MILP, warm-started with the best plan, runs for the rest of the time
   limit: it publishes any better plan and proves the gap of the best one.

Every improvement is published through ``on_improvement``.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable

from ground_station.planning.fast import FastPlanner, GroundingFailure, ground
from ground_station.planning.feasibility import objective_lower_bound
from ground_station.planning.milp import MilpModel, MilpParts, corridor_around, relative_gap
from ground_station.planning.optimality import BoundNotApplicable, decomposition_bound, leaf_count
from ground_station.planning.problem import PlanningProblem
from ground_station.planning.routing import Routing, exact_applicable, exact_candidates, heuristic_routing
from ground_station.planning.schedule import Schedule, objective_terms, schedule_to_plan
from ground_station.planning.timing import (
    ExactCache,
    TimingCache,
    time_jointly,
    time_routing,
    time_routing_exact,
)
from ground_station.planning.validate import validate_plan
from protocol.plan import Plan

MONOLITHIC_MAX_BINARIES = 20000
MONOLITHIC_S_PER_BINARY = 2e-4  # seconds of the time limit needed per binary before the stage is worth it
ENUMERATION_S_PER_LEAF = 0.02  # seconds per leaf LP of the decomposition bound (measured: 14-23 ms)
ENUMERATION_MILP_SHARE = 0.1  # share of the time limit left to the monolithic MILP after the enumeration
EXACT_COMBINATIONS = 6  # per routing, how many of its exactly timed combinations are checked, best first


def _estimated_binaries(problem: PlanningProblem) -> int:
    """Binaries of the monolithic model (visits, speed sectors, anti-collision, connectivity)."""
    n_u, n_w, n_s = len(problem.uavs), len(problem.nodes), problem.params.horizon_steps
    pairs = n_u * (n_u - 1) // 2
    count = n_u * n_s * (n_w + 1) + n_u * n_s * problem.xi_vel.shape[0] + pairs * n_s * 2 * problem.dims
    if problem.params.data_flow:
        count += (pairs + n_u) * n_s * (problem.xi_con.shape[0] + 1)
    return count


class CombinedPlanner:
    """Fast plan first, decomposed MILP improvements next, monolithic MILP for the proof."""

    method = "combined"

    def __init__(
        self,
        *,
        routes: int = 12,
        lns_share: float = 0.4,
        monolithic: bool = True,
        threads: int = 1,
        corridor_s: float = 3.0,
        decomposition_share: float = 0.7,
        exact_leaf_s: float = 2.0,
    ) -> None:
        self._routes = routes
        self._lns_share = lns_share
        self._monolithic = monolithic
        self._threads = threads
        self._corridor_s = corridor_s
        self._decomposition_share = decomposition_share
        self._leaf_s = exact_leaf_s
        self._fast = FastPlanner()
        self.goals: Routing | None = None
        self.rejected_goals: tuple[str, ...] = ()

    def plan(
        self,
        problem: PlanningProblem,
        *,
        time_limit_s: float = 10.0,
        on_improvement: Callable[[Plan], None] | None = None,
        stop: threading.Event | None = None,
    ) -> Plan:
        t0 = time.perf_counter()
        end = t0 + time_limit_s
        # the decomposition gets most of the time, the monolithic MILP the rest (for the gap)
        size = _estimated_binaries(problem)
        # the monolithic stage only when it fits: building and starting HiGHS on it takes time
        monolithic = (
            self._monolithic
            and size <= MONOLITHIC_MAX_BINARIES
            and (1.0 - self._decomposition_share) * time_limit_s >= MONOLITHIC_S_PER_BINARY * size
        )
        deadline = t0 + (self._decomposition_share if monolithic else 1.0) * time_limit_s
        count = [0]
        best: list[tuple[float, Schedule]] = []

        def elapsed() -> float:
            return time.perf_counter() - t0

        def offer(sched: Schedule, gap: float | None = None) -> bool:
            total = float(sum(objective_terms(problem, sched).values()))
            if best and total >= best[0][0] - 1e-6:
                return False
            best[:] = [(total, sched)]
            count[0] += 1
            if on_improvement is not None:
                on_improvement(
                    schedule_to_plan(
                        problem, sched, method=self.method, plan_id=count[0], gap=gap, solve_time_s=elapsed()
                    )
                )
            return True

        sched, routing, self.rejected_goals = self._fast.best_schedule(
            problem, goals=self.goals, time_limit_s=min(0.1, time_limit_s)
        )
        offer(sched)
        candidates: list[Routing] = [routing]
        if exact_applicable(problem):
            candidates += exact_candidates(problem, k=self._routes)
        elif time.perf_counter() < deadline:
            budget = max(0.0, self._lns_share * (deadline - time.perf_counter()))
            candidates.append(heuristic_routing(problem, time_budget_s=budget, initial=routing))
        seen: set[tuple[tuple[str, tuple[str, ...]], ...]] = set()
        cache: TimingCache = {}
        # the LP timings of every candidate first; the exact timings of the best of them next
        lp_timed: list[tuple[float, Schedule]] = []
        for cand in candidates:
            key = tuple(sorted(cand.items()))
            if key in seen or time.perf_counter() >= deadline or (stop is not None and stop.is_set()):
                continue
            seen.add(key)
            g = ground(problem, cand)
            if isinstance(g, GroundingFailure):
                continue
            g_valid = self._valid(problem, g)
            if g_valid:
                offer(g)
            timed = time_routing(problem, g, cache=cache, deadline=deadline - 0.05)
            if timed is not None:
                lp_timed.append((float(sum(objective_terms(problem, timed).values())), timed))
            separated = self._separated(problem, timed) if timed is not None else None
            if separated is not None:
                offer(separated)
            elif g_valid and time.perf_counter() < deadline:
                # data flow (or separation) not met by the timing LPs: the corridor MILP
                got = self._corridor(problem, g, deadline)
                if got is not None:
                    offer(got)
        self._time_exactly(problem, lp_timed, deadline, stop, offer)
        sched = best[0][1]
        self.goals = sched.routing()
        bound = objective_lower_bound(problem)
        if not (stop is not None and stop.is_set()):
            bound = max(bound, self._enumerate(problem, end - ENUMERATION_MILP_SHARE * time_limit_s, offer))
            sched = best[0][1]
            self.goals = sched.routing()
        remaining = end - time.perf_counter()
        if monolithic and remaining > 0.2 and not (stop is not None and stop.is_set()):
            model = MilpModel(problem)

            def incumbent(s: Schedule, obj: float, bound: float) -> None:
                offer(s, relative_gap(obj, bound))

            res = model.solve(
                time_limit_s=max(0.05, end - time.perf_counter()),
                warm_start=sched,
                on_incumbent=incumbent,
                stop=stop,
                threads=self._threads,
            )
            if res.schedule is not None:
                offer(res.schedule, res.gap)
            if res.bound is not None:
                bound = max(bound, res.bound)
            sched = best[0][1]
            self.goals = sched.routing()
        gap = relative_gap(best[0][0], bound)
        return schedule_to_plan(
            problem, sched, method=self.method, plan_id=count[0] + 1, gap=gap, solve_time_s=elapsed()
        )

    def _time_exactly(
        self,
        problem: PlanningProblem,
        lp_timed: list[tuple[float, Schedule]],
        deadline: float,
        stop: threading.Event | None,
        offer: Callable[[Schedule], bool],
    ) -> None:
        """The LP-timed routings, best first, re-timed with the exact single-UAV timings
        (sectors free) until ``deadline``: the first valid combination of each is offered
        (re-timed in one LP with the anti-collision boxes when its UAVs come too close)."""
        cache: ExactCache = {}
        for _total, timed in sorted(lp_timed, key=lambda e: e[0]):
            if time.perf_counter() >= deadline or (stop is not None and stop.is_set()):
                return
            combos = time_routing_exact(problem, timed, deadline, cache=cache, leaf_time_s=self._leaf_s)
            for got in combos[:EXACT_COMBINATIONS]:
                separated = self._separated(problem, got)
                if separated is not None:
                    offer(separated)
                    break

    def _separated(self, problem: PlanningProblem, sched: Schedule) -> Schedule | None:
        """``sched`` when valid; else, its UAVs (timed one by one) having come too close, the
        one LP re-timing with the anti-collision boxes when that is valid; else None."""
        if self._valid(problem, sched):
            return sched
        joint = time_jointly(problem, sched)
        return joint if joint is not None and self._valid(problem, joint) else None

    def _valid(self, problem: PlanningProblem, sched: Schedule) -> bool:
        return not validate_plan(schedule_to_plan(problem, sched, method=self.method), problem)

    def _enumerate(
        self, problem: PlanningProblem, end: float, offer: Callable[[Schedule, float | None], bool]
    ) -> float:
        """The decomposition bound when it fits before ``end``, refined until then: offers its
        plan, returns the bound."""
        budget = end - time.perf_counter()
        cap = int(budget / ENUMERATION_S_PER_LEAF)
        if cap <= 0:
            return -math.inf
        try:
            if leaf_count(problem, cap) > cap:
                return -math.inf
            got = decomposition_bound(problem, deadline=end, refine_until=end)
        except (BoundNotApplicable, TimeoutError):
            return -math.inf
        if got.schedule is not None and not validate_plan(
            schedule_to_plan(problem, got.schedule, method=self.method), problem
        ):
            offer(got.schedule, got.gap)
        return got.lower_bound

    def _corridor(self, problem: PlanningProblem, ref: Schedule, deadline: float) -> Schedule | None:
        """The thesis MILP restricted to a corridor around a valid reference, warm-started with it."""
        model = MilpModel(
            problem, parts=MilpParts(connectivity_iff=False), corridor=corridor_around(problem, ref)
        )
        remaining = deadline - time.perf_counter()
        res = model.solve(
            time_limit_s=min(max(remaining, 0.05), self._corridor_s), warm_start=ref, threads=self._threads
        )
        return res.schedule


__all__ = ["CombinedPlanner"]
