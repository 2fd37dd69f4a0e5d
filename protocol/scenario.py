"""The scenario file: one mission's world, fleet, planner and controller settings.

The format is fixed by example in ``scenarios/thesis_static.toml`` (thesis ch. 7). This module
loads it into frozen pydantic models (unknown keys rejected, numbers type-checked, units in
the names) and checks what no single field can: positions inside the flight area, unique
ids, and that every node can be visited and brought home within the planning horizon.
Every problem becomes one :class:`~protocol.errors.InputError` naming the file, the dotted
field path (``nodes[2].pos_ned_m``) and the reason.

Quantities derived from the settings (the big-M constants and direction vectors of the
MILP of thesis 5.2) are properties, never written in the file, so they cannot disagree
with the values they derive from.

Positions are NED metres in the local tangent plane at ``[origin]``; times are mission
seconds from the start of the run.
"""

from __future__ import annotations

import math
import os
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Annotated, Any, Literal, get_args

import numpy as np
from numpy.typing import NDArray
from pydantic import AllowInfNan, BaseModel, ConfigDict, Field, Strict, ValidationError, field_validator

from protocol.airframe import known_airframes
from protocol.errors import InputError
from protocol.frames import LocalTangentPlane

__all__ = [
    "LINK_PROFILES",
    "Area",
    "Base",
    "Companion",
    "ConstantVelocityMotion",
    "Node",
    "Origin",
    "Planner",
    "Scenario",
    "ScenarioError",
    "ScenarioInfo",
    "StaticMotion",
    "TrackMotion",
    "Uav",
    "Wind",
    "load_scenario",
    "parse_scenario",
]

# Numbers: int accepted (TOML ``5`` for ``5.0``), bool and str not; TOML's nan/inf rejected.
Float = Annotated[float, Strict(), AllowInfNan(False)]
Int = Annotated[int, Strict()]
Str = Annotated[str, Strict()]
Bool = Annotated[bool, Strict()]
PositiveFloat = Annotated[Float, Field(gt=0.0)]
NonNegFloat = Annotated[Float, Field(ge=0.0)]
Vec3 = tuple[Float, Float, Float]
Interval = tuple[Float, Float]
Id = Annotated[str, Strict(), Field(min_length=1, max_length=32, pattern=r"^[A-Za-z][A-Za-z0-9_\-]*$")]

LinkProfile = Literal["iridium_sbd", "rfd900", "wifi"]
LINK_PROFILES: tuple[str, ...] = get_args(LinkProfile)  # the link emulator's named profiles
BASE_ID = "base"  # reserved: the base station's id in plans and custody steps


class ScenarioError(InputError):
    """A scenario file is malformed or infeasible (file, dotted field path, reason)."""


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class ScenarioInfo(_Model):
    """``[scenario]``: name, free text, the seed of every random process, and run length."""

    name: Id
    description: Str = ""
    seed: Annotated[int, Strict(), Field(ge=0)]
    duration_s: PositiveFloat  # simulated time after which a run is stopped


class Origin(_Model):
    """``[origin]``: the WGS84 origin of the local tangent plane."""

    lat_deg: Annotated[Float, Field(gt=-90.0, lt=90.0)]
    lon_deg: Annotated[Float, Field(ge=-180.0, le=180.0)]
    alt_amsl_m: Float = 0.0


def _check_interval(value: tuple[float, float]) -> tuple[float, float]:
    if not value[0] < value[1]:
        raise ValueError(f"lower bound {value[0]} must be below upper bound {value[1]}")
    return value


class Area(_Model):
    """``[area]``: the flight-area box (thesis 5.14-5.16), NED metres, ``[min, max]`` per axis."""

    north_m: Interval
    east_m: Interval
    down_m: Interval

    _ordered = field_validator("north_m", "east_m", "down_m")(_check_interval)

    def contains(self, pos_ned_m: tuple[float, float, float], tol_m: float = 1e-6) -> bool:
        """Whether a NED point lies in the box (boundary included, ``tol_m`` slack)."""
        return all(
            lo - tol_m <= p <= hi + tol_m
            for p, (lo, hi) in zip(pos_ned_m, (self.north_m, self.east_m, self.down_m), strict=True)
        )

    @property
    def extent_m(self) -> tuple[float, float, float]:
        """Edge lengths of the box (north, east, down)."""
        return (
            self.north_m[1] - self.north_m[0],
            self.east_m[1] - self.east_m[0],
            self.down_m[1] - self.down_m[0],
        )

    @property
    def diagonal_m(self) -> float:
        """Space diagonal of the box: no two points in it are farther apart."""
        return math.hypot(*self.extent_m)


class Base(_Model):
    """``[base]``: the base station, the only data sink, where every UAV finishes."""

    pos_ned_m: Vec3


class StaticMotion(_Model):
    """A node that stays at its ``pos_ned_m`` (a moored buoy)."""

    kind: Literal["static"]


class ConstantVelocityMotion(_Model):
    """A node moving in a straight line from ``pos_ned_m`` at t = 0 (a ship holding course)."""

    kind: Literal["constant_velocity"]
    vel_ned_m_s: Vec3


class TrackMotion(_Model):
    """A node following a piecewise-linear track of ``[t_s, n_m, e_m, d_m]`` points.

    Before the first point the node holds the first position, after the last the last.
    Times strictly increase; the node's ``pos_ned_m`` must be the track position at t = 0.
    """

    kind: Literal["track"]
    points: Annotated[tuple[tuple[Float, Float, Float, Float], ...], Field(min_length=2)]

    @field_validator("points")
    @classmethod
    def _times_increase(
        cls, points: tuple[tuple[float, float, float, float], ...]
    ) -> tuple[tuple[float, float, float, float], ...]:
        for k in range(1, len(points)):
            if not points[k][0] > points[k - 1][0]:
                raise ValueError(
                    f"track times must strictly increase: point {k} has t_s = {points[k][0]} "
                    f"after t_s = {points[k - 1][0]}"
                )
        return points


Motion = Annotated[StaticMotion | ConstantVelocityMotion | TrackMotion, Field(discriminator="kind")]
MOTION_KINDS = ("static", "constant_velocity", "track")


class Node(_Model):
    """``[[nodes]]``: a sensor node holding ``data_bits`` to be collected and delivered."""

    id: Id
    pos_ned_m: Vec3  # position at t = 0
    data_bits: PositiveFloat
    motion: Motion

    def pos_ned_at(self, t_s: float) -> tuple[float, float, float]:
        """Where the node is at mission time ``t_s`` (NED metres)."""
        m = self.motion
        if isinstance(m, StaticMotion):
            return self.pos_ned_m
        if isinstance(m, ConstantVelocityMotion):
            p, v = self.pos_ned_m, m.vel_ned_m_s
            return (p[0] + v[0] * t_s, p[1] + v[1] * t_s, p[2] + v[2] * t_s)
        times = [pt[0] for pt in m.points]
        return (
            float(np.interp(t_s, times, [pt[1] for pt in m.points])),
            float(np.interp(t_s, times, [pt[2] for pt in m.points])),
            float(np.interp(t_s, times, [pt[3] for pt in m.points])),
        )

    def pos_ned_at_times(self, t_s: NDArray[np.float64]) -> NDArray[np.float64]:
        """Vectorised :meth:`pos_ned_at`: times of shape ``(k,)`` -> positions ``(k, 3)``."""
        t = np.asarray(t_s, dtype=np.float64).reshape(-1)
        m = self.motion
        p0 = np.asarray(self.pos_ned_m, dtype=np.float64)
        if isinstance(m, StaticMotion):
            return np.tile(p0, (t.size, 1))
        if isinstance(m, ConstantVelocityMotion):
            return p0 + np.outer(t, np.asarray(m.vel_ned_m_s, dtype=np.float64))
        pts = np.asarray(m.points, dtype=np.float64)
        return np.column_stack([np.interp(t, pts[:, 0], pts[:, j]) for j in (1, 2, 3)])

    def vel_ned_at(self, t_s: float) -> tuple[float, float, float]:
        """The node's velocity at ``t_s`` (m/s); on a track vertex, the velocity of the next leg."""
        m = self.motion
        if isinstance(m, StaticMotion):
            return (0.0, 0.0, 0.0)
        if isinstance(m, ConstantVelocityMotion):
            return m.vel_ned_m_s
        pts = m.points
        if t_s < pts[0][0] or t_s >= pts[-1][0]:
            return (0.0, 0.0, 0.0)
        k = next(i for i in range(1, len(pts)) if t_s < pts[i][0])
        dt = pts[k][0] - pts[k - 1][0]
        return (
            (pts[k][1] - pts[k - 1][1]) / dt,
            (pts[k][2] - pts[k - 1][2]) / dt,
            (pts[k][3] - pts[k - 1][3]) / dt,
        )

    def motion_breakpoints_s(self, t_end_s: float) -> tuple[float, ...]:
        """Times in ``[0, t_end_s]`` between which the motion is linear (for area checks)."""
        inner: list[float] = []
        if isinstance(self.motion, TrackMotion):
            inner = [pt[0] for pt in self.motion.points if 0.0 < pt[0] < t_end_s]
        return (0.0, *inner, t_end_s)


CompanionTuning = Literal["nominal", "poor"]


class Uav(_Model):
    """``[[uavs]]``: one UAV, its start state, batteries, buffer and long-range link.

    ``drain_factor`` is simulator truth (energy drawn x this); planners assume 1.
    ``companion_tuning`` selects the companion controller's weights: ``"nominal"``, or
    ``"poor"`` (thesis 8.3): a controller tuned to perform poorly, so that the UAV overshoots
    its turns and falls behind its plan for the replanning loop to repair. The companion
    defines the tuning (:mod:`companion.daemon.nmpc_setup`); the scenario only names the
    intent.
    """

    id: Id
    airframe: Str
    start_pos_ned_m: Vec3
    start_course_rad: Float
    start_airspeed_m_s: PositiveFloat
    battery_propulsion_j: PositiveFloat
    battery_transceiver_j: PositiveFloat
    battery_reserve_01: Annotated[Float, Field(ge=0.0, lt=1.0)]
    buffer_bits: PositiveFloat
    drain_factor: PositiveFloat = 1.0
    link: LinkProfile
    companion_tuning: CompanionTuning = "nominal"

    @field_validator("airframe")
    @classmethod
    def _known_airframe(cls, name: str) -> str:
        known = known_airframes()
        if name not in known:
            raise ValueError(f"unknown airframe {name!r}; known: {', '.join(known)}")
        return name


def _even_at_least_4(value: int) -> int:
    if value < 4 or value % 2:
        raise ValueError(f"must be an even integer >= 4, got {value}")
    return value


def _unit_vectors(d: int) -> NDArray[np.float64]:
    """Directions xi_kl of thesis eq. 5.9 for discretisation level ``d``.

    theta_k = 2 pi k / d (k = 1..d) and phi_l = 2 pi l / d (l = 1..d/2): the same angular
    step in azimuth and in polar angle, phi running from 2 pi / d to pi. Rows are ordered
    k-major (row = (k - 1) * d/2 + (l - 1)); shape ``(d * d / 2, 3)``. The d rows with
    phi = pi coincide (all point along -z); they are kept so that the count matches the
    thesis' M_con = d * d/2 - 1 (5.33).
    """
    k = np.arange(1, d + 1)
    lat = np.arange(1, d // 2 + 1)
    theta = 2.0 * np.pi * k / d
    phi = 2.0 * np.pi * lat / d
    th, ph = np.meshgrid(theta, phi, indexing="ij")
    xi = np.stack([np.cos(th) * np.sin(ph), np.sin(th) * np.sin(ph), np.cos(ph)], axis=-1)
    return xi.reshape(-1, 3)


class Planner(_Model):
    """``[planner]``: the crude planner's settings (thesis 5.2, values of 7.2)."""

    method: Literal["fast", "milp", "combined"]
    dt_s: PositiveFloat
    horizon_steps: Annotated[int, Strict(), Field(ge=1)]
    v_min_m_s: PositiveFloat
    v_max_m_s: PositiveFloat
    d_vel: Int
    d_con: Int
    alpha_vel: Annotated[Float, Field(gt=0.0, le=1.0)]
    r_con_m: PositiveFloat
    c_sensor_bps: PositiveFloat
    c_max_bps: PositiveFloat
    c_max_in_bps: PositiveFloat
    c_max_out_bps: PositiveFloat
    anti_collision_ned_m: tuple[NonNegFloat, NonNegFloat, NonNegFloat]
    d_wp_m: PositiveFloat
    gamma_finish: PositiveFloat
    r_acc: tuple[NonNegFloat, NonNegFloat, NonNegFloat]
    propulsion_j_per_m: NonNegFloat
    transceiver_j_per_step: NonNegFloat
    data_flow: Bool
    three_d: Bool
    replan_period_s: PositiveFloat
    milp_time_limit_s: PositiveFloat

    _even = field_validator("d_vel", "d_con")(_even_at_least_4)

    @field_validator("v_max_m_s")
    @classmethod
    def _v_order(cls, v_max: float, info: Any) -> float:
        v_min = info.data.get("v_min_m_s")
        if v_min is not None and v_max < v_min:
            raise ValueError(f"v_max_m_s = {v_max} must be >= v_min_m_s = {v_min}")
        return v_max

    @property
    def horizon_s(self) -> float:
        """Planning horizon N * dt (s)."""
        return self.horizon_steps * self.dt_s

    @property
    def M_finish(self) -> int:
        """Big-M of the finish-time constraint 5.27: M_finish = N."""
        return self.horizon_steps

    @property
    def M_con(self) -> int:
        """Big-M of the connectivity constraint 5.33: D_con * D_con/2 - 1."""
        return self.d_con * (self.d_con // 2) - 1

    @property
    def xi_vel(self) -> NDArray[np.float64]:
        """Unit vectors of eq. 5.9 for the speed estimate (5.10-5.12), shape (D_vel*D_vel/2, 3)."""
        return _unit_vectors(self.d_vel)

    @property
    def xi_con(self) -> NDArray[np.float64]:
        """Unit vectors of eq. 5.9 for the range estimate (5.30-5.33), shape (D_con*D_con/2, 3)."""
        return _unit_vectors(self.d_con)


class Wind(_Model):
    """``[wind]``: steady wind (NED, m/s, the velocity of the air) and Dryden turbulence level."""

    steady_ned_m_s: Vec3 = (0.0, 0.0, 0.0)
    turbulence: Literal["none", "light", "moderate"] = "none"


class Companion(_Model):
    """``[companion]``: which controller flies the plan, with its horizon and step."""

    controller: Literal["guidance", "thesis"]
    horizon_steps: Annotated[int, Strict(), Field(ge=1)]
    dt_s: PositiveFloat


class Scenario(_Model):
    """A whole scenario file. Build with :func:`load_scenario` or :func:`parse_scenario`.

    Deeply immutable (sequences are tuples), hence hashable: usable as a cache key.
    """

    scenario: ScenarioInfo
    origin: Origin
    area: Area
    base: Base
    nodes: Annotated[tuple[Node, ...], Field(min_length=1)]
    uavs: Annotated[tuple[Uav, ...], Field(min_length=1)]
    planner: Planner
    wind: Wind = Wind()
    companion: Companion

    # --- lookups -------------------------------------------------------------------------

    def node(self, node_id: str) -> Node:
        """The node with this id; ``KeyError`` names the id otherwise."""
        for n in self.nodes:
            if n.id == node_id:
                return n
        raise KeyError(f"scenario {self.scenario.name!r} has no node {node_id!r}")

    def uav(self, uav_id: str) -> Uav:
        """The UAV with this id; ``KeyError`` names the id otherwise."""
        for u in self.uavs:
            if u.id == uav_id:
                return u
        raise KeyError(f"scenario {self.scenario.name!r} has no UAV {uav_id!r}")

    @property
    def ltp(self) -> LocalTangentPlane:
        """The scenario's local tangent plane (NED <-> WGS84)."""
        return LocalTangentPlane(self.origin.lat_deg, self.origin.lon_deg, self.origin.alt_amsl_m)

    # --- derived MILP constants (thesis 5.2) ---------------------------------------------

    @property
    def horizon_s(self) -> float:
        """Planning horizon N * dt (s); same as ``planner.horizon_s``."""
        return self.planner.horizon_s

    @property
    def M_wp_m(self) -> float:
        """Big-M of the waypoint boxes 5.25: larger than any |p - x_wp| - d_wp in the area."""
        return self.area.diagonal_m + self.planner.d_wp_m

    @property
    def M_col_m(self) -> float:
        """Big-M of the anti-collision boxes 5.21-5.23: any separation plus the box size."""
        return max(e + d for e, d in zip(self.area.extent_m, self.planner.anti_collision_ned_m, strict=True))

    @property
    def M_vel_m_s(self) -> float:
        """Big-M of the speed estimate 5.11 / 6.3: bounds V - alpha v^T xi (+ wind term).

        V <= v_max. Every direction lies within 2 pi / D_vel of some xi (the grid step of
        eq. 5.9), so v^T xi <= V for all xi caps |v| at v_max / cos(2 pi / D_vel); for
        D_vel = 4 that cap is infinite and the area bound (diagonal / dt between two
        in-area positions) is used instead. The wind adds its magnitude.
        """
        pl = self.planner
        cap_m_s = self.area.diagonal_m / pl.dt_s
        if pl.d_vel > 4:
            cap_m_s = min(cap_m_s, pl.v_max_m_s / math.cos(2.0 * math.pi / pl.d_vel))
        return pl.v_max_m_s + pl.alpha_vel * cap_m_s + math.hypot(*self.wind.steady_ned_m_s)

    @property
    def M_msg_bits(self) -> float:
        """Big-M of 5.39: no message exceeds what one sensing step creates, c_sensor * dt."""
        return self.planner.c_sensor_bps * self.planner.dt_s

    @property
    def M_con_lambda_m(self) -> float:
        """M^{con lambda} of 5.31-5.32 (m^{con lambda} = -M): bounds |chi^T xi - R_con|."""
        return self.area.diagonal_m + self.planner.r_con_m


# --- loading and whole-scenario checks --------------------------------------------------------


def _field_path(loc: tuple[int | str, ...]) -> str:
    """Pydantic ``loc`` -> ``nodes[2].motion.points[1]`` (union tags dropped)."""
    out = ""
    prev: int | str | None = None
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        elif prev == "motion" and part in MOTION_KINDS:
            pass  # the discriminated union puts the tag in the path; the file has no such level
        else:
            out += f".{part}" if out else part
        prev = part
    return out


def _reason(err: Mapping[str, Any]) -> str:
    kind = err["type"]
    if kind == "extra_forbidden":
        return "unknown key (not part of the scenario format)"
    if kind == "missing":
        return "required field missing"
    if kind == "value_error":  # our own validators already quote the offending value
        return str(err["msg"]).removeprefix("Value error, ")
    return f"{err['msg']} (got {err['input']!r})"


def _check_whole(sc: Scenario, file: str) -> None:
    """Cross-field checks no single model can make; raises ScenarioError on the first."""
    seen: dict[str, str] = {}
    ids = [(f"nodes[{i}].id", n.id) for i, n in enumerate(sc.nodes)]
    ids += [(f"uavs[{i}].id", u.id) for i, u in enumerate(sc.uavs)]
    for path, ident in ids:
        if ident == BASE_ID:
            raise ScenarioError(file, path, f"id {BASE_ID!r} is reserved for the base station")
        if ident in seen:
            raise ScenarioError(file, path, f"duplicate id {ident!r} (also {seen[ident]})")
        seen[ident] = path

    def inside(path: str, pos: tuple[float, float, float], what: str) -> None:
        if not sc.area.contains(pos):
            raise ScenarioError(
                file,
                path,
                f"{what} {list(pos)} is outside the area box north {list(sc.area.north_m)}, "
                f"east {list(sc.area.east_m)}, down {list(sc.area.down_m)}",
            )

    inside("base.pos_ned_m", sc.base.pos_ned_m, "base")
    box_m = sc.planner.anti_collision_ned_m
    for i, u in enumerate(sc.uavs):
        inside(f"uavs[{i}].start_pos_ned_m", u.start_pos_ned_m, f"UAV {u.id!r} start")
        # 5.21-5.24 need every pair apart by the box size along at least one axis.
        for other in sc.uavs[:i]:
            gaps = [abs(a - b) for a, b in zip(u.start_pos_ned_m, other.start_pos_ned_m, strict=True)]
            if all(g < d for g, d in zip(gaps, box_m, strict=True)):
                raise ScenarioError(
                    file,
                    f"uavs[{i}].start_pos_ned_m",
                    f"UAV {u.id!r} starts inside the anti-collision box of {other.id!r}: separation "
                    f"{[round(g, 1) for g in gaps]} m is below anti_collision_ned_m = {list(box_m)} "
                    "on every axis",
                )
    horizon_s = sc.planner.horizon_s
    for i, n in enumerate(sc.nodes):
        inside(f"nodes[{i}].pos_ned_m", n.pos_ned_m, f"node {n.id!r}")
        if isinstance(n.motion, TrackMotion):
            p0 = n.pos_ned_at(0.0)
            if math.dist(p0, n.pos_ned_m) > 1.0:
                raise ScenarioError(
                    file,
                    f"nodes[{i}].motion.points",
                    f"track gives {[round(v, 1) for v in p0]} at t_s = 0 but pos_ned_m is "
                    f"{list(n.pos_ned_m)}",
                )
        # The motion is linear between breakpoints and the box is convex: checking the
        # breakpoints proves the whole path inside.
        for t_s in n.motion_breakpoints_s(horizon_s):
            p = n.pos_ned_at(t_s)
            if not sc.area.contains(p):
                raise ScenarioError(
                    file,
                    f"nodes[{i}].motion",
                    f"node {n.id!r} leaves the area during the horizon: at t_s = {t_s:.1f} it is at "
                    f"{[round(v, 1) for v in p]}, outside north {list(sc.area.north_m)}, "
                    f"east {list(sc.area.east_m)}, down {list(sc.area.down_m)}",
                )
        _check_reachable(sc, file, i)


def _check_reachable(sc: Scenario, file: str, i: int) -> None:
    """Some UAV can fly start -> node -> base within the horizon (straight lines).

    Ground speed is taken as v_max minus the steady wind speed: the worst heading, so a
    scenario that passes is reachable whatever the legs' directions.
    """
    node, pl = sc.nodes[i], sc.planner
    speed_m_s = pl.v_max_m_s - math.hypot(*sc.wind.steady_ned_m_s)
    if speed_m_s <= 0.0:
        raise ScenarioError(
            file, "wind.steady_ned_m_s", f"wind speed is not below v_max_m_s = {pl.v_max_m_s:g}"
        )
    reach_m = pl.horizon_s * speed_m_s
    # Static: the exact condition. Moving: sample the meeting time on a grid ten times finer
    # than the planner's step (the planner itself only sees positions at its steps); a UAV
    # that could be there earlier loiters, so the route costs speed * t_s to the meeting.
    static = isinstance(node.motion, StaticMotion)
    t_s = np.zeros(1) if static else np.linspace(0.0, pl.horizon_s, 10 * pl.horizon_steps + 1)
    p = node.pos_ned_at_times(t_s)  # (k, 3)
    home_m = np.linalg.norm(p - np.asarray(sc.base.pos_ned_m), axis=1)
    best_route_m, best_uav = math.inf, ""
    for u in sc.uavs:
        out_m = np.linalg.norm(p - np.asarray(u.start_pos_ned_m), axis=1)
        if static:
            route_m = out_m + home_m
        else:
            route_m = np.where(out_m <= speed_m_s * t_s + 1e-9, speed_m_s * t_s + home_m, np.inf)
        k = int(np.argmin(route_m))
        if route_m[k] < best_route_m:
            best_route_m, best_uav = float(route_m[k]), u.id
    if best_route_m > reach_m:
        where = "unreachable" if math.isinf(best_route_m) else f"{best_route_m:.0f} m (via {best_uav})"
        raise ScenarioError(
            file,
            f"nodes[{i}]",
            f"node {node.id!r} cannot be visited and brought to the base within the horizon: "
            f"shortest route start -> node -> base is {where}, but the horizon allows "
            f"{pl.horizon_steps} steps * {pl.dt_s:g} s * {speed_m_s:g} m/s "
            f"(v_max_m_s{' less the wind speed' if speed_m_s < pl.v_max_m_s else ''}) = {reach_m:.0f} m",
        )


def parse_scenario(data: Mapping[str, Any], file: str = "<scenario>") -> Scenario:
    """Validate an already-parsed TOML document; ``file`` is only used in error messages."""
    try:
        sc = Scenario.model_validate(data)
    except ValidationError as exc:
        first = exc.errors()[0]
        raise ScenarioError(file, _field_path(tuple(first["loc"])), _reason(first)) from None
    _check_whole(sc, file)
    return sc


def load_scenario(path: str | os.PathLike[str]) -> Scenario:
    """Read, parse and validate a scenario TOML file.

    Raises :class:`ScenarioError` (an :class:`InputError`) for a missing or unreadable file,
    a directory, invalid TOML (with line and column), or any invalid or infeasible value.
    """
    file = str(path)
    p = Path(path)
    if p.is_dir():
        raise ScenarioError(file, "", "is a directory, not a scenario file")
    try:
        raw = p.read_bytes()
    except FileNotFoundError:
        raise ScenarioError(file, "", "no such file") from None
    except OSError as exc:
        raise ScenarioError(file, "", f"cannot read: {exc.strerror or exc}") from None
    try:
        data = tomllib.loads(raw.decode("utf-8"))
    except UnicodeDecodeError as exc:
        raise ScenarioError(file, "", f"not UTF-8 text (byte {exc.start})") from None
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(file, "", f"invalid TOML: {exc}") from None
    except RecursionError:  # tomllib recurses once per nesting level of arrays and inline tables
        raise ScenarioError(file, "", "invalid TOML: arrays or tables nested too deeply") from None
    return parse_scenario(data, file)
