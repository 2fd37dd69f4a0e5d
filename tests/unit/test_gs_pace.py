"""A UAV that keeps falling behind its plans (thesis 8.3): its pace is measured from how its lag
grew while it flew them, plans are judged at it, and its node goes to another UAV when that pays."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping

import pytest

from ground_station.agent.pace import PaceTracker
from ground_station.agent.planner import worth_adopting
from ground_station.planning.fast import FastPlanner
from ground_station.planning.grounding import GroundingFailure, ground
from ground_station.planning.handoff import paced_finish_s, paced_handoff
from ground_station.planning.problem import PlanningProblem, problem_from_scenario
from ground_station.planning.schedule import schedule_to_plan
from ground_station.planning.validate import validate_plan
from protocol.plan import Plan
from protocol.scenario import load_scenario
from tests.unit._gs_agent_rig import REPO, bare_plan

POOR_MPC = REPO / "scenarios" / "thesis_poor_mpc.toml"


def test_the_pace_is_how_the_lag_grows_on_the_plans_after_the_first() -> None:
    """uav2 falls 20 s behind its first plan (taken up from a holding circle: not counted). The
    second is 20 s behind for it from the start (not counted either: the plan is late, not the
    UAV) and it falls 15 s further behind in 30 s: 1 + 15/30; on the third it keeps its lag, and
    after 20 s more it is at 1 + 15/50. Until it has been seen on its later plans for the 30 s
    window it has none; uav1, 2 s ahead of its plans throughout, has none."""
    tracker = PaceTracker(window_s=30.0)
    tracker.observe(10.0, 1, {"uav1": 0.0, "uav2": 0.0})
    tracker.observe(20.0, 1, {"uav1": -2.0, "uav2": 20.0})
    assert tracker.pace() == {}
    tracker.observe(30.0, 2, {"uav1": -2.0, "uav2": 20.0})
    tracker.observe(50.0, 2, {"uav1": -2.0, "uav2": 35.0})
    assert tracker.pace() == {}  # 20 s seen: shorter than the window
    tracker.observe(60.0, 2, {"uav1": -2.0, "uav2": 35.0})
    assert tracker.pace() == {"uav2": 1.5}
    tracker.observe(70.0, 3, {"uav1": -2.0, "uav2": 5.0})
    tracker.observe(90.0, 3, {"uav1": -2.0, "uav2": 5.0})
    assert tracker.pace() == {"uav2": pytest.approx(1.3)}


def test_a_uav_that_wins_back_its_lag_or_loses_little_has_no_pace() -> None:
    """Lags are signed: 10 s lost on uav2's second plan and 12 s won back on its third leave it
    on time. 4 s lost in 60 s (1.07) is below the 1.1 a pace must reach; 8 s (1.13) is not."""
    def after(lags_s: tuple[float, float, float, float]) -> dict[str, float]:
        tracker = PaceTracker(window_s=30.0, min_pace=1.1)
        tracker.observe(0.0, 1, {"uav2": 0.0})
        for (t_s, plan_id), lag_s in zip(((0.0, 2), (20.0, 2), (20.0, 3), (60.0, 3)), lags_s, strict=True):
            tracker.observe(t_s, plan_id, {"uav2": lag_s})
        return tracker.pace()

    assert after((0.0, 10.0, 10.0, -2.0)) == {}
    assert after((0.0, 10.0, 10.0, 4.0)) == {}
    assert after((0.0, 10.0, 10.0, 8.0)) == {"uav2": pytest.approx(1.0 + 8.0 / 60.0)}


def test_a_plan_is_judged_at_each_uavs_pace() -> None:
    """From 100 s, uav2 at 1.5x its plan's time finishes at 220 s instead of 180 s, after uav1's
    200 s; a UAV done before 100 s, or at pace 1, keeps its planned finish."""
    plan = bare_plan({"uav1": 200.0, "uav2": 180.0})
    assert paced_finish_s(plan, {}, 100.0) == 200.0
    assert paced_finish_s(plan, {"uav2": 1.5}, 100.0) == 220.0
    assert paced_finish_s(plan, {"uav2": 1.5}, 190.0) == 200.0
    assert paced_finish_s(plan, {"uav1": 1.0}, 100.0) == 200.0


def test_a_hand_over_is_judged_at_the_late_uavs_pace() -> None:
    """The hand-over that finishes at 220 s is 11 s short of the 20 s gain against a plan done
    at 219 s with uav2 12 s behind; with uav2 flying the rest at 1.25x its plan's time (the
    current plan then done at 100 + 1.25 x 119 + 12 = 260.75 s, the new one, uav1's, at 220 s)
    it is adopted. The pace weighs on both plans: with uav1 slow instead, it is not."""
    current = bare_plan({"uav1": 200.0, "uav2": 219.0}, {"uav1": ("n1", "n3"), "uav2": ("n4", "n2")})
    new = bare_plan({"uav1": 220.0, "uav2": 150.0}, {"uav1": ("n1", "n3", "n2"), "uav2": ("n4",)})

    def adopt(pace: Mapping[str, float]) -> bool:
        return worth_adopting(current, new, delay_s=12.0, collected=frozenset(), improvement_s=5.0,
                              reassign_gain_s=20.0, pace=pace, from_s=100.0)

    assert not adopt({})
    assert adopt({"uav2": 1.25})
    assert not adopt({"uav1": 1.25})


@pytest.fixture(scope="module")
def problem() -> PlanningProblem:
    """The thesis 8.3 mission with a horizon long enough for one UAV to fly three nodes."""
    problem = problem_from_scenario(load_scenario(POOR_MPC))
    return dataclasses.replace(problem, params=dataclasses.replace(problem.params, horizon_steps=60))


def _visits(plan: Plan) -> dict[str, tuple[str, ...]]:
    return {u.uav_id: u.visits for u in plan.uavs}


def test_a_slow_uavs_node_goes_to_the_other_when_that_finishes_sooner_at_its_pace(
    problem: PlanningProblem,
) -> None:
    """The fast plan sends uav1 to n3 and n1 (home at 165 s), uav2 to n4 and n2 (195 s). At 1.05x
    its plan's time uav2 still finishes first by keeping both (204.75 s, against 205 s for uav1
    flying n2 too); at 1.1x (214.5 s) n2 goes to uav1, which ends the mission at 205 s with uav2
    home at 105 s, as in the thesis' figure 8.14. A uav1 at 1.25x keeps its nodes (206.25 s, no
    move does better); at 1.5x its n1 goes to uav2."""
    plan = FastPlanner().plan(problem)
    assert _visits(plan) == {"uav1": ("n3", "n1"), "uav2": ("n4", "n2")}
    assert [u.finish_s for u in plan.uavs] == [165.0, 195.0]
    for pace in ({"uav2": 1.0}, {"uav2": 1.05}, {"uav1": 1.25}):
        assert paced_handoff(problem, plan, pace) == (plan, "")
    handed, moved = paced_handoff(problem, plan, {"uav2": 1.1})
    assert _visits(handed) == {"uav1": ("n3", "n1", "n2"), "uav2": ("n4",)}
    assert [u.finish_s for u in handed.uavs] == [205.0, 105.0]
    assert moved == "n2 from uav2 (pace 1.10x its plan) to uav1: done at 205 s at the paces flown"
    assert not validate_plan(handed, problem)
    slow_uav1, moved = paced_handoff(problem, plan, {"uav1": 1.5})
    assert _visits(slow_uav1) == {"uav1": ("n3",), "uav2": ("n4", "n2", "n1")}
    assert moved.startswith("n1 from uav1 (pace 1.50x its plan) to uav2")


def test_the_hand_off_is_also_sought_in_the_current_plans_routes(problem: PlanningProblem) -> None:
    """A new plan that swapped the UAVs' routes (uav1 n4, n2; uav2 n3, n1) gains nothing from
    moving one of uav2's nodes at 1.25x; moving n2 in the current plan's routes does: the same
    hand-off as from the fast plan."""
    sched = ground(problem, {"uav1": ("n4", "n2"), "uav2": ("n3", "n1")})
    assert not isinstance(sched, GroundingFailure)
    swapped = schedule_to_plan(problem, sched, method="fast")
    pace = {"uav2": 1.25}
    assert paced_handoff(problem, swapped, pace) == (swapped, "")
    current = {"uav1": ("n3", "n1"), "uav2": ("n4", "n2")}
    handed, moved = paced_handoff(problem, swapped, pace, routes=current)
    assert _visits(handed) == {"uav1": ("n3", "n1", "n2"), "uav2": ("n4",)}
    assert moved.startswith("n2 from uav2 (pace 1.25x its plan) to uav1")
