"""The thesis MILP on HiGHS: tiny cases against brute force, parts switchable, warm start, gap;
the decomposition lower bound against brute force and the proven MILP (with the UAVs' home
steps distinct where they would collide at the base)."""

from __future__ import annotations

import time
from dataclasses import replace

import pytest

from ground_station.planning import (
    FastPlanner,
    InfeasibleMission,
    MilpModel,
    MilpParts,
    MilpPlanner,
    make_problem,
    optimality,
    validate_plan,
)
from ground_station.planning.feasibility import objective_lower_bound
from ground_station.planning.optimality import BoundNotApplicable, decomposition_bound
from ground_station.planning.schedule import BASE, objective_terms, schedule_to_plan
from tests.unit._planner_cases import brute_force_by_leaf, tiny_case, tiny_staggered_case, tiny_two_uav_case


def test_milp_optimum_equals_brute_force_on_a_tiny_case() -> None:
    problem = tiny_case()
    model = MilpModel(problem)
    res = model.solve(time_limit_s=30.0, mip_rel_gap=0.0)
    assert res.objective is not None and res.gap is not None
    assert res.gap <= 1e-6
    assert res.objective == pytest.approx(min(brute_force_by_leaf(problem).values()), rel=1e-6, abs=1e-6)


def test_milp_plan_passes_the_independent_validator() -> None:
    problem = tiny_case()
    plan = MilpPlanner().plan(problem, time_limit_s=30.0)
    assert validate_plan(plan, problem) == []
    assert plan.uav("u1").visits == ("n1",)
    assert plan.gap is not None and plan.gap <= 1e-3


def test_parts_switch_changes_the_model() -> None:
    problem = tiny_case()
    full = MilpModel(problem)
    no_acc = MilpModel(problem, parts=MilpParts(acceleration=False, resources=False))
    assert no_acc.lp.num_col < full.lp.num_col
    assert not no_acc.ix.wacc
    res = no_acc.solve(time_limit_s=20.0)
    assert res.objective is not None and res.schedule is not None
    # without the acceleration cost only the finish time is minimised
    assert res.objective == pytest.approx(res.schedule.uavs[0].finish_step * problem.params.gamma_finish)


def test_warm_start_is_accepted_and_reported_as_first_incumbent() -> None:
    problem = make_problem(
        nodes={"n1": (600.0, 300.0, -100.0), "n2": (-400.0, 500.0, -100.0)},
        uavs={"u1": (-60.0, -60.0, -100.0), "u2": (-60.0, 60.0, -100.0)},
        horizon_steps=30,
    )
    sched, _, _ = FastPlanner().best_schedule(problem)
    seen: list[float] = []
    model = MilpModel(problem)
    res = model.solve(time_limit_s=2.0, warm_start=sched, on_incumbent=lambda s, obj, bound: seen.append(obj))
    assert seen, "the MIP start produced no incumbent"
    assert res.objective is not None and res.objective <= seen[0] + 1e-6
    assert res.gap is not None and res.gap >= 0.0


def test_data_flow_tiny_case_delivers_everything_and_validates() -> None:
    problem = tiny_case(300.0, horizon_steps=6, data_flow=True, c_sensor_bps=1.0e6)
    plan = MilpPlanner(parts=MilpParts(connectivity_iff=False)).plan(problem, time_limit_s=30.0)
    assert validate_plan(plan, problem) == []
    delivered = sum(c.bits for c in plan.custody if c.to_id == BASE)
    assert delivered == pytest.approx(problem.node("n1").data_bits, rel=1e-6)


def test_milp_objective_matches_the_objective_recomputed_from_its_plan() -> None:
    """HiGHS' objective of each incumbent is at least the objective recomputed from its path
    (finish step and |dv| per axis, :func:`objective_terms`) — a heuristic incumbent's w_acc
    and eta may be slack — and equal to it at the proven optimum, with data flow on."""
    problem = tiny_case(300.0, horizon_steps=6, data_flow=True, c_sensor_bps=1.0e6)
    seen: list[tuple[float, float]] = []
    model = MilpModel(problem, parts=MilpParts(connectivity_iff=False))
    res = model.solve(
        time_limit_s=30.0,
        mip_rel_gap=0.0,
        on_incumbent=lambda s, obj, bound: seen.append((obj, sum(objective_terms(problem, s).values()))),
    )
    assert seen, "HiGHS reported no incumbent"
    for solver, recomputed in seen:
        assert recomputed <= solver + 1e-6, f"recomputed {recomputed} above HiGHS' {solver}"
    assert res.schedule is not None and res.objective is not None
    assert res.gap is not None and res.gap <= 1e-6
    recomputed = sum(objective_terms(problem, res.schedule).values())
    assert recomputed == pytest.approx(res.objective, abs=1e-5)


def test_too_short_horizon_is_infeasible_for_the_milp() -> None:
    problem = tiny_case(horizon_steps=3)
    with pytest.raises(InfeasibleMission):
        MilpPlanner().plan(problem, time_limit_s=20.0)


def test_objective_lower_bound_is_below_the_optimum() -> None:
    problem = tiny_case()
    lb = objective_lower_bound(problem)
    res = MilpModel(problem).solve(time_limit_s=30.0, mip_rel_gap=0.0)
    assert res.objective is not None
    assert 0.0 < lb <= res.objective + 1e-9


def test_decomposition_bound_is_below_the_optimum_and_proves_it_when_refined() -> None:
    problem = tiny_case()
    optimum = min(brute_force_by_leaf(problem).values())
    relaxed = decomposition_bound(problem)
    assert relaxed.lower_bound <= optimum + 1e-6
    assert relaxed.objective is None or relaxed.objective >= optimum - 1e-6
    refined = decomposition_bound(problem, refine_until=time.perf_counter() + 20.0)
    assert refined.lower_bound == pytest.approx(optimum, rel=1e-6, abs=1e-6)
    assert refined.objective == pytest.approx(optimum, rel=1e-6, abs=1e-6)
    assert refined.gap is not None and refined.gap <= 1e-6
    assert refined.schedule is not None
    assert validate_plan(schedule_to_plan(problem, refined.schedule, method="decomposition"), problem) == []


def test_decomposition_bound_holds_for_two_uavs_against_the_proven_milp() -> None:
    problem = tiny_two_uav_case()
    res = MilpModel(problem).solve(time_limit_s=25.0, mip_rel_gap=0.0)
    assert res.objective is not None and res.gap is not None and res.gap <= 1e-6
    got = decomposition_bound(problem, refine_until=time.perf_counter() + 20.0)
    assert got.lower_bound <= res.objective + 1e-6
    # every leaf of the least combination solved exactly: the bound is the optimum without
    # anti-collision, which these paths keep anyway
    assert got.objective is not None and got.objective >= res.objective - 1e-6
    assert got.lower_bound == pytest.approx(res.objective, rel=1e-6, abs=1e-6)


def test_decomposition_bound_with_distinct_home_steps_equals_the_proven_milp(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    # both UAVs would be cheapest home at the horizon's end; only one can be (they would
    # meet in the base's box): with the home steps distinct the refined bound is the optimum
    problem = tiny_staggered_case()
    res = MilpModel(problem).solve(time_limit_s=25.0, mip_rel_gap=0.0)
    assert res.objective is not None and res.gap is not None and res.gap <= 1e-6
    assert res.schedule is not None
    assert len({u.finish_step for u in res.schedule.uavs}) == 2
    assert optimality.distinct_finishes(problem)
    got = decomposition_bound(problem, refine_until=time.perf_counter() + 20.0)
    assert got.lower_bound == pytest.approx(res.objective, rel=1e-6, abs=1e-6)
    assert got.objective == pytest.approx(res.objective, rel=1e-6, abs=1e-6)
    assert got.schedule is not None
    assert validate_plan(schedule_to_plan(problem, got.schedule, method="decomposition"), problem) == []
    # without the distinct home steps the same refinement stays well below the optimum
    monkeypatch.setattr(optimality, "distinct_finishes", lambda _problem: False)
    loose = decomposition_bound(problem, refine_until=time.perf_counter() + 20.0)
    assert loose.lower_bound < res.objective - 10.0


def test_moving_nodes_are_refused_by_the_decomposition_bound() -> None:
    problem = tiny_case()
    moving = replace(problem, nodes=(replace(problem.nodes[0], vel_ned_m_s=(1.0, 0.0, 0.0)),))
    with pytest.raises(BoundNotApplicable, match="moving nodes"):
        decomposition_bound(moving)
