"""Soak: ``ampe-sim`` and a ground station replanning every 10 s fly for a long stretch of lock-step
mission time, and no process's memory or handles grow (see :mod:`tests.faults._soak_rig`).

Pass criterion, for the simulator and the station alike: after the warm-up, resident memory
grows by less than :data:`RSS_GROWTH_BOUND_MB`, and open file descriptors and sockets never
exceed their count at the end of the warm-up. The short run (5 min of mission time, about 30 s
wall) is in the default suite; the two-hour run needs ``--run-slow`` (about 11 min wall here).
``benchmarks/soak.py`` runs the same soak and prints the samples' table.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.faults._soak_rig import SoakResult, growth, run_soak

SCENARIO = Path(__file__).resolve().parents[2] / "scenarios" / "thesis_static.toml"
REPLAN_PERIOD_S = 10.0  # the scenario's replan_period_s
RSS_GROWTH_BOUND_MB = 20.0
THREADS_TRANSIENT = 2  # a planner deliberation and an upload may each have a worker thread alive


def assert_soak_held(result: SoakResult, *, warmup_s: float) -> None:
    """The run reached its end with every participant, replanned all along, and nothing grew."""
    assert result.clock_reason == f"reached until_s={result.until_s}", result.clock_reason
    assert result.dropped == (), f"participants dropped by the clock: {result.dropped}"
    station = result.station
    assert station["replans"] >= 0.5 * result.until_s / REPLAN_PERIOD_S, station
    assert all(n >= 1 for n in station["uploads"].values()), station
    assert all(n > result.until_s for n in station["telemetry_messages"].values()), station
    for g in growth(result.samples, warmup_s=warmup_s).values():
        assert g.rss_max_growth_mb < RSS_GROWTH_BOUND_MB, g
        assert g.fds_max_growth <= 0 and g.sockets_max_growth <= 0, g
        assert g.threads_max_growth <= THREADS_TRANSIENT, g


@pytest.mark.timeout(240)
def test_soak_five_minutes_of_mission_time(tmp_path: Path) -> None:
    result = run_soak(SCENARIO, tmp_path, until_s=300.0, sample_period_s=1.0, timeout_s=180.0)
    assert_soak_held(result, warmup_s=100.0)


@pytest.mark.slow
@pytest.mark.timeout(3600)
def test_soak_two_hours_of_mission_time(tmp_path: Path) -> None:
    result = run_soak(SCENARIO, tmp_path, until_s=7200.0, sample_period_s=5.0, timeout_s=3300.0)
    assert_soak_held(result, warmup_s=600.0)
