"""The common agent's reactors on a ManualClock: telemetry from real MAVLink bytes over a UDP socket
pair, the planner planning and replanning from observed states, the uplink putting a plan on the
emulated autopilot (real mission protocol over UDP), and the base station's data timeline."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterator
from pathlib import Path

import pytest

from ground_station.agent.fleet_view import FleetView
from ground_station.agent.link import UavLink
from ground_station.agent.planner import (
    BASE_DATA_TIMELINE,
    PlannerSettings,
    mission_timeline,
    plan_of,
)
from ground_station.agent.telemetry import TelemetryReactor, state_timeline
from ground_station.agent.world import BaseStationReactor
from ground_station.ledger import DataLedger
from ground_station.planning.fast import FastPlanner
from ground_station.planning.problem import problem_from_scenario
from protocol.clock import ManualClock
from protocol.frames import to_alt_mm, to_lat_e7, to_lon_e7
from protocol.mavlink import MavEndpoint
from protocol.scenario import Scenario, load_scenario
from protocol.trex import Agent
from tests.unit._gs_agent_rig import (
    SCENARIO,
    Recorder,
    link_to_vehicle,
    plan_token,
    planner_agent,
    state_at,
    uplink_agent,
    vehicle_and_link,
)


@pytest.fixture(scope="module")
def scenario() -> Scenario:
    return load_scenario(SCENARIO)


@pytest.fixture
def udp_pair(tmp_path: Path) -> Iterator[tuple[MavEndpoint, UavLink]]:
    """A 'vehicle' endpoint listening on loopback and the ground station's link to it."""
    with vehicle_and_link(tmp_path, "uav1", system_id=1, component_id=1) as pair:
        yield pair


def test_telemetry_reactor_turns_mavlink_into_state(
    scenario: Scenario, udp_pair: tuple[MavEndpoint, UavLink], tmp_path: Path
) -> None:
    vehicle, link = udp_pair
    uav = scenario.uav("uav1")
    telemetry = TelemetryReactor(
        {"uav1": link},
        ltp=scenario.ltp,
        capacities_j={"uav1": (uav.battery_propulsion_j, uav.battery_transceiver_j)},
    )
    recorder = Recorder([state_timeline("uav1")])
    agent = Agent("gs", ManualClock(), period_s=1.0, reactors=[telemetry, recorder], deliberation_wait_s=None)
    agent.step()  # tick 0: the heartbeat opens the vehicle's return path
    heartbeat = vehicle.recv_match("HEARTBEAT", 5.0)
    assert heartbeat is not None and heartbeat.get_srcSystem() == 255
    assert recorder.seen == []  # nothing received yet, nothing observed
    pos_ned_m = (412.0, -233.0, -100.0)
    lat, lon, alt = scenario.ltp.ned_to_geodetic(pos_ned_m)
    mav = vehicle.mav
    for msg in (
        mav.heartbeat_encode(1, 3, 217, 10, 4, 3),  # fixed wing, ArduPilot, custom mode 10 = AUTO
        mav.global_position_int_encode(
            12_500, to_lat_e7(lat), to_lon_e7(lon), to_alt_mm(alt), 100_000, 1900, -50, 0, 0
        ),
        mav.battery_status_encode(0, 0, 1, 32767, [11100] + [65535] * 9, 500, -1, 123, 97),
        mav.mission_current_encode(3, 7, 3, 0),
        mav.mission_item_reached_encode(2),
    ):
        vehicle.send(msg)
    assert link.wait_received(5, 5.0), "the ground station did not receive the vehicle's five messages"
    agent.step()
    assert len(recorder.seen) == 1
    token = recorder.seen[0]
    assert token.predicate == "State" and token.start.earliest_s == 1.0
    p = token.params
    assert p["mode"] == "AUTO"
    assert p["t_s"] == 12.5
    observed = p["pos_ned_m"]
    assert isinstance(observed, tuple)
    assert math.dist([float(x) for x in observed], pos_ned_m) < 0.05
    assert p["vel_ned_m_s"] == (19.0, -0.5, 0.0)
    assert p["battery_propulsion_j"] == uav.battery_propulsion_j - 12_300.0  # 123 hJ consumed
    assert p["mission_seq"] == 3 and p["mission_total"] == 7
    assert p["reached_seqs"] == (2.0,)
    agent.step()  # nothing new arrived: no new observation
    assert len(recorder.seen) == 1
    link.close()
    from pymavlink import mavutil

    log = mavutil.mavlink_connection(str(tmp_path / "uav1.tlog"))
    types = []
    while (msg := log.recv_match()) is not None:
        types.append(msg.get_type())
    assert "GLOBAL_POSITION_INT" in types and "HEARTBEAT" in types  # both directions are logged


def test_planner_plans_then_replans_when_a_node_is_collected(scenario: Scenario) -> None:
    fleet = FleetView(scenario, capture_radius_m=50.0)
    agent, feeder, planner, recorder = planner_agent(
        scenario,
        PlannerSettings(method="fast", replan_period_s=1000.0, budget_wall_s=0.2, latency_ticks=2),
        fleet,
    )
    agent.step()  # no UAV state yet: nothing to plan from
    assert planner.records == []
    for u in scenario.uavs:
        feeder.queue.append(state_at(scenario, u.id, u.start_pos_ned_m, 1.0))
    agent.step()  # tick 1: states dispatched, deliberation starts
    agent.step()
    assert recorder.seen == []  # latency 2: not yet
    agent.step()  # tick 3: collected
    assert len(recorder.seen) == 1
    first = plan_of(recorder.seen[0])
    visited = sorted(n for up in first.uavs for n in up.visits)
    assert visited == sorted(n.id for n in scenario.nodes)
    assert planner.records[0].reason == "initial plan" and planner.records[0].adopted
    # Both UAVs are at their first nodes long before the plan said: the nodes are collected, the
    # planner replans without them, and the new plan (finishing far earlier) replaces the first.
    targets = {uav_id: first.uav(uav_id).visits[0] for uav_id in ("uav1", "uav2")}
    for uav_id, node_id in targets.items():
        feeder.queue.append(state_at(scenario, uav_id, scenario.node(node_id).pos_ned_m, 4.0))
    for _ in range(4):  # ticks 4-7: events, but within min_event_gap_s (5 s) of the last adoption
        agent.step()
    assert len(planner.records) == 1
    for _ in range(3):  # tick 8 starts the replan, tick 10 collects it
        agent.step()
    assert len(recorder.seen) == 2, [r.reason for r in planner.records]
    record = planner.records[-1]
    assert record.started_s == 8.0 and record.collected_s == 10.0 and record.adopted
    assert record.reason == f"uav1 collected {targets['uav1']}; uav2 collected {targets['uav2']}"
    second = plan_of(recorder.seen[1])
    assert not set(targets.values()) & {n for up in second.uavs for n in up.visits}
    assert max(u.finish_s for u in second.uavs) < max(u.finish_s for u in first.uavs) - 5.0
    assert recorder.seen[1].params["collected"] == tuple(sorted(targets.values()))
    held = {u.uav_id: u.held_message_ids for u in fleet.fleet_state(8.0).uavs}
    assert held == {uav_id: (f"msg-{node_id}",) for uav_id, node_id in targets.items()}


def test_uplink_puts_the_plan_on_the_autopilot(scenario: Scenario) -> None:
    """Over real UDP to the emulated autopilot: upload, verify, set current, AUTO; a second plan with
    the same visits leaves the mission alone."""
    from tests.integration.vehicle_harness import running_vehicles

    plan = FastPlanner().plan(problem_from_scenario(scenario))
    with running_vehicles(("uav1",), rtf=10.0) as (_host, vehicles), link_to_vehicle(vehicles[0]) as link:
        agent, feeder, uplink, recorder = uplink_agent(
            scenario, link, ManualClock(), [mission_timeline("uav1"), state_timeline("uav1")], lead_s=0.0
        )
        agent.step()  # heartbeat: the vehicle starts streaming to us
        assert link.wait_received(60, 10.0), "no 60 telemetry messages (over 1 s: a heartbeat among them)"
        agent.step()
        assert recorder.seen[-1].params["mode"] == "LOITER"  # where the vehicle starts
        feeder.queue.append(plan_token(plan, 0.0))
        agent.step()  # plan dispatched, upload starts
        agent.step()  # latency 1: the confirmed upload is collected
        assert [r.result for r in uplink.records] == ["success"]
        record = uplink.records[0]
        assert record.operation == "upload" and record.mode_set
        missions = [t for t in recorder.seen if t.timeline == mission_timeline("uav1")]
        assert missions[-1].params["result"] == "success" and missions[-1].params["plan_id"] == 1
        held = uplink.client.vehicle_mission
        assert held is not None and len(held) == record.items
        assert vehicles[0].mode == 10  # AUTO
        assert vehicles[0].mission_current >= 1
        # once telemetry shows AUTO, a plan with the same nodes in the same order sends nothing
        assert link.wait_received(link.received + 60, 10.0), "telemetry stopped"
        agent.step()
        assert recorder.seen[-1].params["mode"] == "AUTO"
        sent = link.endpoint.stats().frames_sent
        feeder.queue.append(plan_token(plan, 2.0, plan_id=2))
        agent.step()
        agent.step()
        agent.step()
        assert uplink.records[-1].operation == "unchanged"
        assert link.endpoint.stats().frames_sent - sent == 3  # one heartbeat per tick, no transfer


def test_base_station_posts_what_the_ledger_holds(tmp_path: Path) -> None:
    ledger = DataLedger(tmp_path / "ledger.jsonl")
    base = BaseStationReactor(ledger)
    recorder = Recorder([BASE_DATA_TIMELINE])
    agent = Agent("gs", ManualClock(), period_s=1.0, reactors=[base, recorder])
    agent.step()
    assert recorder.seen[-1].params["delivered_ids"] == ()
    ledger.record(message_id="msg-n1", node_id="n1", bits=10e6, via="uav1", received_s=0.5)
    ledger.record(message_id="msg-n1", node_id="n1", bits=10e6, via="uav2", received_s=0.7)
    agent.step()
    assert recorder.seen[-1].params["delivered_ids"] == ("msg-n1",)
    assert recorder.seen[-1].params["bits"] == (10e6,)
    agent.step()
    assert len(recorder.seen) == 2  # unchanged ledger: no new observation
    ledger.close()


def test_planner_retires_a_uav_whose_battery_cannot_fly_any_route(scenario: Scenario) -> None:
    """uav1 reports a battery 2 kJ above its reserve (thesis 9.1): the planner proves the mission
    infeasible for it, plans again without it, and uav2 gets every node (of the two left, which
    one UAV can fly within the planning horizon)."""
    scenario = scenario.model_copy(update={"nodes": tuple(n for n in scenario.nodes if n.id in ("n1", "n3"))})
    agent, feeder, planner, recorder = planner_agent(
        scenario, PlannerSettings(method="fast", replan_period_s=1000.0, budget_wall_s=0.2, latency_ticks=1)
    )
    low = scenario.uav("uav1")
    for u in scenario.uavs:
        token = state_at(scenario, u.id, u.start_pos_ned_m, 0.0)
        if u.id == "uav1":
            energy_j = low.battery_reserve_01 * low.battery_propulsion_j + 2000.0
            token = dataclasses.replace(token, params={**token.params, "battery_propulsion_j": energy_j})
        feeder.queue.append(token)
    for _ in range(3):
        agent.step()
    assert len(recorder.seen) == 1, [(r.error, r.retired) for r in planner.records]
    plan = plan_of(recorder.seen[0])
    assert [u.uav_id for u in plan.uavs] == ["uav2"]
    assert sorted(plan.uav("uav2").visits) == sorted(n.id for n in scenario.nodes)
    record = planner.records[0]
    assert record.retired == ("uav1",) and record.abandoned == ()
    assert "battery (UAV uav1)" in record.error  # why, kept with the record
    assert recorder.seen[0].params["retired"] == ("uav1",)


def test_a_battery_below_the_prediction_is_an_event_only_when_the_plan_no_longer_leaves_the_reserve(
        scenario: Scenario) -> None:
    """Halfway through its plan, a UAV that drew 10 % more than predicted can still fly the rest
    above its reserve: the plan holds. One that drew so much more that, at that rate, it would
    end below its reserve is a battery event."""
    from ground_station.agent.fleet_view import EventKind, ReplanThresholds, planned_at
    from protocol.fleet import UavState

    plan = FastPlanner().plan(problem_from_scenario(scenario))
    up = plan.uav("uav1")
    t_s = 0.5 * (up.path[0].t_s + up.finish_s)
    pos, _, predicted_j = planned_at(up, t_s)
    start_j, end_j = up.battery_propulsion_j[0], up.battery_propulsion_j[-1]
    reserve_j = scenario.uav("uav1").battery_reserve_01 * scenario.uav("uav1").battery_propulsion_j
    thresholds = ReplanThresholds(battery_margin_01=0.0)

    def battery_events(overdraw: float) -> list[str]:
        fleet = FleetView(scenario, capture_radius_m=50.0)
        fleet.observe_uav(
            UavState(uav_id="uav1", t_s=t_s, pos_ned_m=tuple(pos), vel_ned_m_s=up.path[0].vel_ned_m_s,
                     battery_propulsion_j=start_j - overdraw * (start_j - predicted_j),
                     battery_transceiver_j=20e3, buffer_used_bits=0.0),
            mode="AUTO", mission_seq=2, mission_state=3,
        )
        events = fleet.events(plan, t_s, thresholds, {"uav1": True, "uav2": False})
        return [e.text for e in events if e.kind is EventKind.BATTERY]

    def left_at_end_j(overdraw: float) -> float:
        return start_j - overdraw * (start_j - end_j)

    short = 1.2 * (start_j - reserve_j) / (start_j - end_j)
    assert left_at_end_j(1.1) > reserve_j > left_at_end_j(short)  # the two cases are what they say
    assert battery_events(1.1) == []
    assert [t.split()[0] for t in battery_events(short)] == ["uav1"]


def test_fleet_view_finds_what_makes_a_plan_stale(scenario: Scenario) -> None:
    """A node reported away from where the plan meets it, a UAV far from its planned position, a
    battery below the plan's prediction: each is an event of its kind; a fresh plan has none."""
    from ground_station.agent.fleet_view import EventKind, ReplanThresholds
    from protocol.fleet import NodeState, UavState

    plan = FastPlanner().plan(problem_from_scenario(scenario))
    fleet = FleetView(scenario, capture_radius_m=50.0)
    thresholds = ReplanThresholds()
    t_s = 30.0

    def observe(uav_id: str, pos: tuple[float, float, float], battery_j: float) -> None:
        fleet.observe_uav(
            UavState(
                uav_id=uav_id,
                t_s=t_s,
                pos_ned_m=pos,
                vel_ned_m_s=(0.0, 19.0, 0.0),
                battery_propulsion_j=battery_j,
                battery_transceiver_j=20e3,
                buffer_used_bits=0.0,
            ),
            mode="AUTO",
            mission_seq=2,
            mission_state=3,
        )

    def planned(uav_id: str) -> tuple[float, float, float]:
        path = plan.uav(uav_id).path
        return next(s.pos_ned_m for s in path if s.t_s >= t_s)

    in_force = {"uav1": True, "uav2": True}
    for u in scenario.uavs:
        observe(u.id, planned(u.id), u.battery_propulsion_j)
    assert fleet.events(plan, t_s, thresholds, in_force) == []
    # uav1 is where the plan had it 30 s earlier, with barely more than its reserve left
    uav1 = scenario.uav("uav1")
    nearly_reserve_j = 1.02 * uav1.battery_reserve_01 * uav1.battery_propulsion_j
    observe("uav1", plan.uav("uav1").path[0].pos_ned_m, nearly_reserve_j)
    node_id = plan.uav("uav2").visits[0]
    node = scenario.node(node_id)
    fleet.observe_node(
        NodeState(
            node_id=node_id,
            t_s=t_s,
            pos_ned_m=(node.pos_ned_m[0] + 300.0, *node.pos_ned_m[1:]),
            vel_ned_m_s=(0.0, 0.0, 0.0),
        )
    )
    events = fleet.events(plan, t_s, thresholds, in_force)
    kinds = {(e.kind, e.text.split()[0]) for e in events}
    assert (EventKind.BEHIND, "uav1") in kinds
    assert (EventKind.BATTERY, "uav1") in kinds
    assert (EventKind.NODE_MOVED, "node") in kinds and any(node_id in e.text for e in events)
    assert all(e.text.split()[0] != "uav2" for e in events if e.kind is EventKind.BEHIND)
    behind = next(e for e in events if e.kind is EventKind.BEHIND)
    assert behind.delay_s > thresholds.behind_s
    # a UAV that does not fly this plan yet cannot be behind it
    assert not [
        e
        for e in fleet.events(plan, t_s, thresholds, {"uav1": False, "uav2": True})
        if e.kind is EventKind.BEHIND
    ]
