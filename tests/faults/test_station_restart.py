"""The ground station killed mid-mission and restarted: plan, counters, fleet and ledger recovered.

``ampe fly --kill-station-at 45 --restart-after 20`` on the fault scenario (see
:mod:`tests.faults._fly_faults`): the ground station runs in its own OS process
(:mod:`ground_station.run.station_process`) and 45 mission seconds in gets SIGKILL: nothing
flushed, saved or closed on the way down. The vehicles fly on with the missions they hold
(their ground-station failsafe continues), the companions keep collecting, and data offered to
the base meanwhile is not acknowledged, so its holder keeps it. 20 mission seconds later a new
station starts from the run folder and the vehicles only. About 40-60 s wall.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from tests.faults._fly_faults import NODES, adopted, brief, fly_with_faults, ledger_lines
from tests.integration._helpers.custody import assert_custody_balanced

KILL_AT_S = 45.0
RESTART_AFTER_S = 20.0
KILLED = re.compile(r"fault: ground station process (\d+) killed \(SIGKILL\)")  # ampe fly's log line


@pytest.mark.sitl
@pytest.mark.timeout(200)
def test_a_restarted_station_continues_the_plan_and_counts_every_message_once(tmp_path: Path) -> None:
    """Pass: the station that died was its own process, killed by SIGKILL after it had worked
    (collections logged); the mission completes; the restart took back the pre-kill plan (same plan id),
    every replan and upload record and the collected nodes, and verified each vehicle's mission
    by download and CRC (or sent the plan again); plan ids and replan numbers go on from there;
    no plan or upload after the restart sends a UAV to a node collected before the kill; the
    ledger the restart reopened held every message received before the kill, and holds each
    node's message exactly once at the end (no duplicate counted); custody balances (collected =
    delivered + still held, by message id)."""
    out = tmp_path / "run"
    summary = fly_with_faults(
        out, "--kill-station-at", f"{KILL_AT_S:g}", "--restart-after", f"{RESTART_AFTER_S:g}"
    )
    info = brief(summary)
    station = summary["station"]
    assert len(station["crashes_s"]) == 1 and len(station["restarts"]) == 1, info
    crashed_s = station["crashes_s"][0]
    recovery = station["restarts"][0]
    killed = KILLED.findall((out / "ground_station.log").read_text())
    assert len(killed) == 1 and int(killed[0]) != int((out / "run.pid").read_text()), killed
    assert "companion collected" in (out / "logs" / "station.log").read_text(), "the station did nothing"
    assert recovery["restarted_s"] - crashed_s >= RESTART_AFTER_S - 1.0, recovery

    assert recovery["plan_id"] is not None and recovery["collected"], (
        f"kill before a plan and a collection: {info}"
    )
    # The records from before the kill are all there: same plan, same replans and uploads.
    before = [r for r in summary["replans"] if r["collected_s"] <= crashed_s]
    plans_before = [r["plan_id"] for r in before if r["adopted"]]
    assert len(before) == recovery["replans"] and plans_before, f"replan records lost in the restart: {info}"
    assert plans_before[-1] == recovery["plan_id"] and len(plans_before) == recovery["plans"], info
    uploads_before = [u for u in summary["uplinks"] if u["finished_s"] <= crashed_s]
    assert len(uploads_before) == recovery["uploads"], (recovery, uploads_before)
    for uav_id, verdict in recovery["missions"].items():
        assert verdict.startswith("verified") or uav_id in recovery["reuploads"], recovery

    # Counters go on: replans numbered 1..N across the restart, plan ids unique and increasing.
    assert [r["index"] for r in summary["replans"]] == list(range(1, len(summary["replans"]) + 1))
    plan_ids = [r["plan_id"] for r in adopted(summary)]
    assert plan_ids == sorted(set(plan_ids)), info
    after = [r for r in adopted(summary) if r["started_s"] >= recovery["restarted_s"]]
    assert all(r["plan_id"] > recovery["plan_id"] for r in after), info
    # No UAV is sent back to a node collected before the kill.
    done = set(recovery["collected"])
    for record in after:
        for uav_id, visits in record["visits"].items():
            assert not done & set(visits), f"plan {record['plan_id']} sends {uav_id} to {visits}: {info}"
    for upload in summary["uplinks"]:
        if upload["started_s"] >= recovery["restarted_s"]:
            assert not done & set(upload["visits"]), (upload, info)

    # The fleet's record of who collected what, taken back from the run folder, stands to the end.
    assert all(summary["nodes"][n]["collected_by"] == u for n, u in recovery["collected"].items()), info

    assert summary["end_reason"] == "mission complete", info
    first = [e for e in ledger_lines(out) if not e["duplicate"]]
    # What the killed station had forced to the ledger (a delivery or none, as the run goes) is
    # what the restarted one reopened.
    before_kill = [e["message_id"] for e in first if e["received_s"] <= crashed_s]
    assert len(before_kill) == recovery["ledger_deliveries"], (before_kill, recovery)
    assert sorted(e["message_id"] for e in first) == sorted(f"msg-{n}" for n in NODES), ledger_lines(out)
    assert summary["data_delivered"]["by_node"] == {n: 10.0e6 for n in NODES}, info
    assert_custody_balanced(summary)
