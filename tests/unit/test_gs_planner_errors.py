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
