"""The run folder: summary JSON, mission exports and the plan files of a finished ``ampe fly``.

Layout::

    summary.json              mission time, end reason, per-UAV final state and distance flown,
                              data delivered per node, every replan (times, planner wall time,
                              adopted or not, why), every upload, link statistics per UAV,
                              lowest battery against the reserve and least separation per pair
    tlogs/<uav>.tlog          MAVLink of each UAV's link, both directions (pymavlink tlog)
    missions/<uav>.plan       the UAV's last confirmed mission, QGroundControl .plan
    missions/<uav>.waypoints  the same, WPL 110 (MAVProxy ``wp load``)
    plans/plan-<k>.json       every adopted plan (protocol.plan JSON)
    plots/paths.png           planned and flown paths, nodes, base and area per replan
    plots/battery.png         propulsion energy over mission time, observed and planned
    plots/planner_times.png   planner wall time per deliberation
    plots/nmpc_<uav>.png      the UAV's states and NMPC inputs against trim and limits
    plots/nmpc_times.png      NMPC feedback and preparation wall time per step
    station/state.json        what the ground station must not forget across a crash (its
                              plans, records, collected nodes, each vehicle's mission CRC)
    ledger.jsonl              the base station's data ledger
    links/<uav>.json          the link emulator's final statistics
    companions/<uav>/         each companion's plan and custody state; <uav>.status.json its
                              last status (mode, NMPC statistics, custody);
                              <uav>.flight.jsonl its flight log (every NMPC step)
    logs/                     the children's error output; ground_station.log
"""

from __future__ import annotations

import itertools
import json
import math
from collections.abc import Sequence
from dataclasses import asdict
from typing import Any

from ground_station.agent.common import CommonAgent
from ground_station.agent.telemetry import TrackPoint
from ground_station.run.custody import custody_accounting
from ground_station.run.fly import FlyRun, flight_log_path
from ground_station.run.nmpc_plots import read_flight_logs, write_nmpc_plots
from ground_station.run.plots import write_plots
from ground_station.run.safety import safety_summary
from protocol.mission import MAV_CMD_NAV_WAYPOINT, write_qgc_plan, write_wpl
from protocol.plan import plan_to_json


def write_run_folder(run: FlyRun) -> dict[str, Any]:
    """Write everything but the tlogs, ledger and link files (written while flying); returns the summary."""
    out = run.settings.out_dir
    summary = build_summary(run)
    agent = run.agent
    if agent is not None:
        plans_dir = out / "plans"
        plans_dir.mkdir(exist_ok=True)
        for plan in agent.planner.plans:
            (plans_dir / f"plan-{plan.plan_id}.json").write_bytes(plan_to_json(plan))
        missions_dir = out / "missions"
        missions_dir.mkdir(exist_ok=True)
        for uav_id, uplink in agent.uplinks.items():
            if uplink.missions:
                items = uplink.missions[max(uplink.missions)]
                write_qgc_plan(missions_dir / f"{uav_id}.plan", items)
                write_wpl(missions_dir / f"{uav_id}.waypoints", items)
        write_plots(run, agent, out / "plots")
    log_paths = {u.id: flight_log_path(out, u.id) for u in run.scenario.uavs}
    logs, missing = read_flight_logs(log_paths)
    write_nmpc_plots(logs, out / "plots")
    summary["flight_logs"] = {
        **{uav_id: {"path": str(log_paths[uav_id]), "steps": int(log.t_s.size)}
           for uav_id, log in logs.items()},
        **{uav_id: {"error": why} for uav_id, why in missing.items()},
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=2, default=_json_default) + "\n")
    return summary


def _json_default(value: object) -> object:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, tuple | set):
        return list(value)
    return str(value)


def _finite(value: float) -> float | None:
    return value if math.isfinite(value) else None


def _links_in_mission_time(stats: dict[str, Any], time_scale: float) -> dict[str, Any]:
    """The emulators' figures (latency, throughput) in mission seconds: the emulators' seconds
    times ``time_scale`` (the real-time factor for emulators on the wall clock, 1 on the
    lock-step clock)."""
    out: dict[str, Any] = {}
    for uav_id, link in stats.items():
        if "up" not in link:
            continue
        elapsed_s = float(link["elapsed_s"]) * time_scale
        out[uav_id] = {
            direction: {
                "packets_out": link[direction]["packets_out"],
                "dropped_total": link[direction]["dropped_total"],
                "latency_median_s": _scaled(link[direction]["latency_median_s"], time_scale),
                "latency_p99_s": _scaled(link[direction]["latency_p99_s"], time_scale),
                "throughput_bps": 8.0 * link[direction]["bytes_out"] / elapsed_s if elapsed_s > 0 else None,
            }
            for direction in ("up", "down")
        }
    return out


def _scaled(value: float | None, factor: float) -> float | None:
    return None if value is None else value * factor


def _mode_fractions(track: Sequence[TrackPoint]) -> dict[str, float]:
    """Share of the flown time (between consecutive position fixes) spent in each flight mode."""
    spent: dict[str, float] = {}
    for a, b in itertools.pairwise(track):
        spent[a.mode] = spent.get(a.mode, 0.0) + max(0.0, b.t_s - a.t_s)
    total = sum(spent.values())
    return {mode: round(t / total, 3) for mode, t in sorted(spent.items())} if total > 0 else {}


def build_summary(run: FlyRun) -> dict[str, Any]:
    agent = run.agent
    sc = run.scenario
    summary: dict[str, Any] = {
        "scenario": sc.scenario.name,
        "scenario_file": str(run.scenario_path),
        "planner": sc.planner.method,
        "real_time_factor": run.settings.real_time_factor,
        "clock": run.settings.clock,
        # lock-step clock: mission time over real_time_factor x wall time, while the agent ticked
        "clock_pace_01": None if run.pace_01 is None else round(run.pace_01, 3),
        "end_reason": run.end_reason,
        "wall_s": round(run.wall_s, 3),
        "mission_start_s": _finite(run.started_s),
        "mission_end_s": _finite(run.ended_s),
        "mission_time_s": _finite(run.ended_s - run.started_s),
        "children": run.children,
        "companions": run.companions,
        "mavlink_endpoints": run.endpoint_stats,
        "links": run.link_stats,
        "link_time_scale": run.link_time_scale,
        "links_in_mission_time": _links_in_mission_time(run.link_stats, run.link_time_scale),
        "link_params_in_force": run.link_params,
    }
    if agent is None:
        return summary
    summary["mission_complete"] = agent.mission_complete()
    fleet = agent.fleet
    uavs: dict[str, Any] = {}
    for uav_id, tel in agent.telemetry.uavs.items():
        track = agent.telemetry.history[uav_id]
        flown_m = sum(math.dist(a.pos_ned_m, b.pos_ned_m) for a, b in itertools.pairwise(track))
        uplink = agent.uplinks[uav_id]
        ok = [r for r in uplink.records if r.result == "success"]
        transfers = [r for r in ok if r.operation != "unchanged"]
        last = transfers[-1] if transfers else None
        items = uplink.missions.get(last.plan_id, ()) if last is not None else ()
        nav_seqs = [it.seq for it in items if it.seq > 0 and it.command == MAV_CMD_NAV_WAYPOINT]
        start_seq = last.start_seq if last is not None and last.start_seq is not None else 1
        to_fly = [s for s in nav_seqs if s >= start_seq]
        since_s = last.finished_s if last is not None else math.inf
        reached = sorted({seq for t_s, seq in tel.reached_log if t_s >= since_s - 1.0})
        uavs[uav_id] = {
            "final": {
                "t_s": _finite(tel.t_s),
                "pos_ned_m": tel.pos_ned_m,
                "mode": tel.mode_name,
                "battery_propulsion_j": tel.battery_propulsion_j,
                "battery_propulsion_01": tel.battery_propulsion_j / tel.capacity_propulsion_j,
                "battery_transceiver_j": tel.battery_transceiver_j,
                "mission_seq": tel.mission_seq,
                "mission_total": tel.mission_total,
                "mission_complete": tel.mission_state == 5,
            },
            "distance_flown_m": round(flown_m, 1),
            "track_points": len(track),
            "nodes_collected": [n for n, u in fleet.collected_by.items() if u == uav_id],
            "last_plan_id": ok[-1].plan_id if ok else None,
            "last_upload_plan_id": None if last is None else last.plan_id,
            "last_mission_items": len(items),
            "last_mission_waypoints_to_fly": to_fly,
            "items_reached_since_last_upload": reached,
            "flew_all_items": bool(to_fly) and set(to_fly) <= set(reached),
            "uploads": len(transfers),
            "plans_kept_unchanged": len(ok) - len(transfers),
            "uploads_failed": len(uplink.records) - len(ok),
            "partial_writes": sum(1 for r in ok if r.operation == "partial_write"),
            "telemetry_messages": tel.messages,
            "mode_fractions": _mode_fractions(track),
            "companion_accepted_plans": [plan_id for _t, plan_id in tel.companion_plans],
        }
    summary["uavs"] = uavs
    vehicle_times = [t.t_s for t in agent.telemetry.uavs.values() if math.isfinite(t.t_s)]
    # How far the ground station's mission clock ran ahead of the vehicles' own (a simulator
    # that cannot keep the real-time factor falls behind; telemetry latency adds a little).
    summary["clock_lead_over_vehicles_s"] = (
        _finite(run.ended_s - max(vehicle_times)) if vehicle_times and math.isfinite(run.ended_s) else None
    )
    ledger = run.ledger
    delivered = ledger.bits_by_node() if ledger is not None else {}
    summary["nodes"] = {
        n.id: {
            "collected_by": fleet.collected_by.get(n.id),
            "data_bits": n.data_bits,
            "delivered_bits": delivered.get(n.id, 0.0),
        }
        for n in sc.nodes
    }
    summary["data_delivered"] = {
        "bits_total": sum(delivered.values()),
        "by_node": delivered,
        "messages": [asdict(d) for d in ledger.deliveries()] if ledger is not None else [],
        "note": "" if delivered else "nothing reached the base: see the companions' logs and status",
    }
    summary["node_reports_received"] = agent.nodes.received
    current = agent.planner.current
    summary["abandoned_nodes"] = list(agent.planner.abandoned)
    summary["uavs_in_last_plan"] = [] if current is None else [u.uav_id for u in current.uavs]
    summary["replans"] = [asdict(r) for r in agent.planner.records]
    summary["replans_adopted"] = sum(1 for r in agent.planner.records if r.adopted)
    summary["uplinks"] = [asdict(r) for u in agent.uplinks.values() for r in u.records]
    summary["deliberation_overruns"] = [asdict(o) for o in agent.agent.overruns]
    summary["station"] = _station_faults(run, agent, delivered)
    summary["safety"] = safety_summary(sc, agent.telemetry.history)
    summary["custody"] = custody_accounting(
        run.node_custody,
        {uav_id: c.get("status") for uav_id, c in run.companions.items()},
        ledger.delivered_ids() if ledger is not None else (),
    )
    return summary


def _station_faults(run: FlyRun, agent: CommonAgent, delivered: dict[str, float]) -> dict[str, Any]:
    """Ground-station crashes and what each restart recovered; UAVs lost (injected, and those
    the station finds silent at the end) with the data that went down with them: collected by
    the UAV, never delivered."""
    silent = agent.fleet.lost_uavs(run.ended_s) if math.isfinite(run.ended_s) else ()
    lost = {}
    for uav_id in sorted(set(run.uavs_lost) | set(silent)):
        tel = agent.telemetry.uavs[uav_id]
        collected = [n for n, u in agent.fleet.collected_by.items() if u == uav_id]
        lost[uav_id] = {
            "lost_s": run.uavs_lost.get(uav_id),
            "last_fix_s": _finite(tel.t_s),
            "silent_at_end": uav_id in silent,
            "data_lost_with_vehicle": [n for n in collected if delivered.get(n, 0.0) <= 0.0],
        }
    return {
        "crashes_s": run.station_crashes,
        "restarts": [asdict(r) for r in run.recoveries],
        "uavs_lost": lost,
    }
