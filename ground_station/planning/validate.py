"""An independent check of a plan against the problem it was built for.

It reads only the :class:`protocol.plan.Plan` (paths, visits, custody) and the problem, never
a solver's variables, and recomputes every constraint: the polyhedral speed band, the flight
box, visit boxes at the nodes' predicted positions, each node once, everyone home within the
horizon, battery reserves, anti-collision boxes, buffer sizes and the custody of every
message (conserved, the base the only sink, relays only between UAVs, rates within C_max
only while in range, everything delivered within the horizon, data held at the start too).
"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass

import numpy as np

from ground_station.planning.problem import BASE, PlanningProblem, message_id
from protocol.plan import CustodyKind, Plan, Predicate

_TOL = 1e-3


@dataclass(frozen=True, kw_only=True)
class Violation:
    constraint: str
    detail: str
    uav_id: str | None = None
    node_id: str | None = None
    t_s: float | None = None


def validate_plan(
    plan: Plan, problem: PlanningProblem, *, anti_collision: bool = True, data_flow: bool | None = None
) -> list[Violation]:
    """Every constraint the plan breaks (empty list: the plan is valid)."""
    par = problem.params
    dt = par.dt_s
    dims = problem.dims
    flow = par.data_flow if data_flow is None else data_flow
    out: list[Violation] = []
    lo = np.asarray(problem.area_lo_ned_m[:dims]) - _TOL
    hi = np.asarray(problem.area_hi_ned_m[:dims]) + _TOL
    base = problem.project(problem.base_pos_ned_m)
    xi = problem.xi_vel
    paths: dict[str, np.ndarray] = {}
    finish: dict[str, int] = {}
    visited: dict[str, list[tuple[str, float]]] = defaultdict(list)
    plan_ids = {u.uav_id for u in plan.uavs}
    for spec in problem.uavs:
        if spec.uav_id not in plan_ids:
            out.append(Violation(constraint="fleet", uav_id=spec.uav_id, detail="UAV has no plan"))
    for up in plan.uavs:
        found = next((s for s in problem.uavs if s.uav_id == up.uav_id), None)
        if found is None:
            out.append(Violation(constraint="fleet", uav_id=up.uav_id, detail="plan for an unknown UAV"))
            continue
        spec = found
        pos = np.asarray([problem.project(s.pos_ned_m) for s in up.path])
        times = np.asarray([s.t_s for s in up.path])
        if pos.shape[0] == 0:
            out.append(Violation(constraint="path", uav_id=up.uav_id, detail="empty path"))
            continue
        if np.any(np.abs(times - (problem.t0_s + dt * np.arange(len(times)))) > _TOL):
            out.append(
                Violation(constraint="path", uav_id=up.uav_id, detail="path not sampled at the planner's dt")
            )
            continue
        paths[up.uav_id] = pos
        finish[up.uav_id] = len(times) - 1
        if np.linalg.norm(pos[0] - problem.project(spec.pos_ned_m)) > _TOL:
            out.append(
                Violation(constraint="start", uav_id=up.uav_id, detail="path does not start at the UAV")
            )
        air = np.diff(pos, axis=0) / dt - problem.wind
        for i, a in enumerate(air):
            vp = float(np.max(xi @ a))
            if vp < par.alpha_vel * par.v_min_m_s - _TOL or vp > par.v_max_m_s + _TOL:
                out.append(
                    Violation(
                        constraint="speed",
                        uav_id=up.uav_id,
                        t_s=float(times[i]),
                        detail=f"polyhedral air speed {vp:.2f} m/s outside the band",
                    )
                )
            if dims == 3 and abs(a[2]) > par.max_climb_m_s + _TOL:
                out.append(
                    Violation(constraint="climb", uav_id=up.uav_id, t_s=float(times[i]), detail="climb rate")
                )
        for i_out in np.flatnonzero(np.any((pos < lo) | (pos > hi), axis=1)).tolist():
            out.append(
                Violation(
                    constraint="flight_box", uav_id=up.uav_id, t_s=float(times[i_out]), detail="outside"
                )
            )
        if float(np.max(np.abs(pos[-1] - base))) > par.d_wp_m + _TOL:
            out.append(Violation(constraint="home", uav_id=up.uav_id, detail="path does not end at the base"))
        if times[-1] > problem.horizon_end_s + _TOL:
            out.append(Violation(constraint="horizon", uav_id=up.uav_id, detail="home after the horizon"))
        for tok in up.tokens:
            if tok.predicate != Predicate.AT or tok.target_id in (None, BASE):
                continue
            k = round((tok.start_s - problem.t0_s) / dt)
            visited[tok.target_id].append((up.uav_id, tok.start_s))
            if not 0 <= k < len(pos):
                out.append(
                    Violation(constraint="visit", uav_id=up.uav_id, node_id=tok.target_id, detail="off path")
                )
                continue
            try:
                nd = problem.node(tok.target_id)
            except KeyError:
                out.append(
                    Violation(
                        constraint="visit", uav_id=up.uav_id, node_id=tok.target_id, detail="unknown node"
                    )
                )
                continue
            err = float(np.max(np.abs(pos[k] - problem.project(nd.pos_at(tok.start_s)))))
            if err > par.d_wp_m + _TOL:
                out.append(
                    Violation(
                        constraint="visit",
                        uav_id=up.uav_id,
                        node_id=nd.node_id,
                        t_s=tok.start_s,
                        detail=f"{err:.1f} m from the node (d_wp {par.d_wp_m} m)",
                    )
                )
        dist = float(np.sum(np.linalg.norm(air, axis=1)) * dt)
        if dist * par.propulsion_j_per_m > spec.usable_propulsion_j + _TOL:
            out.append(
                Violation(constraint="battery", uav_id=up.uav_id, detail="propulsion reserve breached")
            )
        n_visits = sum(
            1 for t in up.tokens if t.predicate == Predicate.AT and t.target_id not in (None, BASE)
        )
        if n_visits * par.transceiver_j_per_step > spec.usable_transceiver_j + _TOL:
            out.append(
                Violation(constraint="transceiver_battery", uav_id=up.uav_id, detail="reserve breached")
            )
    for nd in problem.nodes:
        got = visited.get(nd.node_id, [])
        if len(got) != 1:
            out.append(
                Violation(constraint="assignment", node_id=nd.node_id, detail=f"visited {len(got)} times")
            )
    if anti_collision:
        out.extend(_anti_collision(problem, paths, finish))
    out.extend(_custody(plan, problem, paths, finish, visited, flow))
    return out


def _anti_collision(
    problem: PlanningProblem, paths: dict[str, np.ndarray], finish: dict[str, int]
) -> list[Violation]:
    sep = np.asarray(problem.params.anti_collision_ned_m[: problem.dims])
    out = []
    ids = sorted(paths)
    for a_k, a in enumerate(ids):
        for b in ids[a_k + 1 :]:
            # The step the first of the two reaches home counts (see grounding.first_conflict).
            for i in range(1, min(finish[a], finish[b], len(paths[a]) - 1, len(paths[b]) - 1) + 1):
                diff = np.abs(paths[a][i] - paths[b][i])
                if np.all(diff < sep - _TOL):
                    out.append(
                        Violation(
                            constraint="anti_collision",
                            uav_id=f"{a}/{b}",
                            t_s=problem.step_time_s(i),
                            detail=f"separation {diff.round(1).tolist()} m inside {sep.tolist()} m",
                        )
                    )
    return out


def _custody(
    plan: Plan,
    problem: PlanningProblem,
    paths: dict[str, np.ndarray],
    finish: dict[str, int],
    visited: dict[str, list[tuple[str, float]]],
    flow: bool,
) -> list[Violation]:
    par = problem.params
    dt = par.dt_s
    out: list[Violation] = []
    base = problem.project(problem.base_pos_ned_m)
    holders = set(paths) | {BASE}
    msgs = {message_id(n.node_id): n for n in problem.nodes}
    held: dict[str, dict[str, float]] = {h: defaultdict(float) for h in holders}
    for spec in problem.uavs:
        for m in spec.held:
            held[spec.uav_id][message_id(m.node_id)] += m.bits
    steps = sorted(
        plan.custody, key=lambda c: (round((c.start_s - problem.t0_s) / dt), c.kind != CustodyKind.COLLECT)
    )
    horizon = par.horizon_steps
    per_step_out: dict[tuple[str, int], float] = defaultdict(float)
    per_step_in: dict[tuple[str, int], float] = defaultdict(float)
    collected: dict[str, float] = defaultdict(float)

    def pos_of(h: str, i: int) -> np.ndarray:
        if h == BASE:
            return base
        return paths[h][min(i, finish[h])]

    cur = -1
    for c in steps:
        i = round((c.start_s - problem.t0_s) / dt)
        if i != cur and flow:
            for h, content in held.items():
                if h != BASE and cur >= 0:
                    spec = next(s for s in problem.uavs if s.uav_id == h)
                    if sum(content.values()) > spec.buffer_bits + _TOL:
                        out.append(
                            Violation(
                                constraint="buffer", uav_id=h, t_s=problem.step_time_s(cur), detail="full"
                            )
                        )
        cur = i
        if c.kind == CustodyKind.COLLECT:
            who = [u for u, _ in visited.get(c.node_id, [])]
            if c.to_id not in who:
                out.append(
                    Violation(
                        constraint="custody", node_id=c.node_id, detail="collected by a UAV not visiting"
                    )
                )
            collected[c.message_id] += c.bits
            if c.to_id in held:
                held[c.to_id][c.message_id] += c.bits
            continue
        if c.from_id == BASE:
            out.append(
                Violation(
                    constraint="custody", node_id=c.node_id, detail="the base sent data (it is the sink)"
                )
            )
            continue
        if c.kind == CustodyKind.DELIVER and c.to_id != BASE:
            out.append(
                Violation(constraint="custody", node_id=c.node_id, detail="delivered to a non-base holder")
            )
        if c.kind == CustodyKind.RELAY and (c.to_id == BASE or c.to_id == c.from_id):
            out.append(Violation(constraint="custody", node_id=c.node_id, detail="relay not to another UAV"))
        if c.from_id not in held or c.to_id not in held:
            out.append(Violation(constraint="custody", node_id=c.node_id, detail="unknown holder"))
            continue
        held[c.from_id][c.message_id] -= c.bits
        if held[c.from_id][c.message_id] < -_TOL * 1e3:
            out.append(
                Violation(
                    constraint="custody",
                    uav_id=c.from_id,
                    node_id=c.node_id,
                    t_s=c.start_s,
                    detail="sent more of a message than it held",
                )
            )
        held[c.to_id][c.message_id] += c.bits
        if flow:
            per_step_out[(c.from_id, i)] += c.bits
            per_step_in[(c.to_id, i)] += c.bits
            if c.bits > par.c_max_bps * dt * (1 + 1e-6) + _TOL:
                out.append(
                    Violation(constraint="rate", uav_id=c.from_id, t_s=c.start_s, detail="above C_max")
                )
            chi = pos_of(c.from_id, i) - pos_of(c.to_id, i)
            if float(np.max(problem.xi_con @ chi)) > par.r_con_m + 1e-2:
                out.append(
                    Violation(
                        constraint="connectivity",
                        uav_id=c.from_id,
                        t_s=c.start_s,
                        detail=f"transfer to {c.to_id} out of range",
                    )
                )
            if i > horizon:
                out.append(
                    Violation(constraint="horizon", uav_id=c.from_id, detail="transfer after the horizon")
                )
    if flow:
        for (h, i), bits in per_step_out.items():
            if bits > par.c_max_out_bps * dt * (1 + 1e-6) + _TOL:
                out.append(
                    Violation(
                        constraint="rate", uav_id=h, t_s=problem.step_time_s(i), detail="above C_max_out"
                    )
                )
        for (h, i), bits in per_step_in.items():
            if bits > par.c_max_in_bps * dt * (1 + 1e-6) + _TOL:
                out.append(
                    Violation(
                        constraint="rate", uav_id=h, t_s=problem.step_time_s(i), detail="above C_max_in"
                    )
                )
    if flow:
        # Data held at the start (a replan) is not a node to visit, but it must reach the base too.
        for spec in problem.uavs:
            for m in spec.held:
                mid = message_id(m.node_id)
                if mid not in msgs and held[BASE].get(mid, 0.0) < m.bits * (1 - 1e-4):
                    out.append(
                        Violation(
                            constraint="delivery",
                            uav_id=spec.uav_id,
                            node_id=m.node_id,
                            detail="held message not delivered to the base",
                        )
                    )
    for mid, nd in msgs.items():
        expected = nd.data_bits
        if abs(collected.get(mid, 0.0) - expected) > 1e-3 * expected:
            out.append(
                Violation(constraint="custody", node_id=nd.node_id, detail="message not collected in full")
            )
        total = sum(held[h].get(mid, 0.0) for h in holders)
        if abs(total - collected.get(mid, 0.0)) > 1e-3 * expected:
            out.append(Violation(constraint="custody", node_id=nd.node_id, detail="bits not conserved"))
        if flow and held[BASE].get(mid, 0.0) < expected * (1 - 1e-4):
            out.append(
                Violation(constraint="delivery", node_id=nd.node_id, detail="not delivered to the base")
            )
    return out
