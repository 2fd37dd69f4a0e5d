"""FleetView: a UAV with no new position fix for ``lost_after_s`` of station time is lost; the
fleet state reports it dead (the planning problem drops it), a plan flying it is stale, and it
is alive again once heard. Vehicle timestamps that lag the station's clock (a simulator behind
its real-time factor) do not make a UAV that still reports look lost."""

from __future__ import annotations

from pathlib import Path

from ground_station.agent.fleet_view import EventKind, FleetView, ReplanThresholds
from ground_station.planning.fast import FastPlanner
from ground_station.planning.problem import problem_from_scenario, with_fleet_state
from protocol.fleet import UavState
from protocol.scenario import load_scenario

SCENARIO = Path(__file__).resolve().parents[2] / "scenarios" / "thesis_static.toml"


def _observe(fleet: FleetView, uav_id: str, t_s: float) -> None:
    state = UavState(
        uav_id=uav_id,
        t_s=t_s,
        pos_ned_m=(-60.0, 0.0, -100.0),
        vel_ned_m_s=(19.0, 0.0, 0.0),
        battery_propulsion_j=3.9e5,
        battery_transceiver_j=2.0e4,
        buffer_used_bits=0.0,
    )
    fleet.observe_uav(state, mode="AUTO", mission_seq=1, mission_state=2)


def test_a_silent_uav_is_lost_dropped_from_the_problem_and_found_again() -> None:
    scenario = load_scenario(SCENARIO)
    fleet = FleetView(scenario, capture_radius_m=50.0, lost_after_s=30.0)
    for uav in scenario.uavs:
        _observe(fleet, uav.id, 100.0)
    assert fleet.lost_uavs(100.0) == ()
    # uav1 keeps reporting, its timestamps 10 s behind the station's clock; uav2 falls silent.
    _observe(fleet, "uav1", 110.0)
    assert fleet.lost_uavs(120.0) == ()
    _observe(fleet, "uav1", 119.0)
    assert fleet.lost_uavs(129.0) == ()
    assert fleet.lost_uavs(131.0) == ("uav2",)

    state = fleet.fleet_state(131.0)
    assert {u.uav_id: u.alive for u in state.uavs} == {"uav1": True, "uav2": False}
    problem = problem_from_scenario(scenario)
    assert [u.uav_id for u in with_fleet_state(problem, state).uavs] == ["uav1"]

    plan = FastPlanner().plan(problem, time_limit_s=0.5)
    assert "uav2" in {u.uav_id for u in plan.uavs}
    events = fleet.events(plan, 131.0, ReplanThresholds(), in_force={})
    assert [e.kind for e in events if e.kind is EventKind.LOST] == [EventKind.LOST]
    assert "uav2 lost" in next(e.text for e in events if e.kind is EventKind.LOST)

    _observe(fleet, "uav2", 125.0)  # heard again
    assert fleet.lost_uavs(133.0) == ()
    assert all(u.alive for u in fleet.fleet_state(133.0).uavs)


def test_a_uav_never_heard_is_not_lost_but_keeps_the_fleet_unready() -> None:
    """Ages count from when the station first saw a fix (so a restarted station does not call
    the whole fleet lost at once); a UAV never heard is not lost, but nothing is planned."""
    scenario = load_scenario(SCENARIO)
    fleet = FleetView(scenario, capture_radius_m=50.0, lost_after_s=30.0)
    _observe(fleet, "uav1", 0.0)
    assert fleet.lost_uavs(500.0) == ()  # first seen now, however old its timestamp
    assert fleet.lost_uavs(531.0) == ("uav1",) and not fleet.ready
