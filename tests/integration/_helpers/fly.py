"""Whole-mission runs of ``ampe fly`` for the tests that check what a run leaves in its folder."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

from tests.integration._helpers.custody import assert_custody_balanced

REPO = Path(__file__).resolve().parents[3]
AMPE = str(Path(sys.executable).parent / "ampe")


def fly_summary(scenario: Path, out: Path, *, timeout_s: float) -> dict[str, Any]:
    """Fly ``scenario`` with ``ampe fly --out out --quiet`` (from the repository root) to its end
    and return the run's ``summary.json``.

    Fails the test with the end of ``ampe fly``'s stderr when it exits non-zero; raises
    ``subprocess.TimeoutExpired`` when the run takes longer than ``timeout_s``.
    """
    proc = subprocess.run(
        [AMPE, "fly", str(scenario), "--out", str(out), "--quiet"],
        capture_output=True,
        text=True,
        timeout=timeout_s,
        cwd=REPO,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    summary: dict[str, Any] = json.loads((out / "summary.json").read_text())
    return summary


def assert_thesis_run_ok(summary: dict[str, Any]) -> None:
    """The pass criteria every thesis run shares: the mission complete, every node's data in the
    base's ledger (by message id: collected = delivered + still held), no UAV below its battery
    reserve and no two airborne UAVs ever inside each other's anti-collision box (the summary's
    ``safety`` section, from the flown tracks sampled every 0.5 s)."""
    adopted = [(r["started_s"], r["reason"], r["visits"]) for r in summary["replans"] if r["adopted"]]
    assert summary["end_reason"] == "mission complete", adopted
    for node_id, node in summary["nodes"].items():
        assert node["delivered_bits"] == node["data_bits"], (node_id, node, adopted)
    safety = summary["safety"]
    assert safety["every_uav_above_reserve"], safety["batteries"]
    assert safety["no_pair_inside_anti_collision_box"], safety["pairs"]
    assert_custody_balanced(summary)
