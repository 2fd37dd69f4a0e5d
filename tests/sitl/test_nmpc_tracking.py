"""The companion's NMPC tracks a timed crude plan in the real SITL bridge, in a 5 m/s wind.

Processes and links as flown: ``ampe-sim`` (one X-8: the 6-DOF model behind the emulated
autopilot, scenario ``thesis_wind`` with its steady 5 m/s westerly and no turbulence) at
``RTF`` times real time, and ``ampe-companion`` (guidance NMPC, the scenario's N = 40 at
0.25 s) on the vehicle's companion port at the same time scale, over real UDP MAVLink. The
test is the ground station on the vehicle's GCS port: it uploads a timed mission - a crude
plan of straight legs with 90 deg corners (a lead-in leg ahead of the vehicle, then a box),
legs timed at 18 m/s airspeed in the wind as a wind-aware planner times them - puts the
vehicle in AUTO and sends the plan's timing to the companion (routed by the vehicle), which
takes GUIDED and flies it.

From the vehicle's own position reports (GLOBAL_POSITION_INT, mission time) it measures,
from the first node's planned time to the last's:

* the horizontal cross-track error to the **refined, flyable path** (the companion's
  refinement of the plan it persisted: corners filleted within the turn radius, nodes'
  times kept, starting with an entry turn from where the UAV was when the NMPC took the plan,
  as the companion reports in its status file) - asserted RMS <= 3 m;
  and, reported only, to the raw crude polyline;
* per node, the time of closest approach to the node minus its planned arrival time -
  asserted <= 1 s at every node - and the distance then, which must be the refined path's
  own offset from the corner (the fillet passes inside it) plus at most 10 m.

Run time: about 45 s wall (code generation of the NMPC included).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from companion.daemon.plan_model import PLAN_ADAPTER
from companion.nmpc.evaluation import (
    cross_track_to_polyline_m,
    ground_speeds_in_wind,
    node_arrivals,
    tracking_metrics,
)
from companion.nmpc.flyable import EntryState, RefineSettings, refine_plan
from protocol.mission import TimedWaypoint, waypoints_to_mission_items
from protocol.scenario import load_scenario
from tests.conftest import REPO_ROOT, ProcessGroup
from tests.integration.test_companion_daemon import AUTO, GUIDED, GroundStation, _status, wait_for

pytestmark = pytest.mark.sitl

RTF = 4.0
PLAN_ID = 11
AIRSPEED_M_S = 18.0
POSITION_HZ = 20.0
LEAD_S = 4.0  # mission seconds from making the plan to its start (upload and verification take ~4 s)
# The crude plan relative to the vehicle's position and course when it is made (forward,
# right): a lead-in leg ahead, then a box with 90 deg corners; the nodes are the corners.
CORNERS_FR_M = ((500.0, 0.0), (500.0, 400.0), (100.0, 400.0), (100.0, -50.0), (500.0, -50.0))


def _ready(log: Path) -> dict[str, Any] | None:
    for line in log.read_text().splitlines():
        if line.startswith("{") and json.loads(line).get("event") == "ready":
            return dict(json.loads(line))
    return None


def _crude_plan(start_ned_m: tuple[float, float, float], course_rad: float, t0_s: float,
                wind_ned_m_s: np.ndarray) -> list[TimedWaypoint]:
    n, e, d = start_ned_m
    c, s = math.cos(course_rad), math.sin(course_rad)
    points = [(n, e, d)] + [(n + f * c - r * s, e + f * s + r * c, d) for f, r in CORNERS_FR_M]
    speeds = ground_speeds_in_wind(points, AIRSPEED_M_S, wind_ned_m_s)
    out, t = [], t0_s
    for a, b, v in zip(points[:-1], points[1:], speeds, strict=True):
        t += math.dist(a, b) / v
        out.append(TimedWaypoint(pos_ned_m=b, arrival_s=t, speed_m_s=v))
    return out


@pytest.mark.timeout(150)
def test_nmpc_tracks_the_refined_plan_and_meets_node_times_in_wind(
    processes: ProcessGroup, tmp_path: Path
) -> None:
    scenario_path = tmp_path / "wind_steady.toml"
    text = (REPO_ROOT / "scenarios" / "thesis_wind.toml").read_text()
    scenario_path.write_text(text.replace('turbulence = "light"', 'turbulence = "none"'))
    scenario = load_scenario(scenario_path)
    assert scenario.wind.turbulence == "none"
    ltp = scenario.ltp
    wind = np.asarray(scenario.wind.steady_ned_m_s, dtype=float)
    assert np.linalg.norm(wind) == pytest.approx(5.0)

    sim_log = tmp_path / "sim.log"
    sim = processes.start(["python", "-m", "sim_bridge.cli", "run", str(scenario_path), "--uav", "uav1",
                           "--gcs-port", "0", "--companion-port", "0", "--speed", str(RTF),
                           "--duration-s", "2000"], log_path=sim_log)
    ready = wait_for(lambda: _ready(sim_log) or sim.poll() is not None, 20.0, "ampe-sim's ready line")
    assert sim.poll() is None, sim_log.read_text()[-2000:]
    ports = ready["vehicles"][0]
    status_path = tmp_path / "status.json"
    companion = processes.start(
        ["python", "-m", "companion.cli", "run", "--scenario", str(scenario_path), "--uav", "uav1",
         "--autopilot", f"udp:127.0.0.1:{ports['companion_port']}", "--time-scale", str(RTF),
         "--state-dir", str(tmp_path / "state"), "--status-file", str(status_path),
         "--codegen-cache-dir", str(tmp_path / "casadi")],
        log_path=tmp_path / "companion.log")
    gcs = GroundStation(int(ports["gcs_port"]), None)
    try:
        # Any frame opens the vehicle's return path (an onboard-type heartbeat arms no GCS failsafe).
        gcs.vehicle.send(gcs.vehicle.mav.heartbeat_encode(18, 8, 0, 0, 4))
        # GLOBAL_POSITION_INT at 20 Hz of mission time on this link (MAV_CMD_SET_MESSAGE_INTERVAL).
        interval_us = 1e6 / POSITION_HZ
        gcs.vehicle.send(gcs.vehicle.mav.command_long_encode(1, 1, 511, 0, 33, interval_us, 0, 0, 0, 0, 0))
        wait_for(lambda: (gcs.pump(ltp), gcs.pos_ned_m)[1], 10.0, "vehicle telemetry")
        wait_for(lambda: _status(status_path) or companion.poll() is not None, 90.0,
                 "the companion's first status")
        assert companion.poll() is None, (tmp_path / "companion.log").read_text()[-2000:]
        gcs.pump(ltp)
        assert gcs.pos_ned_m is not None
        (_, before), (_, now) = gcs.track[-5], gcs.track[-1]
        course = math.atan2(now[1] - before[1], now[0] - before[0])
        waypoints = _crude_plan(gcs.pos_ned_m, course, gcs.boot_s + LEAD_S, wind)
        conv = waypoints_to_mission_items(waypoints, ltp, home_ned_m=(0.0, 0.0, 0.0),
                                          acceptance_radius_m=30.0)
        gcs.upload(conv.items, ltp)
        gcs.set_mode(AUTO)
        wait_for(lambda: (gcs.pump(ltp), gcs.mode == AUTO)[1], 10.0, "AUTO")
        finish_s = waypoints[-1].arrival_s
        wait_for(lambda: gcs.plan_confirmed(PLAN_ID, conv, finish_s, ltp), 20.0,
                 "the companion's AMPE_PLAN_SUMMARY", step_s=0.5)
        wait_for(lambda: (gcs.pump(ltp), gcs.mode == GUIDED)[1], 30.0, "GUIDED taken by the companion")
        wall_left_s = (finish_s - gcs.boot_s) / RTF + 10.0
        wait_for(lambda: (gcs.pump(ltp), gcs.boot_s > finish_s + 1.0)[1], wall_left_s, "the plan's end")
        status = _status(status_path)
    finally:
        gcs.close()
    assert status is not None and status["nmpc_healthy"] and status["setpoints_sent"] > 0, status
    plan = PLAN_ADAPTER.validate_json((tmp_path / "state" / "plan.json").read_bytes())
    assert plan.plan_id == PLAN_ID
    t_all = np.array([t for t, _ in gcs.track])
    p_all = np.array([p for _, p in gcs.track])
    np.save(tmp_path / "track.npy", np.column_stack([t_all, p_all]))
    # The companion's refinement of the plan it flew, from where the UAV was when the NMPC took it.
    entry = status["reference_entry"]
    flyable = refine_plan(plan.tokens(), RefineSettings(), EntryState(
        t_s=entry["t_s"], pos_ned_m=tuple(entry["pos_ned_m"]), vel_ned_m_s=tuple(entry["vel_ned_m_s"])))
    window = (t_all >= waypoints[0].arrival_s) & (t_all <= finish_s)
    t_s, pos = t_all[window], p_all[window]
    assert len(t_s) > 0.9 * POSITION_HZ * (finish_s - waypoints[0].arrival_s), "position reports missing"
    xt_flyable = cross_track_to_polyline_m(pos, flyable.path_points(0.5))
    raw = np.array([plan.start_pos_ned_m] + [w.pos_ned_m for w in waypoints])
    xt_raw = cross_track_to_polyline_m(pos, raw)
    timing = tracking_metrics(t_s, pos, flyable)
    arrivals = node_arrivals(t_all, p_all, [(w.pos_ned_m, w.arrival_s) for w in waypoints])
    offsets = [p.miss_m for p in flyable.passages]

    rms = float(np.sqrt(np.mean(xt_flyable**2)))
    print(f"\ncross-track to the refined path: RMS {rms:.2f} m, max {xt_flyable.max():.2f} m; "
          f"to the raw crude path: RMS {np.sqrt(np.mean(xt_raw**2)):.2f} m, max {xt_raw.max():.2f} m; "
          f"along-track timing RMS {timing.timing_rms_s:.2f} s, max {timing.timing_max_s:.2f} s")
    for k, (a, off) in enumerate(zip(arrivals, offsets, strict=True)):
        print(f"node {k + 1}: arrival error {a.error_s:+.2f} s, closest {a.miss_m:.1f} m "
              f"(refined path {off:.1f} m inside the corner)")
    print(f"NMPC: {status['nmpc']}; modes {gcs.mode_changes}")
    assert rms <= 3.0
    for k, (a, off) in enumerate(zip(arrivals, offsets, strict=True)):
        assert abs(a.error_s) <= 1.0, f"node {k + 1}: arrival {a.error_s:+.2f} s off its planned time"
        assert a.miss_m <= off + 10.0, f"node {k + 1}: passed {a.miss_m:.1f} m from it"
