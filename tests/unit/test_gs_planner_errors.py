"""The planner reactor when a planner finds no plan: the agent keeps flying the current plan.

The thesis MILP run cold with a 10 ms budget finds no plan (HiGHS stops at its time limit
without an incumbent) and raises ``NoPlanFound``; the reactor must record why, keep the
plan in force and keep ticking.
"""

from __future__ import annotations

import pytest

from ground_station.agent.planner import PlannerSettings, plan_of
from ground_station.planning.milp import MilpPlanner
from protocol.scenario import load_scenario
from tests.unit._gs_agent_rig import SCENARIO, planner_agent, state_at


def test_no_plan_found_keeps_the_current_plan_and_is_recorded(monkeypatch: pytest.MonkeyPatch) -> None:
    scenario = load_scenario(SCENARIO)
    agent, feeder, planner, recorder = planner_agent(
        scenario, PlannerSettings(method="fast", replan_period_s=3.0, budget_wall_s=0.01, latency_ticks=1)
    )
    for u in scenario.uavs:
        feeder.queue.append(state_at(scenario, u.id, u.start_pos_ned_m, 0.0))
    for _ in range(3):
        agent.step()
    assert len(recorder.seen) == 1 and planner.records[0].adopted
    first = planner.current
    assert first is not None
    # From now on the planner is the cold thesis MILP, which finds nothing in 10 ms.
    monkeypatch.setattr(planner, "_planner", MilpPlanner())
    for _ in range(8):  # two replan periods: both deliberations fail, the agent ticks on
        agent.step()
    failed = planner.records[1:]
    assert len(failed) >= 2
    assert all(not r.adopted and r.plan_id is None for r in failed)
    assert all(r.error.startswith("NoPlanFound: HiGHS found no plan") for r in failed)
    assert planner.current is first  # the plan in force is untouched
    assert len(recorder.seen) == 1 and plan_of(recorder.seen[0]).plan_id == first.plan_id


@pytest.mark.parametrize("factor", [2.0, 1.0])
def test_a_mission_longer_than_the_horizon_is_planned_on_a_longer_one(factor: float) -> None:
    """The thesis mission takes about 195 s; on a 125 s horizon no plan holds every node, on
    one extended up to twice that the reactor plans them all (receding horizon) and says so in
    the record; held to the scenario's horizon it must retire UAVs and abandon nodes."""
    base = load_scenario(SCENARIO)
    scenario = base.model_copy(update={"planner": base.planner.model_copy(update={"horizon_steps": 25})})
    agent, feeder, planner, recorder = planner_agent(
        scenario, PlannerSettings(method="fast", replan_period_s=3.0, budget_wall_s=0.5, latency_ticks=1,
                                  max_horizon_factor=factor)
    )
    for u in scenario.uavs:
        feeder.queue.append(state_at(scenario, u.id, u.start_pos_ned_m, 0.0))
    for _ in range(3):
        agent.step()
    record = planner.records[0]
    assert record.adopted and "horizon" in record.error
    if factor > 1.0:
        assert "horizon 25 -> 32 steps" in record.error
        assert not record.retired and not record.abandoned
        plan = plan_of(recorder.seen[0])
        assert sorted(n for u in plan.uavs for n in u.visits) == ["n1", "n2", "n3", "n4"]
        assert plan.makespan_s > 25 * scenario.planner.dt_s
    else:
        assert record.abandoned


def test_the_last_uav_short_of_battery_leaves_its_costliest_nodes_and_comes_home_above_reserve() -> None:
    """uav1 alone with a 40 kJ battery cannot fly all four thesis nodes (the route needs about
    50 kJ above its 8 kJ reserve): nobody is left to retire it for, so the reactor abandons the
    nodes with the longest way out and home, one at a time (n2, then n1), and the plan it adopts
    flies the other two and ends above the reserve."""
    base = load_scenario(SCENARIO)
    uav = base.uavs[0].model_copy(update={"battery_propulsion_j": 40.0e3})
    scenario = base.model_copy(update={"uavs": (uav,)})
    agent, feeder, planner, recorder = planner_agent(
        scenario, PlannerSettings(method="fast", replan_period_s=3.0, budget_wall_s=0.5, latency_ticks=1)
    )
    feeder.queue.append(state_at(scenario, uav.id, uav.start_pos_ned_m, 0.0))
    for _ in range(3):
        agent.step()
    record = planner.records[0]
    assert record.adopted and record.abandoned == ("n2", "n1") and "battery (UAV uav1)" in record.error
    (flown,) = plan_of(recorder.seen[0]).uavs
    assert sorted(flown.visits) == ["n3", "n4"]
    assert flown.battery_propulsion_j[-1] >= uav.battery_reserve_01 * uav.battery_propulsion_j
