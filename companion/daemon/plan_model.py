"""The plan the daemon flies: timed waypoints of the mission the autopilot holds.

A :class:`TimedPlan` is what the plan intake verified: the mission's CRC and item count
(equal to the ground station's AMPE_PLAN_SUMMARY), and per navigation item its NED position
and planned arrival and hold. From it come the plan's ``At`` / ``Going`` tokens (thesis
app. B navigator predicates) and the timed path the NMPC tracks: straight legs flown at
the speed that meets each arrival time, the UAV's position when the plan was installed as
the first leg's start. It is persisted as JSON so a restarted daemon resumes the same plan.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace

import numpy as np
from pydantic import TypeAdapter

from companion.daemon.timelines import num
from protocol.plan import NavToken, PathSample, Predicate, UavPlan, Vec3
from protocol.trex import ParamValue


@dataclass(frozen=True, kw_only=True)
class PlanWaypoint:
    """Mission item ``seq``: be at ``pos_ned_m`` at ``arrival_s`` and stay ``hold_s``."""

    seq: int
    pos_ned_m: Vec3
    arrival_s: float
    hold_s: float = 0.0


@dataclass(frozen=True, kw_only=True)
class TimedPlan:
    """A verified plan (see the module docstring); times are mission seconds."""

    plan_id: int
    mission_crc32: int
    item_count: int
    start_s: float
    start_pos_ned_m: Vec3
    waypoints: tuple[PlanWaypoint, ...]

    @property
    def finish_s(self) -> float:
        last = self.waypoints[-1]
        return last.arrival_s + last.hold_s

    def tokens(self) -> tuple[NavToken, ...]:
        """``Going`` to each waypoint, then ``At`` it for its hold (zero-length when none):
        token ``2 k`` and ``2 k + 1`` belong to waypoint ``k``."""
        out: list[NavToken] = []
        pos, t = self.start_pos_ned_m, self.start_s
        for wp in self.waypoints:
            out.append(NavToken(predicate=Predicate.GOING, start_s=t, end_s=max(t, wp.arrival_s),
                                from_ned_m=pos, to_ned_m=wp.pos_ned_m))
            out.append(NavToken(predicate=Predicate.AT, start_s=wp.arrival_s, end_s=wp.arrival_s + wp.hold_s,
                                from_ned_m=wp.pos_ned_m, to_ned_m=wp.pos_ned_m))
            pos, t = wp.pos_ned_m, wp.arrival_s + wp.hold_s
        return tuple(out)

    def next_waypoint(self, t_s: float) -> PlanWaypoint | None:
        """The first waypoint whose planned departure is still ahead at ``t_s``."""
        for wp in self.waypoints:
            if wp.arrival_s + wp.hold_s > t_s:
                return wp
        return None

    def remaining_path_m(self, t_s: float, pos_ned_m: Vec3) -> float:
        """Distance still to fly at ``t_s`` from ``pos_ned_m``: to the next waypoint, then leg by leg."""
        total, here = 0.0, np.asarray(pos_ned_m, dtype=float)
        ahead = [wp for wp in self.waypoints if wp.arrival_s + wp.hold_s > t_s]
        for wp in ahead:
            there = np.asarray(wp.pos_ned_m, dtype=float)
            total += float(np.linalg.norm(there - here))
            here = there
        return total


def _timeline_order(tk: NavToken) -> tuple[float, bool]:
    """Tokens by start time; at one instant the leg before the hold (a zero-length hold and the
    next leg start together)."""
    return (tk.start_s, tk.predicate != Predicate.GOING)


def without_waypoints(tokens: Sequence[NavToken],
                      skip: Callable[[Vec3, float], bool]) -> tuple[NavToken, ...]:
    """``tokens`` (``Going`` to each waypoint, then ``At`` it) without the waypoints for which
    ``skip(pos_ned_m, arrival_s)`` holds: the leg to such a waypoint and the hold there are
    left out, and the next leg starts where and when the left-out one did, so the path goes
    straight on to the waypoint after it, at its planned time. The last waypoint is always
    kept: the plan ends there."""
    ordered = sorted(tokens, key=_timeline_order)
    goings = [tk for tk in ordered if tk.predicate == Predicate.GOING]
    legs: list[NavToken] = []
    gone: list[tuple[Vec3, float]] = []  # the left-out waypoints and their arrival times
    carried: NavToken | None = None  # the leg to the last left-out waypoint
    for k, tk in enumerate(goings):
        if carried is not None:
            tk = replace(tk, start_s=carried.start_s, from_ned_m=carried.from_ned_m)
            carried = None
        if k != len(goings) - 1 and skip(tk.to_ned_m, tk.end_s):
            gone.append((tk.to_ned_m, tk.end_s))
            carried = tk
            continue
        legs.append(tk)
    # A hold starts at its waypoint's arrival: the holds at the left-out waypoints go too.
    def left_out(hold: NavToken) -> bool:
        return any(math.dist(hold.from_ned_m, pos) < 1.0 and abs(hold.start_s - t_s) < 1e-6
                   for pos, t_s in gone)

    holds = [tk for tk in ordered if tk.predicate != Predicate.GOING and not left_out(tk)]
    return tuple(sorted((*legs, *holds), key=_timeline_order))


def tokens_to_uav_plan(uav_id: str, tokens: tuple[NavToken, ...]) -> UavPlan:
    """The timed path of ``At`` / ``Going`` tokens as a :class:`UavPlan` for the NMPC's reference.

    Samples sit at every token boundary; the velocity at a boundary is the mean of the legs
    on either side (zero across an ``At`` hold), so the interpolated path is continuous.
    """
    ordered = sorted(tokens, key=_timeline_order)
    legs: list[tuple[float, float, np.ndarray, np.ndarray]] = []
    for tk in ordered:
        dt = tk.end_s - tk.start_s
        if dt <= 1e-6:
            continue
        a, b = np.asarray(tk.from_ned_m, dtype=float), np.asarray(tk.to_ned_m, dtype=float)
        legs.append((tk.start_s, tk.end_s, a, (b - a) / dt))
    samples: list[PathSample] = []
    for k, (t0, _t1, a, v) in enumerate(legs):
        v_prev = legs[k - 1][3] if k > 0 and abs(legs[k - 1][1] - t0) < 1e-6 else v
        samples.append(PathSample(t_s=t0, pos_ned_m=_vec(a), vel_ned_m_s=_vec(0.5 * (v + v_prev))))
    if legs:
        t0, t1, a, v = legs[-1]
        samples.append(PathSample(t_s=t1, pos_ned_m=_vec(a + v * (t1 - t0)), vel_ned_m_s=_vec(v)))
    finish = max((tk.end_s for tk in tokens), default=0.0)
    n = len(samples)
    return UavPlan(uav_id=uav_id, tokens=tuple(ordered), path=tuple(samples), visits=(), finish_s=finish,
                   battery_propulsion_j=(0.0,) * n, battery_transceiver_j=(0.0,) * n, buffer_bits=(0.0,) * n)


def _vec(a: np.ndarray) -> Vec3:
    return (float(a[0]), float(a[1]), float(a[2]))


PLAN_ADAPTER: TypeAdapter[TimedPlan] = TypeAdapter(TimedPlan)


def plan_observation_params(plan: TimedPlan) -> dict[str, ParamValue]:
    """The ``Plan`` observation's parameters: identity and the waypoints, flattened."""
    return {
        "plan_id": plan.plan_id, "mission_crc32": plan.mission_crc32, "item_count": plan.item_count,
        "start_s": plan.start_s, "start_pos_ned_m": plan.start_pos_ned_m, "finish_s": plan.finish_s,
        "wp_seq": tuple(float(w.seq) for w in plan.waypoints),
        "wp_ned_m": tuple(c for w in plan.waypoints for c in w.pos_ned_m),
        "wp_arrival_s": tuple(w.arrival_s for w in plan.waypoints),
        "wp_hold_s": tuple(w.hold_s for w in plan.waypoints),
    }


def plan_from_observation(params: Mapping[str, ParamValue]) -> TimedPlan:
    """Inverse of :func:`plan_observation_params`."""
    seqs, ned = _floats(params["wp_seq"]), _floats(params["wp_ned_m"])
    arrivals, holds = _floats(params["wp_arrival_s"]), _floats(params["wp_hold_s"])
    start = _floats(params["start_pos_ned_m"])
    return TimedPlan(
        plan_id=int(num(params["plan_id"])), mission_crc32=int(num(params["mission_crc32"])),
        item_count=int(num(params["item_count"])), start_s=num(params["start_s"]),
        start_pos_ned_m=(start[0], start[1], start[2]),
        waypoints=tuple(PlanWaypoint(seq=int(seqs[k]), pos_ned_m=(ned[3 * k], ned[3 * k + 1], ned[3 * k + 2]),
                                     arrival_s=arrivals[k], hold_s=holds[k]) for k in range(len(seqs))))


def _floats(value: ParamValue) -> tuple[float, ...]:
    if not isinstance(value, tuple):
        raise TypeError(f"expected a tuple of numbers, got {value!r}")
    return tuple(num(v) for v in value)
