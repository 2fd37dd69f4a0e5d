"""What keeps a whole mission on its plan: the ground station learns a node is collected from the
companion's custody report (real MAVLink bytes over UDP), judges a UAV's lag on the vehicles' own
clock, and does not hand a node to the other UAV for a small gain."""

from __future__ import annotations

import math
from collections.abc import Iterator, Mapping
from pathlib import Path

import pytest

from ground_station.agent.fleet_view import EventKind, FleetView, ReplanThresholds, behind_plan_s, planned_at
from ground_station.agent.link import UavLink
from ground_station.agent.planner import fleet_at_start, worth_adopting
from ground_station.agent.telemetry import TelemetryReactor, state_timeline
from ground_station.planning.fast import FastPlanner
from ground_station.planning.problem import problem_from_scenario, with_fleet_state
from protocol.clock import ManualClock
from protocol.fleet import UavState
from protocol.frames import to_alt_mm, to_lat_e7, to_lon_e7
from protocol.mavlink import MavEndpoint
from protocol.mavlink.messages import CustodyEvent, custody_report_message
from protocol.plan import Plan
from protocol.scenario import Scenario, load_scenario
from protocol.trex import Agent
from tests.unit._gs_agent_rig import (
    SCENARIO,
    Recorder,
    bare_plan,
    link_to_vehicle,
    plan_token,
    uplink_agent,
    vehicle_and_link,
)


@pytest.fixture(scope="module")
def scenario() -> Scenario:
    return load_scenario(SCENARIO)


@pytest.fixture
def companion_and_link(tmp_path: Path) -> Iterator[tuple[MavEndpoint, UavLink]]:
    """A 'vehicle' endpoint speaking as the UAV's companion (component 191) and the ground
    station's link to it, on loopback."""
    with vehicle_and_link(tmp_path, "uav2", system_id=2, component_id=191) as pair:
        yield pair


def test_custody_report_collects_a_node_the_uav_passed_outside_the_capture_radius(
    scenario: Scenario, companion_and_link: tuple[MavEndpoint, UavLink]
) -> None:
    """The companion read n4 over the radio while its UAV passed 120 m away (outside the 50 m
    capture radius): its AMPE_CUSTODY_REPORT COLLECTED makes the telemetry's State token carry
    n4, and the fleet view counts n4 collected by uav2, held in its buffer, not to be planned."""
    vehicle, link = companion_and_link
    caps = {u.id: (u.battery_propulsion_j, u.battery_transceiver_j) for u in scenario.uavs}
    telemetry = TelemetryReactor(
        {"uav2": link},
        ltp=scenario.ltp,
        capacities_j={"uav2": caps["uav2"]},
        node_ids=["n1", "n2", "n3", "n4"],
    )
    recorder = Recorder([state_timeline("uav2")])
    agent = Agent("gs", ManualClock(), period_s=1.0, reactors=[telemetry, recorder], deliberation_wait_s=None)
    agent.step()  # the heartbeat opens the vehicle's return path
    assert vehicle.recv_match("HEARTBEAT", 5.0) is not None
    n4 = scenario.node("n4").pos_ned_at(0.0)
    pos_ned_m = (n4[0] + 120.0, n4[1], -100.0)
    lat, lon, alt = scenario.ltp.ned_to_geodetic(pos_ned_m)
    dialect = vehicle.dialect
    for msg in (
        vehicle.mav.global_position_int_encode(
            75_000, to_lat_e7(lat), to_lon_e7(lon), to_alt_mm(alt), 100_000, 1900, 0, 0, 0
        ),
        custody_report_message(
            dialect,
            message_id="msg-n4",
            node_index=3,
            holder_system_id=2,
            event=CustodyEvent.COLLECTED,
            bits=10e6,
            time_s=75.0,
        ),
        custody_report_message(  # a hand-over is not a collection
            dialect,
            message_id="msg-n2",
            node_index=1,
            holder_system_id=2,
            event=CustodyEvent.HANDED_OVER,
            bits=10e6,
            time_s=75.0,
        ),
    ):
        vehicle.send(msg)
    assert link.wait_received(3, 5.0), "the ground station did not receive the three messages"
    agent.step()
    assert len(recorder.seen) == 1
    token = recorder.seen[0]
    assert token.params["collected_nodes"] == ("n4",)

    fleet = FleetView(scenario, capture_radius_m=50.0)
    for uav in scenario.uavs:
        fleet.observe_uav(
            _fix(uav.id, 75.0, pos_ned_m, (19.0, 0.0, 0.0), 390.0e3),
            mode="GUIDED",
            mission_seq=1,
            mission_state=3,
        )
    assert "n4" not in fleet.collected_by  # 120 m is outside the capture radius
    fleet.observe_collected("uav2", ("n4",), 75.0)
    assert fleet.collected_by == {"n4": "uav2"}
    assert fleet.take_collections() == [("n4", "uav2", 75.0)]
    state = fleet.fleet_state(75.0)
    assert next(u for u in state.uavs if u.uav_id == "uav2").held_message_ids == ("msg-n4",)
    problem = with_fleet_state(problem_from_scenario(scenario), state)
    assert sorted(n.node_id for n in problem.nodes) == ["n1", "n2", "n3"]


def test_a_node_emptied_earlier_is_put_on_the_uav_that_took_it_not_the_one_passing_close(
    scenario: Scenario, companion_and_link: tuple[MavEndpoint, UavLink], tmp_path: Path
) -> None:
    """uav2's companion polled n3 and heard TAKEN_EARLIER naming system 1: the State token of
    uav2 names uav1 (the link flying system 1) as n3's holder, and a holder no link flies is
    dropped. uav2 passing over n3 had made the fleet view guess uav2 collected it; the report
    overrules the guess, and n3's message is held by uav1, not uav2 (if uav1 is lost, so is it)."""
    vehicle2, link2 = companion_and_link
    caps = {u.id: (u.battery_propulsion_j, u.battery_transceiver_j) for u in scenario.uavs}
    n3 = scenario.node("n3").pos_ned_at(0.0)
    over_n3_ned_m = (n3[0], n3[1], -100.0)
    with vehicle_and_link(tmp_path, "uav1", system_id=1, component_id=1) as (vehicle1, link1):
        telemetry = TelemetryReactor(
            {"uav1": link1, "uav2": link2},
            ltp=scenario.ltp,
            capacities_j=caps,
            node_ids=["n1", "n2", "n3", "n4"],
        )
        recorder = Recorder([state_timeline("uav2")])
        agent = Agent(
            "gs", ManualClock(), period_s=1.0, reactors=[telemetry, recorder], deliberation_wait_s=None
        )
        agent.step()
        assert vehicle2.recv_match("HEARTBEAT", 5.0) is not None and vehicle1.recv_match("HEARTBEAT", 5.0)
        lat, lon, alt = scenario.ltp.ned_to_geodetic(over_n3_ned_m)
        vehicle2.send(
            vehicle2.mav.global_position_int_encode(
                90_000, to_lat_e7(lat), to_lon_e7(lon), to_alt_mm(alt), 100_000, 1900, 0, 0, 0
            )
        )
        for node, index, holder in (("n3", 2, 1), ("n2", 1, 9)):
            vehicle2.send(
                custody_report_message(
                    vehicle2.dialect,
                    message_id=f"msg-{node}",
                    node_index=index,
                    holder_system_id=holder,
                    event=CustodyEvent.TAKEN_EARLIER,
                    bits=10e6,
                    time_s=61.5,
                )
            )
        assert link2.wait_received(3, 5.0), "the ground station did not receive the three messages"
        agent.step()
    (token,) = recorder.seen
    assert (token.params["taken_earlier_nodes"], token.params["taken_earlier_by"]) == (("n3",), ("uav1",))

    fleet = FleetView(scenario, capture_radius_m=50.0)
    fleet.observe_uav(
        _fix("uav2", 90.0, over_n3_ned_m, (19.0, 0.0, 0.0), 390.0e3),
        mode="AUTO",
        mission_seq=3,
        mission_state=3,
    )
    fleet.observe_uav(
        _fix("uav1", 90.0, (0.0, 0.0, -100.0), (19.0, 0.0, 0.0), 390.0e3),
        mode="AUTO",
        mission_seq=3,
        mission_state=3,
    )
    assert fleet.collected_by == {"n3": "uav2"}  # the guess
    fleet.observe_collected("uav1", ("n3",), 90.0)
    fleet.observe_uav(
        _fix("uav2", 91.0, over_n3_ned_m, (19.0, 0.0, 0.0), 390.0e3),
        mode="AUTO",
        mission_seq=3,
        mission_state=3,
    )  # passing close again guesses nothing
    assert fleet.collected_by == {"n3": "uav1"}
    assert fleet.take_collections() == [("n3", "uav2", 90.0), ("n3", "uav1", 90.0)]
    held = {u.uav_id: u.held_message_ids for u in fleet.fleet_state(91.0).uavs}
    assert held == {"uav1": ("msg-n3",), "uav2": ()}


def _fix(
    uav_id: str,
    t_s: float,
    pos: tuple[float, float, float],
    vel: tuple[float, float, float],
    battery_j: float,
) -> UavState:
    return UavState(
        uav_id=uav_id,
        t_s=t_s,
        pos_ned_m=pos,
        vel_ned_m_s=vel,
        battery_propulsion_j=battery_j,
        battery_transceiver_j=20.0e3,
        buffer_used_bits=0.0,
    )


def _plan_for(scenario: Scenario) -> Plan:
    return FastPlanner().plan(problem_from_scenario(scenario), time_limit_s=0.5)


def test_lag_is_judged_at_the_vehicles_fix_time(scenario: Scenario) -> None:
    """The vehicles' clock is what plans are timed on (a simulator behind the agent's clock does not
    make its UAVs late): each UAV exactly where its plan puts it at the time of its own fix gives no
    BEHIND event; the same positions stamped 40 s later are 40 s of lag, and one."""
    plan = _plan_for(scenario)
    fleet = FleetView(scenario, capture_radius_m=50.0)
    t_fix_s = 60.0
    for up in plan.uavs:
        k = next(i for i, s in enumerate(up.path) if s.t_s >= t_fix_s)
        sample = up.path[k]
        fleet.observe_uav(
            _fix(up.uav_id, sample.t_s, sample.pos_ned_m, sample.vel_ned_m_s, up.battery_propulsion_j[k]),
            mode="GUIDED",
            mission_seq=1,
            mission_state=3,
        )
    in_force = dict.fromkeys(fleet.uavs, True)
    thresholds = ReplanThresholds()
    assert math.isclose(fleet.vehicle_time_s(), t_fix_s)
    assert fleet.events(plan, fleet.vehicle_time_s(), thresholds, in_force) == []
    for up in plan.uavs:  # the same positions 40 s later on the vehicles' clock: 40 s behind
        u = fleet.uavs[up.uav_id].state
        assert u is not None
        fleet.observe_uav(
            _fix(up.uav_id, u.t_s + 40.0, u.pos_ned_m, u.vel_ned_m_s, u.battery_propulsion_j),
            mode="GUIDED",
            mission_seq=1,
            mission_state=3,
        )
    events = fleet.events(plan, fleet.vehicle_time_s(), thresholds, in_force)
    behind = [e for e in events if e.kind is EventKind.BEHIND]
    assert {e.text.split()[0] for e in behind} == {up.uav_id for up in plan.uavs}, events
    assert all(e.delay_s > thresholds.behind_s for e in behind)


def _fleet_on_plan(scenario: Scenario, plan: Plan, t_s: float, *, east_m: float) -> FleetView:
    """A fleet view whose UAVs are where ``plan`` puts them at ``t_s``, ``east_m`` to the east,
    with the battery it predicts (samples at or after ``t_s``)."""
    fleet = FleetView(scenario, capture_radius_m=50.0)
    for up in plan.uavs:
        k = next((i for i, s in enumerate(up.path) if s.t_s >= t_s), len(up.path) - 1)
        s = up.path[k]
        pos = (s.pos_ned_m[0], s.pos_ned_m[1] + east_m, s.pos_ned_m[2])
        fix = _fix(up.uav_id, s.t_s, pos, s.vel_ned_m_s, up.battery_propulsion_j[k])
        fleet.observe_uav(fix, mode="GUIDED", mission_seq=1, mission_state=3)
    return fleet


def test_a_node_passed_without_collecting_it_makes_the_plan_stale(scenario: Scenario) -> None:
    """A UAV that passed its first node 60 m off (outside the capture radius) and out of radio
    contact (no custody report) flies on along its plan: not behind, yet the plan counts on a node
    it does not hold. At the meeting that is no event; ``missed_s`` after it, a MISSED event;
    with the node reported collected, none."""
    plan = _plan_for(scenario)
    thresholds = ReplanThresholds()
    in_force = {u.uav_id: True for u in plan.uavs}
    up = plan.uavs[0]
    meet = next(t for t in up.tokens if t.target_id == up.visits[0])

    def missed(fleet: FleetView) -> list[str]:
        events = fleet.events(plan, fleet.vehicle_time_s(), thresholds, in_force)
        assert not [e for e in events if e.kind is EventKind.BEHIND], events
        return [e.text for e in events if e.kind is EventKind.MISSED and e.text.startswith(up.uav_id)]

    assert missed(_fleet_on_plan(scenario, plan, meet.start_s, east_m=60.0)) == []
    late = _fleet_on_plan(scenario, plan, meet.start_s + thresholds.missed_s + 1.0, east_m=60.0)
    assert late.collected_by == {}
    texts = missed(late)
    assert len(texts) == 1 and up.visits[0] in texts[0], texts
    late.observe_collected(up.uav_id, (up.visits[0],), meet.start_s)
    assert missed(late) == []


def test_a_node_changes_uav_only_for_a_real_gain() -> None:
    """uav2 is 12 s behind a plan that finishes at 219 s. A replan that hands n4 to uav1 and finishes
    at 220 s (11 s earlier than the current plan now can) is not adopted; the same hand-over at
    205 s (26 s earlier) is; a new order of each UAV's own nodes needs only 5 s; nodes already
    collected do not count as reassigned. After a BEHIND event (``retime``) the same routes
    retimed are adopted whatever their finish; a new order or a hand-over are not, for less."""
    current = bare_plan(dict.fromkeys(("uav1", "uav2"), 219.0), {"uav1": ("n1", "n3"), "uav2": ("n4", "n2")})

    def adopt(
        visits: Mapping[str, tuple[str, ...]],
        finish_s: float,
        *,
        collected: frozenset[str] = frozenset(),
        retime: bool = False,
    ) -> bool:
        new = bare_plan(dict.fromkeys(visits, finish_s), visits)
        return worth_adopting(
            current,
            new,
            delay_s=12.0,
            collected=collected,
            improvement_s=5.0,
            reassign_gain_s=20.0,
            retime=retime,
        )

    handover = {"uav1": ("n1", "n3", "n4"), "uav2": ("n2",)}
    assert not adopt(handover, 220.0)
    assert adopt(handover, 205.0)
    reorder = {"uav1": ("n3", "n1"), "uav2": ("n2", "n4")}
    assert adopt(reorder, 220.0)
    assert not adopt(reorder, 228.0)
    # n1 collected by uav1: a plan without it keeps the assignment of what is left
    assert adopt({"uav1": ("n3",), "uav2": ("n4", "n2")}, 220.0, collected=frozenset({"n1"}))
    # a UAV fell behind: the same routes retimed (finishing no earlier) replace the current plan,
    # a new order or a hand-over still needs its gain
    same = {"uav1": ("n1", "n3"), "uav2": ("n4", "n2")}
    assert not adopt(same, 235.0)
    assert adopt(same, 235.0, retime=True)
    assert not adopt(reorder, 228.0, retime=True)
    assert not adopt(handover, 220.0, retime=True)


def test_upload_in_guided_leaves_the_vehicle_to_its_companion(scenario: Scenario) -> None:
    """Over real UDP to the emulated autopilot (its offboard timeout off), flying GUIDED as under a
    companion: a new plan is uploaded and verified but the mode stays GUIDED (AUTO would have the
    autopilot fly the mission untimed until the companion takes it back); no companion confirms
    the plan, so half COMPANION_TAKEOVER_S later its timing goes again, and COMPANION_TAKEOVER_S
    later the vehicle is handed to AUTO, its mission."""
    from ground_station.agent.uplink import COMPANION_TAKEOVER_S
    from ground_station.planning.fast import FastPlanner
    from protocol.mavlink.modes import MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, PlaneMode
    from tests.integration.vehicle_harness import running_vehicles

    plan = FastPlanner().plan(problem_from_scenario(scenario), time_limit_s=0.5)
    overrides = {"AMPE_FS_OFB_TOUT": 0.0}
    with (
        running_vehicles(("uav1",), rtf=10.0, param_overrides=overrides) as (_h, vehicles),
        link_to_vehicle(vehicles[0]) as link,
    ):
        clock = ManualClock()
        agent, feeder, uplink, recorder = uplink_agent(scenario, link, clock, [state_timeline("uav1")])
        agent.step()  # heartbeat: the vehicle starts streaming to us
        assert link.wait_received(60, 10.0), "no telemetry from the vehicle"
        guided = (float(MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(PlaneMode.GUIDED))
        assert uplink._command(176, guided), "the vehicle refused GUIDED"
        assert link.wait_received(link.received + 60, 10.0), "telemetry stopped"
        agent.step()
        assert recorder.seen[-1].params["mode"] == "GUIDED"
        feeder.queue.append(plan_token(plan, 0.0))
        agent.step()  # plan dispatched, upload starts
        agent.step()  # the confirmed upload is collected
        record = uplink.records[-1]
        assert (record.result, record.operation, record.companion_takeover) == ("success", "upload", True)
        assert vehicles[0].mode == PlaneMode.GUIDED and uplink.client.vehicle_mission is not None
        sent = link.endpoint.stats().frames_sent
        clock.advance(COMPANION_TAKEOVER_S / 2)  # half-way: the timing goes again
        agent.step()
        agent.step()
        upload = uplink._upload
        assert upload is not None and upload.conversion is not None
        timing_frames = len(upload.conversion.waypoint_times) + 1  # the times and the summary
        assert link.endpoint.stats().frames_sent - sent == 2 + timing_frames  # and 2 heartbeats
        assert len(uplink.records) == 1 and vehicles[0].mode == PlaneMode.GUIDED  # still the companion's
        clock.advance(COMPANION_TAKEOVER_S / 2)
        agent.step()  # the hand-back is dispatched
        agent.step()  # and collected
        back = uplink.records[-1]
        assert (back.operation, back.result, back.mode_set) == ("hand_back", "success", True), back
        assert vehicles[0].mode == PlaneMode.AUTO


def test_the_next_plan_starts_where_each_uav_will_be_when_it_is_on_board(scenario: Scenario) -> None:
    """Planning starts 8 s after the latest fixes, when the plan will be on the vehicles: a UAV that
    flies the current plan (30 m off it) starts 8 s further along that plan, still 30 m off; a UAV
    that flies no plan yet (loitering) starts where it is."""
    plan = _plan_for(scenario)
    fleet = _fleet_on_plan(scenario, plan, 40.0, east_m=30.0)
    fix_s = fleet.vehicle_time_s()
    start = fleet_at_start(fleet.fleet_state(fix_s + 8.0), plan, {"uav1": True, "uav2": False})
    by_id = {u.uav_id: u for u in start.uavs}
    assert all(u.t_s == fix_s + 8.0 for u in start.uavs)
    flying = by_id["uav1"]
    ahead = planned_at(plan.uav("uav1"), fix_s + 8.0)[0]
    assert math.dist(flying.pos_ned_m, (ahead[0], ahead[1] + 30.0, ahead[2])) < 1e-6
    loitering = fleet.uavs["uav2"].state
    assert loitering is not None and by_id["uav2"].pos_ned_m == loitering.pos_ned_m


def test_lag_is_measured_along_the_path(scenario: Scenario) -> None:
    """A UAV 100 m beside its path at the planned time is on time (a corner cut, a gust), one where
    the plan was 30 s ago is 30 s behind, one where it will be in 20 s is 20 s ahead (not late);
    400 m off the path it is late by its distance to the planned position over the planned speed."""
    up = _plan_for(scenario).uav("uav1")
    t_s = 60.0

    def at(t: float, east_m: float = 0.0) -> tuple[float, float, float]:
        p = planned_at(up, t)[0]
        return (float(p[0]), float(p[1]) + east_m, float(p[2]))

    assert abs(behind_plan_s(up, t_s, at(t_s, east_m=100.0))) < 6.0
    assert abs(behind_plan_s(up, t_s, at(t_s - 30.0)) - 30.0) < 1.5
    assert abs(behind_plan_s(up, t_s, at(t_s + 20.0)) + 20.0) < 1.5
    far = at(t_s, east_m=400.0)
    speed_m_s = planned_at(up, t_s)[1]
    assert math.isclose(behind_plan_s(up, t_s, far), math.dist(far[:2], at(t_s)[:2]) / speed_m_s)
