"""The time-indexed MILP of thesis 5.2 and app. C, on HiGHS, every part switchable.

Parts (all per UAV p and grid step i; equation numbers of the thesis):

* UAV model with wind (5.5, 6.1-6.4): ``x[i+1] = x[i] + dt (v[i] + w)``, v the air velocity.
* Polyhedral speed (5.10-5.12): ``V >= v.xi_k`` for all k, and for the one selected
  direction ``v.xi_k >= alpha_vel V`` (written with alpha on V: with alpha on v.xi as printed
  the two inequalities only admit V = 0). Speed band (5.13): ``v_min (1 - b_home) <= V <=
  v_max``; at home the UAV holds station (V may drop to 0, the base box keeps it there).
* Acceleration cost (5.18-5.20), flight box (5.14-5.16), anti-collision boxes (5.21-5.24),
  relaxed while either UAV is home.
* Task assignment with visit boxes (5.25-5.26), each node once; home box with stay-true,
  finish time (5.27-5.29). Moving nodes: the box sits at the node's predicted position at
  each step.
* Connectivity (5.30-5.33): lambda_k <=> chi.xi_k <= R_con, b_con <=> all lambda_k
  (``connectivity_iff=False`` keeps only the direction b_con => in range, which is all the
  data flow needs and has the same optimum).
* Delay-tolerant data flow (5.34-5.43): messages m[h, i, (s, j)] created by UAV s at step j,
  rates c[h, q, i, (s, j)], buffer sizes, the base the only sink, C_max when connected,
  C_max_out / C_max_in, plus every message delivered to the base by the horizon.
* Resources (5.44-5.45): propulsion energy from V, transceiver energy per sensor step.

A :class:`Corridor` restricts the model around a reference route (visit windows, allowed
speed sectors, connectivity only where the reference comes close): the decomposed planner's
timing and data-flow stage. Without one the model is the monolithic thesis MILP.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import highspy
import numpy as np

from ground_station.planning.feasibility import InfeasibleMission, precheck
from ground_station.planning.lp import INF, Lp
from ground_station.planning.problem import PlanningProblem
from ground_station.planning.schedule import (
    BASE,
    Schedule,
    Transfer,
    UavSchedule,
    air_velocities,
    deliveries_after,
    schedule_to_plan,
)
from protocol.plan import Plan


@dataclass(frozen=True, kw_only=True)
class MilpParts:
    """Which parts of the thesis MILP are built (all on by default; data flow from the problem)."""

    speed: bool = True
    acceleration: bool = True
    flight_box: bool = True
    anti_collision: bool = True
    finish: bool = True
    data_flow: bool | None = None  # None: the problem's ``data_flow`` parameter
    connectivity_iff: bool = True
    require_delivery: bool = True
    resources: bool = True


@dataclass(frozen=True, kw_only=True)
class Corridor:
    """Restriction of the MILP around a reference schedule (decomposition).

    ``visit_windows[(uav, node)] = (lo, hi)``: the node may only be visited by that UAV in
    steps lo..hi. ``finish_lo[uav]``: earliest step at home. ``sectors[uav][i]``: speed
    directions allowed at step i. ``con_steps[(a, b)]``: steps at which the pair may be
    connected (absent pair: never).
    """

    visit_windows: dict[tuple[str, str], tuple[int, int]]
    finish_lo: dict[str, int]
    sectors: dict[str, list[tuple[int, ...]]] | None = None
    con_steps: dict[tuple[str, str], tuple[int, ...]] | None = None
    collision_sides: dict[tuple[str, str, int], tuple[int, float]] | None = None


def corridor_around(
    problem: PlanningProblem,
    ref: Schedule,
    *,
    window_steps: int = 2,
    sector_spread: int = 0,
    sector_steps: int = 1,
    con_margin_m: float = 250.0,
    collision_margin_m: float = 300.0,
) -> Corridor:
    """A corridor around a reference schedule: its assignment and order, loosened in time."""
    n_steps = problem.params.horizon_steps
    windows: dict[tuple[str, str], tuple[int, int]] = {}
    finish_lo: dict[str, int] = {}
    sectors: dict[str, list[tuple[int, ...]]] = {}
    xi = problem.xi_vel
    k_total = xi.shape[0]
    d_az = problem.params.d_vel
    for u in ref.uavs:
        for step, tgt in u.visits:
            if tgt != BASE:
                windows[(u.uav_id, tgt)] = (max(1, step - window_steps), min(n_steps, step + window_steps))
        finish_lo[u.uav_id] = max(1, u.finish_step - window_steps)
        v = air_velocities(problem, u)[:n_steps]
        best = np.argmax(v @ xi.T, axis=1)
        per_step: list[tuple[int, ...]] = []
        for i in range(n_steps):
            allowed: set[int] = set()
            for j in range(max(0, i - sector_steps), min(n_steps, i + sector_steps + 1)):
                k = int(best[j])
                ring, az = divmod(k, d_az)
                for da in range(-sector_spread, sector_spread + 1):
                    for dr in (-1, 0, 1) if problem.dims == 3 else (0,):
                        r2 = ring + dr
                        if 0 <= r2 < k_total // d_az:
                            allowed.add(r2 * d_az + (az + da) % d_az)
            per_step.append(tuple(sorted(allowed)))
        sectors[u.uav_id] = per_step
    con_steps: dict[tuple[str, str], tuple[int, ...]] = {}
    if problem.params.data_flow:
        holders = [u.uav_id for u in ref.uavs] + [BASE]
        base = problem.project(problem.base_pos_ned_m)

        def pos_at(h: str, i: int) -> np.ndarray:
            if h == BASE:
                return base
            s = ref.uav(h)
            return s.pos[min(i, s.finish_step)]

        reach = problem.params.r_con_m + con_margin_m
        for a_k in range(len(holders)):
            for b_k in range(a_k + 1, len(holders)):
                a, b = holders[a_k], holders[b_k]
                steps = tuple(
                    i
                    for i in range(1, n_steps + 1)
                    if float(np.linalg.norm(pos_at(a, i) - pos_at(b, i))) <= reach
                )
                if steps:
                    con_steps[(a, b)] = steps
    sides: dict[tuple[str, str, int], tuple[int, float]] = {}
    sep = np.asarray(problem.params.anti_collision_ned_m[: problem.dims])
    for a_k, ua in enumerate(ref.uavs):
        for ub in ref.uavs[a_k + 1 :]:
            for i in range(1, n_steps + 1):
                diff = ua.pos[min(i, ua.finish_step)] - ub.pos[min(i, ub.finish_step)]
                room = np.abs(diff) - sep
                axis = int(np.argmax(room))
                if room[axis] >= collision_margin_m:
                    sides[(ua.uav_id, ub.uav_id, i)] = (axis, float(np.sign(diff[axis])))
    return Corridor(
        visit_windows=windows,
        finish_lo=finish_lo,
        sectors=sectors,
        con_steps=con_steps,
        collision_sides=sides,
    )


@dataclass
class _Index:
    """Column indices of the model's variable families."""

    x: dict[tuple[int, int], list[int]] = field(default_factory=dict)  # (p, i) -> per-axis
    v: dict[tuple[int, int], list[int]] = field(default_factory=dict)
    V: dict[tuple[int, int], int] = field(default_factory=dict)
    bvel: dict[tuple[int, int], dict[int, int]] = field(default_factory=dict)
    wacc: dict[tuple[int, int], list[int]] = field(default_factory=dict)
    bwp: dict[tuple[int, int, int], int] = field(default_factory=dict)  # (p, i, w); w = W for home
    theta: dict[int, int] = field(default_factory=dict)
    eta: int = -1
    bcol: dict[tuple[int, int, int], list[int]] = field(default_factory=dict)
    lam: dict[tuple[int, int, int], list[int]] = field(default_factory=dict)  # (a, b, i); holders, base = P
    bcon: dict[tuple[int, int, int], int] = field(default_factory=dict)
    msgs: list[tuple[int, int]] = field(default_factory=list)  # (s, j); j = 0 with s held data
    m: dict[tuple[int, int, int], int] = field(default_factory=dict)  # (h, i, msg)
    c: dict[tuple[int, int, int, int], int] = field(default_factory=dict)  # (h, q, i, msg)


@dataclass(frozen=True, kw_only=True)
class MilpResult:
    """The solve's outcome: best schedule (None when none found), objective, bound and gap."""

    schedule: Schedule | None
    objective: float | None
    bound: float | None
    gap: float | None
    status: str
    solve_time_s: float
    num_cols: int
    num_rows: int
    num_int: int


def velocity_columns(lp: Lp, problem: PlanningProblem) -> tuple[list[int], int]:
    """One step's air velocity v (per axis, within the polyhedron's box) and speed V columns."""
    par = problem.params
    vb = [par.v_max_m_s / problem.speed_inner_factor] * problem.dims
    if problem.dims == 3:
        vb[2] = par.max_climb_m_s
    return [lp.var(-b, b) for b in vb], lp.var(0.0, par.v_max_m_s)


def sector_rows(
    lp: Lp, problem: PlanningProblem, vv: list[int], V: int, allowed: tuple[int, ...]
) -> dict[int, int]:
    """The polyhedral speed of one step (5.10-5.12): V above every face, one selected sector
    ``k`` (a binary per allowed sector) with ``v.xi_k >= alpha V``. Returns the binaries by k."""
    par = problem.params
    xi = problem.xi_vel
    dims = problem.dims
    m_vel = par.v_max_m_s / problem.speed_inner_factor * math.sqrt(dims) + par.alpha_vel * par.v_max_m_s
    for k in range(xi.shape[0]):
        lp.row([V, *vv], [1.0, *(-xi[k]).tolist()], 0.0, INF)  # 5.10
    bv: dict[int, int] = {}
    for k in allowed:
        b = lp.binary()
        bv[k] = b
        # 5.11: v.xi_k - alpha V >= -M (1 - b)
        lp.row([*vv, V, b], [*xi[k].tolist(), -par.alpha_vel, -m_vel], -m_vel, INF)
    lp.row(list(bv.values()), [1.0] * len(bv), 1.0, 1.0)  # 5.12
    return bv


def acceleration_columns(lp: Lp, problem: PlanningProblem, v_a: list[int], v_b: list[int]) -> list[int]:
    """The acceleration cost of one step pair (5.18-5.20): ``w_d >= |v_b,d - v_a,d|`` at cost r_d."""
    r = problem.params.r_acc[: problem.dims]
    ws = [lp.var(0.0, INF, cost=float(r[d])) for d in range(problem.dims)]
    for d in range(problem.dims):
        lp.row([ws[d], v_b[d], v_a[d]], [1.0, -1.0, 1.0], 0.0, INF)
        lp.row([ws[d], v_b[d], v_a[d]], [1.0, 1.0, -1.0], 0.0, INF)
    return ws


class MilpModel:
    """The thesis MILP for one problem, built once, solvable with a warm start and a time limit."""

    def __init__(
        self, problem: PlanningProblem, *, parts: MilpParts | None = None, corridor: Corridor | None = None
    ) -> None:
        self.problem = problem
        self.parts = parts or MilpParts()
        self.corridor = corridor
        self.data_flow = problem.params.data_flow if self.parts.data_flow is None else self.parts.data_flow
        self.lp = Lp()
        self.ix = _Index()
        self._build()

    # ---------------------------------------------------------------------------- build

    def _build(self) -> None:
        pr = self.problem
        par = pr.params
        lp, ix = self.lp, self.ix
        dims = pr.dims
        n_steps = par.horizon_steps
        dt = par.dt_s
        lo = np.asarray(pr.area_lo_ned_m[:dims])
        hi = np.asarray(pr.area_hi_ned_m[:dims])
        if not self.parts.flight_box:
            lo, hi = lo - 1e4, hi + 1e4
        w = pr.wind
        xi = pr.xi_vel
        for p, u in enumerate(pr.uavs):
            x0 = pr.project(u.pos_ned_m)
            for i in range(n_steps + 1):
                if i == 0:
                    ix.x[(p, 0)] = [lp.var(float(x0[d]), float(x0[d])) for d in range(dims)]
                else:
                    ix.x[(p, i)] = [lp.var(float(lo[d]), float(hi[d])) for d in range(dims)]
            for i in range(n_steps):
                ix.v[(p, i)], ix.V[(p, i)] = velocity_columns(lp, pr)
                # 5.5 / 6.1: x[i+1] - x[i] - dt v[i] = dt w
                for d in range(dims):
                    lp.row(
                        [ix.x[(p, i + 1)][d], ix.x[(p, i)][d], ix.v[(p, i)][d]],
                        [1.0, -1.0, -dt],
                        dt * float(w[d]),
                        dt * float(w[d]),
                    )
            if self.parts.speed:
                for i in range(n_steps):
                    allowed = self._sectors(u.uav_id, i, xi.shape[0])
                    ix.bvel[(p, i)] = sector_rows(lp, pr, ix.v[(p, i)], ix.V[(p, i)], allowed)
            if self.parts.acceleration:
                for i in range(n_steps - 1):
                    ix.wacc[(p, i)] = acceleration_columns(lp, pr, ix.v[(p, i)], ix.v[(p, i + 1)])
        self._build_tasks()
        if self.parts.speed:
            for p in range(len(pr.uavs)):
                for i in range(n_steps):
                    home = ix.bwp.get((p, i, len(pr.nodes)))
                    V = ix.V[(p, i)]
                    if home is None:
                        lp.row([V], [1.0], par.v_min_m_s, INF)
                    else:  # 5.13, relaxed at home
                        lp.row([V, home], [1.0, par.v_min_m_s], par.v_min_m_s, INF)
        # 5.13 at home (V = 0 in the thesis): the UAV holds station, ground speed 0, so its
        # air velocity is -w (with no wind exactly the thesis' v = 0)
        w = pr.wind
        big_v = par.v_max_m_s / pr.speed_inner_factor + float(np.max(np.abs(w)))
        for p in range(len(pr.uavs)):
            for i in range(n_steps):
                home = ix.bwp.get((p, i, len(pr.nodes)))
                if home is None:
                    continue
                for d in range(pr.dims):
                    vd = ix.v[(p, i)][d]
                    lp.row([vd, home], [1.0, big_v], -INF, big_v - float(w[d]))
                    lp.row([vd, home], [1.0, -big_v], -big_v - float(w[d]), INF)
        if self.parts.anti_collision:
            self._build_anti_collision(lo, hi)
        if self.data_flow:
            self._build_connectivity(lo, hi)
            self._build_data_flow()
        if self.parts.resources:
            self._build_resources()

    def _sectors(self, uav_id: str, i: int, k_total: int) -> tuple[int, ...]:
        if self.corridor is None or self.corridor.sectors is None:
            return tuple(range(k_total))
        per = self.corridor.sectors.get(uav_id)
        if per is None or i >= len(per):
            return tuple(range(k_total))
        return per[i]

    def _visit_allowed(self, uav_id: str, node_id: str, i: int) -> bool:
        if self.corridor is None:
            return True
        win = self.corridor.visit_windows.get((uav_id, node_id))
        return win is not None and win[0] <= i <= win[1]

    def _build_tasks(self) -> None:
        pr = self.problem
        par = pr.params
        lp, ix = self.lp, self.ix
        dims = pr.dims
        n_steps = par.horizon_steps
        lo = np.asarray(pr.area_lo_ned_m[:dims])
        hi = np.asarray(pr.area_hi_ned_m[:dims])
        n_nodes = len(pr.nodes)
        home_w = n_nodes
        base = pr.project(pr.base_pos_ned_m)

        def box_rows(b: int, xs: list[int], centre: np.ndarray) -> None:
            # 5.25: |x_d - centre_d| <= d_wp when b = 1, big-M tight per axis
            for d in range(dims):
                big = max(float(hi[d] - centre[d]), float(centre[d] - lo[d]), 0.0) + par.d_wp_m
                lp.row([xs[d], b], [1.0, big], -INF, float(centre[d]) + par.d_wp_m + big)
                lp.row([xs[d], b], [-1.0, big], -INF, -float(centre[d]) + par.d_wp_m + big)

        for w_k, nd in enumerate(pr.nodes):
            once: list[int] = []
            for p, u in enumerate(pr.uavs):
                for i in range(1, n_steps + 1):
                    if not self._visit_allowed(u.uav_id, nd.node_id, i):
                        continue
                    b = lp.binary()
                    ix.bwp[(p, i, w_k)] = b
                    once.append(b)
                    box_rows(b, ix.x[(p, i)], pr.project(nd.pos_at(pr.step_time_s(i))))
            if not once:
                raise InfeasibleMission(
                    constraint="assignment", node_id=nd.node_id, detail="no visit allowed"
                )
            lp.row(once, [1.0] * len(once), 1.0, 1.0)  # 5.26
        for p, u in enumerate(pr.uavs):
            i_lo = 1
            if self.corridor is not None:
                i_lo = self.corridor.finish_lo.get(u.uav_id, 1)
            homes = []
            for i in range(i_lo, n_steps + 1):
                b = lp.binary()
                ix.bwp[(p, i, home_w)] = b
                homes.append(b)
                box_rows(b, ix.x[(p, i)], base)
            lp.row(homes, [1.0] * len(homes), 1.0, INF)  # every UAV home within the horizon
            for i in range(i_lo, n_steps):  # stay true once home
                lp.row([ix.bwp[(p, i + 1, home_w)], ix.bwp[(p, i, home_w)]], [1.0, -1.0], 0.0, INF)
            if self.parts.finish:
                th = lp.var(0.0, float(n_steps))
                ix.theta[p] = th
                for i in range(1, n_steps + 1):
                    b_home = ix.bwp.get((p, i, home_w))
                    if b_home is None:
                        lp.row([th], [1.0], float(i + 1) if i < n_steps else float(n_steps), INF)
                        continue
                    lp.row([th, b_home], [1.0, float(i + 1)], float(i + 1), INF)  # 5.27 lower
                    lp.row([th, b_home], [1.0, float(n_steps - i)], -INF, float(n_steps))  # 5.27 upper
        if self.parts.finish:
            ix.eta = lp.var(0.0, float(n_steps), cost=par.gamma_finish)
            for th in ix.theta.values():
                lp.row([ix.eta, th], [1.0, -1.0], 0.0, INF)  # 5.28

    def _build_anti_collision(self, lo: np.ndarray, hi: np.ndarray) -> None:
        pr = self.problem
        lp, ix = self.lp, self.ix
        dims = pr.dims
        sep = pr.params.anti_collision_ned_m[:dims]
        home_w = len(pr.nodes)
        sides = self.corridor.collision_sides if self.corridor is not None else None
        for p in range(len(pr.uavs)):
            for q in range(p + 1, len(pr.uavs)):
                for i in range(1, pr.params.horizon_steps + 1):
                    side = None if sides is None else sides.get((pr.uavs[p].uav_id, pr.uavs[q].uav_id, i))
                    if side is not None:
                        d, sign = side
                        xp, xq = ix.x[(p, i)][d], ix.x[(q, i)][d]
                        if sign > 0:
                            lp.row([xp, xq], [1.0, -1.0], sep[d], INF)
                        else:
                            lp.row([xp, xq], [1.0, -1.0], -INF, -sep[d])
                        continue
                    bs = []
                    for d in range(dims):
                        big = float(hi[d] - lo[d]) + sep[d]
                        b1, b2 = lp.binary(), lp.binary()
                        xp, xq = ix.x[(p, i)][d], ix.x[(q, i)][d]
                        lp.row([xp, xq, b1], [1.0, -1.0, big], sep[d], INF)  # 5.21 left
                        lp.row([xp, xq, b2], [1.0, -1.0, -big], -INF, -sep[d])  # 5.21 right
                        bs += [b1, b2]
                    ix.bcol[(p, q, i)] = bs
                    cols, coefs = list(bs), [1.0] * len(bs)
                    # Relaxed once either UAV was home at the step before: the step it gets
                    # there counts (two UAVs must not reach the base at the same step).
                    for h in (p, q):
                        b_home = ix.bwp.get((h, i - 1, home_w))
                        if b_home is not None:
                            cols.append(b_home)
                            coefs.append(-1.0)
                    lp.row(cols, coefs, -INF, float(2 * dims - 1))  # 5.24

    def _holders(self) -> list[str]:
        return [u.uav_id for u in self.problem.uavs] + [BASE]

    def _con_allowed(self, a: int, b: int, i: int) -> bool:
        if self.corridor is None or self.corridor.con_steps is None:
            return True
        hs = self._holders()
        steps = self.corridor.con_steps.get((hs[a], hs[b]))
        return steps is not None and i in steps

    def _build_connectivity(self, lo: np.ndarray, hi: np.ndarray) -> None:
        pr = self.problem
        par = pr.params
        lp, ix = self.lp, self.ix
        dims = pr.dims
        xi = pr.xi_con
        n_uav = len(pr.uavs)
        base = pr.project(pr.base_pos_ned_m)
        span = float(np.linalg.norm(hi - lo)) + float(np.linalg.norm(base))
        big = span + par.r_con_m
        eps = 1e-3
        for a in range(n_uav + 1):
            for b in range(a + 1, n_uav + 1):
                for i in range(1, par.horizon_steps + 1):
                    if not self._con_allowed(a, b, i):
                        continue
                    bc = lp.binary()
                    ix.bcon[(a, b, i)] = bc
                    lams = []
                    for k in range(xi.shape[0]):
                        lam = lp.binary()
                        lams.append(lam)
                        # chi.xi_k = (x_a - x_b).xi_k; the base is a constant position
                        cols: list[int] = []
                        coefs: list[float] = []
                        const = 0.0
                        for d in range(dims):
                            cols.append(ix.x[(a, i)][d])
                            coefs.append(float(xi[k, d]))
                            if b < n_uav:
                                cols.append(ix.x[(b, i)][d])
                                coefs.append(-float(xi[k, d]))
                            else:
                                const -= float(xi[k, d] * base[d])
                        # 5.31: chi.xi - R <= M (1 - lambda)
                        lp.row([*cols, lam], [*coefs, big], -INF, par.r_con_m - const + big)
                        if self.parts.connectivity_iff:
                            # 5.32: chi.xi - R >= eps + (m - eps) lambda, m = -M
                            lp.row([*cols, lam], [*coefs, big + eps], par.r_con_m - const + eps, INF)
                        lp.row([bc, lam], [1.0, -1.0], -INF, 0.0)  # b_con => every lambda (5.33)
                    ix.lam[(a, b, i)] = lams
                    if self.parts.connectivity_iff:  # every lambda => b_con (5.33)
                        lp.row([bc, *lams], [1.0, *([-1.0] * len(lams))], -(len(lams) - 1.0), INF)

    def _created_terms(self, s: int, j: int) -> tuple[list[int], list[float], float]:
        """The bits message (s, j) is created with: sum_w bits_w bwp[s, j, w] (+ held data at j=0)."""
        pr = self.problem
        if j == 0:
            return [], [], pr.uavs[s].held_bits
        cols, coefs = [], []
        for w_k, nd in enumerate(pr.nodes):
            b = self.ix.bwp.get((s, j, w_k))
            if b is not None:
                cols.append(b)
                coefs.append(nd.data_bits)
        return cols, coefs, 0.0

    def _build_data_flow(self) -> None:
        pr = self.problem
        par = pr.params
        lp, ix = self.lp, self.ix
        n_uav = len(pr.uavs)
        base_h = n_uav
        n_steps = par.horizon_steps
        dt = par.dt_s
        msgs: list[tuple[int, int]] = []
        for s in range(n_uav):
            if pr.uavs[s].held_bits > 0:
                msgs.append((s, 0))
            for j in range(1, n_steps + 1):
                if self._created_terms(s, j)[0]:
                    msgs.append((s, j))
        ix.msgs = msgs

        def connected(h: int, q: int, i: int) -> int | None:
            a, b = min(h, q), max(h, q)
            return ix.bcon.get((a, b, i))

        buffer_terms: dict[tuple[int, int], list[int]] = {}
        out_terms: dict[tuple[int, int], list[int]] = {}
        in_terms: dict[tuple[int, int], list[int]] = {}
        for mk, (s, j) in enumerate(msgs):
            cre_cols, cre_coefs, cre_const = self._created_terms(s, j)
            for i in range(j, n_steps + 1):
                for h in range(n_uav + 1):
                    ix.m[(h, i, mk)] = lp.var(0.0, INF)  # 5.34
                for h in range(n_uav):  # 5.40: the base never sends
                    for q in range(n_uav + 1):
                        if q == h or i == 0:
                            continue
                        bc = connected(h, q, i)
                        if bc is None:
                            continue
                        c = lp.var(0.0, par.c_max_bps)  # 5.35
                        ix.c[(h, q, i, mk)] = c
                        lp.row([c, bc], [1.0, -par.c_max_bps], -INF, 0.0)  # 5.41
                        out_terms.setdefault((h, i), []).append(c)
                        in_terms.setdefault((q, i), []).append(c)
            for i in range(j, n_steps + 1):
                for h in range(n_uav + 1):
                    cols = [ix.m[(h, i, mk)]]
                    coefs = [1.0]
                    rhs = 0.0
                    if i > j:
                        cols.append(ix.m[(h, i - 1, mk)])
                        coefs.append(-1.0)
                    elif h == s:  # 5.36: created at j on its creator
                        cols += cre_cols
                        coefs += [-c for c in cre_coefs]
                        rhs = cre_const
                    for q in range(n_uav + 1):
                        c_in = ix.c.get((q, h, i, mk))
                        if c_in is not None:
                            cols.append(c_in)
                            coefs.append(-dt)
                        c_out = ix.c.get((h, q, i, mk))
                        if c_out is not None:
                            cols.append(c_out)
                            coefs.append(dt)
                    lp.row(cols, coefs, rhs, rhs)  # 5.36 / 5.37 conservation
                    if h < n_uav:
                        buffer_terms.setdefault((h, i), []).append(ix.m[(h, i, mk)])
                        if cre_cols:  # 5.39: nothing of a message that was never created
                            lp.row([ix.m[(h, i, mk)], *cre_cols], [1.0, *[-c for c in cre_coefs]], -INF, 0.0)
            if self.parts.require_delivery:
                last = ix.m[(base_h, n_steps, mk)]
                lp.row([last, *cre_cols], [1.0, *[-c for c in cre_coefs]], cre_const, cre_const)
        for (h, _i), cols in buffer_terms.items():
            lp.row(cols, [1.0] * len(cols), -INF, pr.uavs[h].buffer_bits)  # 5.38
        for cols in out_terms.values():
            lp.row(cols, [1.0] * len(cols), -INF, par.c_max_out_bps)  # 5.42
        for cols in in_terms.values():
            lp.row(cols, [1.0] * len(cols), -INF, par.c_max_in_bps)  # 5.43

    def _build_resources(self) -> None:
        pr = self.problem
        par = pr.params
        lp, ix = self.lp, self.ix
        inner = pr.speed_inner_factor
        for p, u in enumerate(pr.uavs):
            # 5.44: propulsion energy, V dt U_prop / inner bounds the true air distance's cost
            cols = [ix.V[(p, i)] for i in range(par.horizon_steps)]
            lp.row(cols, [par.dt_s * par.propulsion_j_per_m / inner] * len(cols), -INF, u.usable_propulsion_j)
            sensor = [b for (pp, _i, w_k), b in ix.bwp.items() if pp == p and w_k < len(pr.nodes)]
            if sensor:  # 5.45: transceiver energy per sensor step
                lp.row(sensor, [par.transceiver_j_per_step] * len(sensor), -INF, u.usable_transceiver_j)

    # ------------------------------------------------------------------- warm start

    def solution_from_schedule(self, sched: Schedule) -> np.ndarray:
        """A full column vector for a schedule (the MIP start); HiGHS checks it."""
        pr = self.problem
        par = pr.params
        ix = self.ix
        sol = np.zeros(self.lp.num_col)
        lb = np.asarray(self.lp.lb)
        ub = np.asarray(self.lp.ub)
        xi = pr.xi_vel
        n_steps = par.horizon_steps
        home_w = len(pr.nodes)
        node_k = {nd.node_id: k for k, nd in enumerate(pr.nodes)}
        positions = {}
        for p, spec in enumerate(pr.uavs):
            u = sched.uav(spec.uav_id)
            pos = np.vstack([u.pos, np.repeat(u.pos[-1:], max(0, n_steps + 1 - u.pos.shape[0]), axis=0)])
            positions[p] = pos
            v = air_velocities(pr, u)[:n_steps]
            for i in range(n_steps + 1):
                sol[ix.x[(p, i)]] = pos[i]
            for i in range(n_steps):
                sol[ix.v[(p, i)]] = v[i]
                home_flag = 1.0 if i >= u.finish_step and i >= 1 else 0.0
                vp = float(np.max(xi @ v[i]))
                V = vp if home_flag else max(vp, par.v_min_m_s)
                sol[ix.V[(p, i)]] = min(V, par.v_max_m_s)
                bv = ix.bvel.get((p, i))
                if bv:
                    scores = {k: float(xi[k] @ v[i]) for k in bv}
                    kbest = max(scores, key=lambda k: scores[k])
                    sol[bv[kbest]] = 1.0
            for i in range(n_steps - 1):
                ws = ix.wacc.get((p, i))
                if ws:
                    sol[ws] = np.abs(v[i + 1] - v[i])
            for step, tgt in u.visits:
                if tgt != BASE and (p, step, node_k[tgt]) in ix.bwp:
                    sol[ix.bwp[(p, step, node_k[tgt])]] = 1.0
            for i in range(u.finish_step, n_steps + 1):
                b = ix.bwp.get((p, i, home_w))
                if b is not None:
                    sol[b] = 1.0
            if p in ix.theta:
                sol[ix.theta[p]] = u.finish_step
        if ix.eta >= 0:
            sol[ix.eta] = max(u.finish_step for u in sched.uavs)
        dims = pr.dims
        sep = np.asarray(pr.params.anti_collision_ned_m[:dims])
        for (p, q, i), bs in ix.bcol.items():
            diff = positions[p][i] - positions[q][i]
            flags = [1.0] * len(bs)
            for d in range(dims):
                if diff[d] >= sep[d]:
                    flags[2 * d] = 0.0
                    break
                if diff[d] <= -sep[d]:
                    flags[2 * d + 1] = 0.0
                    break
            # no axis separated: valid only while a UAV is home (5.24 relaxed); else HiGHS rejects the start
            sol[bs] = flags
        if self.data_flow:
            base = pr.project(pr.base_pos_ned_m)
            xic = pr.xi_con
            hold_pos = dict(positions)
            for (a, b, i), bc in ix.bcon.items():
                pa = hold_pos[a][i]
                pb = base if b == len(pr.uavs) else hold_pos[b][i]
                chi = xic @ (pa - pb)
                lam = (chi <= par.r_con_m).astype(float)
                sol[ix.lam[(a, b, i)]] = lam
                sol[bc] = 1.0 if lam.all() else 0.0
            self._warm_data_flow(sched, sol)
        return np.clip(sol, lb, ub)

    def _warm_data_flow(self, sched: Schedule, sol: np.ndarray) -> None:
        pr = self.problem
        ix = self.ix
        n_steps = pr.params.horizon_steps
        dt = pr.params.dt_s
        hs = {u.uav_id: k for k, u in enumerate(pr.uavs)}
        hs[BASE] = len(pr.uavs)
        msg_of_node: dict[str, int] = {}
        for mk, (s, j) in enumerate(ix.msgs):
            if j == 0:
                for m in pr.uavs[s].held:
                    msg_of_node[m.node_id] = mk
            for t in sched.transfers:
                if t.from_id == t.node_id and t.step == j and hs.get(t.to_id) == s:
                    msg_of_node[t.node_id] = mk
        created: dict[int, tuple[int, float]] = {}
        for mk, (s, j) in enumerate(ix.msgs):
            if j == 0:
                created[mk] = (s, pr.uavs[s].held_bits)
        flows: dict[tuple[int, int, int, int], float] = {}
        for t in sched.transfers:
            mk_opt = msg_of_node.get(t.node_id)
            if mk_opt is None:
                continue
            if t.from_id == t.node_id:
                s, _ = ix.msgs[mk_opt]
                prev = created.get(mk_opt, (s, 0.0))[1]
                created[mk_opt] = (s, prev + t.bits)
            else:
                key = (hs[t.from_id], hs[t.to_id], t.step, mk_opt)
                flows[key] = flows.get(key, 0.0) + t.bits / dt
        for key, rate in flows.items():
            col = ix.c.get(key)
            if col is not None:
                sol[col] = rate
        for mk, (s, j) in enumerate(ix.msgs):
            for h in range(len(pr.uavs) + 1):
                level = created[mk][1] if (h == s and mk in created) else 0.0
                for i in range(j, n_steps + 1):
                    for q in range(len(pr.uavs) + 1):
                        level += dt * (flows.get((q, h, i, mk), 0.0) - flows.get((h, q, i, mk), 0.0))
                    sol[ix.m[(h, i, mk)]] = max(level, 0.0)

    # --------------------------------------------------------------------- extract

    def schedule_from_solution(self, col: np.ndarray) -> Schedule:
        pr = self.problem
        par = pr.params
        ix = self.ix
        n_steps = par.horizon_steps
        home_w = len(pr.nodes)
        uavs = []
        for p, spec in enumerate(pr.uavs):
            finish = n_steps
            for i in range(1, n_steps + 1):
                b = ix.bwp.get((p, i, home_w))
                if b is not None and col[b] > 0.5:
                    finish = i
                    break
            pos = np.asarray([[col[c] for c in ix.x[(p, i)]] for i in range(finish + 1)])
            visits: list[tuple[int, str]] = []
            for i in range(1, n_steps + 1):
                for w_k, nd in enumerate(pr.nodes):
                    b = ix.bwp.get((p, i, w_k))
                    if b is not None and col[b] > 0.5:
                        visits.append((i, nd.node_id))
            visits.append((finish, BASE))
            uavs.append(UavSchedule(uav_id=spec.uav_id, pos=pos, visits=tuple(visits)))
        u_t = tuple(uavs)
        if not self.data_flow:
            return Schedule(uavs=u_t, transfers=deliveries_after(pr, u_t))
        return Schedule(uavs=u_t, transfers=self._transfers(col, u_t))

    def _transfers(self, col: np.ndarray, uavs: tuple[UavSchedule, ...]) -> tuple[Transfer, ...]:
        pr = self.problem
        ix = self.ix
        dt = pr.params.dt_s
        holders = self._holders()
        transfers: list[Transfer] = []
        msg_nodes: dict[int, list[tuple[str, float]]] = {}
        for mk, (s, j) in enumerate(ix.msgs):
            if j == 0:
                msg_nodes[mk] = [(m.node_id, m.bits) for m in pr.uavs[s].held]
                continue
            here = [(t, j) for (step, t) in uavs[s].visits if step == j and t != BASE]
            msg_nodes[mk] = [(nid, pr.node(nid).data_bits) for nid, _ in here]
            for nid, bits in msg_nodes[mk]:
                transfers.append(Transfer(step=j, node_id=nid, from_id=nid, to_id=holders[s], bits=bits))
        for (h, q, i, mk), c in ix.c.items():
            rate = col[c]
            if rate * dt <= 1.0:  # below a bit: solver noise
                continue
            parts = msg_nodes.get(mk, [])
            total = sum(b for _, b in parts) or 1.0
            for nid, bits in parts:
                transfers.append(
                    Transfer(
                        step=i,
                        node_id=nid,
                        from_id=holders[h],
                        to_id=holders[q],
                        bits=rate * dt * bits / total,
                    )
                )
        transfers.sort(key=lambda t: (t.step, t.from_id != t.node_id))
        return tuple(transfers)

    # ------------------------------------------------------------------------ solve

    def solve(
        self,
        *,
        time_limit_s: float,
        warm_start: Schedule | None = None,
        on_incumbent: Callable[[Schedule, float, float], None] | None = None,
        stop: threading.Event | None = None,
        threads: int = 1,
        mip_rel_gap: float = 1e-4,
    ) -> MilpResult:
        """Solve with HiGHS; ``on_incumbent(schedule, objective, bound)`` on each improvement."""
        t0 = time.perf_counter()
        h = highspy.Highs()
        h.silent()
        h.setOptionValue("time_limit", max(0.01, float(time_limit_s)))
        h.setOptionValue("threads", threads)
        h.setOptionValue("mip_rel_gap", mip_rel_gap)
        h.setOptionValue("random_seed", 0)
        h.passModel(self.lp.highs_lp())
        if warm_start is not None:
            start = self.solution_from_schedule(warm_start)
            sol = highspy.HighsSolution()
            sol.col_value = start.tolist()
            sol.value_valid = True
            h.setSolution(sol)
        if on_incumbent is not None:

            def improving(e: Any) -> None:
                x = np.asarray(e.data_out.mip_solution)
                try:
                    sched = self.schedule_from_solution(x)
                except (ValueError, IndexError):  # a partial vector: skip this report
                    return
                on_incumbent(
                    sched, float(e.data_out.objective_function_value), float(e.data_out.mip_dual_bound)
                )

            h.cbMipImprovingSolution.subscribe(improving)
        if stop is not None:

            def interrupt(e: Any) -> None:
                if stop.is_set():
                    e.interrupt()

            h.cbMipInterrupt.subscribe(interrupt)
        h.run()
        info = h.getInfo()
        status = h.modelStatusToString(h.getModelStatus())
        has_sol = info.primal_solution_status == highspy.SolutionStatus.kSolutionStatusFeasible
        sched = None
        obj = bound = gap = None
        if has_sol:
            x = np.asarray(h.getSolution().col_value)
            sched = self.schedule_from_solution(x)
            obj = float(info.objective_function_value)
            bound = float(info.mip_dual_bound)
            gap = relative_gap(obj, bound)
        return MilpResult(
            schedule=sched,
            objective=obj,
            bound=bound,
            gap=gap,
            status=status,
            solve_time_s=time.perf_counter() - t0,
            num_cols=self.lp.num_col,
            num_rows=self.lp.num_row,
            num_int=sum(self.lp.integer),
        )


class NoPlanFound(RuntimeError):
    """The MILP found no plan within its time limit (the problem may still be feasible)."""


def relative_gap(objective: float, bound: float) -> float:
    """(objective - bound) / |objective|, 0 when proven optimal."""
    if not math.isfinite(bound):
        return math.inf
    return max(0.0, (objective - bound) / max(abs(objective), 1e-9))


class MilpPlanner:
    """The monolithic thesis MILP (or a corridor of it) as a planner.

    ``parts`` switches the model's parts; ``warm_start`` (a schedule, e.g. the fast
    planner's) is handed to HiGHS as a MIP start; improvements are published through
    ``on_improvement``; at the time limit the best plan found is returned with its gap.
    """

    method = "milp"

    def __init__(
        self, *, parts: MilpParts | None = None, threads: int = 1, mip_rel_gap: float = 1e-4
    ) -> None:
        self.parts = parts or MilpParts()
        self.threads = threads
        self.mip_rel_gap = mip_rel_gap
        self.last_result: MilpResult | None = None

    def plan(
        self,
        problem: PlanningProblem,
        *,
        time_limit_s: float = 60.0,
        on_improvement: Callable[[Plan], None] | None = None,
        warm_start: Schedule | None = None,
        corridor: Corridor | None = None,
        stop: threading.Event | None = None,
    ) -> Plan:
        precheck(problem)
        t0 = time.perf_counter()
        model = MilpModel(problem, parts=self.parts, corridor=corridor)
        remaining = max(0.01, time_limit_s - (time.perf_counter() - t0))
        count = [0]

        def publish(sched: Schedule, obj: float, bound: float) -> None:
            if on_improvement is None:
                return
            count[0] += 1
            on_improvement(
                schedule_to_plan(
                    problem,
                    sched,
                    method=self.method,
                    plan_id=count[0],
                    gap=relative_gap(obj, bound),
                    solve_time_s=time.perf_counter() - t0,
                )
            )

        res = model.solve(
            time_limit_s=remaining,
            warm_start=warm_start,
            on_incumbent=publish,
            stop=stop,
            threads=self.threads,
            mip_rel_gap=self.mip_rel_gap,
        )
        self.last_result = res
        if res.schedule is None:
            if res.status == "Infeasible":
                raise InfeasibleMission(constraint="milp", detail="HiGHS proved the MILP infeasible")
            raise NoPlanFound(f"HiGHS found no plan within {time_limit_s:.1f} s ({res.status})")
        return schedule_to_plan(
            problem,
            res.schedule,
            method=self.method,
            plan_id=count[0] + 1,
            gap=res.gap,
            solve_time_s=time.perf_counter() - t0,
        )
