"""A proven lower bound on the thesis MILP's objective by decomposition, and the best plan met.

Every feasible plan gives each UAV p a node set S_p, an order, a visit step per node and a
first home step F_p; its objective is ``gamma * eta + sum_p J_acc,p`` with ``eta >= max_p F_p``.
For fixed (order, visit steps, F_p) the UAV's acceleration is at least the value of the
single-UAV MILP with those binaries fixed and the speed sectors relaxed (an LP,
:class:`~ground_station.planning.timing.UavTimingModel`): dropping the other UAVs (anti-
collision, data flow) and relaxing the sectors only removes constraints. Enumerating every
(order, visit steps, F) a UAV can fly — visit steps limited by reachability at the fastest
ground speed, which no plan can beat — gives per UAV and node set ``L_p(S, F)``, the least
bound with home at F; the least ``gamma * max_p F_p + sum_p L_p(S_p, F_p)`` over assignments
is then a lower bound on every plan's objective, with or without data flow (whose parts add
constraints, not costs). Where the anti-collision box is wider than two visit boxes on every
axis, the F_p are moreover distinct: two UAVs first home at the same step are both in the
base's box at that step, and that step counts for anti-collision (5.24, as the validator
checks). Home at the horizon's end costs no deceleration to holding station, so without
this every UAV's least bound is often at the last step, which only one of them can have.
The same enumeration rounds each leaf's relaxed velocities to sectors and solves the LP
again, a feasible path per leaf, so the best combination is also a plan (checked by the
validator: anti-collision is not in the per-UAV model; paths that come too close are
re-timed jointly with the anti-collision boxes); its objective and the bound make a proven
gap.

The relaxed LP is weak where a leg has more time than it needs: it flies slowly, straight,
where a real UAV (never below v_min) must turn to waste the distance, and at the stops, where
it turns slowly. The leaves that set the bound are therefore refined, best first: first with
the speed sectors integer at the stops
(:meth:`~ground_station.planning.timing.UavTimingModel.turn_bound`, a small MILP), then with
leg cuts added (per leg the least turning within it, :mod:`~ground_station.planning.legs`, a
small exact MILP per (from, to, steps) shared by every leaf), then as a single-UAV MILP with
sectors integer at every step and the same cuts.
"""

from __future__ import annotations

import itertools
import math
import time
from dataclasses import dataclass

import numpy as np
from scipy.optimize import linear_sum_assignment

from ground_station.planning.legs import LegBounds
from ground_station.planning.problem import PlanningProblem
from ground_station.planning.schedule import (
    BASE,
    Schedule,
    deliveries_after,
    objective_terms,
    schedule_to_plan,
)
from ground_station.planning.timing import TimedUav, UavTimingModel, time_jointly
from ground_station.planning.validate import validate_plan


@dataclass(frozen=True, kw_only=True)
class DecompositionBound:
    """Outcome of the enumeration: the bound, the best valid plan met (if any), the work done."""

    lower_bound: float
    schedule: Schedule | None
    objective: float | None
    leaves: int
    solve_time_s: float

    @property
    def gap(self) -> float | None:
        if self.objective is None:
            return None
        return max(0.0, (self.objective - self.lower_bound) / max(abs(self.objective), 1e-9))


class BoundNotApplicable(ValueError):
    """The enumeration does not apply (moving nodes, or too many assignments to enumerate)."""


def _min_steps(problem: PlanningProblem, a: np.ndarray, b: np.ndarray, boxes: int) -> int:
    """Fewest grid steps from a to b: fastest ground speed, ``boxes`` ends cut by a visit box."""
    par = problem.params
    g = par.v_max_m_s / problem.speed_inner_factor + float(np.linalg.norm(problem.wind))
    slack = boxes * par.d_wp_m * math.sqrt(problem.dims)
    return max(0, math.ceil((float(np.linalg.norm(b - a)) - slack) / (g * par.dt_s) - 1e-9))


def _leaf_steps(
    problem: PlanningProblem, uav_id: str, order: tuple[str, ...]
) -> list[tuple[tuple[int, ...], int]]:
    """Every (visit steps, home step) the UAV could fly its order in, by reachability."""
    n_steps = problem.params.horizon_steps
    pts = [problem.project(problem.uav(uav_id).pos_ned_m)]
    pts += [problem.project(problem.node(n).pos_ned_m) for n in order]
    pts.append(problem.project(problem.base_pos_ned_m))
    legs = [_min_steps(problem, pts[k], pts[k + 1], 1 if k == 0 else 2) for k in range(len(pts) - 1)]
    tail = np.cumsum(legs[::-1])[::-1]  # fewest steps from stop k to home
    out: list[tuple[tuple[int, ...], int]] = []

    def extend(k: int, prev: int, chosen: tuple[int, ...]) -> None:
        if k == len(order):
            for f in range(max(1, prev + legs[k]), n_steps + 1):
                out.append((chosen, f))
            return
        for s in range(max(1, prev + legs[k]), n_steps - int(tail[k + 1]) + 1):
            extend(k + 1, s, (*chosen, s))

    extend(0, 0, ())
    return out


def leaf_count(problem: PlanningProblem, cap: int) -> int:
    """How many leaves :func:`decomposition_bound` would solve (counting stops above ``cap``)."""
    total = 0
    for u in problem.uavs:
        for size in range(len(problem.nodes) + 1):
            for subset in itertools.combinations(problem.node_ids, size):
                for order in itertools.permutations(subset):
                    total += len(_leaf_steps(problem, u.uav_id, order))
                    if total > cap:
                        return total
    return total


RELAXED, TURNS, LEG_CUTS, EXACT = 0, 1, 2, 3  # how far a leaf's bound has been refined


@dataclass
class _Leaf:
    """One (order, visit steps, home step) of one UAV: its model, bound and state of proof."""

    model: UavTimingModel
    steps: tuple[int, ...]
    finish: int
    bound: float
    stage: int = RELAXED  # TURNS: sectors integer at the stops; LEG_CUTS: and the leg cuts;
    # EXACT: solved as a MILP (with the leg cuts)
    proven: bool = False  # and its optimum proven (its bound is exact)
    exact_time_s: float = 0.0  # the time limit of its last exact solve
    leg_costs: list[float] | None = None


def leg_costs(
    problem: PlanningProblem,
    legs: LegBounds,
    model: UavTimingModel,
    steps: tuple[int, ...],
    finish: int,
    until: float | None = None,
) -> list[float]:
    """The least within-leg acceleration of each leg (start, the model's nodes, home) of a
    leaf; legs not yet solved get the time left until ``until`` (a perf_counter value) at most."""
    uid = model.uav_id
    half = problem.params.d_wp_m
    stops: list[tuple[str, tuple[np.ndarray, float]]] = [
        (f"start:{uid}", (problem.project(problem.uav(uid).pos_ned_m), 0.0))
    ]
    stops += [(n, (problem.project(problem.node(n).pos_ned_m), half)) for n in model.nodes]
    stops.append((BASE, (problem.project(problem.base_pos_ned_m), half)))
    ranges = model.leg_ranges(steps, finish)
    holds = model.holds_after(finish)
    return [
        legs.bound(
            *stops[k],
            *stops[k + 1],
            n,
            holds_after=holds and k == len(ranges) - 1,
            time_limit_s=None if until is None else until - time.perf_counter(),
        )
        for k, (_first, n) in enumerate(ranges)
    ]


def _refine(
    problem: PlanningProblem,
    legs: LegBounds,
    tables: _Tables,
    leaf: _Leaf,
    until: float,
    leaf_time_s: float,
    turn_time_s: float,
) -> None:
    """Raise one leaf's bound one stage: the sectors integer at the stops first (a second at
    most; it raises a leaf the most), then with the leg cuts too (their leg MILPs take up to
    seconds each, shared by the leaves), then the exact MILP with the leg cuts."""
    limit = min(turn_time_s, until - time.perf_counter())
    if leaf.stage == RELAXED:
        leaf.stage = TURNS
        turned = leaf.model.turn_bound(leaf.steps, leaf.finish, limit, None)
        leaf.bound = math.inf if turned is None else max(leaf.bound, turned)
        return
    if leaf.stage == TURNS:
        leaf.stage = LEG_CUTS
        leaf.leg_costs = leg_costs(problem, legs, leaf.model, leaf.steps, leaf.finish, until)
        if any(math.isinf(c) for c in leaf.leg_costs):
            leaf.bound = math.inf  # a leg cannot be flown in its steps
            return
        turned = leaf.model.turn_bound(leaf.steps, leaf.finish, limit, leaf.leg_costs)
        leaf.bound = math.inf if turned is None else max(leaf.bound, turned)
        return
    # solved: proven, or its bound raised as far as its time allowed (then again, with twice
    # the time, when it is still in the least combination)
    leaf.exact_time_s = leaf_time_s if leaf.stage < EXACT else 2.0 * leaf.exact_time_s
    leaf.stage = EXACT
    exact = leaf.model.solve_exact(
        leaf.steps, leaf.finish, min(leaf.exact_time_s, until - time.perf_counter()), leaf.leg_costs
    )
    if exact is None:
        leaf.bound = math.inf
        return
    bound, timed, leaf.proven = exact
    leaf.bound = max(leaf.bound, bound)
    if timed is not None:
        tables.add_path((leaf.model.uav_id, frozenset(leaf.model.nodes)), timed)


Key = tuple[str, frozenset[str]]  # (UAV, node set)


class _Tables:
    """Per UAV and node set: the leaves by home step and the best path per home step."""

    def __init__(self) -> None:
        self.leaves: dict[Key, list[_Leaf]] = {}
        self.paths: dict[Key, dict[int, TimedUav]] = {}

    def add_path(self, key: Key, timed: TimedUav) -> None:
        p_f = self.paths.setdefault(key, {})
        f = timed.finish_step
        if f not in p_f or timed.acceleration < p_f[f].acceleration:
            p_f[f] = timed

    def least_by_finish(self, key: Key, n_steps: int) -> list[_Leaf | None]:
        """Per home step 0..n_steps the leaf of least bound home at that step (None: no leaf)."""
        out: list[_Leaf | None] = [None] * (n_steps + 1)
        for lf in self.leaves.get(key, ()):
            cur = out[lf.finish]
            if cur is None or lf.bound < cur.bound:
                out[lf.finish] = lf
        return out

    def least_by_cap(self, key: Key, n_steps: int) -> list[_Leaf | None]:
        """Per cap 0..n_steps the leaf of least bound with home by the cap (None: no leaf)."""
        out = self.least_by_finish(key, n_steps)
        for cap in range(1, n_steps + 1):
            prev, cur = out[cap - 1], out[cap]
            if prev is not None and (cur is None or prev.bound < cur.bound):
                out[cap] = prev
        return out


def _assignments(problem: PlanningProblem) -> list[list[Key]]:
    ids = problem.node_ids
    n_w = len(ids)
    return [
        [
            (u.uav_id, frozenset(ids[k] for k in range(n_w) if assign[k] == p))
            for p, u in enumerate(problem.uavs)
        ]
        for assign in itertools.product(range(len(problem.uavs)), repeat=n_w)
    ]


def distinct_finishes(problem: PlanningProblem) -> bool:
    """Whether no two UAVs can first get home at the same step: both would then be in the
    base's box (half-width d_wp), closer than the anti-collision box on every axis, at a step
    that counts for anti-collision (5.24 is relaxed only from the step after one got home)."""
    sep = problem.params.anti_collision_ned_m[: problem.dims]
    return len(problem.uavs) > 1 and all(s > 2.0 * problem.params.d_wp_m for s in sep)


def _least_distinct(
    gamma: float, rows: list[list[_Leaf | None]], n_steps: int
) -> tuple[float, list[_Leaf]]:
    """Per UAV the leaves by home step (``rows``): the least ``gamma * max home step + sum of
    bounds`` with every UAV home at a different step, and its leaves. Per cap (the largest
    home step allowed) the home steps are an assignment problem, solved exactly."""
    cost = np.asarray([[math.inf if lf is None else lf.bound for lf in row] for row in rows])
    finite = np.isfinite(cost)
    if not finite.any(axis=1).all():
        return math.inf, []
    # an impossible home step costs more than any assignment of possible ones
    no_leaf = (float(np.abs(cost[finite]).max()) + 1.0) * (len(rows) + 1)
    cost[~finite] = no_leaf
    best = math.inf
    arg: list[_Leaf] = []
    for cap in range(len(rows), n_steps + 1):
        if not finite[:, cap].any():
            continue  # no UAV can be home at the cap: a smaller cap gives the same
        sub = cost[:, 1 : cap + 1]
        r, c = linear_sum_assignment(sub)
        total = float(sub[r, c].sum())
        if not finite[r, c + 1].all() or gamma * cap + total >= best:
            continue
        best = gamma * cap + total
        picked = [rows[int(p)][int(f) + 1] for p, f in zip(r, c, strict=True)]
        arg = [lf for lf in picked if lf is not None]
    return best, arg


def _lower_bound(problem: PlanningProblem, tables: _Tables) -> tuple[float, list[_Leaf]]:
    """The least ``gamma * cap + sum of least leaf bounds`` and the leaves that give it (with
    every UAV home at a different step where :func:`distinct_finishes`)."""
    gamma = problem.params.gamma_finish
    n_steps = problem.params.horizon_steps
    best = math.inf
    arg: list[_Leaf] = []
    if distinct_finishes(problem):
        empty: list[_Leaf | None] = [None] * (n_steps + 1)
        by_finish = {key: tables.least_by_finish(key, n_steps) for key in tables.leaves}
        for keys in _assignments(problem):
            total, got = _least_distinct(gamma, [by_finish.get(k, empty) for k in keys], n_steps)
            if total < best:
                best, arg = total, got
        return best, arg
    least = {key: tables.least_by_cap(key, n_steps) for key in tables.leaves}
    for keys in _assignments(problem):
        for cap in range(1, n_steps + 1):
            leaves = [least[k][cap] if k in least else None for k in keys]
            chosen = [lf for lf in leaves if lf is not None]
            if len(chosen) < len(leaves):
                continue
            total = gamma * cap + sum(lf.bound for lf in chosen)
            if total < best:
                best, arg = total, chosen
    return best, arg


def _valid(problem: PlanningProblem, sched: Schedule) -> bool:
    return not validate_plan(schedule_to_plan(problem, sched, method="decomposition"), problem)


PLAN_OPTIONS = 8  # per UAV and node set, how many of its paths (cheapest first) are combined


def _best_plan(problem: PlanningProblem, tables: _Tables) -> tuple[float, Schedule | None]:
    """The best valid combination of per-UAV paths (the validator checks anti-collision):
    every combination of each UAV's cheapest paths, cheapest first, until the next one cannot
    beat the best valid one met."""
    gamma = problem.params.gamma_finish
    distinct = distinct_finishes(problem)
    combos: list[tuple[float, tuple[TimedUav, ...]]] = []
    for keys in _assignments(problem):
        options = [
            sorted(tables.paths.get(k, {}).values(), key=lambda t: gamma * t.finish_step + t.acceleration)[
                :PLAN_OPTIONS
            ]
            for k in keys
        ]
        for chosen in itertools.product(*options):
            if distinct and len({t.finish_step for t in chosen}) < len(chosen):
                continue  # both home at one step: inside each other's anti-collision box
            total = gamma * max(t.finish_step for t in chosen) + sum(t.acceleration for t in chosen)
            combos.append((total, chosen))
    combos.sort(key=lambda c: c[0])
    best_obj = math.inf
    best_sched: Schedule | None = None
    for total, chosen in combos:
        if total >= best_obj - 1e-9:
            break
        uavs = tuple(t.schedule for t in chosen)
        got: Schedule | None = Schedule(uavs=uavs, transfers=deliveries_after(problem, uavs))
        if got is not None and not _valid(problem, got):
            got = time_jointly(problem, got)  # the paths collide: separated in one LP
        if got is None or not _valid(problem, got):
            continue
        obj = float(sum(objective_terms(problem, got).values()))
        if obj < best_obj:
            best_obj, best_sched = obj, got
    return best_obj, best_sched


def decomposition_bound(
    problem: PlanningProblem,
    *,
    max_assignments: int = 5000,
    deadline: float | None = None,
    refine_until: float | None = None,
    leaf_time_s: float = 10.0,
    leg_time_s: float = 5.0,
    turn_time_s: float = 5.0,
) -> DecompositionBound:
    """The lower bound and best plan of the enumeration above (static nodes only).

    ``deadline`` (a ``time.perf_counter()`` value) stops the enumeration early: the result is
    then no bound, so :class:`TimeoutError` is raised. With ``refine_until`` the bound is then
    raised, best first, until that time: a leaf of the least combination gets its sectors
    integer at the stops (at most ``turn_time_s``), or, once it has them, the leg cuts too
    (each leg's MILP at most ``leg_time_s``, its dual bound), or, once it has those, is solved
    as a MILP (sectors integer, at most ``leaf_time_s``), its bound raised to HiGHS' dual
    bound each time (an exact solve stopped at its limit is solved again with twice the time
    when its leaf is still in the least combination); the exact solve's path joins the
    candidates. It stops early when every leaf of the least combination is proven optimal:
    the bound is then the optimum of the problem with anti-collision only at the base (home
    steps distinct, :func:`distinct_finishes`).
    """
    t0 = time.perf_counter()
    if any(nd.vel_ned_m_s != (0.0, 0.0, 0.0) for nd in problem.nodes):
        raise BoundNotApplicable("moving nodes: the reachability windows assume static nodes")
    base = problem.project(problem.base_pos_ned_m)
    for nd in problem.nodes:
        if _min_steps(problem, problem.project(nd.pos_ned_m), base, 2) == 0:
            # visits after the home step would be possible: the enumeration does not cover them
            raise BoundNotApplicable(f"node {nd.node_id}: its visit box touches the base's")
    n_u, n_w = len(problem.uavs), len(problem.nodes)
    if n_u**n_w > max_assignments:
        raise BoundNotApplicable(f"{n_u**n_w} assignments of nodes to UAVs exceed {max_assignments}")
    n_steps = problem.params.horizon_steps
    tables = _Tables()
    count = 0
    for u in problem.uavs:
        for size in range(n_w + 1):
            for subset in itertools.combinations(problem.node_ids, size):
                key = (u.uav_id, frozenset(subset))
                leaves = tables.leaves.setdefault(key, [])
                for order in itertools.permutations(subset):
                    cand = _leaf_steps(problem, u.uav_id, order)
                    if not cand:
                        continue
                    earliest = tuple(min(c[0][k] for c in cand) for k in range(len(order)))
                    f_lo = min(c[1] for c in cand)
                    model = UavTimingModel(
                        problem, u.uav_id, order, earliest, f_lo, slack_steps=0, later_steps=n_steps
                    )
                    for steps, f in cand:
                        if deadline is not None and time.perf_counter() >= deadline:
                            raise TimeoutError("decomposition bound: deadline reached")
                        count += 1
                        got = model.evaluate_bound(steps, f)
                        if got is None:
                            continue
                        leaves.append(_Leaf(model=model, steps=steps, finish=f, bound=got[0]))
                        if got[1] is not None:
                            tables.add_path(key, got[1])
    lower, arg = _lower_bound(problem, tables)
    legs = LegBounds(problem, time_limit_s=leg_time_s)
    exact_solves = dict.fromkeys((u.uav_id for u in problem.uavs), 0)
    while refine_until is not None and time.perf_counter() < refine_until:
        todo = [lf for lf in arg if lf.stage < EXACT or not lf.proven]
        if not todo:
            break  # the least combination is proven leaf by leaf
        # the cheaper stages first; then MILPs taking the UAVs in turn (each UAV's exact path
        # also improves the plan), least bound first
        leaf = min(todo, key=lambda lf: (lf.stage, exact_solves[lf.model.uav_id], lf.bound))
        exact_solves[leaf.model.uav_id] += leaf.stage == LEG_CUTS
        _refine(problem, legs, tables, leaf, refine_until, leaf_time_s, turn_time_s)
        lower, arg = _lower_bound(problem, tables)
    best_obj, best_sched = _best_plan(problem, tables)
    return DecompositionBound(
        lower_bound=lower,
        schedule=best_sched,
        objective=best_obj if best_sched is not None else None,
        leaves=count,
        solve_time_s=time.perf_counter() - t0,
    )
