"""Plans judged at the paces the UAVs fly, and the hand-off of a slow UAV's node (thesis 8.3).

The planners time every UAV at the model's speeds. A UAV that keeps falling behind its plans
(a poorly tuned controller overshoots every turn) flies the rest of any plan slower than that,
``pace`` times the planned time (:class:`~ground_station.agent.pace.PaceTracker` measures it).
Judged at that pace, a plan that gives one of its nodes to another UAV may finish the mission
first although the planners, at the model's speeds, never propose it.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping

from ground_station.planning.grounding import GroundingFailure, ground
from ground_station.planning.problem import PlanningProblem
from ground_station.planning.routing import Routing
from ground_station.planning.schedule import schedule_to_plan
from ground_station.planning.validate import validate_plan
from protocol.plan import Plan, UavPlan


def paced_finish_s(plan: Plan, pace: Mapping[str, float], from_s: float) -> float:
    """When the plan's last UAV is done if each UAV flies the rest of its plan after ``from_s``
    at its pace (``pace[uav]`` times the planned time; 1 for a UAV not in ``pace``)."""

    def finish_s(up: UavPlan) -> float:
        factor = pace.get(up.uav_id, 1.0)
        if up.finish_s <= from_s:
            return up.finish_s
        return from_s + factor * (up.finish_s - from_s)

    return max((finish_s(up) for up in plan.uavs), default=plan.created_s)


def paced_handoff(
    problem: PlanningProblem,
    plan: Plan,
    pace: Mapping[str, float],
    *,
    routes: Mapping[str, tuple[str, ...]] | None = None,
) -> tuple[Plan, str]:
    """``plan``, or the plan that moves one node of a slow UAV (``pace`` > 1) to another UAV, at
    the place in that UAV's route where the mission then finishes earliest at the UAVs' paces
    (:func:`paced_finish_s` from the problem's start), when that is earlier than ``plan``'s;
    and what was moved ("" if nothing).

    The node is moved in ``plan``'s routes and, if given, in ``routes`` (per UAV, the nodes the
    current plan leaves it), as the planners' new plan may have reordered nodes of its own.
    Each candidate is grounded at earliest start times (which keeps the UAVs apart) and must
    pass the plan validator."""
    node_ids = set(problem.node_ids)
    planned = {up.uav_id: tuple(v for v in up.visits if v in node_ids) for up in plan.uavs}
    bases = [planned]
    current = {u: tuple(v for v in r if v in node_ids) for u, r in (routes or {}).items() if u in planned}
    if current and current != planned:  # the same routes would ground the same candidates again
        bases.append(current)
    best, best_s, moved = plan, paced_finish_s(plan, pace, problem.t0_s), ""
    for base in bases:
        for slow in (u for u, factor in pace.items() if factor > 1.0 and u in base):
            for node, other, routing in _moves(base, slow):
                sched = ground(problem, routing)
                if isinstance(sched, GroundingFailure):
                    continue
                candidate = schedule_to_plan(problem, sched, method=plan.method)
                finish_s = paced_finish_s(candidate, pace, problem.t0_s)
                if finish_s < best_s and not validate_plan(candidate, problem):
                    best, best_s = candidate, finish_s
                    moved = (
                        f"{node} from {slow} (pace {pace[slow]:.2f}x its plan) to {other}: "
                        f"done at {finish_s:.0f} s at the paces flown"
                    )
    return best, moved


def _moves(routes: Routing, slow: str) -> Iterator[tuple[str, str, Routing]]:
    """Each routing that moves one of ``slow``'s nodes to another UAV, at each place in its route:
    (node, the UAV it goes to, the routing)."""
    for node in routes[slow]:
        rest = tuple(v for v in routes[slow] if v != node)
        for other, route in routes.items():
            if other != slow:
                for k in range(len(route) + 1):
                    yield node, other, {**routes, slow: rest, other: (*route[:k], node, *route[k:])}
