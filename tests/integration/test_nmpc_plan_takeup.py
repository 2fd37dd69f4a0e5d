"""A plan taken up mid-flight, made for where the UAV was seconds before: the node is still passed.

Over a slow link (Iridium) a plan reaches the companion 6-16 s after the ground station made
it from the UAV's state then. Its first waypoint can then lie behind the UAV, or hundreds of
metres away, and be due within seconds; when a near-U-turn follows the node, a reference
timed as asked runs away from the UAV, past the node and round the turn, and the NMPC chasing
it turns back 200-300 m short of the node (its data is not collected on that pass).

The companion's own NMPC as the daemon builds it for the Iridium mission (guidance NMPC,
N = 40 at 0.25 s, the refined flyable reference) flies a point-mass plant whose autopilot lags
differ from the model's. The UAV flies north on a first plan; at 10 s it takes up a plan made
at 2 s that sends it back to a node behind it (due in 9 s, 420 m away) with a near-U-turn
after it; at 20 s the next replan (made at 12 s) arrives. The UAV must pass within the
mission's collection radius of the node, and in fact over it.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from companion.daemon.nmpc_setup import controller_factory
from companion.daemon.plan_model import PlanWaypoint, TimedPlan, tokens_to_uav_plan
from companion.model.pointmass import PointMassParams
from companion.nmpc.evaluation import PointMassPlant
from protocol.plan import UavPlan, Vec3
from protocol.scenario import load_scenario
from tests.conftest import REPO_ROOT

CRUISE_M_S = 18.5  # the planner's ground speed (v_min 18, v_max 19)
PLANT_LAGS = PointMassParams(tau_roll_s=0.35, tau_gamma_s=1.0, tau_airspeed_s=3.0)  # not the model's
ALT_D_M = -100.0
NODE_NED_M = (-150.0, 250.0, ALT_D_M)
MADE_AT_NED_M = (36.0, 0.0, ALT_D_M)  # where the UAV was (flying north) when the first plan was made
PASS_WITHIN_M = 25.0  # the refined path passes over the node; this allows for tracking


@pytest.fixture(scope="module")
def cache_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One code-generation cache for the module: the model is compiled once, then loaded."""
    return tmp_path_factory.mktemp("casadi_cache")


def _turned(direction_ne: np.ndarray, turn_deg: float) -> np.ndarray:
    """``direction_ne`` turned by ``turn_deg`` (> 0 to the right, N-E axes)."""
    a = math.radians(turn_deg)
    return np.array([math.cos(a) * direction_ne[0] - math.sin(a) * direction_ne[1],
                     math.sin(a) * direction_ne[0] + math.cos(a) * direction_ne[1]])


def _route_after_node(turn_deg: float) -> list[Vec3]:
    """The node, then a leg turning ``turn_deg`` away from the leg that came to it, then one more."""
    node = np.array(NODE_NED_M[:2])
    d_in = node - np.array(MADE_AT_NED_M[:2])
    d_out = _turned(d_in / np.linalg.norm(d_in), turn_deg)
    out = node + 600.0 * d_out
    last = out + 600.0 * _turned(d_out, -60.0)
    return [NODE_NED_M, (float(out[0]), float(out[1]), ALT_D_M), (float(last[0]), float(last[1]), ALT_D_M)]


def _taken_up(made_s: float, made_at_ned_m: Vec3, route: list[Vec3], now_s: float,
              uav_ned_m: Vec3) -> UavPlan:
    """A plan timed at cruise from ``made_at_ned_m`` at ``made_s``, as the companion holds it when it
    takes it up at ``now_s``: starting at the UAV, with the waypoints still due."""
    t_s, here, waypoints = made_s, made_at_ned_m, []
    for seq, pos in enumerate(route, start=1):
        t_s += math.dist(here[:2], pos[:2]) / CRUISE_M_S
        waypoints.append(PlanWaypoint(seq=seq, pos_ned_m=pos, arrival_s=t_s))
        here = pos
    due = tuple(w for w in waypoints if w.arrival_s > now_s)
    plan = TimedPlan(plan_id=1, mission_crc32=0, item_count=len(route), start_s=now_s,
                     start_pos_ned_m=uav_ned_m, waypoints=due)
    return tokens_to_uav_plan("uav1", plan.tokens())


def _vec(p: np.ndarray) -> Vec3:
    return (float(p[0]), float(p[1]), float(p[2]))


@pytest.mark.parametrize("turn_deg", [150.0, 172.0])
def test_a_late_plan_with_its_node_behind_the_uav_and_a_u_turn_after_it_passes_over_the_node(
    cache_dir: Path, turn_deg: float
) -> None:
    scenario = load_scenario(REPO_ROOT / "scenarios" / "thesis_iridium.toml")
    ctl = controller_factory(scenario, "uav1", cache_dir=cache_dir)()
    dt_s = ctl.spec.dt_s
    plant = PointMassPlant(PLANT_LAGS, np.array([0.0, 0.0, ALT_D_M, 0.0, 0.0, CRUISE_M_S, 0.0]), np.zeros(3))
    route = _route_after_node(turn_deg)
    north = [(1500.0, 0.0, ALT_D_M), (1500.0, 600.0, ALT_D_M)]
    start = (0.0, 0.0, ALT_D_M)
    ctl.set_reference(_taken_up(0.0, start, north, 0.0, start), 0.0, plant.state())
    positions: dict[int, np.ndarray] = {}
    track = []
    for k in range(round(90.0 / dt_s)):
        t_s = k * dt_s
        positions[k] = plant.pos_ned_m.copy()
        if k == round(10.0 / dt_s):  # the plan made at 2 s, 8 s on its way: the node is behind the UAV
            plan = _taken_up(2.0, MADE_AT_NED_M, route, t_s, _vec(plant.pos_ned_m))
            first = plan.tokens[0]
            assert first.end_s - t_s < 10.0 and math.dist(first.to_ned_m, plant.pos_ned_m) > 400.0
            ctl.set_reference(plan, t_s, plant.state())
        if k == round(20.0 / dt_s):  # the next replan, made at 12 s from where the UAV was then
            made_at = _vec(positions[round(12.0 / dt_s)])
            ctl.set_reference(_taken_up(12.0, made_at, route, t_s, _vec(plant.pos_ned_m)), t_s, plant.state())
        ctl.step(t_s, plant.state())
        assert ctl.last_result is not None
        plant.advance(ctl.last_result.u_applied, dt_s)
        track.append(plant.pos_ned_m.copy())
    miss_m = np.linalg.norm(np.array(track)[:, 0:2] - np.array(NODE_NED_M[:2])[None, :], axis=1)
    closest_m = float(np.min(miss_m))
    assert closest_m <= scenario.planner.r_con_m, f"passed {closest_m:.0f} m from the node: no data collected"
    assert closest_m <= PASS_WITHIN_M, f"passed {closest_m:.1f} m from the node"
