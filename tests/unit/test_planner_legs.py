"""Leg bounds (least turning within a leg) and the leg cuts of the decomposition bound: every
leaf's bound with the cuts stays below the brute-force optimum of that leaf, and the cuts do
raise some leaf's bound (a leg with more time than it needs must turn); so does the bound
with the speed sectors integer at the stops (the UAV turns at v_min or more there)."""

from __future__ import annotations

import itertools
from collections.abc import Iterator

import numpy as np
import pytest

from ground_station.planning.legs import LegBounds
from ground_station.planning.optimality import leg_costs
from ground_station.planning.problem import PlanningProblem
from ground_station.planning.timing import UavTimingModel
from tests.unit._planner_cases import brute_force_by_leaf, tiny_case


def _flyable_leaves(
    problem: PlanningProblem, legs: LegBounds
) -> Iterator[tuple[int, int, float, UavTimingModel, list[float]]]:
    """Per leaf (visit step, home step) of the one-node case that brute force can fly: its
    optimum acceleration, its timing model and its leg costs."""
    gamma = problem.params.gamma_finish
    n_steps = problem.params.horizon_steps
    for (visit, home), obj in brute_force_by_leaf(problem).items():
        model = UavTimingModel(problem, "u1", ("n1",), (visit,), home, slack_steps=0, later_steps=n_steps)
        yield visit, home, obj - gamma * home, model, leg_costs(problem, legs, model, (visit,), home)


def test_leg_cuts_stay_below_brute_force_for_every_leaf_and_raise_some() -> None:
    # a node 200 m north: flown in one step (190 m) it is a straight leg; given more steps
    # the UAV cannot slow below 18 m/s and must turn to waste the distance
    problem = tiny_case(200.0)
    legs = LegBounds(problem)
    n_steps = problem.params.horizon_steps
    raised = 0
    flyable = set()
    for visit, home, acc, model, costs in _flyable_leaves(problem, legs):
        flyable.add((visit, home))
        relaxed = model.evaluate_bound((visit,), home)
        assert relaxed is not None, f"visit {visit}, home {home}: flyable, yet the LP found no path"
        with_legs = model.bound_with_legs((visit,), home, costs)
        assert with_legs is not None
        assert with_legs <= acc + 1e-6, f"visit {visit}, home {home}: leg cuts {with_legs} > optimum {acc}"
        assert with_legs >= relaxed[0] - 1e-6
        raised += with_legs > relaxed[0] + 1e-3
    assert raised > 0, "no leaf's bound was raised by the leg cuts: the test checks nothing"
    # a leaf that cannot be flown has no brute-force path; its legs say so
    for visit, home in itertools.product(range(1, n_steps + 1), repeat=2):
        if home >= visit and (visit, home) not in flyable:
            model = UavTimingModel(problem, "u1", ("n1",), (visit,), home, slack_steps=0, later_steps=n_steps)
            costs = leg_costs(problem, legs, model, (visit,), home)
            assert (
                model.evaluate_bound((visit,), home) is None
                or any(np.isinf(costs))
                or (model.bound_with_legs((visit,), home, costs) is None)
            )


def test_turn_bound_stays_below_brute_force_for_every_leaf_and_raises_some() -> None:
    # sectors integer at the stops: at least the leg-cut bound, at most the leaf's optimum,
    # and above the leg cuts where the UAV turns at a node it reaches with time to spare
    problem = tiny_case(200.0)
    raised = 0
    for visit, home, acc, model, costs in _flyable_leaves(problem, LegBounds(problem)):
        with_legs = model.bound_with_legs((visit,), home, costs)
        turned = model.turn_bound((visit,), home, 10.0, costs)
        assert with_legs is not None and turned is not None
        assert with_legs - 1e-6 <= turned <= acc + 1e-6, f"visit {visit}, home {home}: {turned} vs {acc}"
        raised += turned > with_legs + 1.0
    assert raised > 0, "no leaf's bound was raised by the integer sectors at the stops"


def test_leg_bound_is_zero_when_straight_and_infinite_when_out_of_reach() -> None:
    problem = tiny_case(200.0)
    legs = LegBounds(problem)
    a = (np.array([0.0, 0.0]), 0.0)
    near = (np.array([380.0, 0.0]), 10.0)  # two steps at 19 m/s, straight north
    far = (np.array([1000.0, 0.0]), 10.0)
    assert legs.bound("a", a, "near", near, 2, holds_after=False) == pytest.approx(0.0, abs=1e-6)
    assert legs.bound("a", a, "far", far, 2, holds_after=False) == float("inf")
    # holding station after the leg: the deceleration from >= 18 m/s to 0 along one axis, r = 2
    assert legs.bound("a", a, "near", near, 2, holds_after=True) >= 2.0 * 18.0 * 0.98 - 1e-6
