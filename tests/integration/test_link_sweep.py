"""``ampe experiment link-sweep --quick``: two whole missions (thesis_static over rfd900 and over
iridium_sbd, each cut at 100 s of mission time) flown by ``ampe fly`` child processes, and the
table, the uploads and the plots written from their run folders.

Asserted from what the runs did: over rfd900 every UAV's plan went up by the standard mission
protocol, over Iridium by the compact path (a few chunks, verified); no transfer beat the
protocol's lower bound on the link in force (how close they come is measured, not asserted:
``benchmarks/uplink.py``); a plan is older at the vehicle over Iridium than over the radio;
the CSV, JSON and PNG are there and agree. About 45 s of wall time on two cores."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

REPO = Path(__file__).resolve().parents[2]
SCENARIO = REPO / "scenarios" / "thesis_static.toml"
AMPE = str(Path(sys.executable).parent / "ampe")


@pytest.mark.sitl
@pytest.mark.timeout(300)
def test_quick_link_sweep_compares_the_radio_and_iridium(tmp_path: Path) -> None:
    out = tmp_path / "sweep"
    proc = subprocess.run(
        [AMPE, "experiment", "link-sweep", str(SCENARIO), "--out", str(out), "--quick"],
        capture_output=True,
        text=True,
        timeout=280,
        cwd=REPO,
    )
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    result = json.loads((out / "link_sweep.json").read_text())
    rows = {r["point"]: r for r in result["rows"]}
    assert list(rows) == ["rfd900", "iridium_sbd"], proc.stdout
    for name, row in rows.items():
        assert "error" not in row, row
        assert row["end_reason"] == "reached 100 s of mission time", row
        logs = out / name / "run" / "summary.json"
        assert logs.exists(), f"{logs}: the point's run folder has no summary"
    uploads: dict[str, list[dict[str, Any]]] = {name: [] for name in rows}
    for up in result["uploads"]:
        uploads[str(up["point"])].append(up)

    radio = [u for u in uploads["rfd900"] if u["result"] == "success"]
    iridium = [u for u in uploads["iridium_sbd"] if u["result"] == "success"]
    assert {u["uav_id"] for u in radio} == {"uav1", "uav2"}, uploads["rfd900"]
    assert {u["uav_id"] for u in iridium} == {"uav1", "uav2"}, uploads["iridium_sbd"]
    assert {u["operation"] for u in radio} <= {"upload", "partial_write"}, radio
    assert {u["operation"] for u in iridium} == {"compact_upload"}, iridium
    for u in iridium:
        assert 1 <= int(u["chunks"]) <= int(u["frames_sent"]), u
        assert int(u["bytes_sent"]) > 0 and int(u["items"]) >= 2, u
    bounded = [u for u in radio + iridium if u["lower_bound_s"] is not None]
    assert any(u["point"] == "rfd900" for u in bounded) and any(u["point"] == "iridium_sbd" for u in bounded)
    for u in bounded:
        transfer_s, bound_s = float(u["transfer_s"]), float(u["lower_bound_s"])
        assert transfer_s >= bound_s, f"a transfer faster than the link allows: {u}"
    # The satellite's seconds of one-way delay outweigh a whole radio upload of a few items; how
    # many times over depends on how many items the radio's uploads carried, so no ratio is fixed.
    assert rows["iridium_sbd"]["lower_bound_median_s"] > rows["rfd900"]["lower_bound_median_s"], rows
    assert rows["iridium_sbd"]["plan_age_median_s"] > rows["rfd900"]["plan_age_median_s"] > 0.0, rows

    with (out / "link_sweep.csv").open() as f:
        table = list(csv.DictReader(f))
    assert [r["point"] for r in table] == ["rfd900", "iridium_sbd"]
    assert [r["paths"] for r in table] == [rows["rfd900"]["paths"], "compact_upload"]
    png = (out / "link_sweep.png").read_bytes()
    assert png.startswith(b"\x89PNG") and len(png) > 20_000, len(png)
