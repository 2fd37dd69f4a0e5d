"""The common agent (thesis 1.7, 4.2.2): one T-REX agent at the base station for the whole fleet.

Reactors, in tick order: telemetry (``state.<uav>``), nodes (``nodes``), base station
(``base.data``), planner (``plan``), one uplink per UAV (``mission.<uav>``), which takes the
compact path and thins the telemetry on an Iridium-class link (the scenario UAV's ``link``,
:mod:`ground_station.uplink.link_class`). The agent never waits for an upload past its latency
(it needs the vehicles to answer, so the fleet flies on meanwhile); it waits for the planner
past its latency only as ``CommonAgentSettings.planner_wait_s`` says.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

from ground_station.agent.fleet_view import FleetView, ReplanThresholds
from ground_station.agent.link import UavLink
from ground_station.agent.planner import PlannerReactor, PlannerSettings
from ground_station.agent.telemetry import MISSION_STATE_COMPLETE, TelemetryReactor
from ground_station.agent.uplink import UplinkReactor
from ground_station.agent.world import BaseStationReactor, NodeReactor
from ground_station.ledger import DataLedger
from ground_station.uplink import RtoSettings, UplinkSettings
from ground_station.uplink.holding import DEFAULT_LOITER_RADIUS_M, HoldingRule
from ground_station.uplink.link_class import compact_settings, link_class
from protocol.bus import Bus
from protocol.clock import Clock
from protocol.scenario import Scenario
from protocol.trex import Agent

AGENT_NAME = "common"


@dataclass(frozen=True, kw_only=True)
class CommonAgentSettings:
    """How the common agent runs.

    ``planner_budget_wall_s`` is the wall time one deliberation of the planner may take;
    ``planner_latency_ticks`` when its result is due. ``capture_radius_m``: a UAV this close
    to a node has collected it; ``acceptance_radius_m`` goes into every mission waypoint;
    a UAV without a position fix for ``lost_after_s`` (mission time) is lost;
    ``loiter_radius_m`` is the autopilots' loiter radius (``AMPE_LOIT_RAD``), which the
    holding points of UAVs done with their missions are spaced for (:mod:`~ground_station.uplink.holding`).

    ``planner_wait_s`` is how long (wall seconds) a tick waits for a planner still running at
    its latency: ``0`` in real time (the fleet flies on, as it would in the air, and the plan is
    collected at the first tick after it is done); ``None`` on the lock-step clock, which then
    waits for the planner, so a plan always comes ``planner_latency_ticks`` after it started,
    whatever the machine's speed.
    """

    period_s: float = 1.0
    planner_budget_wall_s: float = 1.0
    planner_latency_ticks: int = 5
    uplink_latency_ticks: int = 2
    capture_radius_m: float = 50.0
    acceptance_radius_m: float = 20.0
    lost_after_s: float = 30.0
    loiter_radius_m: float = DEFAULT_LOITER_RADIUS_M
    planner_wait_s: float | None = 0.0
    thresholds: ReplanThresholds = field(default_factory=ReplanThresholds)
    uplink: UplinkSettings = field(
        default_factory=lambda: UplinkSettings(rto=RtoSettings(initial_rtt_s=0.2, floor_s=0.05))
    )


class CommonAgent:
    """The agent and its reactors for one scenario, over the given links, clock and bus."""

    def __init__(
        self,
        scenario: Scenario,
        links: Mapping[str, UavLink],
        *,
        clock: Clock,
        bus: Bus,
        ledger: DataLedger,
        settings: CommonAgentSettings,
        start_s: float | None = None,
    ) -> None:
        self.scenario = scenario
        self.settings = settings
        self.fleet = FleetView(
            scenario, capture_radius_m=settings.capture_radius_m, lost_after_s=settings.lost_after_s
        )
        self.telemetry = TelemetryReactor(
            links,
            ltp=scenario.ltp,
            capacities_j={u.id: (u.battery_propulsion_j, u.battery_transceiver_j) for u in scenario.uavs},
            node_ids=[n.id for n in scenario.nodes],
        )
        self.nodes = NodeReactor(bus)
        self.base = BaseStationReactor(ledger)
        self.planner = PlannerReactor(
            scenario,
            PlannerSettings(
                method=scenario.planner.method,
                replan_period_s=scenario.planner.replan_period_s,
                budget_wall_s=settings.planner_budget_wall_s,
                latency_ticks=settings.planner_latency_ticks,
                thresholds=settings.thresholds,
                # the plan starts when it is about on the vehicles: planned, uploaded, taken over
                start_lead_s=(settings.planner_latency_ticks + settings.uplink_latency_ticks + 1)
                * settings.period_s,
            ),
            self.fleet,
        )
        # Mission seconds per protocol (wall) second: a run faster than real time scales its links.
        time_scale = float(getattr(clock, "real_time_factor", 1.0))
        link_classes = {u.id: link_class(u.link) for u in scenario.uavs}
        holding = HoldingRule.of(scenario, loiter_radius_m=settings.loiter_radius_m)
        self.uplinks = {
            u.id: UplinkReactor(
                u.id,
                links[u.id],
                ltp=scenario.ltp,
                acceptance_radius_m=settings.acceptance_radius_m,
                clock=clock,
                settings=settings.uplink,
                latency_ticks=settings.uplink_latency_ticks,
                compact=(
                    compact_settings(link_classes[u.id], time_scale=time_scale)
                    if link_classes[u.id].high_latency
                    else None
                ),
                time_scale=time_scale,
                stream_intervals_s=link_classes[u.id].stream_intervals_s,
                lead_s=link_classes[u.id].uplink_lead_s,
                holding=holding,
            )
            for u in scenario.uavs
        }
        self.agent = Agent(
            AGENT_NAME,
            clock,
            period_s=settings.period_s,
            reactors=[self.telemetry, self.nodes, self.base, self.planner, *self.uplinks.values()],
            start_s=start_s,
            deliberation_wait_s=0.0,
            deliberation_waits_s={self.planner.name: settings.planner_wait_s},
        )

    def step(self) -> int:
        """Run the tick that is due now (the caller waits on the clock)."""
        return self.agent.step()

    @property
    def next_tick_s(self) -> float:
        return self.agent.time_of(self.agent.tick)

    def mission_complete(self) -> bool:
        """Every node collected and every UAV that flies the latest plan at the end of its mission."""
        return not self.planner.abandoned and self.mission_over()

    def mission_over(self) -> bool:
        """Nothing left to do: every node the plan has not abandoned (out of reach) is collected,
        and every UAV the latest plan flies has finished its mission or been recovered (landed:
        a mission uploaded to it after that is never flown)."""
        plan = self.planner.current
        if plan is None:
            return False
        if any(
            n.id not in self.fleet.collected_by and n.id not in self.planner.abandoned
            for n in self.scenario.nodes
        ):
            return False
        flying = {u.uav_id for u in plan.uavs}
        for uav_id, uplink in self.uplinks.items():
            if uav_id not in flying:
                continue
            state = self.telemetry.uavs[uav_id]
            if state.landed:
                continue
            flown = [r for r in uplink.records if r.plan_id == plan.plan_id and r.result == "success"]
            if (
                not flown
                or state.mission_state != MISSION_STATE_COMPLETE
                or state.mission_total != flown[-1].items
            ):
                return False
        return True

    def distance_to_next_m(self, uav_id: str) -> float:
        """Distance from the UAV to the next place its plan visits (``nan`` if none)."""
        plan = self.planner.current
        state = self.telemetry.uavs[uav_id]
        if plan is None or state.pos_ned_m is None or uav_id not in {u.uav_id for u in plan.uavs}:
            return math.nan
        for token in plan.uav(uav_id).tokens:
            target = token.target_id
            if target is not None and token.start_s >= state.t_s and target not in self.fleet.collected_by:
                return math.dist(state.pos_ned_m[:2], token.to_ned_m[:2])
        return math.nan

    def close(self) -> None:
        self.agent.close()
