"""``ampe plan``: plan a scenario once from its initial state, print it, write it and its missions.

The missions are those ``ampe fly`` would upload for the plan: each ends at the UAV's holding
point (:mod:`ground_station.uplink.holding`) after the base.
"""

from __future__ import annotations

from pathlib import Path

from rich.console import Console
from rich.table import Table

from ground_station.agent.planner import make_planner
from ground_station.planning.feasibility import InfeasibleMission
from ground_station.planning.problem import problem_from_scenario
from ground_station.uplink.holding import HoldingRule, holding_loiter_radius_m
from protocol.errors import InputError
from protocol.mission import timed_waypoints, waypoints_to_mission_items, write_qgc_plan, write_wpl
from protocol.plan import Plan, plan_to_json
from protocol.scenario import load_scenario


def plan_once(
    scenario_path: Path, *, method: str | None, out: Path, time_limit_s: float | None, console: Console
) -> Plan:
    """Plan, print a table, write ``out`` (plan JSON) and ``<out stem>.<uav>.plan/.waypoints``."""
    sc = load_scenario(scenario_path)
    chosen = method or sc.planner.method
    if chosen not in ("fast", "milp", "combined"):
        raise InputError("command line", "--method", f"{chosen!r} is not one of fast, milp, combined")
    limit_s = sc.planner.milp_time_limit_s if time_limit_s is None else time_limit_s
    if not limit_s > 0:
        raise InputError("command line", "--time-limit-s", f"must be > 0, got {limit_s}")
    try:
        plan = make_planner(chosen).plan(problem_from_scenario(sc), time_limit_s=limit_s)
    except InfeasibleMission as exc:
        raise InputError(str(scenario_path), "planner", str(exc)) from None
    table = Table(
        title=f"{sc.scenario.name}: {plan.method} plan, makespan {plan.makespan_s:.0f} s, "
        f"solved in {plan.solve_time_s:.2f} s, gap {'-' if plan.gap is None else f'{plan.gap:.3f}'}",
        title_justify="left",
    )
    for column in ("UAV", "visits", "finish", "waypoints", "propulsion used"):
        table.add_column(column)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_bytes(plan_to_json(plan))
    holding = HoldingRule.of(sc, loiter_radius_m=holding_loiter_radius_m(sc))
    for uav in sc.uavs:
        up = plan.uav(uav.id)
        conversion = waypoints_to_mission_items(
            holding.extend(timed_waypoints(up), plan, uav.id),
            sc.ltp,
            home_ned_m=(uav.start_pos_ned_m[0], uav.start_pos_ned_m[1], 0.0),
            acceptance_radius_m=2.0 * sc.planner.d_wp_m,
        )
        stem = out.with_suffix("")
        write_qgc_plan(Path(f"{stem}.{uav.id}.plan"), conversion.items)
        write_wpl(Path(f"{stem}.{uav.id}.waypoints"), conversion.items)
        used_j = up.battery_propulsion_j[0] - up.battery_propulsion_j[-1] if up.battery_propulsion_j else 0.0
        table.add_row(
            uav.id,
            " -> ".join((*up.visits, "base")),
            f"{up.finish_s:.0f} s",
            str(len(conversion.waypoint_times)),
            f"{used_j / 1e3:.1f} kJ",
        )
    console.print(table)
    console.print(f"wrote {out} and the missions {out.with_suffix('')}.<uav>.plan / .waypoints")
    return plan
