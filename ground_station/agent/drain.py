"""How much faster than the planners' energy model a UAV really drains its propulsion battery.

The planners charge ``propulsion_j_per_m`` per metre flown through the air at cruise speed
(thesis 5.44); a UAV with a worn battery or a draggy airframe draws more (thesis 9.1: three
times as fast). The estimator compares the battery reports with what the model would have
drawn over the same flight, over the last ``window_s``: at air speed ``V`` (ground velocity
minus the scenario's steady wind) the model's draw per metre is taken to grow as
``(V / V_cruise)^2`` (parasitic drag dominates at these speeds), so a UAV that flew fast to
catch up on its plan is not mistaken for a drained one. The turns still cost what the model
does not charge (a UAV flying the thesis routes measures 1.3-1.4): a ratio below
``anomaly_ratio`` is the model's own error and reads 1, as does anything below 1, so a plan is
never made on less energy per metre than the model's.

The planners keep their linear model: a UAV that drains ``k`` times faster can fly, on the
model, what ``(E - E_reserve) / k`` pays for, so the fleet state gives them that usable energy
(:func:`planning_battery_j`), and the plan's predicted battery is in the same units.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

Vec3 = tuple[float, float, float]


@dataclass(frozen=True, kw_only=True)
class DrainSettings:
    """``min_air_m``: the least air distance (at cruise speed) the ratio is measured over
    (shorter: it reads 1); ``anomaly_ratio``: the least ratio taken for a real drain."""

    window_s: float = 120.0
    min_air_m: float = 600.0
    anomaly_ratio: float = 1.8
    max_ratio: float = 10.0


class DrainEstimator:
    """The drain ratio of one UAV from its (time, battery, ground velocity) reports."""

    def __init__(self, *, propulsion_j_per_m: float, cruise_air_m_s: float, wind_ned_m_s: Vec3,
                 settings: DrainSettings | None = None) -> None:
        self._j_per_m = propulsion_j_per_m
        self._cruise_m_s = cruise_air_m_s
        self._wind = wind_ned_m_s
        self.settings = settings or DrainSettings()
        # (t_s, battery_j, model metres: air distance weighted by (V / V_cruise)^2, cumulative)
        self._samples: deque[tuple[float, float, float]] = deque()
        self._last_vel: Vec3 | None = None

    def observe(self, t_s: float, battery_j: float, vel_ned_m_s: Vec3) -> None:
        if self._samples and t_s <= self._samples[-1][0]:
            return  # a repeated or older fix adds nothing
        model_m = 0.0
        if self._samples and self._last_vel is not None:
            t_prev, _, model_prev = self._samples[-1]
            air_m_s = math.dist(self._last_vel, self._wind)  # |v_ground - v_wind|
            model_m = model_prev + air_m_s * (air_m_s / self._cruise_m_s) ** 2 * (t_s - t_prev)
        self._samples.append((t_s, battery_j, model_m))
        self._last_vel = vel_ned_m_s
        while len(self._samples) > 2 and self._samples[1][0] <= t_s - self.settings.window_s:
            self._samples.popleft()

    @property
    def ratio(self) -> float:
        """Real draw over the model's, over the window; 1 until enough has been flown."""
        if len(self._samples) < 2 or self._j_per_m <= 0.0:
            return 1.0
        _, e0_j, d0_m = self._samples[0]
        _, e1_j, d1_m = self._samples[-1]
        if d1_m - d0_m < self.settings.min_air_m:
            return 1.0
        measured = (e0_j - e1_j) / (self._j_per_m * (d1_m - d0_m))
        return 1.0 if measured < self.settings.anomaly_ratio else min(self.settings.max_ratio, measured)


def planning_battery_j(battery_j: float, reserve_j: float, ratio: float) -> float:
    """The battery the planners' model should see for a UAV draining ``ratio`` times as fast:
    the same reserve, the usable energy above it divided by the ratio."""
    return reserve_j + (battery_j - reserve_j) / ratio
