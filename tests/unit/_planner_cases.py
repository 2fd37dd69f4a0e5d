"""Small planning problems the planner tests share (built with ``make_problem``).

Tiny cases have few steps and a square speed polyhedron so that the thesis MILP solves them
(or brute force enumerates them) in seconds; keyword arguments override ``make_problem``'s.
"""

from __future__ import annotations

import itertools
from typing import Any

import highspy
import numpy as np

from ground_station.planning import MilpModel, PlanningProblem, make_problem

_TINY: dict[str, Any] = {"dt_s": 10.0, "horizon_steps": 4, "d_vel": 4, "d_con": 4}


def tiny_case(node_north_m: float = 350.0, **params: Any) -> PlanningProblem:
    """One UAV 10 m south of the base, one node ``node_north_m`` north of it; 4 steps of 10 s,
    square speed polyhedron (``d_vel = d_con = 4``)."""
    return make_problem(
        nodes={"n1": (node_north_m, 0.0, -100.0)}, uavs={"u1": (-10.0, 0.0, -100.0)}, **{**_TINY, **params}
    )


def tiny_two_uav_case(**params: Any) -> PlanningProblem:
    """Two UAVs beside the base (20 m west and east of it, 10 m south), a node 350 m north and
    one 250 m east (so that they need not reach the base at the same step); 5 steps of 10 s,
    square speed polyhedron."""
    return make_problem(
        nodes={"n1": (350.0, 0.0, -100.0), "n2": (0.0, 250.0, -100.0)},
        uavs={"u1": (-10.0, -20.0, -100.0), "u2": (-10.0, 20.0, -100.0)},
        **{**_TINY, "horizon_steps": 5, **params},
    )


def tiny_staggered_case(**params: Any) -> PlanningProblem:
    """As :func:`tiny_two_uav_case` but with both nodes 350 m out (north and east): each UAV
    alone would get home at the horizon's end (no deceleration to holding station after it),
    which only one of them can, as two UAVs reaching the base at one step collide there."""
    return make_problem(
        nodes={"n1": (350.0, 0.0, -100.0), "n2": (0.0, 350.0, -100.0)},
        uavs={"u1": (-10.0, -20.0, -100.0), "u2": (-10.0, 20.0, -100.0)},
        **{**_TINY, "horizon_steps": 5, **params},
    )


def buffer_of_two_case() -> PlanningProblem:
    """One UAV, three nodes 600 m out and a buffer of two messages, data flow on, 60 steps: it
    must pass the base to deliver before it can collect the third."""
    return make_problem(
        nodes={"a": (600.0, 0.0, -100.0), "b": (600.0, 400.0, -100.0), "c": (0.0, 600.0, -100.0)},
        uavs={"u1": (-60.0, -60.0, -100.0)},
        uav_changes={"buffer_bits": 20.0e6},
        data_flow=True,
        horizon_steps=60,
    )


def brute_force_by_leaf(problem: PlanningProblem) -> dict[tuple[int, int], float]:
    """A one-UAV, one-node problem's exact objective per (visit step, home step), least over
    every speed-sector sequence: each binary vector of the thesis MILP enumerated and the
    remaining LP solved (no branch and bound). Its least value is the MILP's optimum."""
    model = MilpModel(problem)
    ix = model.ix
    lp = model.lp.highs_lp()
    lp.integrality_ = [highspy.HighsVarType.kContinuous] * lp.num_col_
    h = highspy.Highs()
    h.silent()
    h.setOptionValue("threads", 1)  # as every planner's HiGHS: the thread pool is per process
    h.passModel(lp)
    lb0 = np.asarray(model.lp.lb)
    ub0 = np.asarray(model.lp.ub)
    ints = np.flatnonzero(np.asarray(model.lp.integer))
    n_steps = problem.params.horizon_steps
    best: dict[tuple[int, int], float] = {}
    for sectors in itertools.product(range(problem.xi_vel.shape[0]), repeat=n_steps):
        for visit in range(1, n_steps + 1):
            for home in range(visit, n_steps + 1):
                lb, ub = lb0.copy(), ub0.copy()
                lb[ints] = ub[ints] = 0.0
                for i, k in enumerate(sectors):
                    lb[ix.bvel[(0, i)][k]] = ub[ix.bvel[(0, i)][k]] = 1.0
                lb[ix.bwp[(0, visit, 0)]] = ub[ix.bwp[(0, visit, 0)]] = 1.0
                for i in range(home, n_steps + 1):
                    lb[ix.bwp[(0, i, 1)]] = ub[ix.bwp[(0, i, 1)]] = 1.0
                h.changeColsBounds(len(lb), np.arange(len(lb), dtype=np.int32), lb, ub)
                h.run()
                if h.getModelStatus() == highspy.HighsModelStatus.kOptimal:
                    obj = h.getInfo().objective_function_value
                    best[(visit, home)] = min(best.get((visit, home), np.inf), obj)
    return best
