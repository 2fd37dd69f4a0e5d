"""Holding points: where each UAV circles once its mission is flown, clear of the others.

A plan ends every UAV at the base, and a vehicle that has flown its whole mission circles its
last waypoint at the autopilot's loiter radius. Two UAVs circling the base would sit inside
each other's anti-collision box, and a UAV still coming home would fly through the circle of
one already there. So each mission gets one more waypoint after the base: the UAV's holding
point, on a ring around the base, one point per UAV of the plan, evenly spaced. A UAV comes
home on the bearing of its last node; the ring is turned (UAVs in the order of those bearings)
so that the other UAVs' holding points are as far as can be from that bearing, the angle
``alpha``, and then so that each point is as near its own UAV's bearing as can be. The ring's
radius keeps

* two holding circles apart: chord >= 2 loiter radii + the box's horizontal diagonal + margin;
* every circle clear of the other UAVs' way home, straight in to the base:
  radius * sin(alpha) >= loiter radius + diagonal + margin (alpha capped at 90 deg: beyond,
  the base itself is the nearest point of the way);
* every circle clear of the other UAVs' way out from the base to their own points, which are
  ``2 pi / n`` away: the same with that angle.

(Inside the box means closer than the box on every axis, so a horizontal distance of at
least the box's horizontal diagonal is outside it at any altitude.) The data is handed to the
base on the way in (the base is within R_con as the UAV passes over it); the holding circle
need not be. A plan of one UAV gets no holding point: it circles the base, with nobody near.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace

import numpy as np

from protocol.mission import TimedWaypoint, Vec3
from protocol.plan import Plan
from protocol.scenario import Scenario
from protocol.units import GRAVITY_M_S2

ROTATION_STEPS = 720  # ring rotations tried: 0.5 deg apart
DEFAULT_LOITER_RADIUS_M = 80.0  # the autopilots' AMPE_LOIT_RAD default
HOLDING_BANK_DEG = 25.0
"""The bank a holding circle is sized for: below the autopilot's 30 deg limit, which keeps the
rest for gusts and for capturing the circle."""


def holding_loiter_radius_m(scenario: Scenario) -> float:
    """The loiter radius to hold at: the autopilots' default, or, in a steady wind, the least
    radius a UAV at the planner's top airspeed holds on the downwind side of its circle (ground
    speed airspeed + wind) at :data:`HOLDING_BANK_DEG`.

    An autopilot that cannot bank enough for its circle drifts downwind by about the circle's
    size: in the thesis' 5 m/s wind an 80 m circle needs 34 deg of bank downwind, and a UAV
    holding 160 m from the base came within 20 m of it, across another UAV's way home.
    """
    wind_m_s = math.hypot(*scenario.wind.steady_ned_m_s[:2])
    ground_m_s = scenario.planner.v_max_m_s + wind_m_s
    needed_m = ground_m_s**2 / (GRAVITY_M_S2 * math.tan(math.radians(HOLDING_BANK_DEG)))
    return max(DEFAULT_LOITER_RADIUS_M, float(math.ceil(needed_m)))


@dataclass(frozen=True, kw_only=True)
class HoldingRule:
    """The ring of holding points around the base of one scenario."""

    base_ned_m: Vec3
    loiter_radius_m: float  # the autopilot's loiter radius (AMPE_LOIT_RAD)
    box_diagonal_m: float  # horizontal diagonal of the anti-collision box
    north_m: tuple[float, float]  # the area box the holding points must stay in
    east_m: tuple[float, float]
    at_base_m: float  # a plan's last waypoint this close to the base ends at the base
    cruise_m_s: float  # the leg to the holding point of a UAV already at the base (no leg left)
    margin_m: float = 10.0  # for the vehicles' tracking error

    @classmethod
    def of(cls, sc: Scenario, *, loiter_radius_m: float) -> HoldingRule:
        box = sc.planner.anti_collision_ned_m
        return cls(
            base_ned_m=sc.base.pos_ned_m,
            loiter_radius_m=loiter_radius_m,
            box_diagonal_m=math.hypot(box[0], box[1]),
            north_m=sc.area.north_m,
            east_m=sc.area.east_m,
            at_base_m=math.sqrt(3.0) * sc.planner.d_wp_m,  # the corner of the base's visit box
            cruise_m_s=sc.planner.v_max_m_s,
        )

    def points(self, plan: Plan) -> dict[str, Vec3]:
        """Each UAV's holding point (NED, the base's altitude); empty for a plan of one UAV or
        when the ring does not fit in the area box."""
        return self.points_for({up.uav_id: self._home_bearing_rad(up.uav_id, plan) for up in plan.uavs})

    def points_for(self, bearings: Mapping[str, float]) -> dict[str, Vec3]:
        """The holding points of UAVs coming home on these bearings (rad from north, seen from
        the base); empty for fewer than two UAVs or when the ring does not fit in the area box."""
        n = len(bearings)
        if n < 2:
            return {}
        order = sorted(bearings, key=bearings.__getitem__)
        spacing = 2.0 * math.pi / n
        phi = np.array([bearings[u] for u in order])
        rotations = np.linspace(0.0, 2.0 * math.pi, ROTATION_STEPS, endpoint=False)
        theta = rotations[:, None] + np.arange(n)[None, :] * spacing  # (rotation, UAV)
        # angle between UAV j's holding point and UAV k's way home, every rotation
        apart = np.abs(np.angle(np.exp(1j * (theta[:, :, None] - phi[None, None, :]))))
        own = np.diagonal(apart, axis1=1, axis2=2).max(axis=1)
        apart[:, np.arange(n), np.arange(n)] = np.inf
        alpha = apart.min(axis=(1, 2))
        best = int(np.lexsort((own, -np.round(alpha, 3)))[0])
        radius_m = self._ring_radius_m(n, float(alpha[best]))
        north0, east0, down0 = self.base_ned_m
        out = {
            uav_id: (north0 + radius_m * math.cos(t), east0 + radius_m * math.sin(t), down0)
            for uav_id, t in zip(order, theta[best], strict=True)
        }
        reach_m = self.loiter_radius_m
        fits = all(
            self.north_m[0] + reach_m <= p[0] <= self.north_m[1] - reach_m
            and self.east_m[0] + reach_m <= p[1] <= self.east_m[1] - reach_m
            for p in out.values()
        )
        return out if fits else {}

    def _ring_radius_m(self, n_uavs: int, alpha_rad: float) -> float:
        """The least ring radius that keeps the circles apart and clear of the ways home
        (``alpha_rad`` off the nearest other holding point) and out (see the module docstring)."""
        clear_m = self.loiter_radius_m + self.box_diagonal_m + self.margin_m
        chord_m = 2.0 * self.loiter_radius_m + self.box_diagonal_m + self.margin_m
        half_spacing = math.pi / n_uavs
        worst_angle = min(alpha_rad, 2.0 * half_spacing, math.pi / 2.0)
        if worst_angle <= 0.0:
            return math.inf
        return max(clear_m / math.sin(worst_angle), chord_m / (2.0 * math.sin(half_spacing)))

    def _home_bearing_rad(self, uav_id: str, plan: Plan) -> float:
        """Bearing from the base of where the UAV comes home from: its last node, or where it
        is when it has none left."""
        up = plan.uav(uav_id)
        nodes = [t.to_ned_m for t in up.tokens if t.target_id in up.visits]
        north, east = nodes[-1][:2] if nodes else up.path[0].pos_ned_m[:2]
        return math.atan2(east - self.base_ned_m[1], north - self.base_ned_m[0])

    def extend(self, waypoints: Sequence[TimedWaypoint], plan: Plan, uav_id: str) -> list[TimedWaypoint]:
        """``waypoints`` of ``uav_id`` in ``plan``, ending at the base, followed by the leg to its
        holding point, flown at the last leg's speed (``cruise_m_s`` for a UAV planned at the
        base already: it has no leg left, and without its holding point it would circle the
        base, where the others come home); the stay at the base goes (the UAV waits at its
        holding point instead). Unchanged when there is no holding point for it or the
        waypoints do not end at the base."""
        out = list(waypoints)
        point_ned_m = self.points(plan).get(uav_id)
        speed_m_s = next((w.speed_m_s for w in reversed(out) if w.speed_m_s), self.cruise_m_s)
        if point_ned_m is None or not out or math.dist(out[-1].pos_ned_m, self.base_ned_m) > self.at_base_m:
            return out
        last = replace(out[-1], hold_s=0.0)
        leg_s = math.dist(last.pos_ned_m, point_ned_m) / speed_m_s
        return [*out[:-1], last, TimedWaypoint(pos_ned_m=point_ned_m, arrival_s=last.arrival_s + leg_s,
                                               speed_m_s=speed_m_s)]


__all__ = ["DEFAULT_LOITER_RADIUS_M", "HoldingRule", "holding_loiter_radius_m"]
