"""The planner reactor: the common agent's crude path planner (thesis 4.2.2), replanning online.

It uses every UAV's ``state.<uav>`` timeline, each ``mission.<uav>`` (which plan a UAV
flies), ``base.data`` (what the base has received) and ``nodes`` (node fixes), and owns
``plan``, on which it posts each adopted plan as a ``Plan`` observation.

Deliberation follows T-REX (thesis fig. 4.4): when work is due, the agent snapshots the
planning problem advanced to the latest observed :class:`~protocol.fleet.FleetState`; the
planner (``fast``, ``milp`` or ``combined``, from ``scenario.planner.method``) runs on a
worker thread with a wall-time budget, and its plan is collected ``latency_ticks`` later
(or, if it overran, at the first tick after it finished). Meanwhile the fleet flies on.

Work is due on the replan period and on events (:class:`ReplanThresholds`): a node moved
away from where the plan meets it, a UAV behind its plan, a battery below the plan's
prediction, a node collected, a node passed without being collected. A plan made after a
moved node, a low battery or a missed node always replaces the current one; any other
replaces it only when it changes who flies or what is out of reach, or finishes earlier than
the current plan now can by ``improvement_s`` when each UAV keeps its nodes, and by
``reassign_gain_s`` when a node changes UAV (:func:`worth_adopting`: a UAV a little behind its
plan does not hand its nodes back and forth); after a UAV fell behind, a plan that keeps every
UAV's route is adopted as it is, retimed from where the UAVs are.

A UAV that keeps falling behind its plans flies slower than the planners' model of it (thesis
8.3: a poorly tuned controller overshoots its turns). Its pace, measured from how its lag grows
while it flies its plans (:class:`~ground_station.agent.pace.PaceTracker`), judges the rest of
every plan (:func:`~ground_station.planning.handoff.paced_finish_s`), and each of its nodes is
offered to the other UAVs (:func:`~ground_station.planning.handoff.paced_handoff`): the late
UAV's node goes to another UAV when that finishes the mission sooner at the paces flown.

Plans are timed on the vehicles' clock (:meth:`FleetView.vehicle_time_s`), the one the
companions fly by, and start ``start_lead_s`` after the latest fixes, when they are about on
the vehicles (:func:`fleet_at_start`).
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from ground_station.agent.fleet_view import EventKind, FleetView, PlanEvent, ReplanThresholds, planned_at
from ground_station.agent.pace import PaceTracker
from ground_station.planning.combined import CombinedPlanner
from ground_station.planning.fast import FastPlanner
from ground_station.planning.feasibility import InfeasibleMission
from ground_station.planning.handoff import paced_finish_s, paced_handoff
from ground_station.planning.milp import MilpPlanner, NoPlanFound
from ground_station.planning.problem import NodeSpec, PlanningProblem, problem_from_scenario, with_fleet_state
from protocol.errors import InputError
from protocol.fleet import FleetState, NodeState, UavState
from protocol.plan import Plan, plan_from_json, plan_to_json
from protocol.scenario import Scenario
from protocol.trex import Interval, Reactor, Token

PLAN_TIMELINE = "plan"
BASE_DATA_TIMELINE = "base.data"
NODES_TIMELINE = "nodes"
PLAN_PREDICATE = "Plan"
_FORCING = frozenset({EventKind.NODE_MOVED, EventKind.BATTERY, EventKind.MISSED})
"""Events after which the new plan replaces the current one whatever it costs: the current plan
meets a node where it no longer is, spends energy the UAV no longer has, or counts on a node
its UAV has passed without collecting. After the others (a UAV behind, a node collected) the
current plan is still flyable, so a new one must be better."""


def mission_timeline(uav_id: str) -> str:
    return f"mission.{uav_id}"


class _Planner(Protocol):
    def plan(self, problem: PlanningProblem, *, time_limit_s: float) -> Plan: ...


class _MilpWarmStarted:
    """The thesis MILP, warm-started from the fast planner's schedule (a MIP start for HiGHS)."""

    def __init__(self) -> None:
        self._fast = FastPlanner()
        self._milp = MilpPlanner()

    def plan(self, problem: PlanningProblem, *, time_limit_s: float) -> Plan:
        schedule, _, _ = self._fast.best_schedule(problem, time_limit_s=min(0.1, time_limit_s))
        return self._milp.plan(problem, time_limit_s=time_limit_s, warm_start=schedule)


def make_planner(method: str) -> _Planner:
    """The crude planner named by ``scenario.planner.method``."""
    if method == "fast":
        return FastPlanner()
    if method == "milp":
        return _MilpWarmStarted()
    if method == "combined":
        return CombinedPlanner()
    raise ValueError(f"planner method {method!r} is not one of fast, milp, combined")


@dataclass(frozen=True, kw_only=True)
class PlannerSettings:
    """How the reactor plans: method, replan period and per-deliberation wall budget.

    ``latency_ticks`` is when the result is collected; ``start_lead_s`` is how long after the
    snapshot (vehicle time) the plan starts, about when it is on the vehicles: each UAV starts
    it where it will be then (:func:`fleet_at_start`); ``min_event_gap_s`` keeps events
    from replanning faster than a plan can reach the UAVs; ``improvement_s`` and
    ``reassign_gain_s`` are the gains a plan must bring to replace the current one
    (:func:`worth_adopting`); a mission that does not fit the scenario's horizon is planned
    again on one up to ``max_horizon_factor`` times as long (receding horizon: what is left
    after a UAV is retired may take longer than the horizon sized for the whole fleet);
    ``pace_window_s`` is how long a UAV flies its later plans before it has a pace
    (:class:`~ground_station.agent.pace.PaceTracker`).
    """

    method: str
    replan_period_s: float
    budget_wall_s: float
    latency_ticks: int
    thresholds: ReplanThresholds = field(default_factory=ReplanThresholds)
    start_lead_s: float = 0.0
    improvement_s: float = 5.0
    reassign_gain_s: float = 20.0
    min_event_gap_s: float = 5.0
    max_horizon_factor: float = 2.0
    pace_window_s: float = 30.0


@dataclass(frozen=True, kw_only=True)
class ReplanRecord:
    """One deliberation: when it started and was collected (mission s), what it took, what came of it."""

    index: int
    started_s: float
    collected_s: float
    reason: str
    method: str
    planner_wall_s: float
    adopted: bool
    plan_id: int | None
    makespan_s: float | None
    gap: float | None
    visits: dict[str, tuple[str, ...]]
    error: str = ""
    retired: tuple[str, ...] = ()
    abandoned: tuple[str, ...] = ()
    pace: dict[str, float] = field(default_factory=dict)  # uav -> its pace (> 1: slower than planned)


@dataclass(frozen=True, kw_only=True)
class _Snapshot:
    problem: PlanningProblem
    reason: str
    started_s: float  # the agent's mission time of the snapshot
    plan_t0_s: float  # the vehicles' time the plan starts at (behind started_s if they lag)
    event: bool
    delay_s: float
    behind: bool = False  # a UAV was behind its plan
    pace: Mapping[str, float] = field(default_factory=dict)  # uav -> its pace (> 1: slower than planned)
    routes: Mapping[str, tuple[str, ...]] = field(default_factory=dict)  # the current plan's, what is left


@dataclass(frozen=True, kw_only=True)
class _Outcome:
    snapshot: _Snapshot
    plan: Plan | None
    wall_s: float
    error: str
    retired: tuple[str, ...] = ()  # UAVs left out of the plan (they go home)
    abandoned: tuple[str, ...] = ()  # nodes left out of the plan (out of reach)


class PlannerReactor(Reactor):
    """See the module docstring."""

    def __init__(
        self, scenario: Scenario, settings: PlannerSettings, fleet: FleetView, *, name: str = "planner"
    ) -> None:
        uav_ids = [u.id for u in scenario.uavs]
        super().__init__(
            name,
            internal_timelines=(PLAN_TIMELINE,),
            external_timelines=[f"state.{u}" for u in uav_ids]
            + [mission_timeline(u) for u in uav_ids]
            + [BASE_DATA_TIMELINE, NODES_TIMELINE],
            latency_ticks=settings.latency_ticks,
        )
        self._scenario = scenario
        self._settings = settings
        self._problem0 = problem_from_scenario(scenario)
        self._planner = make_planner(settings.method)
        self.fleet = fleet
        self.current: Plan | None = None
        self.abandoned: tuple[str, ...] = ()  # nodes the current plan leaves out (out of reach)
        self.plans: list[Plan] = []
        self.records: list[ReplanRecord] = []
        self._in_force: dict[str, int] = {}  # uav -> plan id it flies
        self._now_s = -math.inf
        self._last_start_s = -math.inf
        self._last_adopt_s = -math.inf
        self._collections: list[PlanEvent] = []  # nodes collected since the last deliberation started
        self._stale: list[PlanEvent] = []  # why the current plan no longer holds, as of this tick
        self._pace = PaceTracker(window_s=settings.pace_window_s)

    # --- observations -------------------------------------------------------------------------

    def handle_observation(self, token: Token) -> None:
        if token.timeline.startswith("state."):
            p = token.params
            state = UavState(
                uav_id=str(p["uav_id"]),
                t_s=_f(p["t_s"]),
                pos_ned_m=_v3(p["pos_ned_m"]),
                vel_ned_m_s=_v3(p["vel_ned_m_s"]),
                battery_propulsion_j=_f(p["battery_propulsion_j"]),
                battery_transceiver_j=_f(p["battery_transceiver_j"]),
                buffer_used_bits=0.0,
            )
            self.fleet.observe_uav(
                state,
                mode=str(p["mode"]),
                mission_seq=int(_f(p["mission_seq"])),
                mission_state=int(_f(p["mission_state"])),
                landed=bool(p.get("landed", False)),
            )
            collected = p.get("collected_nodes", ())
            if isinstance(collected, tuple) and collected:
                self.fleet.observe_collected(state.uav_id, tuple(str(c) for c in collected), state.t_s)
            taken_nodes, taken_by = p.get("taken_earlier_nodes", ()), p.get("taken_earlier_by", ())
            if isinstance(taken_nodes, tuple) and isinstance(taken_by, tuple):
                for node_id, holder in zip(taken_nodes, taken_by, strict=True):
                    if str(holder) in self.fleet.uavs:
                        self.fleet.observe_collected(str(holder), (str(node_id),), state.t_s)
        elif token.timeline.startswith("mission."):
            if token.params.get("result") == "success":
                self._in_force[token.timeline.removeprefix("mission.")] = int(_f(token.params["plan_id"]))
        elif token.timeline == BASE_DATA_TIMELINE:
            delivered = token.params.get("delivered_ids", ())
            carriers = token.params.get("carriers", ())
            self.fleet.observe_delivered(
                tuple(str(m) for m in delivered) if isinstance(delivered, tuple) else (),
                carriers=tuple(str(c) for c in carriers) if isinstance(carriers, tuple) else (),
            )
        elif token.timeline == NODES_TIMELINE:
            p = token.params
            self.fleet.observe_node(
                NodeState(
                    node_id=str(p["node_id"]),
                    t_s=_f(p["t_s"]),
                    pos_ned_m=_v3(p["pos_ned_m"]),
                    vel_ned_m_s=_v3(p["vel_ned_m_s"]),
                )
            )

    def synchronize(self, tick: int) -> None:
        self._now_s = self.time_of(tick)

    # --- deliberation -------------------------------------------------------------------------

    def has_work(self) -> bool:
        if not self.fleet.ready:
            return False
        self._collections += [
            PlanEvent(kind=EventKind.COLLECTED, text=f"{uav} collected {node}")
            for node, uav, _ in self.fleet.take_collections()
        ]
        self._stale = []
        if self.current is not None:
            in_force = self._flying_current()
            self._stale = self.fleet.events(
                self.current,
                self.fleet.vehicle_time_s(),
                self._settings.thresholds,
                in_force,
                station_t_s=self._now_s,
            )
        if self.current is None:
            return True
        if (
            self._collections or self._stale
        ) and self._now_s >= self._last_adopt_s + self._settings.min_event_gap_s:
            return True
        return self._now_s >= self._last_start_s + self._settings.replan_period_s

    def _flying_current(self) -> dict[str, bool]:
        """Per UAV whether the vehicle holds the current plan (its upload was confirmed)."""
        plan_id = None if self.current is None else self.current.plan_id
        return {u: plan_id is not None and self._in_force.get(u) == plan_id for u in self.fleet.uavs}

    def snapshot(self, tick: int) -> _Snapshot:
        started_s = self._last_start_s = self.time_of(tick)
        t_s = self.fleet.vehicle_time_s() + self._settings.start_lead_s  # on the vehicles' clock
        events = self._collections + self._stale
        event = any(e.kind in _FORCING for e in events) and self.current is not None
        texts = "; ".join(e.text for e in events)
        reason = "initial plan" if self.current is None else (texts or "replan period")
        self._collections, self._stale = [], []
        state = fleet_at_start(
            self.fleet.fleet_state(t_s, station_t_s=started_s), self.current, self._flying_current()
        )
        problem = with_fleet_state(self._problem0, state)
        routes = {} if self.current is None else nodes_left(self.current, frozenset(self.fleet.collected_by))
        if isinstance(self._planner, CombinedPlanner) and self.current is not None:
            # The adopted plan's node order as the fast stage's rejectable goals (thesis 10.6): it
            # is kept unless it has become infeasible, so plans do not swap nodes back and forth.
            self._planner.goals = dict(routes)
        if self.current is not None:
            lags_s = self.fleet.lags_s(self.current, self._flying_current())
            self._pace.observe(self.fleet.vehicle_time_s(), self.current.plan_id, lags_s)
        delay_s = max((e.delay_s for e in events), default=0.0)
        return _Snapshot(
            problem=problem,
            reason=reason,
            started_s=started_s,
            plan_t0_s=t_s,
            event=event,
            delay_s=delay_s,
            behind=any(e.kind is EventKind.BEHIND for e in events),
            pace=self._pace.pace(),
            routes=routes,
        )

    def deliberate(self, tick: int, snapshot: Any) -> _Outcome:
        """Plan; when the planner proves the mission infeasible within the horizon, plan again
        on a longer one (up to ``max_horizon_factor``); because of one UAV (its battery) or one
        node (out of reach), plan again without it: the UAV is retired (sent home), the node
        abandoned, and the rest of the fleet takes the rest of the mission (thesis 9.1). When
        the UAV is the last one, its costliest node is abandoned instead (:func:`costliest_node`),
        one at a time: it flies what it can and comes home above its reserve rather than keep a
        plan it cannot finish."""
        t0 = time.perf_counter()
        problem: PlanningProblem = snapshot.problem
        max_steps = math.floor(self._settings.max_horizon_factor * problem.params.horizon_steps)
        retired: list[str] = []
        abandoned: list[str] = []
        notes: list[str] = []
        while True:
            try:
                plan = self._planner.plan(problem, time_limit_s=self._settings.budget_wall_s)
            except InfeasibleMission as exc:
                uav_ids = [u.uav_id for u in problem.uavs]
                node_ids = [n.node_id for n in problem.nodes]
                steps = problem.params.horizon_steps
                if exc.constraint == "horizon" and steps < max_steps:
                    longer = min(max_steps, math.ceil(1.25 * steps))
                    problem = dataclasses.replace(
                        problem, params=dataclasses.replace(problem.params, horizon_steps=longer)
                    )
                    notes.append(f"{exc}: horizon {steps} -> {longer} steps")
                    continue
                if exc.node_id in node_ids:
                    abandoned.append(exc.node_id)
                    problem = dataclasses.replace(
                        problem, nodes=tuple(n for n in problem.nodes if n.node_id != exc.node_id)
                    )
                elif exc.uav_id in uav_ids and len(uav_ids) > 1:
                    retired.append(exc.uav_id)
                    problem = dataclasses.replace(
                        problem, uavs=tuple(u for u in problem.uavs if u.uav_id != exc.uav_id)
                    )
                elif exc.uav_id in uav_ids and node_ids:
                    dropped = costliest_node(problem, exc.uav_id)
                    abandoned.append(dropped)
                    problem = dataclasses.replace(
                        problem, nodes=tuple(n for n in problem.nodes if n.node_id != dropped)
                    )
                else:
                    return _Outcome(
                        snapshot=snapshot,
                        plan=None,
                        wall_s=time.perf_counter() - t0,
                        error="; ".join([*notes, f"{type(exc).__name__}: {exc}"]),
                    )
                notes.append(str(exc))
                continue
            except (InputError, ValueError, NoPlanFound) as exc:
                # No plan this time (e.g. the MILP found none within its budget): the current
                # plan stays in force and the record says why; the next deliberation tries again.
                return _Outcome(
                    snapshot=snapshot,
                    plan=None,
                    wall_s=time.perf_counter() - t0,
                    error=f"{type(exc).__name__}: {exc}",
                )
            if snapshot.pace:
                plan, moved = paced_handoff(problem, plan, snapshot.pace, routes=snapshot.routes)
                if moved:
                    notes.append(moved)
            return _Outcome(
                snapshot=snapshot,
                plan=plan,
                wall_s=time.perf_counter() - t0,
                error="; ".join(notes),
                retired=tuple(retired),
                abandoned=tuple(abandoned),
            )

    def collect(self, result: Any, tick: int) -> None:
        outcome: _Outcome = result
        snap = outcome.snapshot
        t_s = self.time_of(tick)
        adopted = False
        plan_id: int | None = None
        plan = outcome.plan
        if plan is not None and self._adopt(plan, snap, outcome.abandoned):
            plan_id = len(self.plans) + 1
            plan = dataclasses.replace(plan, plan_id=plan_id, created_s=snap.plan_t0_s)
            self.current = plan
            self.abandoned = outcome.abandoned
            self.plans.append(plan)
            self._last_adopt_s = t_s
            adopted = True
            self.post_observation(
                Token(
                    timeline=PLAN_TIMELINE,
                    predicate=PLAN_PREDICATE,
                    start=Interval.singleton(t_s),
                    end=Interval.from_s(t_s),
                    params={
                        "plan_id": plan_id,
                        "plan_json": plan_to_json(plan).decode(),
                        "reason": snap.reason,
                        "collected": tuple(sorted(self.fleet.collected_by)),
                        "retired": outcome.retired,
                        "abandoned": outcome.abandoned,
                    },
                )
            )
        self.records.append(
            ReplanRecord(
                index=len(self.records) + 1,
                started_s=snap.started_s,
                collected_s=t_s,
                reason=snap.reason,
                method=self._settings.method,
                planner_wall_s=outcome.wall_s,
                adopted=adopted,
                plan_id=plan_id,
                makespan_s=None if plan is None else plan.makespan_s,
                gap=None if plan is None else plan.gap,
                visits={} if plan is None else {u.uav_id: u.visits for u in plan.uavs},
                error=outcome.error,
                retired=outcome.retired,
                abandoned=outcome.abandoned,
                pace=dict(snap.pace),
            )
        )

    def _adopt(self, plan: Plan, snap: _Snapshot, abandoned: tuple[str, ...]) -> bool:
        """Forced by an event or a change of who flies and what is left out, or worth it
        (:func:`worth_adopting`)."""
        current = self.current
        if current is None or snap.event:
            return True
        if {u.uav_id for u in plan.uavs} != {u.uav_id for u in current.uavs} or abandoned != self.abandoned:
            return True
        return worth_adopting(
            current,
            plan,
            delay_s=snap.delay_s,
            collected=frozenset(self.fleet.collected_by),
            improvement_s=self._settings.improvement_s,
            reassign_gain_s=self._settings.reassign_gain_s,
            retime=snap.behind,
            pace=snap.pace,
            from_s=snap.plan_t0_s,
        )


def worth_adopting(
    current: Plan,
    new: Plan,
    *,
    delay_s: float,
    collected: frozenset[str],
    improvement_s: float,
    reassign_gain_s: float,
    retime: bool = False,
    pace: Mapping[str, float] | None = None,
    from_s: float = 0.0,
) -> bool:
    """Whether ``new`` should replace ``current``.

    A plan that moves a node to another UAV must finish ``reassign_gain_s`` earlier than
    ``current`` now can (its planned finish plus ``delay_s``, how far the UAVs have fallen
    behind it): a handed-over node throws away the approach already flown, and the gain is
    judged from a delay that a corner cut or a gust makes noisy, so a small gain would swap
    nodes back and forth. With ``retime`` (a UAV fell behind) a plan that keeps every UAV's
    route is taken as it is: the companions fly the plan's times, and a UAV left behind them
    cuts corners to catch up, out of radio range of the node at the corner. Any other plan (a
    new order) must finish ``improvement_s`` earlier. With ``pace`` (per UAV, > 1: it flies
    slower than planned) both plans are judged at the UAVs' paces from ``from_s``
    (:func:`~ground_station.planning.handoff.paced_finish_s`).
    """
    pace = pace or {}
    gain_s = paced_finish_s(current, pace, from_s) + delay_s - paced_finish_s(new, pace, from_s)
    if _routes(new, collected, ordered=False) != _routes(current, collected, ordered=False):
        return gain_s > reassign_gain_s
    if retime and _routes(new, collected, ordered=True) == _routes(current, collected, ordered=True):
        return True
    return gain_s > improvement_s


def costliest_node(problem: PlanningProblem, uav_id: str) -> str:
    """The node of ``problem`` that costs ``uav_id`` the most to fly: the longest way from
    where the UAV is to the node (where it is now) and on to the base."""
    uav = next(u for u in problem.uavs if u.uav_id == uav_id)
    here, base = np.asarray(uav.pos_ned_m), np.asarray(problem.base_pos_ned_m)

    def way_m(node: NodeSpec) -> float:
        at = np.asarray(node.pos_at(problem.t0_s))
        return float(np.linalg.norm(at - here) + np.linalg.norm(base - at))

    return max(problem.nodes, key=way_m).node_id


def nodes_left(plan: Plan, collected: frozenset[str]) -> dict[str, tuple[str, ...]]:
    """Per UAV the nodes the plan has it visit that are not collected yet, in order."""
    return {u.uav_id: tuple(v for v in u.visits if v not in collected) for u in plan.uavs}


def _routes(plan: Plan, collected: frozenset[str], *, ordered: bool) -> dict[str, object]:
    """:func:`nodes_left`, in order or as a set."""
    left = nodes_left(plan, collected)
    return {uav_id: nodes if ordered else frozenset(nodes) for uav_id, nodes in left.items()}


def fleet_at_start(state: FleetState, current: Plan | None, in_force: Mapping[str, bool]) -> FleetState:
    """The fleet as it will be at ``state.t_s``, the start of the next plan (a little after the
    latest fixes: the plan is on the vehicles only then, and meanwhile they fly on).

    A UAV flying ``current`` moves as that plan does from its fix to the start (its offset from
    the plan kept); any other (loitering, before the first plan) is taken to stay where it is,
    which a loiter circle about does. Planning from where the UAV was at the fix instead puts
    it behind the new plan from the start by the whole planning and upload time."""
    flying = {} if current is None else {up.uav_id: up for up in current.uavs if in_force.get(up.uav_id)}
    uavs = []
    for u in state.uavs:
        pos = np.asarray(u.pos_ned_m, dtype=float)
        up = flying.get(u.uav_id)
        if up is not None and up.path and u.t_s < state.t_s:
            pos = pos + planned_at(up, state.t_s)[0] - planned_at(up, u.t_s)[0]
        p = (float(pos[0]), float(pos[1]), float(pos[2]))
        uavs.append(dataclasses.replace(u, t_s=state.t_s, pos_ned_m=p))
    return dataclasses.replace(state, uavs=tuple(uavs))


def _f(value: object) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise TypeError(f"expected a number, got {value!r}")
    return float(value)


def _v3(value: object) -> tuple[float, float, float]:
    if not isinstance(value, tuple | list) or len(value) != 3:
        raise TypeError(f"expected a 3-vector, got {value!r}")
    return (_f(value[0]), _f(value[1]), _f(value[2]))


def plan_of(token: Token) -> Plan:
    """The plan a ``Plan`` observation carries."""
    return plan_from_json(str(token.param("plan_json")))
