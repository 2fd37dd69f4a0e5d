"""Pieces the ground-station agent tests build their agents from.

Reactors that record and feed timelines, a 'vehicle' UDP endpoint with the ground station's link
to it (or the link to an emulated autopilot), State and Plan tokens as the agent's reactors post
them, the planner agent (feeder, planner reactor, plan recorder) and the uplink agent (telemetry,
plan feeder, uplink reactor, recorder) on a manual clock.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from ground_station.agent.fleet_view import FleetView
from ground_station.agent.link import TlogWriter, UavLink
from ground_station.agent.planner import (
    BASE_DATA_TIMELINE,
    NODES_TIMELINE,
    PLAN_TIMELINE,
    PlannerReactor,
    PlannerSettings,
    mission_timeline,
)
from ground_station.agent.telemetry import TelemetryReactor, UavTelemetry, state_timeline, state_token
from ground_station.agent.uplink import UplinkReactor
from protocol.clock import ManualClock
from protocol.mavlink import MavEndpoint, open_udp_endpoint
from protocol.plan import Plan, UavPlan, plan_to_json
from protocol.scenario import Scenario
from protocol.trex import Agent, Interval, Reactor, Token
from sim_bridge.vehicle import Vehicle
from tests.integration.vehicle_harness import port_of

REPO = Path(__file__).resolve().parents[2]
SCENARIO = REPO / "scenarios" / "thesis_static.toml"


class Recorder(Reactor):
    """Subscribes to timelines and keeps every observation it gets."""

    def __init__(self, timelines: list[str]) -> None:
        super().__init__("recorder", external_timelines=timelines)
        self.seen: list[Token] = []

    def handle_observation(self, token: Token) -> None:
        self.seen.append(token)


class Feeder(Reactor):
    """Owns timelines and posts, at the next tick, the tokens a test queues."""

    def __init__(self, timelines: list[str]) -> None:
        super().__init__("feeder", internal_timelines=timelines)
        self.queue: list[Token] = []

    def synchronize(self, tick: int) -> None:
        for token in self.queue:
            self.post_observation(token)
        self.queue = []


@contextmanager
def vehicle_and_link(
    tmp_path: Path, uav_id: str, *, system_id: int, component_id: int
) -> Iterator[tuple[MavEndpoint, UavLink]]:
    """A 'vehicle' endpoint (``system_id``/``component_id``) listening on loopback and the ground
    station's link to it (its tlog in ``tmp_path``); both closed on exit."""
    vehicle = open_udp_endpoint(listen=("127.0.0.1", 0), system_id=system_id, component_id=component_id)
    gcs = open_udp_endpoint(connect=vehicle.local_address, system_id=255, component_id=190)
    link = UavLink(uav_id, gcs, target_system=system_id, tlog=TlogWriter(tmp_path / f"{uav_id}.tlog"))
    try:
        yield vehicle, link
    finally:
        link.close()
        vehicle.close()


@contextmanager
def link_to_vehicle(vehicle: Vehicle, uav_id: str = "uav1") -> Iterator[UavLink]:
    """The ground station's link (system 255, component 190) to a running emulated autopilot
    (:func:`tests.integration.vehicle_harness.running_vehicles`); closed on exit."""
    gcs = open_udp_endpoint(connect=("127.0.0.1", port_of(vehicle)), system_id=255, component_id=190)
    link = UavLink(uav_id, gcs, target_system=1)
    try:
        yield link
    finally:
        link.close()


def state_at(scenario: Scenario, uav_id: str, pos: tuple[float, float, float], t_s: float) -> Token:
    """The State token of ``uav_id`` at ``pos`` (NED, m) and ``t_s``, flying north at 19 m/s in
    AUTO with full batteries."""
    uav = scenario.uav(uav_id)
    tel = UavTelemetry(
        uav_id=uav_id,
        capacity_propulsion_j=uav.battery_propulsion_j,
        capacity_transceiver_j=uav.battery_transceiver_j,
        t_s=t_s,
        vel_ned_m_s=(19.0, 0.0, 0.0),
        mode=10,
    )
    return state_token(tel, pos, t_s, ())


def plan_token(plan: Plan, t_s: float, plan_id: int = 1) -> Token:
    """The Plan token the planner posts for ``plan`` (renumbered ``plan_id``) at ``t_s``."""
    plan = dataclasses.replace(plan, plan_id=plan_id)
    return Token(
        timeline=PLAN_TIMELINE,
        predicate="Plan",
        start=Interval.singleton(t_s),
        end=Interval.from_s(t_s),
        params={"plan_id": plan_id, "plan_json": plan_to_json(plan).decode(), "collected": ()},
    )


def planner_agent(
    scenario: Scenario, settings: PlannerSettings, fleet: FleetView | None = None
) -> tuple[Agent, Feeder, PlannerReactor, Recorder]:
    """An agent on a manual clock (1 s ticks) of a feeder of every UAV's State and Mission and of
    the base's and nodes' timelines, the planner reactor and a recorder of its plans."""
    uav_ids = [u.id for u in scenario.uavs]
    feeder = Feeder(
        [state_timeline(u) for u in uav_ids]
        + [mission_timeline(u) for u in uav_ids]
        + [BASE_DATA_TIMELINE, NODES_TIMELINE]
    )
    planner = PlannerReactor(
        scenario, settings, fleet if fleet is not None else FleetView(scenario, capture_radius_m=50.0)
    )
    recorder = Recorder([PLAN_TIMELINE])
    agent = Agent(
        "gs", ManualClock(), period_s=1.0, reactors=[feeder, planner, recorder], deliberation_wait_s=None
    )
    return agent, feeder, planner, recorder


def uplink_agent(
    scenario: Scenario, link: UavLink, clock: ManualClock, recorded: list[str], **uplink_options: Any
) -> tuple[Agent, Feeder, UplinkReactor, Recorder]:
    """An agent on ``clock`` (1 s ticks) of the telemetry of ``link``'s UAV, a feeder of plans,
    the uplink reactor towards it (acceptance radius 20 m; ``uplink_options`` for the rest) and
    a recorder of the ``recorded`` timelines."""
    uav = scenario.uav(link.uav_id)
    telemetry = TelemetryReactor(
        {uav.id: link},
        ltp=scenario.ltp,
        capacities_j={uav.id: (uav.battery_propulsion_j, uav.battery_transceiver_j)},
    )
    feeder = Feeder([PLAN_TIMELINE])
    uplink = UplinkReactor(
        uav.id, link, ltp=scenario.ltp, acceptance_radius_m=20.0, clock=clock, **uplink_options
    )
    recorder = Recorder(recorded)
    agent = Agent(
        "gs", clock, period_s=1.0, reactors=[telemetry, feeder, uplink, recorder], deliberation_wait_s=None
    )
    return agent, feeder, uplink, recorder


def bare_plan(finish_s: Mapping[str, float], visits: Mapping[str, tuple[str, ...]] | None = None) -> Plan:
    """A plan of only each UAV's finish time and visits (no path): what the adoption rules read."""
    uavs = tuple(
        UavPlan(
            uav_id=uav_id,
            tokens=(),
            path=(),
            visits=(visits or {}).get(uav_id, ()),
            finish_s=t_s,
            battery_propulsion_j=(),
            battery_transceiver_j=(),
            buffer_bits=(),
        )
        for uav_id, t_s in finish_s.items()
    )
    makespan_s = max(finish_s.values())
    return Plan(plan_id=0, method="fast", created_s=0.0, uavs=uavs, custody=(), makespan_s=makespan_s)
