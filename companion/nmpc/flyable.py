"""The crude plan refined into a flyable timed reference (thesis 5.3: the MPC refines the crude plan).

A crude plan is straight legs between timed waypoints: its corners (90 deg and more) are
tighter than the X-8 can turn (about 64 m at 19 m/s and 30 deg of bank), so tracking it as it
is makes the NMPC cut every corner late and overshoot. :func:`refine_plan` keeps what the plan
means - pass each node at its planned time - and makes the geometry flyable:

* every corner becomes a circular fillet tangent to both legs, of radius
  ``V^2 / (g tan(bank_rad))`` for the legs' planned ground speed ``V`` (a steady wind only
  shifts the air-relative speed, so in a steady turn the bank needed is that of the ground
  path); a fillet is shrunk when the legs are too short for it;
* the node is passed over, at the fillet's midpoint, at the node's planned arrival time: the
  corner is moved out along its bisector so that the fillet passes through the node (a fillet
  about the node itself would pass ``R (1 / cos(delta / 2) - 1)`` inside it, at sharp corners
  the edge of its radio range, on a path shorter and so slower than the plan's);
* a hold of at least ``min_loop_fraction`` of a turn circle becomes whole loops of a circle
  through the node (tangent to the path there), so the UAV stays near the node for the hold;
  a shorter hold is absorbed in the next leg's speed;
* between two timed points (node passages, loop ends) the reference moves at constant speed
  along the path: the arrival times of the plan are kept exactly, the speeds change little;
  the turns are sized again for the re-timed speeds;
* from where the UAV is when it takes the plan (:class:`EntryState`) an entry turn on its
  course joins the line to the first waypoint ahead, the short way round; when the first leg
  has far more time than it needs, the long way round or after whole loops, whichever keeps
  the first leg's speed nearest the plan's cruise speed;
* no stretch of the path is timed faster than ``max_speed_fraction`` of the plan's fastest
  leg after the first (in wind, a tailwind leg: the plan's own legs are never slowed). A plan
  made for where the UAV was seconds before it reaches the UAV (a slow link) can ask for a
  first waypoint behind the UAV, or hundreds of metres away, within seconds.
  Timed as asked, the reference would run away from the UAV, past the next node and round
  the turn after it, and the NMPC chasing it would cut across that turn, far from the node.
  Such a stretch is given the time it needs at that speed, and the rest of the plan (its
  node passages included) is that much later: the path still passes over every node.

Height is interpolated along the path between the nodes' heights. Before the plan's start the
reference extrapolates back along its first leg, after its end forward along its last
direction. :class:`FlyableReference` is a :class:`~companion.nmpc.reference.Reference`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import NDArray

from protocol.plan import NavToken, Predicate
from protocol.units import GRAVITY_M_S2

FloatArray = NDArray[np.float64]
_LINE, _ARC = 0, 1
_MIN_LEG_M = 1.0
_SIZING_PASSES = 4
_APEX_PASSES = 8
_ENTRY_PASSES = 3


class RefineError(ValueError):
    """A plan that cannot be refined (no leg, times not increasing, non-finite values)."""


@dataclass(frozen=True, kw_only=True)
class RefineSettings:
    """Turn design of the refined path.

    ``bank_rad`` is the bank of the refined turns: below the autopilot's limit (30 deg) so
    the NMPC keeps authority to correct errors in the turn. ``min_radius_m`` bounds the
    fillet from below; ``max_leg_fraction`` is how much of a leg one fillet may take. A hold
    of at least ``min_loop_fraction`` of a circle of the turn radius is flown as loops.
    ``min_lead_s``: see :func:`refine_plan`. When the first leg, entered the short way, would be
    flown slower than ``slack_speed_fraction`` of the plan's cruise speed, its slack is flown.
    ``max_speed_fraction``: no stretch is timed faster than this times the plan's fastest leg
    after the first (see the module docstring).
    """

    bank_rad: float = math.radians(22.0)
    min_radius_m: float = 25.0
    max_leg_fraction: float = 0.45
    min_loop_fraction: float = 0.85
    min_lead_s: float = 1.0
    slack_speed_fraction: float = 0.6
    max_speed_fraction: float = 1.25

    def turn_radius_m(self, ground_speed_m_s: float) -> float:
        """The radius of a steady turn at ``ground_speed_m_s`` and the design bank."""
        return max(self.min_radius_m, ground_speed_m_s**2 / (GRAVITY_M_S2 * math.tan(self.bank_rad)))


@dataclass(frozen=True, kw_only=True)
class TimedWaypoint:
    """Be at ``pos_ned_m`` at ``arrival_s`` and stay ``hold_s``."""

    pos_ned_m: tuple[float, float, float]
    arrival_s: float
    hold_s: float = 0.0


@dataclass(frozen=True, kw_only=True)
class NodePassage:
    """Where and when the refined path passes waypoint ``index``; ``miss_m`` from the waypoint."""

    index: int
    pos_ned_m: tuple[float, float, float]
    t_s: float
    miss_m: float


@dataclass(frozen=True, kw_only=True, eq=False)
class FlyableReference:
    """Lines and arcs in the N-E plane with a piecewise-linear time-to-arc-length map.

    Primitive ``k`` starts at arc length ``prim_s0[k]``: a line from ``prim_a[k]`` (N, E)
    along the unit vector ``prim_b[k]``, or an arc about centre ``prim_a[k]`` with radius
    ``prim_radius[k]``, start angle ``prim_b[k, 0]`` and turn sign ``prim_b[k, 1]`` (+1
    clockwise seen from above, i.e. to the right). At arc length ``knot_s[j]`` the reference
    is at time ``knot_t_s[j]`` and height ``height_d_m[j]`` (D, linear in between).
    ``passages`` are the node passages, ``radii_m`` the turn radius used at each waypoint.
    """

    prim_s0: FloatArray
    prim_kind: NDArray[np.int64]
    prim_a: FloatArray
    prim_b: FloatArray
    prim_radius: FloatArray
    knot_s: FloatArray
    knot_t_s: FloatArray
    height_d_m: FloatArray
    passages: tuple[NodePassage, ...]
    radii_m: tuple[float, ...]
    _speeds: FloatArray = field(init=False, repr=False)
    _slopes: FloatArray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        ds = np.diff(self.knot_s)
        object.__setattr__(self, "_speeds", ds / np.diff(self.knot_t_s))
        object.__setattr__(self, "_slopes", np.diff(self.height_d_m) / np.maximum(ds, 1e-9))

    @property
    def length_m(self) -> float:
        """Arc length from the start to the end of the plan (node passages and loops included)."""
        return float(self.knot_s[-1])

    @property
    def passage_s(self) -> FloatArray:
        """Arc length at each node passage."""
        return np.interp([p.t_s for p in self.passages], self.knot_t_s, self.knot_s)

    @property
    def speeds_m_s(self) -> FloatArray:
        """Ground speed along the path between consecutive timed knots."""
        return self._speeds.copy()

    def arc_length_at(self, t_s: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Arc length (m) and its rate (m/s) at times ``t_s``, extrapolated at the ends."""
        t = np.asarray(t_s, dtype=float)
        k = np.clip(np.searchsorted(self.knot_t_s, t, side="right") - 1, 0, len(self._speeds) - 1)
        speed = self._speeds[k]
        return self.knot_s[k] + speed * (t - self.knot_t_s[k]), speed

    def geometry(self, s_m: FloatArray) -> tuple[FloatArray, FloatArray]:
        """NED position (K, 3) and tangent (K, 3; unit in N-E, dD/ds in D) at arc lengths ``s_m``."""
        s = np.asarray(s_m, dtype=float)
        k = np.clip(np.searchsorted(self.prim_s0, s, side="right") - 1, 0, len(self.prim_s0) - 1)
        ds = s - self.prim_s0[k]
        a, b, r = self.prim_a[k], self.prim_b[k], self.prim_radius[k]
        is_arc = self.prim_kind[k] == _ARC
        sign = np.where(is_arc, b[:, 1], 0.0)
        ang = b[:, 0] + sign * ds / np.where(is_arc, r, 1.0)
        arc_pos = a + r[:, None] * np.stack([np.cos(ang), np.sin(ang)], axis=1)
        arc_dir = sign[:, None] * np.stack([-np.sin(ang), np.cos(ang)], axis=1)
        pos_ne = np.where(is_arc[:, None], arc_pos, a + ds[:, None] * b)
        dir_ne = np.where(is_arc[:, None], arc_dir, b)
        j = np.clip(np.searchsorted(self.knot_s, s, side="right") - 1, 0, len(self._slopes) - 1)
        inside = (s > self.knot_s[0]) & (s < self.knot_s[-1])
        slope = np.where(inside, self._slopes[j], 0.0)
        d = np.interp(s, self.knot_s, self.height_d_m)
        return np.column_stack([pos_ne, d]), np.column_stack([dir_ne, slope])

    def sample(self, t_s: FloatArray) -> tuple[FloatArray, FloatArray]:
        s, speed = self.arc_length_at(t_s)
        pos, tangent = self.geometry(s)
        return pos, tangent * speed[:, None]

    def path_points(self, step_m: float = 1.0) -> FloatArray:
        """Points (K, 3) along the whole path every ``step_m`` or less (for geometric cross-track)."""
        n = max(2, math.ceil(self.length_m / step_m) + 1)
        return self.geometry(np.linspace(0.0, self.length_m, n))[0]


def waypoints_from_tokens(tokens: Sequence[NavToken]) -> tuple[tuple[float, float, float], float,
                                                                 tuple[TimedWaypoint, ...]]:
    """Start position, start time and timed waypoints of a plan's ``Going`` / ``At`` tokens.

    Each ``Going`` token ends at a waypoint at its ``end_s``; an ``At`` token there adds its
    duration as the waypoint's hold. :class:`RefineError` when there is no ``Going`` token.
    """
    ordered = sorted(tokens, key=lambda tk: (tk.start_s, tk.predicate != Predicate.GOING))
    goings = [tk for tk in ordered if tk.predicate == Predicate.GOING]
    if not goings:
        raise RefineError("plan: field 'tokens' holds no Going token")
    start = goings[0].from_ned_m
    start_s = goings[0].start_s
    wps: list[TimedWaypoint] = []
    for tk in ordered:
        if tk.predicate == Predicate.GOING:
            wps.append(TimedWaypoint(pos_ned_m=tk.to_ned_m, arrival_s=tk.end_s))
        elif wps and math.dist(tk.from_ned_m, wps[-1].pos_ned_m) < _MIN_LEG_M:
            last = wps[-1]
            wps[-1] = TimedWaypoint(pos_ned_m=last.pos_ned_m, arrival_s=last.arrival_s,
                                    hold_s=last.hold_s + max(0.0, tk.end_s - tk.start_s))
    return start, start_s, tuple(wps)


@dataclass(frozen=True, kw_only=True)
class EntryState:
    """Where the UAV is when it starts to fly a plan: the refined path begins there."""

    t_s: float
    pos_ned_m: tuple[float, float, float]
    vel_ned_m_s: tuple[float, float, float]

    @property
    def ground_speed_m_s(self) -> float:
        """Horizontal ground speed."""
        return math.hypot(self.vel_ned_m_s[0], self.vel_ned_m_s[1])

    @property
    def course_rad(self) -> float | None:
        """Ground course, ``None`` when (nearly) not moving over the ground."""
        vn, ve = self.vel_ned_m_s[0], self.vel_ned_m_s[1]
        return math.atan2(ve, vn) if math.hypot(vn, ve) >= 1.0 else None


def refine_plan(
    tokens: Sequence[NavToken], settings: RefineSettings | None = None, entry: EntryState | None = None
) -> FlyableReference:
    """The flyable reference of a plan's tokens (see the module docstring).

    With ``entry`` the path starts at the UAV (``entry.pos_ned_m`` at ``entry.t_s``) on its
    course, with an entry turn onto the line to the first waypoint still ahead (arrival more
    than ``min_lead_s`` after ``entry.t_s``): the plan's own start lies where the UAV was when
    the plan was made, and flying back to it would cost time the plan does not have.
    """
    s = settings or RefineSettings()
    start, start_s, wps = waypoints_from_tokens(tokens)
    if entry is None:
        return refine_waypoints(start, start_s, wps, s)
    ahead = tuple(w for w in wps if w.arrival_s > entry.t_s + s.min_lead_s)
    if not ahead:
        return refine_waypoints(start, start_s, wps, s)
    ref = refine_waypoints(entry.pos_ned_m, entry.t_s, ahead, s, entry.course_rad, entry.ground_speed_m_s)
    passed = len(wps) - len(ahead)  # passage indices count the plan's waypoints
    return replace(ref, passages=tuple(replace(p, index=p.index + passed) for p in ref.passages))


def refine_waypoints(
    start_ned_m: tuple[float, float, float],
    start_s: float,
    waypoints: Sequence[TimedWaypoint],
    settings: RefineSettings | None = None,
    start_course_rad: float | None = None,
    start_speed_m_s: float | None = None,
) -> FlyableReference:
    """The flyable reference from ``start_ned_m`` at ``start_s`` through ``waypoints``.

    With ``start_course_rad`` (the UAV's ground course at the start) the path begins with an
    entry turn from that course onto the line to the first waypoint (see the module
    docstring), so that a plan starting behind or beside the UAV is flyable from its first
    second. With ``start_speed_m_s`` (the UAV's ground speed then) that turn is sized for, and
    flown at, the UAV's speed when the rest of the leg can then be flown at most 25 % faster.
    """
    s = settings or RefineSettings()
    pts, times, holds, index = _vertices(start_ned_m, start_s, waypoints)
    legs = np.diff(pts, axis=0)
    crude_speed = np.linalg.norm(legs, axis=1) / np.diff(times)
    # The re-timed speeds differ from the crude ones (a shorter path, an entry turn): the turns
    # are sized again for the faster of the two on each leg, until the speeds settle.
    turn_speed = crude_speed
    # The plan's cruise ground speed: of the legs after the first (the first one's time depends
    # on when the plan was made), or of the only one.
    cruise = float(np.median(crude_speed[1:] if len(crude_speed) > 1 else crude_speed))
    # The fastest the reference may move: relative to the plan's fastest leg after the first, holds
    # left out (one leg only: to the UAV's speed, when known); the entry turn is sized for no more.
    # The fastest, not the median: in wind a tailwind leg is planned faster than the others and
    # must keep its time.
    planned_speed = np.linalg.norm(legs, axis=1) / (np.diff(times) - holds[:-1])
    max_speed_m_s = s.max_speed_fraction * float(
        np.max(planned_speed[1:]) if len(planned_speed) > 1 else start_speed_m_s or planned_speed[0])
    # How the first leg is begun: the entry turn the short way round; but when that leaves the
    # leg far more time than it needs (a plan made long before it is flown), the long way or
    # whole loops at the start first, whichever brings the leg's speed nearest cruise.
    r_entry = s.turn_radius_m(max(start_speed_m_s or 0.0, min(float(crude_speed[0]), max_speed_m_s)))
    start = (1.0, 0.0)
    short = _refine(pts, times, holds, index, s, start_course_rad, start_speed_m_s, turn_speed,
                    (1.0, 0.0, cruise, r_entry))
    short_speed = float(short.arc_length_at(np.array([times[1] - 1e-6]))[1][0])
    if start_course_rad is not None and short_speed < s.slack_speed_fraction * cruise:
        options = []
        for way in (1.0, -1.0):
            ref = _refine(pts, times, holds, index, s, start_course_rad, start_speed_m_s, turn_speed,
                          (way, 0.0, cruise, r_entry))
            slack_s = float(times[1] - times[0]) - float(ref.passage_s[0]) / cruise
            for loop_s in (0.0, slack_s) if slack_s > 0.0 else (0.0,):
                if loop_s > 0.0:
                    ref = _refine(pts, times, holds, index, s, start_course_rad, start_speed_m_s, turn_speed,
                                  (way, loop_s, cruise, r_entry))
                first_leg_speed = float(ref.arc_length_at(np.array([times[1] - 1e-6]))[1][0])
                options.append((abs(math.log(first_leg_speed / cruise)), way, loop_s))
        _, way_best, loop_best = min(options)
        start = (way_best, loop_best)
    for _ in range(_SIZING_PASSES):
        ref = _within_speed(_refine(pts, times, holds, index, s, start_course_rad, start_speed_m_s,
                                    turn_speed, (*start, cruise, r_entry)), max_speed_m_s)
        leg_ends_s = np.array([p.t_s for p in ref.passages])  # each vertex after the start has one
        refined = ref.arc_length_at(leg_ends_s - 1e-6)[1]  # at the end of each leg
        if np.all(refined <= 1.005 * turn_speed):
            break
        turn_speed = np.maximum(turn_speed, refined)
    return ref


def _refine(pts: FloatArray, times: FloatArray, holds: FloatArray, index: list[int], s: RefineSettings,
            start_course_rad: float | None, start_speed_m_s: float | None, leg_speed: FloatArray,
            start: tuple[float, float, float, float]) -> FlyableReference:
    """One construction of the path; ``leg_speed[k]`` sizes the turns at the ends of leg ``k``;
    ``start`` = (way, loop seconds, loop speed, entry radius): the entry turn the short (way 1)
    or the long way (-1) round, after whole loops at the start when the loop seconds are > 0."""
    n = len(pts)
    nodes_ne = pts[:, 0:2]
    ne = _corners_over_nodes(nodes_ne, leg_speed, s)
    if start_course_rad is not None:
        # The first leg starts where the entry turn ends, not at the UAV: the first corner is
        # placed for that (shorter) leg, so that its fillet, too, passes over the node.
        for _ in range(_ENTRY_PASSES):
            entry = _entry_turn(ne[0], start_course_rad, ne[1], start[3], start[0])
            if entry is None:
                break
            after_entry = nodes_ne.copy()
            after_entry[0] = entry[4]
            ne = _corners_over_nodes(after_entry, leg_speed, s)
            ne[0] = nodes_ne[0]
    legs = np.diff(ne, axis=0)
    leg_len = np.linalg.norm(legs, axis=1)
    dirs = legs / leg_len[:, None]
    path = _PathBuilder()
    path.knot(float(times[0]), float(pts[0, 2]))
    passages: list[NodePassage] = []
    radii: list[float] = []
    here = ne[0]
    entry_speed = start_speed_m_s or float(leg_speed[0])
    way, start_loop_s, v, r_entry = start
    if start_loop_s > 0.0:
        heading = dirs[0] if start_course_rad is None else np.array([math.cos(start_course_rad),
                                                                       math.sin(start_course_rad)])
        side = 1.0 if _turn_angle(heading, dirs[0]) >= 0.0 else -1.0
        r = s.turn_radius_m(v)
        turns = start_loop_s * v / (2.0 * math.pi * r)
        if turns >= s.min_loop_fraction:
            loops = max(1, math.floor(turns))
            loop_r = r * turns / loops
            center = ne[0] + loop_r * side * np.array([-heading[1], heading[0]])
            path.arc(center, loop_r, math.atan2(ne[0, 1] - center[1], ne[0, 0] - center[0]),
                     side * 2.0 * math.pi * loops)
            path.knot(float(times[0] + start_loop_s), float(pts[0, 2]))
            entry_speed = v
    if start_course_rad is not None:
        entry = _entry_turn(ne[0], start_course_rad, ne[1], r_entry, way)
        if entry is not None:
            center, r, ang0, sweep, tangent_pt = entry
            path.arc(center, r, ang0, sweep)
            here = tangent_pt
            leg_len[0] = float(np.linalg.norm(ne[1] - here))
            dirs[0] = (ne[1] - here) / leg_len[0]
            # The turn at the UAV's speed, unless the rest of the leg would then need a speed
            # more than 25 % above it (then the whole leg at one speed).
            t_turn = float(path.knot_t[-1] + r * abs(sweep) / entry_speed)
            if t_turn < times[1] and leg_len[0] / (times[1] - t_turn) <= 1.25 * entry_speed:
                path.knot(t_turn, float(pts[0, 2]))
    for k in range(1, n):
        last = k == n - 1
        f = None if last else _fillet(ne[k], dirs[k - 1], dirs[k], float(leg_len[k - 1]), float(leg_len[k]),
                                      s.turn_radius_m(float(max(leg_speed[k - 1], leg_speed[k]))), s)
        if f is None:
            path.line(here, ne[k])
            node_pt, node_dir, r = ne[k], dirs[k - 1], s.turn_radius_m(float(leg_speed[k - 1]))
            side = 1.0
            here = ne[k]
        else:
            r, side = f.radius_m, math.copysign(1.0, f.sweep_rad)
            path.line(here, f.start_ne)
            path.arc(f.center_ne, r, f.start_ang_rad, f.sweep_rad / 2.0)
            node_pt, node_dir = f.apex()
            here = f.end_ne
        radii.append(float(r))
        path.knot(float(times[k]), float(pts[k, 2]))
        passages.append(NodePassage(index=index[k], pos_ned_m=(float(node_pt[0]), float(node_pt[1]),
                                                               float(pts[k, 2])),
                                    t_s=float(times[k]), miss_m=float(np.linalg.norm(node_pt - nodes_ne[k]))))
        # A hold: whole loops at the leg's speed, on a circle of about the turn radius.
        loop_v = float(leg_speed[k - 1] if last else max(leg_speed[k - 1], leg_speed[k]))
        turns = holds[k] * loop_v / (2.0 * math.pi * r)
        if turns >= s.min_loop_fraction:
            loops = max(1, math.floor(turns))
            loop_r = r * turns / loops
            loop_center = node_pt + loop_r * side * np.array([-node_dir[1], node_dir[0]])
            loop_ang0 = math.atan2(node_pt[1] - loop_center[1], node_pt[0] - loop_center[0])
            path.arc(loop_center, loop_r, loop_ang0, side * 2.0 * math.pi * loops)
            path.knot(float(times[k] + holds[k]), float(pts[k, 2]))
        if f is not None:
            path.arc(f.center_ne, r, f.start_ang_rad + f.sweep_rad / 2.0, f.sweep_rad / 2.0)
    path.line_on()
    return path.build(tuple(passages), tuple(radii))


def _within_speed(ref: FlyableReference, max_speed_m_s: float) -> FlyableReference:
    """``ref`` re-timed so that no stretch between timed knots is flown faster than ``max_speed_m_s``:
    such a stretch gets the time it needs at that speed, and every later knot (node passages
    included) is that much later; ``ref`` itself when none is too fast."""
    dt_s = np.diff(ref.knot_t_s)
    needed_s = np.maximum(dt_s, np.diff(ref.knot_s) / max_speed_m_s)
    if np.all(needed_s <= dt_s):
        return ref
    knot_t_s = ref.knot_t_s[0] + np.concatenate([[0.0], np.cumsum(needed_s)])
    # Each passage sits on a knot: it moves with that knot.
    passages = tuple(replace(p, t_s=float(knot_t_s[int(np.argmin(np.abs(ref.knot_t_s - p.t_s)))]))
                     for p in ref.passages)
    return replace(ref, knot_t_s=knot_t_s, passages=passages)


@dataclass(frozen=True, kw_only=True, eq=False)
class _Fillet:
    """The circular turn at a corner, tangent to both legs: from ``start_ne`` on the incoming leg,
    about ``center_ne``, through ``sweep_rad`` (> 0 to the right), to ``end_ne`` on the outgoing one."""

    start_ne: FloatArray
    end_ne: FloatArray
    center_ne: FloatArray
    radius_m: float
    start_ang_rad: float
    sweep_rad: float

    def apex(self) -> tuple[FloatArray, FloatArray]:
        """The fillet's midpoint and the path's direction there."""
        ang = self.start_ang_rad + self.sweep_rad / 2.0
        sign = math.copysign(1.0, self.sweep_rad)
        return (self.center_ne + self.radius_m * np.array([math.cos(ang), math.sin(ang)]),
                sign * np.array([-math.sin(ang), math.cos(ang)]))


def _fillet(corner_ne: FloatArray, d_in: FloatArray, d_out: FloatArray, len_in_m: float, len_out_m: float,
            radius_m: float, s: RefineSettings) -> _Fillet | None:
    """The fillet of ``radius_m`` at ``corner_ne`` between legs of unit directions ``d_in`` and ``d_out``,
    shrunk so that it takes at most ``max_leg_fraction`` of either leg; ``None`` for no turn."""
    delta = _turn_angle(d_in, d_out)
    if abs(delta) < 1e-3:
        return None
    side = 1.0 if delta >= 0.0 else -1.0  # N-E axes: a positive cross product turns right
    half = math.tan(min(abs(delta), math.radians(170.0)) / 2.0)
    t_len = min(radius_m * half, s.max_leg_fraction * min(len_in_m, len_out_m))
    r = t_len / half
    start = corner_ne - d_in * t_len
    center = start + r * side * np.array([-d_in[1], d_in[0]])
    return _Fillet(start_ne=start, end_ne=corner_ne + d_out * t_len, center_ne=center, radius_m=r,
                   start_ang_rad=math.atan2(start[1] - center[1], start[0] - center[0]),
                   sweep_rad=side * abs(delta))


def _corners_over_nodes(nodes_ne: FloatArray, leg_speed: FloatArray, s: RefineSettings) -> FloatArray:
    """The corners of the refined path: each waypoint between two legs moved out along its corner's
    bisector until the fillet's midpoint lies on the waypoint.

    A fillet about the waypoint itself passes ``R (1 / cos(delta / 2) - 1)`` inside it: 100-250 m
    at the 120-170 deg corners of crude plans, the edge of a node's radio range, and the path made
    that much shorter slows the reference below the plan's speed. Moving the corner out passes
    over every node on a path a little longer than the crude one. Each pass moves every corner by
    its fillet's miss; a fillet held to ``max_leg_fraction`` of its legs grows by less than half
    of what its corner moves, so the passes converge."""
    corners = nodes_ne.copy()
    for _ in range(_APEX_PASSES):
        for k in range(1, len(corners) - 1):
            leg_in, leg_out = corners[k] - corners[k - 1], corners[k + 1] - corners[k]
            len_in, len_out = float(np.linalg.norm(leg_in)), float(np.linalg.norm(leg_out))
            f = _fillet(corners[k], leg_in / len_in, leg_out / len_out, len_in, len_out,
                        s.turn_radius_m(float(max(leg_speed[k - 1], leg_speed[k]))), s)
            if f is not None:
                corners[k] = corners[k] + (nodes_ne[k] - f.apex()[0])
    return corners


def _vertices(start_ned_m: tuple[float, float, float], start_s: float, waypoints: Sequence[TimedWaypoint]
              ) -> tuple[FloatArray, FloatArray, FloatArray, list[int]]:
    """Vertex positions, times and holds with legs shorter than 1 m merged (their time to hold);
    ``index[k]`` is the waypoint index of vertex ``k`` (-1 for the start)."""
    pts = [np.asarray(start_ned_m, dtype=float)]
    times, holds, index = [float(start_s)], [0.0], [-1]
    for i, wp in enumerate(waypoints):
        p = np.asarray(wp.pos_ned_m, dtype=float)
        if not (np.all(np.isfinite(p)) and math.isfinite(wp.arrival_s) and math.isfinite(wp.hold_s)):
            raise RefineError(f"plan: waypoint {i} holds non-finite values")
        if wp.hold_s < 0.0:
            raise RefineError(f"plan: field 'waypoints[{i}].hold_s' is negative ({wp.hold_s})")
        if float(np.linalg.norm(p[:2] - pts[-1][:2])) < _MIN_LEG_M:
            holds[-1] += max(0.0, wp.arrival_s - times[-1] - holds[-1]) + wp.hold_s
            continue
        if wp.arrival_s <= times[-1] + holds[-1]:
            raise RefineError(f"plan: field 'waypoints[{i}].arrival_s' ({wp.arrival_s}) is not after the "
                              f"previous departure ({times[-1] + holds[-1]})")
        pts.append(p)
        times.append(float(wp.arrival_s))
        holds.append(float(wp.hold_s))
        index.append(i)
    if len(pts) < 2:
        raise RefineError("plan: needs at least one leg of 1 m or more")
    return np.array(pts), np.array(times), np.array(holds), index


def _entry_turn(start: FloatArray, course_rad: float, target: FloatArray, r: float, way: float
                ) -> tuple[FloatArray, float, float, float, FloatArray] | None:
    """The turn at radius ``r`` from ``start`` on ``course_rad`` onto the line to ``target``, the
    short (``way`` 1) or the long way (-1) round: ``(centre, r, start angle, signed sweep,
    tangent point)``, or ``None`` when the course already points at the target (within 3 deg,
    the short way) or the target lies inside the turn circle."""
    heading = np.array([math.cos(course_rad), math.sin(course_rad)])
    to_target = target - start
    delta = _turn_angle(heading, to_target / max(float(np.linalg.norm(to_target)), 1e-9))
    if abs(delta) < math.radians(3.0) and way > 0:
        return None
    side = way * (1.0 if delta > 0 else -1.0)
    center = start + r * side * np.array([-heading[1], heading[0]])
    dist = float(np.linalg.norm(target - center))
    if dist <= r * 1.05:
        return None
    phi = math.atan2(target[1] - center[1], target[0] - center[0])
    ang_t = phi - side * math.acos(r / dist)
    ang0 = math.atan2(start[1] - center[1], start[0] - center[0])
    sweep = side * ((side * (ang_t - ang0)) % (2.0 * math.pi))
    if abs(sweep) < 1e-3:
        return None
    tangent_pt = center + r * np.array([math.cos(ang_t), math.sin(ang_t)])
    return center, r, ang0, sweep, tangent_pt


def _turn_angle(d_in: FloatArray, d_out: FloatArray) -> float:
    """Signed turn from ``d_in`` to ``d_out`` (N-E unit vectors), > 0 to the right."""
    cross = float(d_in[0] * d_out[1] - d_in[1] * d_out[0])
    return math.atan2(cross, float(np.clip(d_in @ d_out, -1.0, 1.0)))


class _PathBuilder:
    """Accumulates primitives (lines, arcs), timed knots and heights in arc length."""

    def __init__(self) -> None:
        self.s_m = 0.0
        self.s0: list[float] = []
        self.kind: list[int] = []
        self.a: list[tuple[float, float]] = []
        self.b: list[tuple[float, float]] = []
        self.r: list[float] = []
        self.knot_s: list[float] = []
        self.knot_t: list[float] = []
        self.height_d: list[float] = []
        self._end_pos = np.zeros(2)
        self._end_dir = np.array([1.0, 0.0])

    def _add(self, kind: int, a: FloatArray, b: tuple[float, float], r: float, length: float) -> None:
        self.s0.append(self.s_m)
        self.kind.append(kind)
        self.a.append((float(a[0]), float(a[1])))
        self.b.append(b)
        self.r.append(r)
        self.s_m += length

    def line(self, p0: FloatArray, p1: FloatArray) -> None:
        length = float(np.linalg.norm(p1 - p0))
        if length > 1e-6:
            d = (p1 - p0) / length
            self._add(_LINE, p0, (float(d[0]), float(d[1])), 0.0, length)
            self._end_pos, self._end_dir = p1, d

    def arc(self, center: FloatArray, r: float, ang0: float, sweep: float) -> None:
        """``sweep`` signed (rad): > 0 turns right (clockwise seen from above)."""
        sign = math.copysign(1.0, sweep)
        self._add(_ARC, center, (ang0, sign), r, r * abs(sweep))
        ang1 = ang0 + sweep
        self._end_pos = center + r * np.array([math.cos(ang1), math.sin(ang1)])
        self._end_dir = sign * np.array([-math.sin(ang1), math.cos(ang1)])

    def knot(self, t_s: float, d_m: float) -> None:
        self.knot_s.append(self.s_m)
        self.knot_t.append(t_s)
        self.height_d.append(d_m)

    def line_on(self) -> None:
        """The extrapolation after the end: a line on along the last direction."""
        self._add(_LINE, self._end_pos, (float(self._end_dir[0]), float(self._end_dir[1])), 0.0, 0.0)

    def build(self, passages: tuple[NodePassage, ...], radii: tuple[float, ...]) -> FlyableReference:
        return FlyableReference(
            prim_s0=np.array(self.s0), prim_kind=np.array(self.kind, dtype=np.int64),
            prim_a=np.array(self.a), prim_b=np.array(self.b), prim_radius=np.array(self.r),
            knot_s=np.array(self.knot_s), knot_t_s=np.array(self.knot_t),
            height_d_m=np.array(self.height_d), passages=passages, radii_m=radii)
