"""``ampe fly`` over Iridium SBD: the whole thesis mission with plans sent by the compact path.

Scenario ``scenarios/thesis_iridium.toml`` (thesis_static with both UAVs on the ``iridium_sbd``
link: 2.4 kbit/s, 1.5-6 s one way, 270/340-byte messages) on the lock-step clock. Real pieces
throughout: ``ampe-sim``, one ``ampe-link`` per UAV, one ``ampe-companion`` per UAV, the ground
station's agent. What is asserted comes from the run folder: the summary's uploads, the link
emulators' statistics and the ground station's telemetry logs (both directions on the wire).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
from pymavlink import mavutil

from protocol.mavlink import ampe_dialect
from tests.integration._helpers.fly import REPO, assert_thesis_run_ok, fly_summary

SCENARIO = REPO / "scenarios" / "thesis_iridium.toml"


def _tlog(path: Path) -> list[Any]:
    """Every message of a ``.tlog`` (AMPE dialect), with its wall timestamp."""
    log = mavutil.mavlink_connection(str(path), dialect="common")
    log.mav = ampe_dialect().MAVLink(None)
    log.mav.robust_parsing = True
    out = []
    while (msg := log.recv_match()) is not None:
        out.append(msg)
    return out


@pytest.mark.sitl
@pytest.mark.timeout(300)  # a whole mission of 30-50 s wall
def test_fly_thesis_mission_over_iridium_with_compact_uploads(tmp_path: Path) -> None:
    """The mission passes as every thesis run must (complete, every node's data delivered and
    accounted for, every UAV above its reserve, no pair inside the anti-collision box); every
    upload went by the compact path and was confirmed by the companion's AMPE_PLAN_SUMMARY,
    whose item count and CRC-32 on the wire are those the ground station expected; no standard
    mission-protocol upload crossed the link; the vehicle's position came at the thinned 0.5 Hz (not 4 Hz)."""
    out = tmp_path / "run"
    summary = fly_summary(SCENARIO, out, timeout_s=290)
    nodes = {n: (v["collected_by"], v["delivered_bits"], v["data_bits"]) for n, v in summary["nodes"].items()}
    uploads = [u for u in summary["uplinks"] if u["operation"] not in ("unchanged", "retire")]
    brief = {
        "end": summary["end_reason"],
        "nodes": nodes,
        "uploads": [(u["uav_id"], u["plan_id"], u["result"], u["operation"], u["detail"]) for u in uploads],
    }
    assert_thesis_run_ok(summary)
    ok = [u for u in uploads if u["result"] == "success"]
    assert {u["uav_id"] for u in ok} == {"uav1", "uav2"}, brief
    assert {u["operation"] for u in uploads} == {"compact_upload"}, brief
    for uav_id in ("uav1", "uav2"):
        messages = _tlog(out / "tlogs" / f"{uav_id}.tlog")
        sent = [m for m in messages if m.get_srcSystem() == 255]
        assert not [m for m in sent if m.get_type() in ("MISSION_COUNT", "MISSION_ITEM_INT")], uav_id
        summaries = {
            (int(m.plan_id), int(m.item_count), int(m.mission_crc32))
            for m in messages
            if m.get_type() == "AMPE_PLAN_SUMMARY" and m.get_srcComponent() == 191
        }
        chunks = [m for m in sent if m.get_type() == "AMPE_PLAN_CHUNK"]
        for u in (u for u in ok if u["uav_id"] == uav_id):
            assert (u["vehicle_plan_id"], u["items"], u["mission_crc32"]) in summaries, (u, summaries)
            assert 1 <= u["chunks"] <= u["frames_sent"] and u["bytes_sent"] > 0, u
            assert [c for c in chunks if c.plan_id == u["vehicle_plan_id"]], u
        positions = [m.time_boot_ms / 1000.0 for m in messages if m.get_type() == "GLOBAL_POSITION_INT"]
        late = [t for t in positions if t > positions[0] + 60.0]  # after the stream request has landed
        span_s = late[-1] - late[0]
        assert span_s > 60.0 and len(late) <= span_s / 2.0 * 1.1 + 2, (uav_id, len(late), span_s)
