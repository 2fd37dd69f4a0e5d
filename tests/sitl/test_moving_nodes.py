"""Whole missions with moving sensor nodes, flown by ``ampe fly`` (simulator, link emulators, agent)."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from protocol.plan import plan_from_json
from protocol.scenario import load_scenario
from tests.integration._helpers.custody import assert_custody_balanced
from tests.integration._helpers.fly import REPO, fly_summary

pytestmark = pytest.mark.sitl

SCENARIO = REPO / "scenarios" / "thesis_moving_two.toml"


@pytest.mark.timeout(150)
def test_plans_meet_moving_nodes_where_they_will_be(tmp_path: Path) -> None:
    """Scenario thesis_moving_two.toml (thesis 9.2: the two upper nodes sail at 8 knots), 300 s of
    mission time at most: the simulator's world reports node positions to the ground station over
    zenoh; every adopted plan meets each moving node within 50 m of where that node really is at
    the planned time (the planner predicts from the reported fixes); the UAVs fly and collect.
    (Whether all four nodes are collected within 300 s varies from run to run with the planner's
    reassignments, so it is not asserted.)"""
    out = tmp_path / "run"
    summary = fly_summary(SCENARIO, out, timeout_s=140)
    assert summary["node_reports_received"] > 100  # 4 nodes at 1 Hz of mission time
    scenario = load_scenario(SCENARIO)
    moving = {n.id: n for n in scenario.nodes if n.motion.kind != "static"}
    assert len(moving) == 2
    meetings = 0
    for path in sorted((out / "plans").iterdir()):
        plan = plan_from_json(path.read_bytes())
        for up in plan.uavs:
            for token in up.tokens:
                if token.target_id in moving:
                    truth = moving[token.target_id].pos_ned_at(token.start_s)
                    assert math.dist(token.to_ned_m[:2], truth[:2]) < 50.0, (path.name, token)
                    meetings += 1
    assert meetings >= 2
    collected = {n: v["collected_by"] for n, v in summary["nodes"].items() if v["collected_by"]}
    assert len(collected) >= 2, summary["nodes"]
    assert all(u["distance_flown_m"] > 1000.0 for u in summary["uavs"].values())
    assert_custody_balanced(summary)  # collected = delivered + still held, by message id
