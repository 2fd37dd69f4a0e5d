"""Holding points (ground_station.uplink.holding): where UAVs done with their missions circle.

The guarantee is geometric, so it is checked by brute force on the points the rule gives, for
fleets of 2 to 6 UAVs coming home on random bearings (seeded): no two holding circles (the
loiter radius around each point) come within the anti-collision box's horizontal diagonal,
plus margin, of each other, nor of any other UAV's way home (straight in from 1500 m out to the
base) or way out (from the base to its own point).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from ground_station.planning.fast import FastPlanner
from ground_station.planning.problem import problem_from_scenario
from ground_station.uplink.holding import HoldingRule, holding_loiter_radius_m
from protocol.mission import TimedWaypoint, timed_waypoints
from protocol.plan import Plan
from protocol.scenario import load_scenario

SCENARIO = Path(__file__).resolve().parents[2] / "scenarios" / "thesis_static.toml"
RULE = HoldingRule(base_ned_m=(0.0, 0.0, -100.0), loiter_radius_m=80.0, box_diagonal_m=math.hypot(50.0, 50.0),
                   north_m=(-3000.0, 3000.0), east_m=(-3000.0, 3000.0), at_base_m=17.3, cruise_m_s=19.0)
CLEAR_M = RULE.loiter_radius_m + RULE.box_diagonal_m + RULE.margin_m  # centre to any other track


def _to_segment_m(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    t = float(np.clip(np.dot(p - a, b - a) / np.dot(b - a, b - a), 0.0, 1.0))
    return float(np.linalg.norm(p - (a + t * (b - a))))


@pytest.mark.parametrize("n_uavs", [2, 3, 4, 5, 6])
def test_holding_circles_clear_each_other_and_every_other_way_home_and_out(n_uavs: int) -> None:
    rng = np.random.default_rng(n_uavs)
    base = np.zeros(2)
    for trial in range(40):
        bearings = rng.uniform(-math.pi, math.pi, n_uavs)
        if trial % 4 == 0:
            bearings[:] = bearings[0]  # everyone home from the same side
        ids = [f"uav{k}" for k in range(n_uavs)]
        points = RULE.points_for(dict(zip(ids, bearings, strict=True)))
        assert sorted(points) == ids
        centre = {u: np.array(points[u][:2]) for u in ids}
        assert all(points[u][2] == RULE.base_ned_m[2] for u in ids)
        for i, a in enumerate(ids):
            for b in ids[i + 1:]:
                gap_m = float(np.linalg.norm(centre[a] - centre[b])) - 2.0 * RULE.loiter_radius_m
                assert gap_m >= RULE.box_diagonal_m + RULE.margin_m - 1e-6, (bearings, a, b)
        for k, uav in enumerate(ids):
            home_from = 1500.0 * np.array([math.cos(bearings[k]), math.sin(bearings[k])])
            for other in ids:
                if other == uav:
                    continue
                way_home_m = _to_segment_m(centre[other], home_from, base)
                way_out_m = _to_segment_m(centre[other], base, centre[uav])
                assert min(way_home_m, way_out_m) >= CLEAR_M - 1e-6, (bearings, uav, other)


def test_two_uavs_hold_on_their_own_sides_when_they_come_home_from_opposite_ones() -> None:
    points = RULE.points_for({"uav1": 0.0, "uav2": math.pi})
    assert points["uav1"][0] > 150.0 and abs(points["uav1"][1]) < 1.0
    assert points["uav2"][0] < -150.0 and abs(points["uav2"][1]) < 1.0


def test_one_uav_or_a_ring_outside_the_area_gets_no_holding_point() -> None:
    assert RULE.points_for({"uav1": 0.3}) == {}
    tight = HoldingRule(base_ned_m=(0.0, 0.0, -100.0), loiter_radius_m=80.0, box_diagonal_m=70.7,
                        north_m=(-3000.0, 3000.0), east_m=(-100.0, 3000.0), at_base_m=17.3, cruise_m_s=19.0)
    # both home from the north: one holds east, one west, 161 m out, west of the area's -100 m
    assert tight.points_for({"uav1": 0.0, "uav2": 0.0}) == {}


def test_the_thesis_missions_end_with_the_leg_from_the_base_to_the_holding_point() -> None:
    """Each UAV of the thesis plan: its waypoints end at the base, then its holding point, timed
    at the last leg's speed; its stay at the base goes (it waits at the holding point)."""
    sc = load_scenario(SCENARIO)
    plan: Plan = FastPlanner().plan(problem_from_scenario(sc), time_limit_s=0.5)
    rule = HoldingRule.of(sc, loiter_radius_m=80.0)
    points = rule.points(plan)
    assert sorted(points) == ["uav1", "uav2"]
    for up in plan.uavs:
        before = timed_waypoints(up)
        after = rule.extend(before, plan, up.uav_id)
        base_wp, hold_wp = after[-2], after[-1]
        assert len(after) == len(before) + 1 and after[:-2] == before[:-1]
        assert base_wp.pos_ned_m == before[-1].pos_ned_m and before[-1].hold_s > 0.0 and base_wp.hold_s == 0.0
        assert hold_wp.pos_ned_m == points[up.uav_id] and hold_wp.speed_m_s == before[-1].speed_m_s
        assert before[-1].speed_m_s is not None
        leg_s = math.dist(base_wp.pos_ned_m, hold_wp.pos_ned_m) / before[-1].speed_m_s
        assert hold_wp.arrival_s == pytest.approx(base_wp.arrival_s + leg_s)
    # Waypoints that do not end at the base (a plan cut short) are left as they are.
    away = [TimedWaypoint(pos_ned_m=(500.0, 0.0, -100.0), arrival_s=30.0, speed_m_s=18.0)]
    assert rule.extend(away, plan, "uav1") == away


def test_a_uav_planned_at_the_base_already_goes_on_to_its_holding_point() -> None:
    """A plan made when uav2 is home already has it stay at the base: one waypoint, no leg, so no
    leg speed. It still goes on to its holding point, at the planner's top speed: circling the
    base, it would sit in the way of uav1 coming home (thesis 8.3, where uav2 is home 100 s
    before uav1)."""
    sc = load_scenario(SCENARIO)
    plan: Plan = FastPlanner().plan(problem_from_scenario(sc), time_limit_s=0.5)
    rule = HoldingRule.of(sc, loiter_radius_m=80.0)
    at_base = [TimedWaypoint(pos_ned_m=(5.0, -2.0, -100.0), arrival_s=143.0, hold_s=85.0)]
    base_wp, hold_wp = rule.extend(at_base, plan, "uav2")
    assert base_wp == TimedWaypoint(pos_ned_m=(5.0, -2.0, -100.0), arrival_s=143.0, hold_s=0.0)
    assert hold_wp.pos_ned_m == rule.points(plan)["uav2"] and hold_wp.speed_m_s == sc.planner.v_max_m_s
    leg_s = math.dist(base_wp.pos_ned_m, hold_wp.pos_ned_m) / sc.planner.v_max_m_s
    assert hold_wp.arrival_s == pytest.approx(143.0 + leg_s)


def test_in_wind_the_holding_circle_is_one_the_autopilot_can_hold() -> None:
    """Still air keeps the autopilots' 80 m circle. In the thesis' 5 m/s wind (the thesis_wind
    scenario) the circle grows until the bank the downwind side needs at the planner's top
    airspeed is within the autopilot's 30 deg limit with room to spare; the 80 m circle needed
    34 deg, more than the autopilot has, and its UAV drifted downwind across the base."""
    still = load_scenario(SCENARIO)
    assert holding_loiter_radius_m(still) == 80.0
    windy = load_scenario(SCENARIO.with_name("thesis_wind.toml"))
    ground_m_s = windy.planner.v_max_m_s + math.hypot(*windy.wind.steady_ned_m_s[:2])

    def bank_deg(radius_m: float) -> float:
        return math.degrees(math.atan(ground_m_s**2 / (9.80665 * radius_m)))

    radius_m = holding_loiter_radius_m(windy)
    assert bank_deg(80.0) > 30.0 and bank_deg(radius_m) <= 25.0
    # The ring is sized for the larger circle: the circles still clear the base by the box's diagonal.
    rule = HoldingRule.of(windy, loiter_radius_m=radius_m)
    points = rule.points_for({"uav1": 0.0, "uav2": math.pi})
    for point in points.values():
        assert math.dist(point[:2], windy.base.pos_ned_m[:2]) - radius_m >= rule.box_diagonal_m
