"""Whole-mission benchmark: wall time of each thesis mission flown end to end by ``ampe fly``.

Each case is one ``ampe fly SCENARIO`` run, with every process it starts (SITL bridge, link
emulators, companions, ground station), on this machine. The figures come from the run
folder's ``summary.json``: simulated mission time, wall time, the fraction of the nodes' data
delivered to the base, replans, whether every UAV finished its mission, and its safety figures:
the least distance between two airborne UAVs, the time any pair spent inside each other's
anti-collision box, and the lowest battery left above the reserve (fraction of capacity).
From the companions' flight logs: the NMPC's feedback time (median over every step of every
UAV), the 99th percentile of a whole step (feedback + preparation) and its ratio to the step
length (the real-time margin: the thesis' MPC took 1-5 s per step), and two figures of how
hard the NMPC flew: the least airspeed it fed back on and the seconds spent within 2 deg of
its roll limit.

Every case flies on the lock-step clock (``ampe fly``'s default; ``clock_pace_01`` is how far
the clock kept its 20x ceiling); the static mission flies once more on the wall clock
(``--clock wall``, each process pacing itself at 10x) as the baseline of the same run, and
``wall_vs_baseline`` is each row's wall time over that baseline's.

Target (issue): the 3.5-minute thesis mission flies in <= 30 s of wall time on a 2-core machine.

Usage: ``python benchmarks/mission.py [--quick] [--scenario FILE ...] [--keep DIR]``. ``--quick``
flies only the static thesis mission (and its baseline); ``--keep`` keeps the run folders in
DIR. Writes ``benchmarks/results/mission.json``.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from protocol.flight_log import read_flight_log

REPO_ROOT = Path(__file__).resolve().parent.parent
RESULTS = REPO_ROOT / "benchmarks" / "results" / "mission.json"
QUICK = ("thesis_static",)
FULL = ("thesis_static", "thesis_wind", "thesis_poor_mpc", "thesis_battery_drain",
        "thesis_moving_two", "thesis_moving_four", "thesis_iridium")


BASELINE = ("thesis_static", "wall")


def fly(scenario: Path, out_dir: Path, clock: str) -> dict[str, Any]:
    """Fly one scenario with ``ampe fly --clock CLOCK`` and turn its summary into a result row."""
    ampe = Path(sys.executable).parent / "ampe"
    wall0 = time.monotonic()
    done = subprocess.run([str(ampe), "fly", str(scenario), "--out", str(out_dir), "--clock", clock],
                          capture_output=True, text=True, timeout=900, check=False)
    wall_s = time.monotonic() - wall0
    row: dict[str, Any] = {"case": scenario.stem, "clock": clock, "exit_code": done.returncode,
                           "wall_s": round(wall_s, 2)}
    summary_path = out_dir / "summary.json"
    if done.returncode != 0 or not summary_path.exists():
        row["error"] = (done.stderr or done.stdout).strip().splitlines()[-1:] or ["no output"]
        return row
    summary = json.loads(summary_path.read_text())
    total_bits = sum(node["data_bits"] for node in summary["nodes"].values())
    delivered_bits = sum(node["delivered_bits"] for node in summary["nodes"].values())
    row.update({
        "sim_s": round(summary["mission_time_s"], 1),
        "real_time_ratio": round(summary["mission_time_s"] / wall_s, 2),
        "clock_pace_01": summary.get("clock_pace_01"),
        "data_delivered_fraction": round(delivered_bits / total_bits, 3) if total_bits else None,
        "mission_complete": summary["mission_complete"],
        "replans_adopted": summary["replans_adopted"],
        "end_reason": summary["end_reason"],
        **_safety_columns(summary["safety"]),
        **_nmpc_columns(summary),
    })
    return row


def _nmpc_columns(summary: dict[str, Any]) -> dict[str, Any]:
    logs = [read_flight_log(Path(entry["path"])) for entry in summary.get("flight_logs", {}).values()
            if "path" in entry]
    logs = [log for log in logs if log.t_s.size]
    if not logs:
        return {}
    feedback = np.concatenate([log.feedback_ms for log in logs])
    step = np.concatenate([log.feedback_ms + np.nan_to_num(log.prepare_ms) for log in logs])
    step_p99_ms = float(np.percentile(step, 99))
    least_airspeed_m_s = min(float(np.nanmin(log.state("airspeed_m_s")[1])) for log in logs)
    at_limit_s = 0.0
    for log in logs:
        roll, values = log.state("roll_rad")
        if roll.hi is not None:
            at_limit_s += float(np.count_nonzero(np.abs(values) >= roll.hi - np.deg2rad(2.0))) * log.dt_s
    return {
        "nmpc_feedback_median_ms": round(float(np.median(feedback)), 2),
        "nmpc_step_p99_ms": round(step_p99_ms, 2),
        "nmpc_step_p99_vs_dt": round(step_p99_ms / (1e3 * max(log.dt_s for log in logs)), 4),
        "nmpc_min_airspeed_m_s": round(least_airspeed_m_s, 1),
        "nmpc_at_roll_limit_s": round(at_limit_s, 1),
    }


def _safety_columns(safety: dict[str, Any]) -> dict[str, Any]:
    pairs = safety["pairs"].values()
    least = [p["least_distance_m"] for p in pairs]
    margins = [b["lowest_01"] - b["reserve_01"] for b in safety["batteries"].values()]
    return {
        "least_separation_m": min(least) if least else None,
        "inside_box_s": round(sum(p["inside_anti_collision_box_s"] for p in pairs), 1),
        "battery_above_reserve_01": round(min(margins), 3) if margins else None,
    }


def print_table(rows: list[dict[str, Any]]) -> None:
    keys = ("case", "clock", "wall_s", "wall_vs_baseline", "sim_s", "real_time_ratio", "clock_pace_01",
            "data_delivered_fraction",
            "mission_complete", "replans_adopted", "least_separation_m", "inside_box_s",
            "battery_above_reserve_01", "nmpc_feedback_median_ms", "nmpc_step_p99_ms", "nmpc_step_p99_vs_dt",
            "nmpc_min_airspeed_m_s", "nmpc_at_roll_limit_s", "end_reason")
    print(" | ".join(keys))
    for row in rows:
        print(" | ".join(str(row.get(key, row.get("error", "-"))) for key in keys))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="fly only the static thesis mission")
    parser.add_argument("--scenario", type=Path, action="append", help="fly these scenario files instead")
    parser.add_argument("--keep", type=Path, help="keep the run folders in this directory")
    args = parser.parse_args()
    names = QUICK if args.quick else FULL
    scenarios = args.scenario or [REPO_ROOT / "scenarios" / f"{name}.toml" for name in names]
    cases = [(scenario, "lockstep") for scenario in scenarios]
    if not args.scenario:
        cases.append((REPO_ROOT / "scenarios" / f"{BASELINE[0]}.toml", BASELINE[1]))
    rows = []
    with tempfile.TemporaryDirectory(prefix="ampe-mission-bench-") as tmp:
        runs = args.keep or Path(tmp)
        for scenario, clock in cases:
            rows.append(fly(scenario, runs / f"{scenario.stem}-{clock}", clock))
            print_table(rows[-1:])
    baseline = next((r for r in rows if (r["case"], r["clock"]) == BASELINE), None)
    for row in rows:
        if baseline is not None and "sim_s" in baseline:
            row["wall_vs_baseline"] = round(row["wall_s"] / baseline["wall_s"], 2)
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(json.dumps(rows, indent=2) + "\n")
    print()
    print_table(rows)
    print(f"wrote {RESULTS}")


if __name__ == "__main__":
    main()
