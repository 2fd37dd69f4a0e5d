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
constraints, not costs). The same enumeration rounds each leaf's relaxed velocities to
sectors and solves the LP again, a feasible path per leaf, so the best combination is also a
plan (checked by the validator: anti-collision is not in the per-UAV model); its objective
and the bound make a proven gap.
"""

from __future__ import annotations

import itertools
import math
import time
from dataclasses import dataclass

import numpy as np

from ground_station.planning.problem import PlanningProblem
from ground_station.planning.schedule import Schedule, deliveries_after, objective_terms, schedule_to_plan
from ground_station.planning.timing import TimedUav, UavTimingModel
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


def decomposition_bound(
    problem: PlanningProblem, *, max_assignments: int = 5000, deadline: float | None = None
) -> DecompositionBound:
    """The lower bound and best plan of the enumeration above (static nodes only).

    ``deadline`` (a ``time.perf_counter()`` value) stops the enumeration early: the result is
    then no bound, so :class:`TimeoutError` is raised.
    """
    t0 = time.perf_counter()
    if any(nd.vel_ned_m_s != (0.0, 0.0, 0.0) for nd in problem.nodes):
        raise BoundNotApplicable("moving nodes: the reachability windows assume static nodes")
    n_u, n_w = len(problem.uavs), len(problem.nodes)
    if n_u**n_w > max_assignments:
        raise BoundNotApplicable(f"{n_u**n_w} assignments of nodes to UAVs exceed {max_assignments}")
    gamma = problem.params.gamma_finish
    n_steps = problem.params.horizon_steps
    ids = problem.node_ids
    # per UAV and node subset: per home step the least bound and the best feasible path
    bounds: dict[tuple[str, frozenset[str]], dict[int, float]] = {}
    paths: dict[tuple[str, frozenset[str]], dict[int, TimedUav]] = {}
    leaves = 0
    for u in problem.uavs:
        for size in range(n_w + 1):
            for subset in itertools.combinations(ids, size):
                key = (u.uav_id, frozenset(subset))
                b_f: dict[int, float] = {}
                p_f: dict[int, TimedUav] = {}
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
                        leaves += 1
                        got = model.evaluate_bound(steps, f)
                        if got is None:
                            continue
                        bound, timed = got
                        b_f[f] = min(b_f.get(f, math.inf), bound)
                        if timed is not None and (f not in p_f or timed.acceleration < p_f[f].acceleration):
                            p_f[f] = timed
                bounds[key] = b_f
                paths[key] = p_f
    lower = math.inf
    best_obj = math.inf
    best_sched: Schedule | None = None
    for assign in itertools.product(range(n_u), repeat=n_w):
        keys = [
            (u.uav_id, frozenset(ids[k] for k in range(n_w) if assign[k] == p))
            for p, u in enumerate(problem.uavs)
        ]
        if any(not bounds[k] for k in keys):
            continue
        for cap in range(1, n_steps + 1):
            lows = [min((v for f, v in bounds[k].items() if f <= cap), default=math.inf) for k in keys]
            lower = min(lower, gamma * cap + sum(lows))
            picks = [
                min((t for f, t in paths[k].items() if f <= cap), key=lambda t: t.acceleration, default=None)
                for k in keys
            ]
            if any(t is None for t in picks):
                continue
            total = gamma * max(t.finish_step for t in picks if t is not None) + sum(
                t.acceleration for t in picks if t is not None
            )
            if total >= best_obj - 1e-9:
                continue
            uavs = tuple(t.schedule for t in picks if t is not None)
            sched = Schedule(uavs=uavs, transfers=deliveries_after(problem, uavs))
            if validate_plan(schedule_to_plan(problem, sched, method="bound"), problem):
                continue  # e.g. the UAVs' paths collide: not a plan
            best_obj = float(sum(objective_terms(problem, sched).values()))
            best_sched = sched
    return DecompositionBound(
        lower_bound=lower,
        schedule=best_sched,
        objective=best_obj if best_sched is not None else None,
        leaves=leaves,
        solve_time_s=time.perf_counter() - t0,
    )
