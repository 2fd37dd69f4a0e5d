"""The thesis experiments (ch. 8-9) as whole SITL missions, each asserting what the thesis could
only show in a figure.

Every run is ``ampe fly`` with all its processes (``ampe-sim``, one ``ampe-link`` and one
``ampe-companion`` per UAV, the ground station) at 10x real time, 25-45 s of wall time each.
Every run must end with the mission complete, every node's data in the base's ledger (by
message id: collected = delivered + still held), no UAV below its battery reserve and no two
airborne UAVs ever inside each other's anti-collision box (the run summary's ``safety``
section, from the flown tracks sampled every 0.5 s). The planners keep the boxes at their 5 s
steps until the UAVs are home; after that each UAV circles its own holding point
(:mod:`ground_station.uplink.holding`), clear of the others.
"""

from __future__ import annotations

from pathlib import Path

import pytest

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


def test_poorly_tuned_mpc_mission_completes(tmp_path: Path) -> None:
    """Thesis 8.3: UAV 2 flies the thesis NMPC badly tuned. The thesis needed a replan to hand the
    delayed UAV's node to the other; here UAV 2 still tracks its reference within a few seconds
    (a UAV that falls behind is re-timed from where it is), so no node changes UAV, and the
    mission must complete with the thesis criteria and UAV 2's NMPC healthy throughout."""
    summary = fly_summary(SCENARIOS / "thesis_poor_mpc.toml", tmp_path / "run", timeout_s=180)
    assert_thesis_run_ok(summary)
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
