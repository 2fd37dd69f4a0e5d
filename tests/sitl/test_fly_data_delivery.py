"""``ampe fly`` with the companions: every node's data reaches the base station's ledger.

Scenario ``scenarios/thesis_static.toml`` (two X-8s, four static 10 Mbit nodes, base at the
origin) at the default pace of the lock-step clock, for at most the scenario's 450 s of mission
time (the mission takes about 200 s of it): 20-50 s wall on a loaded two-core host; the test
allows 240 s.
Real pieces throughout: ``ampe-sim`` (the vehicles and the world's node radio stations), one
``ampe-link`` per UAV, one ``ampe-companion`` per UAV (NMPC in GUIDED, data reactor on the
simulated radio) and the ground station's agent with its base radio and ledger.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import psutil
import pytest

from tests.integration._helpers.custody import assert_custody_balanced

REPO = Path(__file__).resolve().parents[2]
SCENARIO = REPO / "scenarios" / "thesis_static.toml"
AMPE = str(Path(sys.executable).parent / "ampe")
UNTIL_S = 450.0


def _companions_of(proc: subprocess.Popen[bytes]) -> list[psutil.Process]:
    """The run's ``ampe-companion`` processes (empty until they are started)."""
    try:
        children = psutil.Process(proc.pid).children(recursive=True)
    except psutil.NoSuchProcess:
        return []
    out = []
    for child in children:
        try:
            if "ampe-companion" in " ".join(child.cmdline()):
                out.append(child)
        except psutil.NoSuchProcess:
            continue
    return out


@pytest.mark.sitl
# Behind --run-slow to keep the suite's time: tests/integration/test_fly.py flies the same mission
# to completion in the default suite (every node's data delivered, custody balanced by message
# id); this one adds the ledger entry by entry and the companions' lives.
@pytest.mark.slow
@pytest.mark.timeout(240)
def test_fly_delivers_every_nodes_data_through_the_companions(tmp_path: Path) -> None:
    """Scenario thesis_static.toml: the mission completes; the ledger holds exactly one
    reception per node (its whole data, no duplicate) carried by a UAV; each UAV's companion
    said ready and stopped, exit code 0, accepted at least one plan (its AMPE_PLAN_SUMMARY
    reached the ground station) and held GUIDED for most of the flight; every companion
    process seen while flying is gone after ``ampe fly`` exits."""
    out = tmp_path / "run"
    proc = subprocess.Popen(
        [AMPE, "fly", str(SCENARIO), "--out", str(out), "--until-s", str(UNTIL_S), "--quiet"],
        cwd=REPO,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        start_new_session=True,
    )
    seen: dict[int, psutil.Process] = {}
    try:
        while True:  # until ampe fly ends (bounded by the test timeout): note its companions
            seen.update({c.pid: c for c in _companions_of(proc)})
            try:
                proc.wait(timeout=0.5)
                break
            except subprocess.TimeoutExpired:
                continue
        stderr = proc.stderr.read().decode(errors="replace") if proc.stderr else ""
        assert proc.returncode == 0, stderr[-2000:]
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    summary = json.loads((out / "summary.json").read_text())
    uav_ids = list(summary["uavs"])
    assert len(seen) == len(uav_ids) == 2, sorted(" ".join(p.cmdline()) for p in seen.values())
    _, alive = psutil.wait_procs(list(seen.values()), timeout=10)
    assert alive == [], f"companions left running: {alive}"

    assert summary["end_reason"] == "mission complete", (summary["end_reason"], summary["data_delivered"])
    nodes = summary["nodes"]
    ledger = [json.loads(line) for line in (out / "ledger.jsonl").read_text().splitlines()]
    assert sorted(e["node_id"] for e in ledger) == sorted(nodes), ledger
    assert not any(e["duplicate"] for e in ledger), ledger
    for entry in ledger:
        assert entry["message_id"] == f"msg-{entry['node_id']}"
        assert entry["bits"] == nodes[entry["node_id"]]["data_bits"]
        assert entry["via"] in uav_ids
    delivered = summary["data_delivered"]["by_node"]
    assert delivered == {n: v["data_bits"] for n, v in nodes.items()}, delivered

    settled_by_any: set[str] = set()
    for uav_id in uav_ids:
        companion = summary["companions"][uav_id]
        assert companion["ready"]["event"] == "ready" and companion["ready"]["uav"] == uav_id
        assert companion["stopped"] is not None and companion["exit_code"] == 0, companion
        status = companion["status"]
        assert status["plan_id"] is not None and status["nmpc_healthy"], status
        uav = summary["uavs"][uav_id]
        assert uav["companion_accepted_plans"], uav
        assert status["plan_id"] == uav["companion_accepted_plans"][-1]
        assert uav["mode_fractions"].get("GUIDED", 0.0) > 0.5, uav["mode_fractions"]
        # A UAV settles a message when its receiver (the base, or a UAV nearer the base) acks it;
        # what the base received last from this UAV is therefore among what it settled.
        carried = {e["message_id"] for e in ledger if e["via"] == uav_id}
        assert carried <= set(status["data"]["settled"]) and not status["data"]["held"], (carried, status)
        settled_by_any.update(status["data"]["settled"])
    # Custody closed: every message the base holds was settled by some UAV, and none is still held.
    assert {e["message_id"] for e in ledger} <= settled_by_any, (ledger, settled_by_any)
    assert_custody_balanced(summary)  # collected = delivered + still held, by message id
