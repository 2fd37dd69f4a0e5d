"""Grounding: a routing's actions placed at their earliest start on the planning grid.

Each UAV's stops (nodes, delivery passes over the base, meetings) become GO legs flown at
earliest start within the speed band and the flight box (:mod:`.kinematics`); the legs are
checked against the reservoirs (propulsion and transceiver batteries), the horizon,
anti-collision (repaired by holding a leg back) and, with data flow, the buffers and the
delivery of every bit. A routing that breaks a constraint gives a :class:`GroundingFailure`
naming it, so the search can try the next one.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from ground_station.planning.feasibility import InfeasibleMission
from ground_station.planning.kinematics import fly_leg
from ground_station.planning.problem import BASE, PlanningProblem
from ground_station.planning.routing import with_base_passes
from ground_station.planning.schedule import Schedule, UavSchedule, buffer_profile, deliveries_after


@dataclass(frozen=True, kw_only=True)
class GroundingFailure:
    """Why a candidate routing could not be grounded: the constraint and who broke it."""

    constraint: str
    detail: str
    uav_id: str | None = None
    node_id: str | None = None

    def error(self) -> InfeasibleMission:
        return InfeasibleMission(
            constraint=self.constraint, detail=self.detail, uav_id=self.uav_id, node_id=self.node_id
        )


@dataclass(frozen=True, kw_only=True)
class MeetStop:
    """A MeetUAV stop: fly to where the partner is predicted to be, plus ``offset_m``.

    The offset keeps the two outside each other's anti-collision box but within R_con, so
    the data can be handed over at that step (:mod:`ground_station.planning.relay`).
    """

    partner_id: str
    offset_m: tuple[float, ...]


Stop = str | MeetStop


def _target(
    problem: PlanningProblem, stop: Stop, partners: Mapping[str, UavSchedule] | None
) -> Callable[[int], np.ndarray]:
    """Where a stop is at a grid step: the base, a node's predicted position, or a meeting
    point beside a partner's grounded path (at the base after its finish)."""
    if isinstance(stop, MeetStop):
        if partners is None or stop.partner_id not in partners:
            raise KeyError(f"meeting with {stop.partner_id}: partner not grounded")
        path = partners[stop.partner_id].pos
        offset = np.asarray(stop.offset_m)
        return lambda i: path[min(i, path.shape[0] - 1)] + offset
    if stop == BASE:
        base = problem.base_xy
        return lambda i: base
    return lambda i: problem.node_at_step(stop, i)


LegCache = dict[tuple[str, tuple[Stop, ...], tuple[int, ...]], tuple[int, np.ndarray] | None]
"""Flown legs by (UAV, stops up to the leg, holds up to the leg): that prefix fixes where and
when the leg starts, so candidates and separation repairs sharing a prefix share its legs
(legs from a meeting on depend on the partner's path too, and are not shared)."""


def ground_uav(
    problem: PlanningProblem,
    uav_id: str,
    stops: Sequence[Stop],
    min_steps: Mapping[int, int] | None = None,
    legs: LegCache | None = None,
    *,
    partners: Mapping[str, UavSchedule] | None = None,
    base_passes: bool = True,
) -> UavSchedule | GroundingFailure:
    """One UAV's GO actions at earliest start (``min_steps[k]`` holds leg k back).

    With data flow, delivery passes over the base are inserted where the buffer would
    overflow unless ``base_passes`` is off (the route then relays at its meetings instead).
    """
    p = problem.params
    spec = problem.uav(uav_id)
    nodes = [s for s in stops if isinstance(s, str) and s != BASE]
    plan_stops: tuple[Stop, ...]
    if p.data_flow and base_passes:
        plan_stops = with_base_passes(problem, uav_id, nodes)
    else:
        plan_stops = tuple(s for s in stops if s != BASE)
    x = problem.project(spec.pos_ned_m)
    positions = [x]
    visits: list[tuple[int, str]] = []
    meets: list[tuple[int, str]] = []
    step = 0
    holds = min_steps or {}
    route: tuple[Stop, ...] = (*plan_stops, BASE)
    shareable = legs is not None
    for k, stop in enumerate(route):
        shareable = shareable and not isinstance(stop, MeetStop)
        key = (uav_id, route[: k + 1], tuple(holds.get(j, 0) for j in range(k + 1)))
        if shareable and legs is not None and key in legs:
            leg = legs[key]
        else:
            leg = fly_leg(problem, x, step, _target(problem, stop, partners), min_steps=holds.get(k, 0))
            if shareable and legs is not None:
                legs[key] = leg
        stop_node = stop if isinstance(stop, str) and stop != BASE else None
        if leg is None:
            return GroundingFailure(
                constraint="speed",
                uav_id=uav_id,
                node_id=stop_node,
                detail="no leg within the speed band and flight box reaches it",
            )
        n, samples = leg
        positions.extend(samples)
        step += n
        x = positions[-1]
        if isinstance(stop, MeetStop):
            meets.append((step, stop.partner_id))
        else:
            visits.append((step, stop))
        if step > p.horizon_steps:
            return GroundingFailure(
                constraint="horizon",
                uav_id=uav_id,
                node_id=stop_node,
                detail=f"reached at step {step} > horizon {p.horizon_steps}",
            )
    pos = np.asarray(positions)
    air = np.diff(pos, axis=0) / p.dt_s - problem.wind
    energy = float(np.sum(np.linalg.norm(air, axis=1)) * p.dt_s * p.propulsion_j_per_m)
    if energy > spec.usable_propulsion_j:
        return GroundingFailure(
            constraint="battery",
            uav_id=uav_id,
            detail=f"route needs {energy:.0f} J, {spec.usable_propulsion_j:.0f} J usable",
        )
    tran = len(nodes) * p.transceiver_j_per_step
    if tran > spec.usable_transceiver_j + 1e-9:
        return GroundingFailure(
            constraint="transceiver_battery",
            uav_id=uav_id,
            detail=f"{len(nodes)} visits need {tran:.0f} J, {spec.usable_transceiver_j:.0f} J usable",
        )
    return UavSchedule(uav_id=uav_id, pos=pos, visits=tuple(visits), meets=tuple(meets))


MAX_SEPARATION_REPAIRS = 12


def first_conflict(problem: PlanningProblem, scheds: Sequence[UavSchedule]) -> tuple[int, int, int] | None:
    """First (step, a, b) at which two airborne UAVs are inside each other's anti-collision box.

    The step a UAV reaches home counts too (the thesis model, 5.24, lets a UAV at home go): two
    UAVs reaching the base at the same step come from different sides to the same point, and a
    real UAV is only recovered after it got there, so their arrivals are kept a step apart."""
    sep = np.asarray(problem.params.anti_collision_ned_m[: problem.dims])
    first: tuple[int, int, int] | None = None
    for a in range(len(scheds)):
        for b in range(a + 1, len(scheds)):
            m = min(scheds[a].finish_step, scheds[b].finish_step) + 1
            if m <= 1:
                continue
            close = np.all(np.abs(scheds[a].pos[1:m] - scheds[b].pos[1:m]) < sep[None, :], axis=1)
            hits = np.flatnonzero(close)
            if hits.size and (first is None or hits[0] + 1 < first[0]):
                first = (int(hits[0]) + 1, a, b)
    return first


def separate(
    problem: PlanningProblem,
    routing: Mapping[str, Sequence[Stop]],
    scheds: list[UavSchedule],
    legs: LegCache | None = None,
    *,
    relaying: bool = False,
) -> list[UavSchedule] | GroundingFailure:
    """Resolve anti-collision conflicts (5.21-5.24) by holding one UAV's leg back a step.

    ``relaying``: the routes meet instead of passing over the base (meetings aim at the
    partners' current paths).
    """
    holds: dict[int, dict[int, int]] = {}
    for _ in range(MAX_SEPARATION_REPAIRS):
        conflict = first_conflict(problem, scheds)
        if conflict is None:
            return scheds
        step, a, b = conflict
        order = sorted((a, b), key=lambda k: scheds[k].finish_step)
        for k in order:
            u = scheds[k]
            starts = [0, *sorted(s for s, _ in (*u.visits, *u.meets))]  # legs in route order
            leg = next(j for j in range(len(starts) - 1) if starts[j] < step <= starts[j + 1])
            trial = dict(holds.get(k, {}))
            trial[leg] = starts[leg + 1] - starts[leg] + 1
            got = ground_uav(
                problem,
                u.uav_id,
                routing.get(u.uav_id, ()),
                trial,
                legs,
                partners={s.uav_id: s for s in scheds} if relaying else None,
                base_passes=not relaying,
            )
            if isinstance(got, UavSchedule):
                scheds = [*scheds[:k], got, *scheds[k + 1 :]]
                holds[k] = trial
                break
        else:
            break
    conflict = first_conflict(problem, scheds)
    if conflict is None:
        return scheds
    step, a, b = conflict
    return GroundingFailure(
        constraint="anti_collision",
        uav_id=scheds[b].uav_id,
        detail=f"inside {scheds[a].uav_id}'s separation box at step {step}",
    )


def check_assignment(
    problem: PlanningProblem, routing: Mapping[str, Sequence[Stop]]
) -> GroundingFailure | None:
    """Every node in exactly one route (meetings and base passes aside)."""
    seen: dict[str, str] = {}
    for uid, stops in routing.items():
        for s in stops:
            if not isinstance(s, str) or s == BASE:
                continue
            if s in seen:
                return GroundingFailure(
                    constraint="assignment", node_id=s, detail=f"visited by {seen[s]} and {uid}"
                )
            seen[s] = uid
    for nd in problem.nodes:
        if nd.node_id not in seen:
            return GroundingFailure(constraint="assignment", node_id=nd.node_id, detail="not visited")
    return None


def with_custody(problem: PlanningProblem, uavs: tuple[UavSchedule, ...]) -> Schedule | GroundingFailure:
    """The schedule of grounded paths with its data transfers; with data flow every buffer
    must hold and every bit reach the base within the horizon."""
    p = problem.params
    transfers = deliveries_after(problem, uavs, until_step=p.horizon_steps if p.data_flow else None)
    if p.data_flow:
        for u in uavs:
            spec = problem.uav(u.uav_id)
            buf = buffer_profile(problem, u.uav_id, transfers, p.horizon_steps + 1)
            if float(np.max(buf, initial=0.0)) > spec.buffer_bits + 1e-3:
                return GroundingFailure(
                    constraint="buffer", uav_id=u.uav_id, detail="buffer overflows before delivery"
                )
            if buf[-1] > 1e-3:
                return GroundingFailure(
                    constraint="horizon",
                    uav_id=u.uav_id,
                    detail="data not delivered to the base within the horizon",
                )
    return Schedule(uavs=uavs, transfers=transfers)


def ground(
    problem: PlanningProblem, routing: Mapping[str, Sequence[str]], legs: LegCache | None = None
) -> Schedule | GroundingFailure:
    """Ground a routing at earliest start times; every node must appear exactly once.

    ``legs`` (filled as a side effect) shares flown legs between the routings of one search.
    """
    bad = check_assignment(problem, routing)
    if bad is not None:
        return bad
    scheds = []
    for spec in problem.uavs:
        got = ground_uav(problem, spec.uav_id, routing.get(spec.uav_id, ()), legs=legs)
        if isinstance(got, GroundingFailure):
            return got
        scheds.append(got)
    repaired = separate(problem, routing, scheds, legs)
    if isinstance(repaired, GroundingFailure):
        return repaired
    return with_custody(problem, tuple(repaired))
