"""Least turning within one leg: a lower bound on the acceleration a UAV spends between stops.

A leg is the part of a UAV's path between two consecutive stops (its start, a node's visit
box, the base's box) flown in a given number of steps T: the air velocities v_0 .. v_{T-1}
whose displacement ``dt * sum(v_j + w)`` leads from the first stop's box into the second's.
Each velocity obeys the thesis MILP's speed model (5.10-5.13: V in [v_min, v_max], one
selected sector); the cost is the acceleration between consecutive velocities of the leg
(5.18-5.20), not the turns at its ends — except that a leg ending home before the horizon's
end also pays the deceleration to holding station (air velocity -w) at the base. With more
time than the straight leg needs the UAV cannot fly slower than v_min, so it must turn to
waste the distance — a cost the single-UAV LP with sectors relaxed does not see (it flies
slowly, straight, for free).

The least such cost is a small MILP (T steps, d_vel binaries each), solved once per (from,
to, T) and cached; HiGHS' dual bound is used, so a leg stopped at its time limit still
gives a valid (weaker) bound. Dropping the flight box, the resources and every other leg
only removes constraints, so in every plan the acceleration between the velocities of a
leg is at least the leg's bound.
"""

from __future__ import annotations

import highspy
import numpy as np

from ground_station.planning.lp import Lp
from ground_station.planning.milp import acceleration_columns, sector_rows, velocity_columns
from ground_station.planning.problem import PlanningProblem

Stop = tuple[np.ndarray, float]  # a stop's centre in planned coordinates and its box half-width


class LegBounds:
    """Cached least within-leg acceleration per (from stop, to stop, steps) of one problem."""

    def __init__(self, problem: PlanningProblem, *, time_limit_s: float = 20.0) -> None:
        self.problem = problem
        self.time_limit_s = time_limit_s
        self._cache: dict[tuple[str, str, int, bool], float] = {}
        self.solve_time_s = 0.0

    def bound(
        self,
        key_a: str,
        a: Stop,
        key_b: str,
        b: Stop,
        n_steps: int,
        *,
        holds_after: bool,
        time_limit_s: float | None = None,
    ) -> float:
        """Least acceleration within a leg of ``n_steps`` from stop a to stop b (keys name them);
        ``holds_after``: the UAV holds station from the leg's end (home before the horizon's end).
        ``time_limit_s`` shortens this solve's limit (a weaker bound, cached as it is)."""
        key = (key_a, key_b, n_steps, holds_after)
        if key not in self._cache:
            limit = self.time_limit_s if time_limit_s is None else min(self.time_limit_s, time_limit_s)
            self._cache[key] = self._solve(a, b, n_steps, holds_after, max(0.01, limit))
        return self._cache[key]

    def _solve(self, a: Stop, b: Stop, n_steps: int, holds_after: bool, time_limit_s: float) -> float:
        if n_steps <= 1 and not holds_after:
            return 0.0  # one velocity: no acceleration inside the leg
        if n_steps < 1:
            return 0.0
        pr = self.problem
        par = pr.params
        lp = Lp()
        vs: list[list[int]] = []
        all_sectors = tuple(range(pr.xi_vel.shape[0]))
        for _ in range(n_steps):
            vv, V = velocity_columns(lp, pr)
            lp.row([V], [1.0], par.v_min_m_s, par.v_max_m_s)  # 5.13: not home inside a leg
            sector_rows(lp, pr, vv, V, all_sectors)
            vs.append(vv)
        for j in range(n_steps - 1):
            acceleration_columns(lp, pr, vs[j], vs[j + 1])
        if holds_after:  # holding station at the base: air velocity -w, as 5.13 at home
            hold = [lp.var(float(-w), float(-w)) for w in pr.wind]
            acceleration_columns(lp, pr, vs[-1], hold)
        slack = a[1] + b[1]
        disp = b[0] - a[0] - n_steps * par.dt_s * pr.wind  # what the air velocities must cover
        for d in range(pr.dims):
            lp.row([v[d] for v in vs], [par.dt_s] * n_steps, float(disp[d] - slack), float(disp[d] + slack))
        h = highspy.Highs()
        h.silent()
        h.setOptionValue("threads", 1)
        h.setOptionValue("time_limit", time_limit_s)
        h.setOptionValue("mip_rel_gap", 1e-6)
        h.passModel(lp.highs_lp())
        h.run()
        self.solve_time_s += h.getRunTime()
        if h.getModelStatus() == highspy.HighsModelStatus.kInfeasible:
            return float("inf")  # the leg cannot be flown in n_steps
        return max(0.0, float(h.getInfo().mip_dual_bound))
