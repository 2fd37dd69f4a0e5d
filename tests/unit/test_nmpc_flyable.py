"""The crude plan refined into a flyable timed reference: turn radius, node times, holds, entry."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from companion.nmpc.evaluation import cross_track_to_polyline_m, legs_plan
from companion.nmpc.flyable import (
    EntryState,
    RefineError,
    RefineSettings,
    TimedWaypoint,
    refine_plan,
    refine_waypoints,
)
from protocol.plan import NavToken, Predicate
from protocol.units import GRAVITY_M_S2

BOX = [(0.0, 0.0, -100.0), (400.0, 0.0, -100.0), (400.0, 400.0, -100.0), (0.0, 400.0, -110.0)]


def _lateral_acc(ref: object, t_s: np.ndarray) -> np.ndarray:
    """|a x v| / |v| of the sampled reference: the acceleration normal to the path (N-E)."""
    _, v = ref.sample(t_s)  # type: ignore[attr-defined]
    acc = np.gradient(v, t_s, axis=0)
    cross = np.abs(v[:, 0] * acc[:, 1] - v[:, 1] * acc[:, 0])
    return np.asarray(cross / np.maximum(np.hypot(v[:, 0], v[:, 1]), 1e-9))


def test_box_corners_are_filleted_within_the_turn_radius_and_nodes_passed_over_on_time() -> None:
    settings = RefineSettings()
    plan = legs_plan("u1", BOX, 18.0)
    ref = refine_plan(plan.tokens, settings)
    arrivals = [tk.end_s for tk in plan.tokens if tk.predicate == Predicate.GOING]
    assert [p.t_s for p in ref.passages] == pytest.approx(arrivals)
    t = np.arange(0.0, plan.finish_s, 0.01)
    pos, vel = ref.sample(t)
    speeds = ref.speeds_m_s
    # Continuous, and the velocity is the derivative of the position.
    assert np.max(np.linalg.norm(np.diff(pos, axis=0), axis=1)) < 0.01 * 1.01 * speeds.max()
    assert np.max(np.abs(np.gradient(pos, t, axis=0)[5:-5] - vel[5:-5])) < 0.3
    # Turns flown at the design bank at most (speed jumps at the node knots are tangential).
    bank_max = math.atan(float(np.max(_lateral_acc(ref, t)[2:-2])) / GRAVITY_M_S2)
    assert bank_max <= settings.bank_rad + math.radians(1.0)
    # The fillets pass over the nodes: the path is a little longer than the crude one, never slower.
    assert speeds.min() >= 18.0 - 1e-9 and speeds.max() < 19.0
    for passage, r, node in zip(ref.passages[:-1], ref.radii_m, BOX[1:], strict=False):
        assert r == pytest.approx(settings.turn_radius_m(18.0), rel=0.1)
        assert passage.miss_m < 0.5
        at = ref.sample(np.array([passage.t_s]))[0][0]
        assert math.dist(at[:2], node[:2]) < 0.5
    # The last node (no turn) is reached exactly, at its height.
    end = ref.sample(np.array([arrivals[-1]]))[0][0]
    assert end == pytest.approx(np.array(BOX[-1]), abs=1e-6)
    # Off the raw polyline only about the corners, by well under a turn radius.
    assert np.max(cross_track_to_polyline_m(pos, np.array(BOX))) < 0.4 * min(ref.radii_m)


@pytest.mark.parametrize("turn_deg", [128.0, 150.0, 165.0])
def test_sharp_corners_pass_over_the_node_without_slowing_the_reference(turn_deg: float) -> None:
    """Crude plans turn 120-170 deg at nodes: a fillet about the node would pass it 100-250 m
    inside (the edge of radio range) and fly the leg slower than planned."""
    out = math.radians(180.0 - turn_deg)
    corner = (1000.0, 0.0, -100.0)
    after = (corner[0] - 900.0 * math.cos(out), 900.0 * math.sin(out), -100.0)
    plan = legs_plan("u1", [(0.0, 0.0, -100.0), corner, after], 18.0)
    ref = refine_plan(plan.tokens, RefineSettings())
    node = ref.passages[0]
    assert node.miss_m < 1.0
    assert math.dist(ref.sample(np.array([node.t_s]))[0][0][:2], corner[:2]) < 1.0
    assert ref.speeds_m_s.min() >= 18.0 - 1e-9  # every leg at the plan's speed or faster
    assert ref.speeds_m_s.max() < 1.2 * 18.0


def test_fillets_shrink_on_short_legs_without_overlapping() -> None:
    zigzag = [(0.0, 0.0, -100.0), (300.0, 0.0, -100.0), (300.0, 60.0, -100.0), (600.0, 60.0, -100.0)]
    ref = refine_plan(legs_plan("u1", zigzag, 18.0).tokens, RefineSettings(max_leg_fraction=0.45))
    # Tangent length R tan(45 deg) held to 45 % of the 60 m leg (a little longer with the corners
    # moved out over the nodes).
    assert ref.radii_m[0] == pytest.approx(27.0, rel=0.05) and ref.radii_m[1] == pytest.approx(27.0, rel=0.05)
    assert max(p.miss_m for p in ref.passages) < 0.5
    pos = ref.path_points(0.5)
    assert np.max(cross_track_to_polyline_m(pos, np.array(zigzag))) < 0.5 * 27.0


def test_a_long_hold_is_flown_as_loops_through_the_node() -> None:
    settings = RefineSettings()
    wps = [TimedWaypoint(pos_ned_m=(500.0, 0.0, -100.0), arrival_s=25.0, hold_s=60.0),
           TimedWaypoint(pos_ned_m=(500.0, 500.0, -100.0), arrival_s=115.0)]
    ref = refine_waypoints((0.0, 0.0, -100.0), 0.0, wps, settings)
    node = ref.passages[0]
    at_end_of_hold = ref.sample(np.array([85.0]))[0][0]
    assert math.dist(at_end_of_hold, node.pos_ned_m) < 1e-6  # back at the node when the hold ends
    t = np.arange(25.0, 85.0, 0.1)
    pos, vel = ref.sample(t)
    # Whole loops of a radius between one and two turn radii (here one loop of about 1.9 R).
    assert np.max(np.linalg.norm(pos[:, :2] - np.array(node.pos_ned_m[:2]), axis=1)) < 4.0 * ref.radii_m[0]
    speed = np.hypot(vel[:, 0], vel[:, 1])
    assert np.all(np.abs(speed - 20.0) < 1.0)  # the hold flown at the leg's speed, not stopped
    assert ref.sample(np.array([115.0]))[0][0] == pytest.approx(np.array([500.0, 500.0, -100.0]), abs=1e-6)


def test_entry_turn_starts_at_the_uav_on_its_course_and_keeps_the_first_arrival() -> None:
    plan = legs_plan("u1", [(0.0, 0.0, -100.0), (800.0, 0.0, -100.0), (800.0, 400.0, -100.0)], 18.0)
    first_arrival = plan.tokens[0].end_s
    entry = EntryState(t_s=0.5, pos_ned_m=(20.0, 20.0, -100.0), vel_ned_m_s=(0.0, -19.0, 0.0))  # westbound
    ref = refine_plan(plan.tokens, RefineSettings(), entry)
    p0, v0 = ref.sample(np.array([0.5]))
    assert p0[0] == pytest.approx(np.array(entry.pos_ned_m))
    assert v0[0, 1] == pytest.approx(-19.0, rel=1e-6) and abs(v0[0, 0]) < 1e-6  # the UAV's course, speed
    assert ref.passages[0].t_s == pytest.approx(first_arrival)
    t = np.arange(0.5, first_arrival, 0.01)
    bank_max = math.atan(float(np.max(_lateral_acc(ref, t)[2:-2])) / GRAVITY_M_S2)
    assert bank_max <= RefineSettings().bank_rad + math.radians(1.0)
    # Entering after the first arrival: the path starts towards the next waypoint still ahead.
    late = EntryState(t_s=first_arrival + 2.0, pos_ned_m=(820.0, 40.0, -100.0), vel_ned_m_s=(0.0, 18.0, 0.0))
    assert refine_plan(plan.tokens, RefineSettings(), late).passages[0].index == 1


def test_bad_plans_are_refused_naming_the_field() -> None:
    with pytest.raises(RefineError, match="Going"):
        refine_plan([NavToken(predicate=Predicate.AT, start_s=0.0, end_s=5.0, from_ned_m=(0.0, 0.0, 0.0),
                              to_ned_m=(0.0, 0.0, 0.0))])
    wps = [TimedWaypoint(pos_ned_m=(100.0, 0.0, 0.0), arrival_s=10.0),
           TimedWaypoint(pos_ned_m=(200.0, 0.0, 0.0), arrival_s=9.0)]
    with pytest.raises(RefineError, match=r"waypoints\[1\].arrival_s"):
        refine_waypoints((0.0, 0.0, 0.0), 0.0, wps)
    with pytest.raises(RefineError, match="non-finite"):
        refine_waypoints((0.0, 0.0, 0.0), 0.0, [TimedWaypoint(pos_ned_m=(math.nan, 0.0, 0.0), arrival_s=5.0)])


def test_slack_on_the_first_leg_is_flown_as_a_loop_at_cruise_speed() -> None:
    """60 s for a 400 m first leg (the rest of the plan at 18 m/s): a loop at the start, not a crawl."""
    wps = [TimedWaypoint(pos_ned_m=(400.0, 0.0, -100.0), arrival_s=60.0),
           TimedWaypoint(pos_ned_m=(400.0, 400.0, -100.0), arrival_s=82.2),
           TimedWaypoint(pos_ned_m=(0.0, 400.0, -100.0), arrival_s=104.4)]
    ref = refine_waypoints((0.0, 0.0, -100.0), 0.0, wps, RefineSettings(), start_course_rad=0.0,
                           start_speed_m_s=18.0)
    assert ref.passages[0].t_s == pytest.approx(60.0)
    t = np.arange(0.0, 60.0, 0.1)
    pos, vel = ref.sample(t)
    speed = np.hypot(vel[:, 0], vel[:, 1])
    assert np.all(np.abs(speed - 18.0) < 0.5)
    assert np.min(pos[len(t) // 4:len(t) // 2, 0]) < -50.0  # the loop goes back behind the start
    bank_max = math.atan(float(np.max(_lateral_acc(ref, t)[2:-2])) / GRAVITY_M_S2)
    assert bank_max <= RefineSettings().bank_rad + math.radians(1.0)


def test_a_first_waypoint_behind_the_uav_due_too_soon_is_flown_late_at_bounded_speed_over_the_node() -> None:
    """A plan made for where the UAV was seconds ago (a slow link): its first waypoint, a node with a
    near-U-turn after it, lies 420 m behind the UAV and is due in 9 s (47 m/s). The reference is
    timed no faster than ``max_speed_fraction`` of the fastest later leg, every node is still
    passed over, and the rest of the plan keeps its speeds, later by the time the first leg needed."""
    wps = [TimedWaypoint(pos_ned_m=(-150.0, 250.0, -100.0), arrival_s=18.8),
           TimedWaypoint(pos_ned_m=(250.0, -200.0, -100.0), arrival_s=51.3),
           TimedWaypoint(pos_ned_m=(-200.0, -600.0, -100.0), arrival_s=83.8)]
    settings = RefineSettings()
    ref = refine_waypoints((186.0, -3.0, -100.0), 10.0, wps, settings, start_course_rad=0.0,
                           start_speed_m_s=18.5)
    fastest = max(math.dist(a.pos_ned_m, b.pos_ned_m) / (b.arrival_s - a.arrival_s)
                  for a, b in itertools.pairwise(wps))
    assert np.max(ref.speeds_m_s) <= settings.max_speed_fraction * fastest + 1e-6
    assert all(p.miss_m < 1.0 for p in ref.passages)
    late_s = ref.passages[0].t_s - wps[0].arrival_s
    assert late_s > 10.0  # the first leg got the time it needs
    for p, w in zip(ref.passages[1:], wps[1:], strict=True):
        assert p.t_s - w.arrival_s == pytest.approx(late_s, abs=3.0)


def test_a_tailwind_leg_planned_faster_than_the_others_keeps_its_time() -> None:
    """In a 5 m/s wind an 18 m/s UAV's plan has legs at 13-23 m/s of ground speed: the speed
    cap for late plans slows none of them, and every node is passed at its planned time."""
    legs = [((500.0, 0.0), 23.0), ((500.0, 400.0), 18.0), ((100.0, 400.0), 13.0),
            ((100.0, -50.0), 18.0), ((500.0, -50.0), 23.0)]
    wps, t_s, here = [], 0.0, (0.0, 0.0)
    for (n, e), speed in legs:
        t_s += math.dist(here, (n, e)) / speed
        wps.append(TimedWaypoint(pos_ned_m=(n, e, -100.0), arrival_s=t_s))
        here = (n, e)
    ref = refine_waypoints((0.0, 0.0, -100.0), 0.0, wps, RefineSettings(), start_course_rad=0.0,
                           start_speed_m_s=23.0)
    for passage, wp in zip(ref.passages, wps, strict=True):
        assert passage.t_s == pytest.approx(wp.arrival_s, abs=0.5), (passage, wp)
