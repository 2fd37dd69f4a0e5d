"""The MILP and the fast planner agree on feasibility on small cases (horizon, battery, buffer).

Cases sit away from the visit-box margin the two may use differently (the fast planner cuts
90 % of a visit box, the MILP all of it), and the precheck passes on each, so it is the
planners themselves that decide.
"""

from __future__ import annotations

from dataclasses import replace

import pytest

from ground_station.planning import (
    FastPlanner,
    InfeasibleMission,
    MilpParts,
    MilpPlanner,
    PlanningProblem,
    make_problem,
    precheck,
    validate_plan,
)
from tests.unit._planner_cases import tiny_case


def _battery(usable_j: float) -> PlanningProblem:
    # >= 4 steps at >= alpha * v_min: at least 706 m of flight, about 760 m at the band's top
    p = tiny_case(300.0, d_vel=8)
    u = p.uavs[0]
    cap = usable_j / (1.0 - u.battery_reserve_01)
    return replace(p, uavs=(replace(u, battery_propulsion_j=cap, capacity_propulsion_j=cap),))


def _buffer(horizon_steps: int) -> PlanningProblem:
    # two nodes close together, a buffer of one message and a short radio range: a delivery
    # pass over the base between them (about 1050 m of flight instead of 630 m)
    return make_problem(
        nodes={"n1": (250.0, 0.0, -100.0), "n2": (250.0, 100.0, -100.0)},
        uavs={"u1": (-10.0, 0.0, -100.0)},
        uav_changes={"buffer_bits": 10.0e6},
        dt_s=10.0,
        horizon_steps=horizon_steps,
        d_vel=4,
        d_con=4,
        data_flow=True,
        c_sensor_bps=1.0e6,
        r_con_m=20.0,
    )


CASES = [
    ("near node", tiny_case(300.0), True),
    ("node at 370 m", tiny_case(370.0), True),
    ("node beyond the horizon", tiny_case(400.0), False),
    ("node far beyond the horizon", tiny_case(415.0), False),
    ("battery enough", _battery(5.0 * 1000.0), True),
    ("battery short", _battery(5.0 * 650.0), False),
    ("buffer, time for a delivery pass", _buffer(8), True),
    ("buffer, no time for a delivery pass", _buffer(4), False),
]


@pytest.mark.parametrize(("name", "problem", "feasible"), CASES, ids=[c[0] for c in CASES])
def test_milp_and_fast_planner_agree(name: str, problem: PlanningProblem, feasible: bool) -> None:
    precheck(problem)  # the planners decide, not the precheck
    verdicts = {}
    # a feasibility verdict: the MILP may stop at its first plan
    for planner in (FastPlanner(), MilpPlanner(parts=MilpParts(connectivity_iff=False), mip_rel_gap=1.0)):
        try:
            plan = planner.plan(problem, time_limit_s=30.0)
        except InfeasibleMission:
            verdicts[planner.method] = False
        else:
            assert validate_plan(plan, problem) == [], planner.method
            verdicts[planner.method] = True
    assert verdicts == {"fast": feasible, "milp": feasible}
