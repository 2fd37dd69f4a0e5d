"""The fast temporal planner: valid plans on the thesis scenarios, buffers, moving nodes, goals."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from ground_station.planning import FastPlanner, InfeasibleMission, load_problem, make_problem, validate_plan
from ground_station.planning.fast import first_conflict, ground_uav
from ground_station.planning.schedule import BASE, UavSchedule
from protocol.plan import CustodyKind, Predicate, plan_from_json, plan_to_json
from tests.unit._planner_cases import buffer_of_two_case

SCENARIOS = Path(__file__).resolve().parents[2] / "scenarios"


@pytest.mark.parametrize(
    "name",
    ["thesis_static", "thesis_wind", "thesis_moving_two", "thesis_moving_four", "thesis_milp_dataflow"],
)
def test_fast_plans_on_thesis_scenarios_pass_the_validator(name: str) -> None:
    problem = load_problem(SCENARIOS / f"{name}.toml")
    plan = FastPlanner().plan(problem)
    assert validate_plan(plan, problem) == []
    visited = sorted(n for u in plan.uavs for n in u.visits)
    assert visited == sorted(n.node_id for n in problem.nodes)
    assert plan.gap is None  # the fast planner proves nothing


def test_plan_format_tokens_path_resources_and_json_round_trip() -> None:
    problem = load_problem(SCENARIOS / "thesis_static.toml")
    plan = FastPlanner().plan(problem)
    for up in plan.uavs:
        preds = [t.predicate for t in up.tokens]
        assert preds[0] == Predicate.AT and preds[-1] == Predicate.AT
        assert up.tokens[-1].target_id == BASE and up.tokens[-1].end_s == problem.horizon_end_s
        # At and Going alternate after the start token, and Going tokens chain in time
        for a, b in zip(up.tokens[1:], up.tokens[2:], strict=False):
            assert a.predicate != b.predicate
            assert a.end_s == pytest.approx(b.start_s)
        assert (
            len(up.path)
            == len(up.battery_propulsion_j)
            == len(up.buffer_bits)
            == len(up.battery_transceiver_j)
        )
        dts = np.diff([s.t_s for s in up.path])
        assert np.allclose(dts, problem.params.dt_s)
        assert np.all(np.diff(up.battery_propulsion_j) <= 0)
    collects = [c for c in plan.custody if c.kind == CustodyKind.COLLECT]
    delivers = [c for c in plan.custody if c.kind == CustodyKind.DELIVER]
    assert {c.node_id for c in collects} == {n.node_id for n in problem.nodes}
    assert sum(c.bits for c in delivers) == pytest.approx(sum(n.data_bits for n in problem.nodes))
    assert set(plan.objective) == {"finish", "acceleration"}
    assert plan.objective_total == pytest.approx(sum(plan.objective.values()))
    assert plan_from_json(plan_to_json(plan)) == plan


def test_buffer_of_two_messages_forces_a_delivery_pass() -> None:
    # one UAV, three nodes, buffer of two messages: it must pass the base before the third
    problem = buffer_of_two_case()
    plan = FastPlanner().plan(problem)
    assert validate_plan(plan, problem) == []
    up = plan.uav("u1")
    assert max(up.buffer_bits) <= 20.0e6 + 1e-6
    passes = [t for t in up.tokens if t.predicate == Predicate.AT and t.target_id == BASE]
    assert len(passes) == 2  # a mid-mission delivery pass and home
    early = [c for c in plan.custody if c.kind == CustodyKind.DELIVER and c.start_s < up.finish_s - 30.0]
    assert early, "nothing delivered before the last leg home"


def test_uavs_flying_abreast_are_kept_apart() -> None:
    # side by side, 30 m apart, to nodes 60 m apart: inside the 50 m boxes at every step
    problem = make_problem(
        nodes={"a": (800.0, 0.0, -100.0), "b": (800.0, 60.0, -100.0)},
        uavs={"u1": (-60.0, 0.0, -100.0), "u2": (-60.0, 30.0, -100.0)},
    )
    ungrounded = [ground_uav(problem, "u1", ("a",)), ground_uav(problem, "u2", ("b",))]
    assert all(isinstance(u, UavSchedule) for u in ungrounded)
    scheds = [u for u in ungrounded if isinstance(u, UavSchedule)]
    assert first_conflict(problem, scheds) is not None  # the repair has work to do
    plan, _ = FastPlanner().plan_with_goals(problem, goals={"u1": ("a",), "u2": ("b",)})
    assert plan.uav("u1").visits == ("a",) and plan.uav("u2").visits == ("b",)
    assert validate_plan(plan, problem, anti_collision=True) == []


def test_moving_node_is_intercepted_at_its_predicted_position() -> None:
    problem = make_problem(nodes={"ship": (800.0, -400.0, -100.0)}, uavs={"u1": (-60.0, 0.0, -100.0)})
    ship = replace(problem.nodes[0], vel_ned_m_s=(0.0, 4.0, 0.0))
    problem = replace(problem, nodes=(ship,))
    plan = FastPlanner().plan(problem)
    assert validate_plan(plan, problem) == []
    visit = next(t for t in plan.uav("u1").tokens if t.target_id == "ship")
    predicted = ship.pos_at(visit.start_s)
    assert np.max(np.abs(np.asarray(visit.to_ned_m[:2]) - predicted[:2])) <= problem.params.d_wp_m
    assert abs(predicted[1] - ship.pos_ned_m[1]) > 100.0  # it did move, and was met where it went


def test_rejectable_goals_are_kept_when_feasible_and_rejected_otherwise() -> None:
    problem = load_problem(SCENARIOS / "thesis_static.toml")
    fast = FastPlanner()
    goals: dict[str, tuple[str, ...]] = {"uav1": ("n3", "n1"), "uav2": ("n2", "n4")}  # not its first choice
    plan, rejected = fast.plan_with_goals(problem, goals=goals)
    assert rejected == ()
    assert plan.uav("uav1").visits == ("n3", "n1") and plan.uav("uav2").visits == ("n2", "n4")
    assert FastPlanner().plan(problem).uav("uav1").visits != ("n3", "n1")
    # a goal order that cannot be flown within the horizon is rejected, and a plan still comes
    impossible = {"uav1": ("n2", "n3", "n4", "n1"), "uav2": ()}
    plan, rejected = fast.plan_with_goals(problem, goals=impossible)
    assert set(rejected) == {"n1", "n2", "n3", "n4"}
    assert validate_plan(plan, problem) == []


def test_goals_naming_a_collected_node_drop_it_and_insert_new_ones() -> None:
    problem = load_problem(SCENARIOS / "thesis_static.toml")
    without_n1 = replace(problem, nodes=tuple(n for n in problem.nodes if n.node_id != "n1"))
    plan, rejected = FastPlanner().plan_with_goals(without_n1, goals={"uav1": ("n1", "n3"), "uav2": ("n4",)})
    assert rejected == ()
    assert sorted(v for u in plan.uavs for v in u.visits) == ["n2", "n3", "n4"]
    assert plan.uav("uav1").visits[0] == "n3"


def test_node_out_of_reach_in_the_horizon_is_a_clear_error() -> None:
    problem = make_problem(
        nodes={"far": (1400.0, 1400.0, -100.0)}, uavs={"u1": (0.0, 0.0, -100.0)}, horizon_steps=20
    )
    with pytest.raises(InfeasibleMission) as err:
        FastPlanner().plan(problem)
    assert err.value.constraint == "horizon" and err.value.node_id == "far"
    assert "far" in str(err.value) and "horizon" in str(err.value)


def test_not_enough_battery_names_the_uav() -> None:
    problem = make_problem(
        nodes={"n": (300.0, 0.0, -100.0)},
        uavs={"u1": (-1000.0, 0.0, -100.0)},
        uav_changes={"battery_propulsion_j": 5000.0, "capacity_propulsion_j": 5000.0},
    )
    with pytest.raises(InfeasibleMission) as err:
        FastPlanner().plan(problem)
    assert err.value.constraint == "battery" and err.value.uav_id == "u1"


def test_two_uavs_never_reach_the_base_at_the_same_step() -> None:
    """Mirror-image routes bring both UAVs home at the same step, from two sides to one point: the
    fast planner holds one back a step (the thesis model lets a UAV at home go, 5.24; a real one
    is only recovered after it got there)."""
    problem = make_problem(nodes={"a": (600.0, 300.0, -100.0), "b": (600.0, -300.0, -100.0)},
                           uavs={"u1": (-60.0, 60.0, -100.0), "u2": (-60.0, -60.0, -100.0)})
    plan = FastPlanner().plan(problem, time_limit_s=1.0)
    finishes = sorted(u.finish_s for u in plan.uavs)
    assert finishes[1] - finishes[0] >= problem.params.dt_s
    assert validate_plan(plan, problem) == []
