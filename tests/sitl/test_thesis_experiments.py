"""The thesis experiments (ch. 8-9) as whole SITL missions, each asserting what the thesis could
only show in a figure.

Every run is ``ampe fly`` with all its processes (``ampe-sim``, one ``ampe-link`` and one
``ampe-companion`` per UAV, the ground station) on the lock-step clock, 25-45 s of wall time each.
Every run must end with the mission complete, every node's data in the base's ledger (by
message id: collected = delivered + still held), no UAV below its battery reserve and no two
airborne UAVs ever inside each other's anti-collision box (the run summary's ``safety``
section, from the flown tracks sampled every 0.5 s). The planners keep the boxes at their 5 s
steps until the UAVs are home; after that each UAV circles its own holding point
(:mod:`ground_station.uplink.holding`), clear of the others.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from protocol.flight_log import read_flight_log
from tests.integration._helpers.fly import REPO, assert_thesis_run_ok, fly_summary

pytestmark = [pytest.mark.sitl, pytest.mark.timeout(200)]

SCENARIOS = REPO / "scenarios"


def _with_planner(tmp_path: Path, method: str) -> Path:
    """thesis_static.toml flown with another crude planner."""
    text = (SCENARIOS / "thesis_static.toml").read_text()
    line = 'method = "combined"'
    assert line in text
    path = tmp_path / f"thesis_static_{method}.toml"
    path.write_text(text.replace(line, f'method = "{method}"', 1).replace(
        'name = "thesis_static"', f'name = "thesis_static_{method}"', 1))
    return path


@pytest.mark.parametrize("method", ["fast", "milp"])
def test_static_mission_with_each_planner(method: str, tmp_path: Path) -> None:
    """Thesis 8.1-8.2 with the fast temporal planner alone and with the MILP (warm-started from
    it, within the online budget); the combined planner flies the same mission in test_fly."""
    summary = fly_summary(_with_planner(tmp_path, method), tmp_path / "run", timeout_s=180)
    assert summary["planner"] == method
    assert_thesis_run_ok(summary)


def test_a_poorly_tuned_uav_falls_behind_and_the_replan_hands_its_node_to_the_other(tmp_path: Path) -> None:
    """Thesis 8.3: UAV 2 flies the thesis NMPC tuned to perform poorly. As in the thesis' figure
    8.13 the first plan sends UAV 1 to n3 and n1, UAV 2 to n4 and n2, and UAV 2 overshoots its
    turns, by hundreds of metres, and falls behind its plan. The ground station sees it behind,
    measures its pace, and, as in figure 8.14, the replan sets UAV 1 to handle both upper nodes
    while UAV 2 returns to base. The mission must complete with the thesis criteria, and UAV 2's
    NMPC, however poor, stays healthy."""
    out = tmp_path / "run"
    summary = fly_summary(SCENARIOS / "thesis_poor_mpc.toml", out, timeout_s=180)
    assert_thesis_run_ok(summary)
    error_m = {u: read_flight_log(out / "companions" / f"{u}.flight.jsonl").state("tracking_error_m")[1]
               for u in ("uav1", "uav2")}
    spread = {u: (float(np.median(e)), float(np.max(e))) for u, e in error_m.items()}
    assert spread["uav2"][1] > 150.0 and spread["uav2"][0] > 10.0 * max(spread["uav1"][0], 0.5), spread
    adopted = [r for r in summary["replans"] if r["adopted"]]
    why = [(r["started_s"], r["reason"], r["visits"], r["pace"]) for r in adopted]
    assert adopted[0]["visits"] == {"uav1": ["n3", "n1"], "uav2": ["n4", "n2"]}, why
    handoff = [r for r in adopted if re.search(r"\buav2 is \d+ s behind its plan", r["reason"])
               and "n2" in r["visits"]["uav1"]]
    assert handoff and handoff[0]["visits"]["uav2"] == [] and handoff[0]["pace"]["uav2"] > 1.1, why
    assert {n: node["collected_by"] for n, node in summary["nodes"].items()} == {
        "n1": "uav1", "n2": "uav1", "n3": "uav1", "n4": "uav2"}
    assert summary["companions"]["uav2"]["status"]["nmpc_healthy"]


def test_battery_drain_moves_nodes_to_the_other_uav(tmp_path: Path) -> None:
    """Thesis 9.1: UAV 1 draws three times what the planner assumes. The ground station measures
    the drain, retires UAV 1 (sent home, recovered there above its reserve) and gives its nodes
    to UAV 2, which collects all four."""
    summary = fly_summary(SCENARIOS / "thesis_battery_drain.toml", tmp_path / "run", timeout_s=180)
    assert_thesis_run_ok(summary)
    retired = [r for r in summary["replans"] if r["adopted"] and "uav1" in r["retired"]]
    why = [(r["started_s"], r["reason"], r["error"]) for r in summary["replans"]]
    # Retired on the battery it has at the measured drain (the nominal draw would have let it fly on).
    assert retired and "battery (UAV uav1)" in retired[0]["error"], why
    assert {n["collected_by"] for n in summary["nodes"].values()} == {"uav2"}
    assert summary["safety"]["batteries"]["uav1"]["above_reserve"]
    assert summary["uavs_in_last_plan"] == ["uav2"]


def test_wind_mission_completes(tmp_path: Path) -> None:
    """Thesis ch. 6: a 5 m/s steady wind with light turbulence; the planners use the wind, the
    companions fly their refined references in it."""
    summary = fly_summary(SCENARIOS / "thesis_wind.toml", tmp_path / "run", timeout_s=180)
    assert_thesis_run_ok(summary)


def test_four_moving_nodes_are_all_visited(tmp_path: Path) -> None:
    """Thesis fig. 9.18, the case the thesis lost: three of four nodes sail at 8 knots; every one
    is collected and its data delivered."""
    summary = fly_summary(SCENARIOS / "thesis_moving_four.toml", tmp_path / "run", timeout_s=180)
    assert_thesis_run_ok(summary)
    assert summary["node_reports_received"] > 100
