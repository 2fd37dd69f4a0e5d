"""The independent plan validator catches each kind of broken plan."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Any

import pytest

from ground_station.planning import (
    FastPlanner,
    PlanningProblem,
    load_problem,
    make_problem,
    validate_plan,
    with_params,
)
from protocol.plan import CustodyKind, CustodyStep, PathSample, Plan
from tests.unit._planner_cases import buffer_of_two_case

SCENARIOS = Path(__file__).resolve().parents[2] / "scenarios"


@pytest.fixture(scope="module")
def thesis() -> tuple[PlanningProblem, Plan]:
    problem = load_problem(SCENARIOS / "thesis_static.toml")
    return problem, FastPlanner().plan(problem)


def _replace_uav(plan: Plan, k: int, **changes: Any) -> Plan:
    uavs = list(plan.uavs)
    uavs[k] = replace(uavs[k], **changes)
    return replace(plan, uavs=tuple(uavs))


def _constraints(plan: Plan, problem: PlanningProblem, **kw: Any) -> set[str]:
    return {v.constraint for v in validate_plan(plan, problem, **kw)}


def test_valid_plan_has_no_violation(thesis: tuple[PlanningProblem, Plan]) -> None:
    problem, plan = thesis
    assert validate_plan(plan, problem) == []


def test_speed_outside_the_band_is_caught(thesis: tuple[PlanningProblem, Plan]) -> None:
    problem, plan = thesis
    path = list(plan.uavs[0].path)
    s = path[3]
    path[3] = PathSample(
        t_s=s.t_s,
        pos_ned_m=(s.pos_ned_m[0] + 60.0, s.pos_ned_m[1], s.pos_ned_m[2]),
        vel_ned_m_s=s.vel_ned_m_s,
    )
    assert "speed" in _constraints(_replace_uav(plan, 0, path=tuple(path)), problem)


def test_leaving_the_flight_box_is_caught(thesis: tuple[PlanningProblem, Plan]) -> None:
    problem, plan = thesis
    small = replace(problem, area_hi_ned_m=(500.0, 1500.0, -50.0))
    assert "flight_box" in _constraints(plan, small)


def test_missed_visit_and_double_visit_are_caught(thesis: tuple[PlanningProblem, Plan]) -> None:
    problem, plan = thesis
    moved = replace(
        problem,
        nodes=tuple(
            replace(n, pos_ned_m=(n.pos_ned_m[0] + 50.0, n.pos_ned_m[1], n.pos_ned_m[2]))
            if n.node_id == "n1"
            else n
            for n in problem.nodes
        ),
    )
    assert "visit" in _constraints(plan, moved)
    twice = _replace_uav(plan, 1, tokens=plan.uavs[1].tokens + plan.uavs[1].tokens[2:3])
    assert "assignment" in _constraints(twice, problem)


def test_not_home_and_past_horizon_are_caught(thesis: tuple[PlanningProblem, Plan]) -> None:
    problem, plan = thesis
    assert "home" in _constraints(_replace_uav(plan, 0, path=plan.uavs[0].path[:-3]), problem)
    short = with_params(problem, horizon_steps=20)
    assert "horizon" in _constraints(plan, short)


def test_battery_reserve_breach_is_caught(thesis: tuple[PlanningProblem, Plan]) -> None:
    problem, plan = thesis
    weak = replace(problem, uavs=tuple(replace(u, battery_propulsion_j=90.0e3) for u in problem.uavs))
    assert "battery" in _constraints(plan, weak)


def test_anti_collision_is_caught() -> None:
    problem = make_problem(
        nodes={"a": (800.0, 0.0, -100.0), "b": (800.0, 300.0, -100.0)},
        uavs={"u1": (-60.0, 0.0, -100.0), "u2": (-60.0, 80.0, -100.0)},
    )
    plan = FastPlanner().plan(problem)
    assert "anti_collision" not in _constraints(plan, problem)
    # u2 shadows u1 20 m to the east
    shadow = tuple(
        replace(s, pos_ned_m=(s.pos_ned_m[0], s.pos_ned_m[1] + 20.0, s.pos_ned_m[2]))
        for s in plan.uav("u1").path
    )
    k = [u.uav_id for u in plan.uavs].index("u2")
    bad = _replace_uav(plan, k, path=shadow)
    assert "anti_collision" in _constraints(bad, problem)
    assert "anti_collision" not in _constraints(bad, problem, anti_collision=False)


def test_custody_errors_are_caught() -> None:
    problem = buffer_of_two_case()
    plan = FastPlanner().plan(problem)
    assert validate_plan(plan, problem) == []
    # the base sends data: it is the only sink
    bad = replace(
        plan,
        custody=(
            *plan.custody,
            CustodyStep(
                kind=CustodyKind.RELAY,
                message_id="msg-a",
                node_id="a",
                from_id="base",
                to_id="u1",
                start_s=100.0,
                end_s=105.0,
                bits=1.0e6,
            ),
        ),
    )
    assert "custody" in _constraints(bad, problem)
    # a delivery dropped: not everything reaches the base, and bits are not conserved
    delivers = [c for c in plan.custody if c.kind == CustodyKind.DELIVER]
    dropped = replace(plan, custody=tuple(c for c in plan.custody if c is not delivers[-1]))
    assert "delivery" in _constraints(dropped, problem)
    # a delivery far from the base: out of radio range
    far = replace(
        plan,
        custody=tuple(
            replace(c, start_s=plan.uav("u1").path[6].t_s) if c is delivers[0] else c for c in plan.custody
        ),
    )
    assert "connectivity" in _constraints(far, problem)
    # a smaller buffer than planned
    tiny = replace(problem, uavs=(replace(problem.uavs[0], buffer_bits=10.0e6),))
    assert "buffer" in _constraints(plan, tiny)
