"""The combined planner: a plan at once, published improvements, the MILP's order fed back."""

from __future__ import annotations

import itertools
import math
from dataclasses import replace
from pathlib import Path

import pytest

from ground_station.planning import (
    CombinedPlanner,
    FastPlanner,
    InfeasibleMission,
    MilpPlanner,
    PlanningRun,
    load_problem,
    make_planner,
    make_problem,
    validate_plan,
)
from ground_station.planning.fast import ground
from ground_station.planning.schedule import Schedule, objective_terms, schedule_to_plan
from ground_station.planning.timing import time_jointly, time_routing, time_routing_exact
from protocol.plan import Plan
from tests.unit._planner_cases import tiny_case, tiny_two_uav_case

SCENARIOS = Path(__file__).resolve().parents[2] / "scenarios"


def test_anytime_improvements_are_valid_and_strictly_better() -> None:
    problem = load_problem(SCENARIOS / "thesis_static.toml")
    published: list[Plan] = []
    planner = CombinedPlanner(monolithic=False)
    final = planner.plan(problem, time_limit_s=4.0, on_improvement=published.append)
    assert len(published) >= 2
    objectives = [p.objective_total for p in published]
    assert all(b < a for a, b in itertools.pairwise(objectives))
    for p in published:
        assert validate_plan(p, problem) == []
    fast = FastPlanner().plan(problem)
    assert published[0].objective_total == pytest.approx(fast.objective_total)
    assert final.objective_total == pytest.approx(objectives[-1])
    assert final.objective_total < fast.objective_total
    # the chosen node order is kept as rejectable goals for the next replan
    assert planner.goals == {u.uav_id: u.visits for u in final.uavs}


def test_goals_carry_over_to_a_replan_with_a_moved_node() -> None:
    problem = load_problem(SCENARIOS / "thesis_static.toml")
    planner = CombinedPlanner(monolithic=False)
    first = planner.plan(problem, time_limit_s=3.0)
    moved = replace(
        problem,
        nodes=tuple(
            replace(n, pos_ned_m=(n.pos_ned_m[0], 500.0, n.pos_ned_m[2])) if n.node_id == "n4" else n
            for n in problem.nodes
        ),
    )
    published: list[Plan] = []
    planner.plan(moved, time_limit_s=0.5, on_improvement=published.append)
    assert planner.rejected_goals == ()
    assert {u.uav_id: u.visits for u in published[0].uavs} == {u.uav_id: u.visits for u in first.uavs}
    assert validate_plan(published[0], moved) == []


def test_combined_proves_the_optimum_of_a_tiny_case() -> None:
    problem = tiny_case()
    plan = CombinedPlanner().plan(problem, time_limit_s=20.0)
    optimum = MilpPlanner().plan(problem, time_limit_s=20.0)
    assert plan.gap is not None and plan.gap <= 1e-3
    assert plan.objective_total == pytest.approx(optimum.objective_total, rel=1e-3)


def test_large_case_stays_within_its_time_and_validates() -> None:
    problem = load_problem(SCENARIOS / "bench" / "bench_5uav_20nodes.toml")
    plan = CombinedPlanner().plan(problem, time_limit_s=3.0)
    assert validate_plan(plan, problem) == []
    assert sorted(n for u in plan.uavs for n in u.visits) == sorted(n.node_id for n in problem.nodes)


def test_make_planner_names_the_three_methods() -> None:
    assert isinstance(make_planner("fast"), FastPlanner)
    assert isinstance(make_planner("milp"), MilpPlanner)
    assert isinstance(make_planner("combined"), CombinedPlanner)
    with pytest.raises(ValueError, match="unknown planner method"):
        make_planner("europa")


def test_background_run_gives_a_plan_at_once_and_can_be_cancelled() -> None:
    problem = load_problem(SCENARIOS / "thesis_static.toml")
    seen: list[Plan] = []
    run = PlanningRun(CombinedPlanner(), problem, time_limit_s=60.0, on_improvement=seen.append)
    first = run.wait_first(timeout_s=10.0)
    assert first is not None and run.error is None
    assert validate_plan(first, problem) == []
    run.cancel()
    assert run.wait(timeout_s=30.0), "the run did not stop after cancel()"
    assert run.latest is not None and run.latest.objective_total <= first.objective_total
    assert seen and seen[0].objective_total == pytest.approx(first.objective_total)


def test_background_run_reports_an_infeasible_mission() -> None:
    problem = make_problem(
        nodes={"far": (1400.0, 1400.0, -100.0)}, uavs={"u1": (0.0, 0.0, -100.0)}, horizon_steps=20
    )
    run = PlanningRun(FastPlanner(), problem, time_limit_s=1.0)
    assert run.wait(timeout_s=10.0)
    assert isinstance(run.error, InfeasibleMission) and run.latest is None


def test_combined_proves_a_two_uav_optimum_by_decomposition_alone() -> None:
    problem = tiny_two_uav_case()
    plan = CombinedPlanner(monolithic=False).plan(problem, time_limit_s=15.0)
    optimum = MilpPlanner(mip_rel_gap=0.0).plan(problem, time_limit_s=25.0)
    assert optimum.gap is not None and optimum.gap <= 1e-6
    assert validate_plan(plan, problem) == []
    assert plan.gap is not None and plan.gap <= 1e-6
    assert plan.objective_total == pytest.approx(optimum.objective_total, rel=1e-6)


def test_joint_timing_separates_crossing_routes_timed_one_by_one() -> None:
    problem = make_problem(
        nodes={"n1": (700.0, 500.0, -100.0), "n2": (700.0, -500.0, -100.0)},
        uavs={"u1": (-60.0, -60.0, -100.0), "u2": (-60.0, 60.0, -100.0)},
        horizon_steps=30,
    )
    grounded = ground(problem, {"u1": ("n1",), "u2": ("n2",)})
    assert isinstance(grounded, Schedule)
    alone = time_routing(problem, grounded)
    assert alone is not None
    # the premise: timed one by one, the crossing UAVs come inside each other's box
    assert {v.constraint for v in validate_plan(schedule_to_plan(problem, alone, method="t"), problem)} == {
        "anti_collision"
    }
    joint = time_jointly(problem, alone)
    assert joint is not None
    assert validate_plan(schedule_to_plan(problem, joint, method="t"), problem) == []
    assert [u.visits for u in joint.uavs] == [u.visits for u in alone.uavs]
    # separation costs acceleration: never cheaper than the unconstrained timing
    total = sum(objective_terms(problem, joint).values())
    assert total >= sum(objective_terms(problem, alone).values()) - 1e-6


def test_exact_timing_of_a_fixed_route_meets_the_milp_optimum() -> None:
    # a node close enough that the UAV has spare time: it must turn to waste distance, which
    # the LP timing's speed sectors (rounded from a velocity) get wrong; the exact timing
    # frees the sectors. One UAV, one node: the route is fixed, so the thesis MILP's optimum
    # is the route-restricted one.
    problem = tiny_case(node_north_m=150.0, horizon_steps=6)
    grounded = ground(problem, {"u1": ("n1",)})
    assert isinstance(grounded, Schedule)
    lp_timed = time_routing(problem, grounded)
    assert lp_timed is not None
    optimum = MilpPlanner(mip_rel_gap=0.0).plan(problem, time_limit_s=20.0)
    assert optimum.gap is not None and optimum.gap <= 1e-6
    lp_total = sum(objective_terms(problem, lp_timed).values())
    assert lp_total > optimum.objective_total * 1.05  # the premise: the LP timing is off
    better = time_routing_exact(problem, lp_timed, deadline=math.inf)
    assert better
    assert sum(objective_terms(problem, better[0]).values()) == pytest.approx(
        optimum.objective_total, rel=1e-6
    )
    for s in better:  # every combination offered is a valid plan, better than the LP timing
        assert validate_plan(schedule_to_plan(problem, s, method="t"), problem) == []
        assert sum(objective_terms(problem, s).values()) < lp_total
