"""The planner's picture of the world: latest observations -> :class:`~protocol.fleet.FleetState`,
and the replanning events the current plan is checked against.

Node collection: a node counts as collected (its message held by the UAV) once its UAV's
companion reports taking custody of the message (``AMPE_CUSTODY_REPORT`` COLLECTED: the
radio reads a node anywhere within R_con, so the UAV need not pass close to it), once a UAV
has been within ``capture_radius_m`` of it, or once its message reached the base. Passing
close is only a guess (the node may have been emptied already): a custody report overrules it,
the collecting UAV's own or a node's ``TAKEN_EARLIER`` answer, passed on by the UAV that polled
it, naming the UAV that took the message (which may be lost, the data with it).
Delivered message ids, and the UAV that handed each to the base, come from the base's ledger.
Node positions start at the scenario's fix at t = 0 and follow
``Node`` observations (the world's node reports) when they come.

A UAV from which no new position fix has come for more than ``lost_after_s`` of the ground
station's mission time is lost (crashed, or its link gone for good; the age is counted on the
station's clock from when the fix was first seen, not from the vehicle's own timestamp, which
lags when the simulator falls behind): the fleet state reports it dead, so the planner drops
it and gives its unvisited nodes to the others, and a plan that still flies it is stale
(``LOST``). What it collected stays collected: that data went down with it unless delivered.
A UAV heard again is alive again. A UAV recovered at home (its autopilot disarmed) flies no
more: the planners do not count on it either.

Batteries: a UAV that drains faster than the planners' energy model (:mod:`.drain`) is given
to them with the usable energy that model can spend at its measured drain ratio, and its plan's
predicted battery is checked in the same units.
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from enum import StrEnum

import numpy as np

from ground_station.agent.base_radio import message_name
from ground_station.agent.drain import DrainEstimator, planning_battery_j
from protocol.fleet import FleetState, NodeState, UavState
from protocol.plan import Plan, Predicate, UavPlan
from protocol.scenario import Scenario

Vec3 = tuple[float, float, float]


@dataclass(frozen=True, kw_only=True)
class ReplanThresholds:
    """When an observation makes the current plan stale (thesis 8.3, 9.1, 9.2).

    ``node_moved_m``: a node is farther than this from where the plan meets it;
    ``behind_s``: a UAV is more than this behind its plan, along its path
    (:func:`behind_plan_s`; a UAV ahead of it is not late); ``battery_margin_01``: the
    propulsion battery is below the plan's prediction by more than this fraction of its
    capacity, and the rest of the plan, at the overdraw seen so far, would take it below its
    reserve (a UAV a little below the prediction that can still fly its plan keeps it: the next
    periodic replan sees its battery anyway); ``missed_s``: a node is still not
    collected this long after the plan's meeting with it (its UAV cut the corner and passed
    out of radio range, so the plan, which has it collected by then, no longer holds). A
    collected node is always an event.
    A UAV behind its plan triggers a replan; the new plan replaces the current one if it keeps
    every route (retimed from where the UAVs are: the companions fly the plan's times) or is
    enough better (:func:`ground_station.agent.planner.worth_adopting`).
    """

    node_moved_m: float = 50.0
    behind_s: float = 12.0
    battery_margin_01: float = 0.05
    missed_s: float = 15.0


class EventKind(StrEnum):
    """Why a plan went stale (see :class:`ReplanThresholds`)."""

    NODE_MOVED = "node_moved"
    BEHIND = "behind"
    BATTERY = "battery"
    COLLECTED = "collected"
    LOST = "lost"
    MISSED = "missed"


@dataclass(frozen=True, kw_only=True)
class PlanEvent:
    kind: EventKind
    text: str
    delay_s: float = 0.0  # BEHIND: how far behind its plan the UAV is


@dataclass(kw_only=True)
class _Uav:
    state: UavState | None = None
    collected: list[str] = field(default_factory=list)
    mode: str = "?"
    mission_seq: int = -1
    mission_state: int = 0
    landed: bool = False


class FleetView:
    """Latest observed state of UAVs and nodes, and the checks of a plan against it."""

    def __init__(self, scenario: Scenario, *, capture_radius_m: float, lost_after_s: float = 30.0) -> None:
        self._scenario = scenario
        self.capture_radius_m = capture_radius_m
        self.lost_after_s = lost_after_s
        self._fix_seen: dict[str, tuple[float, float]] = {}  # uav -> (its fix time, station time first seen)
        self.uavs: dict[str, _Uav] = {u.id: _Uav() for u in scenario.uavs}
        self._capacity_j = {u.id: u.battery_propulsion_j for u in scenario.uavs}
        self._reserve_j = {u.id: u.battery_reserve_01 * u.battery_propulsion_j for u in scenario.uavs}
        wind = scenario.wind.steady_ned_m_s
        self._drain = {
            u.id: DrainEstimator(propulsion_j_per_m=scenario.planner.propulsion_j_per_m,
                                 cruise_air_m_s=u.start_airspeed_m_s,
                                 wind_ned_m_s=(wind[0], wind[1], wind[2]))
            for u in scenario.uavs
        }
        self.nodes: dict[str, NodeState] = {
            n.id: NodeState(node_id=n.id, t_s=0.0, pos_ned_m=n.pos_ned_at(0.0), vel_ned_m_s=n.vel_ned_at(0.0))
            for n in scenario.nodes
        }
        self.collected_by: dict[str, str] = {}
        self.delivered: tuple[str, ...] = ()
        self.new_collections: list[tuple[str, str, float]] = []  # (node, uav, t_s) since last taken
        self._guessed: set[str] = set()  # collected_by entries inferred from a UAV passing close

    # --- observations -------------------------------------------------------------------------

    def observe_uav(self, state: UavState, *, mode: str, mission_seq: int, mission_state: int,
                    landed: bool = False) -> None:
        """A UAV's fix; ``landed``: its autopilot reports it recovered (disarmed)."""
        u = self.uavs[state.uav_id]
        u.state, u.mode, u.mission_seq, u.mission_state = state, mode, mission_seq, mission_state
        u.landed = landed
        self._drain[state.uav_id].observe(state.t_s, state.battery_propulsion_j, state.vel_ned_m_s)
        pos = np.asarray(state.pos_ned_m)
        for node_id, _node in self.nodes.items():
            if node_id in self.collected_by:
                continue
            if float(np.linalg.norm(pos - self.node_pos_at(node_id, state.t_s))) <= self.capture_radius_m:
                self._record_collection(node_id, state.uav_id, state.t_s)
                self._guessed.add(node_id)

    def observe_collected(self, uav_id: str, node_ids: tuple[str, ...], t_s: float) -> None:
        """A custody report: ``uav_id`` took these nodes' messages at about ``t_s`` (reported by
        its companion, or by a node to another UAV). It overrules a guess from passing close."""
        for node_id in node_ids:
            if node_id not in self.nodes:
                continue
            if node_id in self._guessed:
                self._guessed.discard(node_id)
                guessed_uav = self.collected_by[node_id]
                if guessed_uav != uav_id:
                    del self.collected_by[node_id]
                    self.uavs[guessed_uav].collected.remove(node_id)
            if node_id not in self.collected_by:
                self._record_collection(node_id, uav_id, t_s)

    def _record_collection(self, node_id: str, uav_id: str, t_s: float) -> None:
        self.collected_by[node_id] = uav_id
        self.uavs[uav_id].collected.append(node_id)
        self.new_collections.append((node_id, uav_id, t_s))

    def observe_node(self, node: NodeState) -> None:
        if node.node_id in self.nodes and node.t_s >= self.nodes[node.node_id].t_s:
            self.nodes[node.node_id] = node

    def observe_delivered(self, message_ids: tuple[str, ...], *, carriers: tuple[str, ...] = ()) -> None:
        """``carriers[k]`` handed ``message_ids[k]`` to the base (may be shorter: carrier unknown)."""
        self.delivered = message_ids
        for message_id, uav_id in zip(message_ids, carriers, strict=False):
            node_id = next((n for n in self.nodes if message_name(n) == message_id), None)
            if node_id is None or node_id in self.collected_by or uav_id not in self.uavs:
                continue
            u = self.uavs[uav_id]
            self._record_collection(node_id, uav_id, u.state.t_s if u.state is not None else 0.0)

    def take_collections(self) -> list[tuple[str, str, float]]:
        out, self.new_collections = self.new_collections, []
        return out

    # --- queries ------------------------------------------------------------------------------

    def node_pos_at(self, node_id: str, t_s: float) -> np.ndarray:
        n = self.nodes[node_id]
        return np.asarray(n.pos_ned_m) + np.asarray(n.vel_ned_m_s) * (t_s - n.t_s)

    def drain_ratio(self, uav_id: str) -> float:
        """How many times faster than the planners' model the UAV drains its propulsion battery."""
        return self._drain[uav_id].ratio

    def planning_battery_j(self, uav_id: str) -> float:
        """The UAV's propulsion battery in the planners' model (see the module docstring)."""
        state = self.uavs[uav_id].state
        if state is None:
            raise RuntimeError(f"no position of {uav_id} observed yet")
        ratio = self.drain_ratio(uav_id)
        return planning_battery_j(state.battery_propulsion_j, self._reserve_j[uav_id], ratio)

    def vehicle_time_s(self) -> float:
        """The vehicles' own time of their latest fix (requires :attr:`ready`).

        Plans are timed on this clock, the one the vehicles and their companions fly by: a
        simulator that cannot keep the real-time factor falls behind the ground station's
        mission clock, and a plan timed on that clock would put the UAVs behind it at once."""
        return max(u.state.t_s for u in self.uavs.values() if u.state is not None)

    @property
    def ready(self) -> bool:
        """Every UAV has reported a position."""
        return all(u.state is not None for u in self.uavs.values())

    def lost_uavs(self, t_s: float) -> tuple[str, ...]:
        """The UAVs without a new fix for longer than ``lost_after_s`` at station time ``t_s``
        (see the module docstring); notes, as of ``t_s``, which fixes are new."""
        out = []
        for uav_id, u in self.uavs.items():
            if u.state is None:
                continue
            fix_s, seen_s = self._fix_seen.get(uav_id, (math.nan, t_s))
            if u.state.t_s != fix_s:
                fix_s, seen_s = u.state.t_s, t_s
                self._fix_seen[uav_id] = (fix_s, seen_s)
            if t_s - seen_s > self.lost_after_s:
                out.append(uav_id)
        return tuple(out)

    def fleet_state(self, t_s: float, *, station_t_s: float | None = None) -> FleetState:
        """The replanning input at ``t_s`` (requires :attr:`ready`); a UAV is lost as of station
        time ``station_t_s`` (default ``t_s``)."""
        uavs = []
        delivered = set(self.delivered)
        bits = {n.id: n.data_bits for n in self._scenario.nodes}
        lost = self.lost_uavs(t_s if station_t_s is None else station_t_s)
        for uav_id, u in self.uavs.items():
            if u.state is None:
                raise RuntimeError(f"no position of {uav_id} observed yet")
            held = tuple(message_name(n) for n in u.collected if message_name(n) not in delivered)
            uavs.append(
                UavState(
                    uav_id=uav_id,
                    t_s=u.state.t_s,
                    pos_ned_m=u.state.pos_ned_m,
                    vel_ned_m_s=u.state.vel_ned_m_s,
                    battery_propulsion_j=self.planning_battery_j(uav_id),
                    battery_transceiver_j=u.state.battery_transceiver_j,
                    buffer_used_bits=sum(bits[n] for n in u.collected if message_name(n) not in delivered),
                    held_message_ids=held,
                    alive=uav_id not in lost and not u.landed,
                )
            )
        nodes = tuple(
            NodeState(
                node_id=n.node_id,
                t_s=n.t_s,
                pos_ned_m=n.pos_ned_m,
                vel_ned_m_s=n.vel_ned_m_s,
                collected=n.node_id in self.collected_by,
            )
            for n in self.nodes.values()
        )
        return FleetState(
            t_s=t_s, uavs=tuple(uavs), nodes=nodes, delivered_message_ids=tuple(sorted(delivered))
        )

    def all_collected(self) -> bool:
        return len(self.collected_by) == len(self.nodes)

    # --- plan checks --------------------------------------------------------------------------

    def lags_s(self, plan: Plan, in_force: Mapping[str, bool]) -> dict[str, float]:
        """Per UAV flying ``plan`` (``in_force``) and not done with it at its latest fix, how many
        seconds behind it the UAV is there (< 0: ahead; :func:`behind_plan_s`)."""
        out = {}
        for up in plan.uavs:
            u = self.uavs.get(up.uav_id)
            state = None if u is None else u.state
            if in_force.get(up.uav_id, False) and state is not None and up.path and state.t_s <= up.finish_s:
                out[up.uav_id] = behind_plan_s(up, state.t_s, state.pos_ned_m)
        return out

    def events(
        self,
        plan: Plan,
        t_s: float,
        thresholds: ReplanThresholds,
        in_force: Mapping[str, bool],
        *,
        station_t_s: float | None = None,
    ) -> list[PlanEvent]:
        """Why ``plan`` is stale at vehicle time ``t_s`` (empty: it still holds). ``in_force[uav]``
        says whether the UAV flies this plan already (only then can it be behind it or miss a
        node); a UAV's position and battery are compared with the plan at the time of its own
        fix; a UAV is lost as of station time ``station_t_s`` (default ``t_s``)."""
        out: list[PlanEvent] = []
        lags_s = self.lags_s(plan, in_force)
        lost = self.lost_uavs(t_s if station_t_s is None else station_t_s)
        for up in plan.uavs:
            u = self.uavs.get(up.uav_id)
            if u is None or u.state is None or not up.path:
                continue
            if up.uav_id in lost:
                text = f"{up.uav_id} lost: no position fix for over {self.lost_after_s:.0f} s"
                out.append(PlanEvent(kind=EventKind.LOST, text=text))
                continue
            for token in up.tokens:
                if (
                    token.predicate is Predicate.AT
                    and token.target_id in self.nodes
                    and token.target_id not in self.collected_by
                    and token.start_s >= t_s
                ):
                    where = self.node_pos_at(token.target_id, token.start_s)
                    moved_m = float(np.linalg.norm(where - np.asarray(token.to_ned_m)))
                    if moved_m > thresholds.node_moved_m:
                        text = f"node {token.target_id} moved {moved_m:.0f} m from where {up.uav_id} meets it"
                        out.append(PlanEvent(kind=EventKind.NODE_MOVED, text=text))
            fix_t_s = u.state.t_s
            if not in_force.get(up.uav_id, False):
                continue
            missed = [
                token.target_id
                for token in up.tokens
                if token.predicate is Predicate.AT
                and token.target_id in self.nodes
                and token.target_id not in self.collected_by
                and token.start_s + thresholds.missed_s < fix_t_s
            ]
            if missed:
                text = f"{up.uav_id} passed its meeting with {', '.join(missed)} without collecting it"
                out.append(PlanEvent(kind=EventKind.MISSED, text=text))
            if fix_t_s > up.finish_s:
                continue
            _, _, predicted_j = planned_at(up, fix_t_s)
            lag_s = lags_s[up.uav_id]
            if lag_s > thresholds.behind_s:
                text = f"{up.uav_id} is {lag_s:.0f} s behind its plan"
                out.append(PlanEvent(kind=EventKind.BEHIND, text=text, delay_s=lag_s))
            margin_j = thresholds.battery_margin_01 * self._capacity_j[up.uav_id]
            battery_j = self.planning_battery_j(up.uav_id)
            if battery_j < predicted_j - margin_j and self._short_on(up, predicted_j, battery_j):
                ratio = self.drain_ratio(up.uav_id)
                drain = f" (drains {ratio:.1f}x the model)" if ratio > 1.0 else ""
                text = (f"{up.uav_id} battery {battery_j / 1e3:.1f} kJ below the planned "
                        f"{predicted_j / 1e3:.1f} kJ{drain}, short of its reserve by the plan's end")
                out.append(PlanEvent(kind=EventKind.BATTERY, text=text))
        return out

    def _short_on(self, up: UavPlan, predicted_j: float, battery_j: float) -> bool:
        """Whether the UAV, now at ``battery_j`` where ``up`` predicted ``predicted_j``, ends
        the plan below its reserve if the rest costs what the part flown did, relative to the
        plan's prediction (a headwind, a worn battery: the overdraw so far goes on)."""
        start_j, end_j = up.battery_propulsion_j[0], up.battery_propulsion_j[-1]
        planned_draw_j = start_j - predicted_j
        if planned_draw_j <= 0.0:
            return True  # below the prediction before the plan has drawn anything: no rate to go by
        overdraw = max(1.0, (start_j - battery_j) / planned_draw_j)
        left_j = battery_j - overdraw * (predicted_j - end_j)
        return left_j < self._reserve_j[up.uav_id]


ON_PATH_M = 150.0
"""A UAV this close to its planned path is on it (a corner cut, a gust); farther, it is off it."""
_LAG_WINDOW_S = (-180.0, 30.0)  # where on the plan's clock a UAV is looked for, around its fix


def behind_plan_s(up: UavPlan, t_s: float, pos_ned_m: Vec3) -> float:
    """How many seconds the UAV at ``pos_ned_m`` at ``t_s`` is behind its plan (< 0: ahead).

    Along the path: the plan's time at the point of the path nearest the UAV (within
    ``_LAG_WINDOW_S`` of ``t_s``, a point nearer in time preferred by 1 m per s), so a UAV that
    cuts a corner or flies beside its path is not late for it. A UAV farther than
    ``ON_PATH_M`` from its path is late by its distance to the planned position over the
    planned speed."""
    t0 = max(up.path[0].t_s, t_s + _LAG_WINDOW_S[0])
    t1 = min(up.path[-1].t_s, t_s + _LAG_WINDOW_S[1])
    here = np.asarray(pos_ned_m[:2], dtype=float)
    if t1 > t0:
        times = np.arange(t0, t1 + 0.5, 1.0)
        ts = np.array([sm.t_s for sm in up.path])
        xy = np.array([sm.pos_ned_m[:2] for sm in up.path])
        pts = np.stack([np.interp(times, ts, xy[:, 0]), np.interp(times, ts, xy[:, 1])], axis=1)
        dist_m = np.linalg.norm(pts - here, axis=1)
        k = int(np.argmin(dist_m + np.abs(times - t_s)))
        if dist_m[k] <= ON_PATH_M:
            return float(t_s - times[k])
    planned, speed_m_s, _ = planned_at(up, t_s)
    return float(np.linalg.norm(here - planned[:2])) / max(speed_m_s, 1.0)


def planned_at(up: UavPlan, t_s: float) -> tuple[np.ndarray, float, float]:
    """Planned position, planned ground speed and predicted propulsion energy at ``t_s``."""
    times = [s.t_s for s in up.path]
    k = max(0, min(len(times) - 1, bisect.bisect_right(times, t_s) - 1))
    a = up.path[k]
    b = up.path[min(k + 1, len(up.path) - 1)]
    span_s = b.t_s - a.t_s
    w = 0.0 if span_s <= 0.0 else min(1.0, max(0.0, (t_s - a.t_s) / span_s))
    pos = (1.0 - w) * np.asarray(a.pos_ned_m) + w * np.asarray(b.pos_ned_m)
    speed = math.hypot(a.vel_ned_m_s[0], a.vel_ned_m_s[1])
    energy = up.battery_propulsion_j
    e_a = energy[k] if k < len(energy) else energy[-1]
    e_b = energy[min(k + 1, len(energy) - 1)]
    return pos, speed, (1.0 - w) * e_a + w * e_b
