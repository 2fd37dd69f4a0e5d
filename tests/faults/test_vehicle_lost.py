"""A vehicle lost for good mid-mission: the ground station replans its nodes to the others.

``ampe fly --lose-uav uav2@30`` on the fault scenario (see :mod:`tests.faults._fly_faults`):
30 mission seconds in (uav2 reads its first node, n2, at about 30 s and its second past 50 s),
uav2's link emulator and companion are killed, so the ground station hears nothing
more of it and what its companion collected goes down with it. The station declares it lost
after 30 s without a position fix and plans the rest of the mission for uav1. A node uav2 read
just before the kill, whose custody report never got through, is learnt from the node itself:
uav1, sent there, is told the message went to uav2 earlier (``TAKEN_EARLIER``). About 50-70 s
wall.
"""

from __future__ import annotations

import subprocess
from pathlib import Path
from typing import Any

import pytest

from tests.faults._fly_faults import AMPE, NODES, SCENARIO, adopted, brief, fly_with_faults, ledger_lines

LOST_UAV = "uav2"
LOSE_AT_S = 30.0


@pytest.mark.sitl
@pytest.mark.timeout(200)
def test_the_nodes_of_a_lost_uav_are_flown_by_the_others(tmp_path: Path) -> None:
    """Pass: the mission completes; a plan adopted after the loss leaves uav2 out and says why;
    every node uav2 had not taken data from before the loss (the nodes' own custody record,
    reported by ampe-sim) is delivered by uav1, exactly once, including at least one node the
    last plan before the loss gave to uav2; the data uav2 took and never delivered is reported
    as lost with the vehicle, exactly those messages."""
    out = tmp_path / "run"
    summary = fly_with_faults(out, "--lose-uav", f"{LOST_UAV}@{LOSE_AT_S:g}")
    _assert_lost_uav_replanned(
        summary, out, replanned_after_s=summary["station"]["uavs_lost"][LOST_UAV]["lost_s"]
    )


def _assert_lost_uav_replanned(summary: dict[str, Any], out: Path, *, replanned_after_s: float) -> None:
    info = brief(summary)
    lost = summary["station"]["uavs_lost"]
    assert list(lost) == [LOST_UAV] and lost[LOST_UAV]["silent_at_end"], info
    lost_s = lost[LOST_UAV]["lost_s"]

    plans_before = [r for r in adopted(summary) if r["collected_s"] <= lost_s]
    replanned = [
        r for r in adopted(summary) if r["started_s"] > replanned_after_s and LOST_UAV not in r["visits"]
    ]
    assert plans_before and replanned, info
    assert f"{LOST_UAV} lost" in replanned[0]["reason"], replanned[0]

    assert not summary["custody"]["missing_witnesses"], info
    gave = summary["custody"]["nodes_gave"]
    taken_by_lost = {n for n, g in gave.items() if g["to"] == LOST_UAV}
    to_others = set(NODES) - taken_by_lost
    handed_over = set(plans_before[-1]["visits"].get(LOST_UAV, [])) - taken_by_lost
    assert handed_over, f"uav2 had nothing left to fly when lost: {info}"

    assert summary["end_reason"] == "mission complete", info
    first = {e["node_id"]: e for e in ledger_lines(out) if not e["duplicate"]}
    for node_id in to_others:
        assert node_id in first and first[node_id]["via"] == "uav1", (node_id, info)
        assert gave[node_id]["to"] == "uav1", (node_id, info)
    assert len(first) == len({e["message_id"] for e in ledger_lines(out)}), ledger_lines(out)
    undelivered = sorted(n for n in taken_by_lost if n not in first)
    assert sorted(lost[LOST_UAV]["data_lost_with_vehicle"]) == undelivered, info


@pytest.mark.parametrize(
    ("flags", "reason"),
    [
        (["--lose-uav", "uav9@10"], "no UAV 'uav9'"),
        (["--lose-uav", "uav2"], "not UAV@SECONDS"),
        (["--lose-uav", "uav1@10", "--lose-uav", "uav2@20"], "at least one UAV"),
        (["--kill-station-at", "-5"], "must be >= 0"),
        (["--kill-station-at", "30", "--until-s", "20"], "not before the end of the run"),
    ],
)
def test_a_bad_fault_flag_is_one_line_and_exit_2(flags: list[str], reason: str, tmp_path: Path) -> None:
    """A fault flag that names no UAV, has no time, leaves nobody to fly or a negative time: one
    line naming the flag and why, exit code 2, nothing started (no run folder)."""
    out = tmp_path / "out"
    proc = subprocess.run(
        [AMPE, "fly", str(SCENARIO), "--out", str(out), *flags], capture_output=True, text=True, timeout=60
    )
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(lines) == 1, proc.stderr
    assert flags[0] in lines[0] and reason in lines[0], lines
    assert not out.exists()
