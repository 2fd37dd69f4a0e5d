"""Whole missions with a fault injected: ``ampe fly`` on the fault tests' short scenario.

Scenario ``fault_mission.toml`` (two X-8s, three static 10 Mbit nodes 850-1030 m from the base)
flown by the real programs (``ampe-sim``, one ``ampe-link`` and one ``ampe-companion`` per UAV,
the ground station) at :data:`REAL_TIME_FACTOR` x real time: slow enough that the simulator
keeps up on a loaded two-core host, so the companions meet the nodes on time.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[2]
SCENARIO = Path(__file__).with_name("fault_mission.toml")
AMPE = str(Path(sys.executable).parent / "ampe")
REAL_TIME_FACTOR = 5.0
NODES = ("n1", "n2", "n3")


def fly_with_faults(out: Path, *fault_args: str, timeout_s: float = 160.0) -> dict[str, Any]:
    """Run ``ampe fly`` with ``fault_args``; its summary (the run must end with exit code 0)."""
    proc = subprocess.run(
        [AMPE, "fly", str(SCENARIO), "--out", str(out), "--quiet",
         "--real-time-factor", f"{REAL_TIME_FACTOR:g}", *fault_args],
        capture_output=True, text=True, timeout=timeout_s, cwd=REPO,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:]
    summary: dict[str, Any] = json.loads((out / "summary.json").read_text())
    return summary


def ledger_lines(out: Path) -> list[dict[str, Any]]:
    """Every reception the base's ledger holds, duplicates included."""
    return [json.loads(line) for line in (out / "ledger.jsonl").read_text().splitlines()]


def adopted(summary: dict[str, Any]) -> list[dict[str, Any]]:
    return [r for r in summary["replans"] if r["adopted"]]


def brief(summary: dict[str, Any]) -> dict[str, Any]:
    """What a failure message should show of a run."""
    return {
        "end": summary["end_reason"],
        "plans": [
            (round(r["started_s"]), r["plan_id"], r["visits"], r["reason"][:60]) for r in adopted(summary)
        ],
        "nodes": {n: v["collected_by"] for n, v in summary["nodes"].items()},
        "station": summary["station"],
        "custody": {k: summary["custody"][k] for k in ("nodes_gave", "delivered", "lost", "still_held")},
    }
