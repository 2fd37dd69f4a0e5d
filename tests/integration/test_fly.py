"""``ampe fly``: the whole thesis mission as child processes (ampe-sim, one ampe-link per UAV) and
the ground-station agent, and a clean stop on Ctrl-C."""

from __future__ import annotations

import dataclasses
import json
import signal
import subprocess
from pathlib import Path

import numpy as np
import psutil
import pytest

from protocol.flight_log import read_flight_log
from protocol.mission import read_qgc_plan, read_wpl
from protocol.scenario import load_scenario
from tests.integration._helpers.custody import assert_custody_balanced
from tests.integration._helpers.fly import AMPE, REPO, fly_summary

SCENARIO = REPO / "scenarios" / "thesis_static.toml"


def _tlog_types(path: Path) -> dict[str, int]:
    from pymavlink import mavutil

    log = mavutil.mavlink_connection(str(path))
    counts: dict[str, int] = {}
    while (msg := log.recv_match()) is not None:
        counts[msg.get_type()] = counts.get(msg.get_type(), 0) + 1
    return counts


def _boot_times_s(path: Path, types: tuple[str, ...]) -> dict[str, list[float]]:
    """Per message type of ``types``, the vehicle's ``time_boot_ms`` (s) of each logged one."""
    from pymavlink import mavutil

    log = mavutil.mavlink_connection(str(path))
    times: dict[str, list[float]] = {t: [] for t in types}
    while (msg := log.recv_match(type=list(types))) is not None:
        times[msg.get_type()].append(msg.time_boot_ms / 1000.0)
    return times


@pytest.mark.sitl
@pytest.mark.timeout(200)
def test_fly_thesis_static_to_completion(tmp_path: Path) -> None:
    """Scenario thesis_static.toml on the lock-step clock at its default pace (about 25 s wall here):
    the mission completes (every node collected, every UAV at the end of its last mission),
    the tlogs hold both directions with position messages at the rates the ground station set on
    its radio link, the summary is consistent with the
    plan files, and the plots and .plan / .waypoints exports are written. On the lock-step clock
    every plan is collected exactly its latency after it started (the clock waits for a planner
    that overruns), and the companions end cleanly on the clock's stop."""
    out = tmp_path / "run"
    summary = fly_summary(SCENARIO, out, timeout_s=190)
    brief = {
        "end": summary["end_reason"],
        "replans": [(r["started_s"], r["adopted"], r["visits"], r["reason"]) for r in summary["replans"]],
        "uavs": {
            k: (u["final"], u["last_mission_waypoints_to_fly"], u["items_reached_since_last_upload"])
            for k, u in summary["uavs"].items()
        },
    }
    assert summary["end_reason"] == "mission complete", brief
    assert summary["mission_complete"]
    assert 100.0 < summary["mission_time_s"] < 450.0  # the scenario stops unfinished runs at 450 s
    assert summary["replans_adopted"] >= 1 and len(summary["replans"]) >= summary["replans_adopted"]
    assert all(r["planner_wall_s"] >= 0.0 for r in summary["replans"])
    assert summary["clock"] == "lockstep" and summary["clock_pace_01"] > 0.0
    latency_s = 0.5 * load_scenario(SCENARIO).planner.replan_period_s  # ampe fly's planner latency
    assert {r["collected_s"] - r["started_s"] for r in summary["replans"]} == {latency_s}
    for uav_id, companion in summary["companions"].items():
        assert companion["exit_code"] == 0 and companion["stopped"] is not None, (uav_id, companion)
    companion_steps = {u: int(c["status"]["nmpc"]["steps"]) for u, c in summary["companions"].items()}
    adopted = [r["plan_id"] for r in summary["replans"] if r["adopted"]]
    assert sorted(p.name for p in (out / "plans").iterdir()) == sorted(f"plan-{k}.json" for k in adopted)
    collected = {n: v["collected_by"] for n, v in summary["nodes"].items()}
    assert all(collected.values()), collected
    for uav_id, uav in summary["uavs"].items():
        assert uav["distance_flown_m"] > 1000.0
        # The companions fly most of the mission in GUIDED, where the autopilot reports no
        # MISSION_ITEM_REACHED for the waypoints the NMPC passes; what counts is that every node
        # was collected (above) and that each UAV finished its last mission.
        assert uav["final"]["mission_complete"]
        assert sorted(uav["nodes_collected"]) == sorted(n for n, u in collected.items() if u == uav_id)
        counts = _tlog_types(out / "tlogs" / f"{uav_id}.tlog")
        assert counts.get("GLOBAL_POSITION_INT", 0) > 100
        # The rates the ground station sets on its radio-class link with its first frames: the
        # position at 4 Hz, attitude at 2 Hz (the vehicle's default is 10 Hz), the local position off.
        streams = _boot_times_s(out / "tlogs" / f"{uav_id}.tlog",
                                ("GLOBAL_POSITION_INT", "ATTITUDE", "LOCAL_POSITION_NED"))
        late = {kind: np.array([t for t in ts if t > 10.0]) for kind, ts in streams.items()}
        assert np.median(np.diff(late["GLOBAL_POSITION_INT"])) == pytest.approx(0.25, abs=0.02)
        assert np.median(np.diff(late["ATTITUDE"])) == pytest.approx(0.5, abs=0.02)
        assert late["LOCAL_POSITION_NED"].size == 0
        assert counts.get("MISSION_ITEM_INT", 0) >= uav["last_mission_items"]  # the uploads, logged as sent
        items = read_qgc_plan(out / "missions" / f"{uav_id}.plan")
        # WPL marks home as the current item; otherwise the two files hold the same mission
        wpl = [
            dataclasses.replace(it, current=0) for it in read_wpl(out / "missions" / f"{uav_id}.waypoints")
        ]
        assert items == wpl
        assert len(items) == uav["last_mission_items"]
        endpoint = summary["mavlink_endpoints"][uav_id]
        assert endpoint["signed"] and endpoint["frames_accepted"] > 1000
        assert endpoint["rejected"]["unsigned"] == 0 and endpoint["rejected"]["bad_signature"] == 0
        link = summary["links"][uav_id]
        assert link["up"]["packets_out"] > 0 and link["down"]["packets_out"] > 0, link
        in_mission_time = summary["links_in_mission_time"][uav_id]
        assert 0.0 < in_mission_time["down"]["latency_median_s"] < 1.0  # rfd900: tens of ms
        # The companion's flight log: every NMPC step it ran, the inputs inside their hard bounds.
        log = read_flight_log(out / "companions" / f"{uav_id}.flight.jsonl")
        assert summary["flight_logs"][uav_id]["steps"] == log.t_s.size == companion_steps[uav_id]
        lo, hi = np.array([c.lo for c in log.inputs]), np.array([c.hi for c in log.inputs])
        assert np.all(log.input_values >= lo - 1e-6) and np.all(log.input_values <= hi + 1e-6)
        assert np.all(np.abs(log.state_values[:, 3] - 100.0) < 20.0)  # the mission altitude, 100 m
    plots = ("paths", "battery", "planner_times", "nmpc_times", *(f"nmpc_{u}" for u in summary["uavs"]))
    for plot in plots:
        assert (out / "plots" / f"{plot}.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (out / "ledger.jsonl").exists()
    assert_custody_balanced(summary)  # collected = delivered + still held, by message id
    assert all(n["delivered_bits"] == n["data_bits"] for n in summary["nodes"].values()), summary["nodes"]
    assert summary["safety"]["every_uav_above_reserve"], summary["safety"]


@pytest.mark.sitl
@pytest.mark.timeout(120)
@pytest.mark.parametrize("clock", ["lockstep", "wall"])
def test_fly_stops_every_child_on_sigint(clock: str, tmp_path: Path) -> None:
    """Scenario thesis_static.toml interrupted mid-flight with SIGINT, on either clock: ampe fly
    exits with 130, every child process (simulator, link emulators, companions) is gone, and the
    run folder still gets its summary with the reason."""
    out = tmp_path / "run"
    proc = subprocess.Popen(
        [AMPE, "fly", str(SCENARIO), "--out", str(out), "--quiet", "--clock", clock],
        cwd=REPO,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        start_new_session=True,
    )
    tlog = out / "tlogs" / "uav1.tlog"
    try:
        for _ in range(300):  # up to 60 s: wait for the run to be flying (its telemetry log grows)
            if tlog.exists() and tlog.stat().st_size > 20_000:
                break
            try:
                proc.wait(timeout=0.2)
            except subprocess.TimeoutExpired:
                continue
            pytest.fail(
                f"ampe fly ended early with {proc.returncode}: {proc.stderr and proc.stderr.read()!r}"
            )
        else:
            pytest.fail("ampe fly never started flying (uav1.tlog stayed small)")
        children = psutil.Process(proc.pid).children(recursive=True)
        names = " ".join(" ".join(c.cmdline()) for c in children)
        assert "ampe-sim" in names and names.count("ampe-link") == 2, names
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=60) == 130
        _, alive = psutil.wait_procs(children, timeout=10)
        assert alive == [], f"children left running: {alive}"
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    summary = json.loads((out / "summary.json").read_text())
    assert summary["end_reason"] == "interrupted" and summary["clock"] == clock


@pytest.mark.parametrize(
    ("argv", "field"),
    [
        (["fly", "scenarios/no_such_scenario.toml"], "no_such_scenario.toml"),
        (["fly", "scenarios/thesis_static.toml", "--real-time-factor", "0"], "--real-time-factor"),
        (["fly", "scenarios/thesis_static.toml", "--clock", "sundial"], "--clock"),
        (["plan", "scenarios/thesis_static.toml", "--method", "simplex"], "--method"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(argv: list[str], field: str, tmp_path: Path) -> None:
    """Bad scenario path or flag: one line on stderr naming it, exit code 2, nothing started."""
    proc = subprocess.run(
        [AMPE, *argv, "--out", str(tmp_path / "out")], capture_output=True, text=True, timeout=60, cwd=REPO
    )
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and field in lines[0], proc.stderr
    assert not (tmp_path / "out").exists()
