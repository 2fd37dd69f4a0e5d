"""How much slower than its plans each UAV flies, from how its lag grows while it flies them.

A plan is timed at the model's speeds. A UAV that falls behind its plans again and again (thesis
8.3: a poorly tuned controller overshoots its turns) will fly the rest of any plan slower than
that too. Its pace is 1 + the seconds it fell behind per second flown: a linear extrapolation
(a UAV that lost 20 s in its last 60 s loses a third of any time still to fly), the factor on
the planned time of what it has still to fly.

What counts is how much the lag grew between the first and the last time it was seen on each
plan, not the lag itself: a plan that reaches the vehicle late (seconds over an Iridium link)
leaves the UAV behind it from the start however well it flies, and the UAV's first plan is
taken up from a holding circle, a one-off, so it is not counted at all. Lags are signed, so a
UAV that wins time back on a plan earns it back. A pace below ``min_pace`` is none: a nominal
UAV loses a little to corners and gusts. In the seven thesis missions of the mission benchmark
only the poorly tuned UAV reached it (1.3-1.55) and, over Iridium, a nominal one once (1.17, no
node moved for it).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field


@dataclass(kw_only=True)
class _OnPlan:
    """One UAV seen on one plan: the first and the latest (mission s, lag s) there."""

    plan_id: int
    counted: bool  # not the UAV's first plan
    first: tuple[float, float]
    last: tuple[float, float]


@dataclass(kw_only=True)
class PaceTracker:
    """Per UAV the seconds lost and flown on its plans after its first.

    ``window_s`` is how long a UAV must have been seen flying those plans before it has a pace:
    one overshoot early on is not a pace yet."""

    window_s: float = 30.0
    min_pace: float = 1.1
    _lost_s: dict[str, float] = field(default_factory=dict)
    _flown_s: dict[str, float] = field(default_factory=dict)
    _on: dict[str, _OnPlan] = field(default_factory=dict)

    def observe(self, t_s: float, plan_id: int, lags_s: Mapping[str, float]) -> None:
        """At mission time ``t_s`` each UAV of ``lags_s`` flies plan ``plan_id``, that many
        seconds behind it (< 0: ahead)."""
        for uav_id, lag_s in lags_s.items():
            on = self._on.get(uav_id)
            if on is not None and on.plan_id == plan_id:
                on.last = (t_s, lag_s)
                continue
            if on is not None:
                self._lost_s[uav_id], self._flown_s[uav_id] = self._totals_s(uav_id, on)
            self._on[uav_id] = _OnPlan(plan_id=plan_id, counted=on is not None, first=(t_s, lag_s),
                                       last=(t_s, lag_s))

    def pace(self) -> dict[str, float]:
        """Per UAV slower than planned (pace >= ``min_pace``): the factor on the planned time
        of the rest of its plan."""
        out = {}
        for uav_id, on in self._on.items():
            lost_s, flown_s = self._totals_s(uav_id, on)
            if flown_s >= self.window_s and 1.0 + lost_s / flown_s >= self.min_pace:
                out[uav_id] = 1.0 + lost_s / flown_s
        return out

    def _totals_s(self, uav_id: str, on: _OnPlan) -> tuple[float, float]:
        """The UAV's seconds lost and flown on its counted plans, ``on`` (its current) included."""
        lost_s, flown_s = self._lost_s.get(uav_id, 0.0), self._flown_s.get(uav_id, 0.0)
        if on.counted:
            lost_s += on.last[1] - on.first[1]
            flown_s += on.last[0] - on.first[0]
        return lost_s, flown_s
