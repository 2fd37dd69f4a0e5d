"""Soak: ``ampe-sim`` and a ground station replanning every 10 s fly for a long stretch of lock-step
mission time, and no process's memory or handles grow (see :mod:`tests.faults._soak_rig`).

Pass criterion, for the simulator and the station alike: after the warm-up, resident memory
grows by less than :func:`~tests.faults._soak_rig.rss_bound_mb` (2 MB of allocator slack, plus
what the station keeps by design: its flown-track history at 320 B a point and 16 KB of records
per replan; 2.8 MB for the short run, about 28 MB for the two-hour one, where the station grew
17.4 MB), and open file descriptors and sockets never exceed their count at the end of the
warm-up. The check is shown to catch a leak: the same short soak with the station keeping
every telemetry message it receives with its fields and its text (about 30 a mission second at
the rates it sets on a radio-class link, some 800 B each: 4.7 MB after the warm-up) fails it.
The short runs (5 min of mission time, about 20 s wall each) are in the default suite; the
two-hour run needs ``--run-slow`` (about 11 min wall here). ``benchmarks/soak.py`` runs the same
soak and prints the samples' table.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.faults._soak_rig import SoakResult, growth, rss_bound_mb, run_soak

SCENARIO = Path(__file__).resolve().parents[2] / "scenarios" / "thesis_static.toml"
REPLAN_PERIOD_S = 10.0  # the scenario's replan_period_s
THREADS_TRANSIENT = 2  # a planner deliberation and an upload may each have a worker thread alive
SHORT_UNTIL_S = 300.0
SHORT_WARMUP_S = 100.0


def assert_soak_ran(result: SoakResult) -> None:
    """The run reached its end with every participant and replanned and uploaded all along."""
    assert result.clock_reason == f"reached until_s={result.until_s}", result.clock_reason
    assert result.dropped == (), f"participants dropped by the clock: {result.dropped}"
    station = result.station
    assert station["replans"] >= 0.5 * result.until_s / REPLAN_PERIOD_S, station
    assert all(n >= 1 for n in station["uploads"].values()), station
    assert all(n > result.until_s for n in station["telemetry_messages"].values()), station


def assert_nothing_grew(result: SoakResult, *, warmup_s: float) -> None:
    """After the warm-up no process's memory grew beyond its bound, nor its handles."""
    for g in growth(result.samples, warmup_s=warmup_s).values():
        bound_mb = rss_bound_mb(result, g.process, warmup_s=warmup_s)
        assert g.rss_max_growth_mb < bound_mb, (
            f"RSS of {g.process} grew {g.rss_max_growth_mb} MB, bound {bound_mb:.2f} MB: {g}")
        assert g.fds_max_growth <= 0 and g.sockets_max_growth <= 0, g
        assert g.threads_max_growth <= THREADS_TRANSIENT, g


@pytest.mark.timeout(240)
def test_soak_five_minutes_of_mission_time(tmp_path: Path) -> None:
    result = run_soak(SCENARIO, tmp_path, until_s=SHORT_UNTIL_S, sample_period_s=1.0, timeout_s=180.0)
    assert_soak_ran(result)
    assert_nothing_grew(result, warmup_s=SHORT_WARMUP_S)


@pytest.mark.timeout(240)
def test_soak_check_catches_a_station_keeping_every_telemetry_message(tmp_path: Path) -> None:
    """The same short soak with the injected leak: it runs as well, and fails on the station's RSS."""
    result = run_soak(SCENARIO, tmp_path, until_s=SHORT_UNTIL_S, sample_period_s=1.0, timeout_s=180.0,
                      inject_leak=True)
    assert_soak_ran(result)
    assert result.station["messages_leaked"] == sum(result.station["telemetry_messages"].values())
    with pytest.raises(AssertionError, match="RSS of station grew"):
        assert_nothing_grew(result, warmup_s=SHORT_WARMUP_S)


@pytest.mark.slow
@pytest.mark.timeout(3600)
def test_soak_two_hours_of_mission_time(tmp_path: Path) -> None:
    result = run_soak(SCENARIO, tmp_path, until_s=7200.0, sample_period_s=5.0, timeout_s=3300.0)
    assert_soak_ran(result)
    assert_nothing_grew(result, warmup_s=600.0)
