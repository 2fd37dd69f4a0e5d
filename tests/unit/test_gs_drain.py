"""The ground station's drain estimate: a battery draining 3x the model's rate is seen as such,
flying fast is not mistaken for a drain, and the planners get the usable energy at that rate."""

from __future__ import annotations

import pytest

from ground_station.agent.drain import DrainEstimator, planning_battery_j

J_PER_M = 6.7


def _fly(est: DrainEstimator, *, seconds: int, air_m_s: float, j_per_m: float, battery_j: float = 70e3,
         wind_m_s: float = 0.0) -> float:
    """Fly east at ``air_m_s`` through the air for ``seconds``, reporting every second."""
    for t in range(seconds + 1):
        est.observe(float(t), battery_j, (0.0, air_m_s + wind_m_s, 0.0))
        battery_j -= j_per_m * air_m_s
    return battery_j


def test_three_times_the_model_reads_three() -> None:
    est = DrainEstimator(propulsion_j_per_m=J_PER_M, cruise_air_m_s=19.0, wind_ned_m_s=(0.0, 5.0, 0.0))
    _fly(est, seconds=20, air_m_s=19.0, j_per_m=3 * J_PER_M, wind_m_s=5.0)
    assert est.ratio == 1.0  # 380 m flown: too short to judge
    _fly(est, seconds=60, air_m_s=19.0, j_per_m=3 * J_PER_M, wind_m_s=5.0)
    assert est.ratio == pytest.approx(3.0, rel=0.02)  # ground speed 24 m/s, air speed 19 m/s


def test_flying_fast_is_not_a_drain() -> None:
    # At 24 m/s the draw per metre is (24/19)^2 = 1.6 times the cruise figure: the model's own
    # error, not a worn battery.
    est = DrainEstimator(propulsion_j_per_m=J_PER_M, cruise_air_m_s=19.0, wind_ned_m_s=(0.0, 0.0, 0.0))
    _fly(est, seconds=60, air_m_s=24.0, j_per_m=J_PER_M * (24.0 / 19.0) ** 2)
    assert est.ratio == 1.0
    slow = DrainEstimator(propulsion_j_per_m=J_PER_M, cruise_air_m_s=19.0, wind_ned_m_s=(0.0, 0.0, 0.0))
    _fly(slow, seconds=60, air_m_s=19.0, j_per_m=0.5 * J_PER_M)
    assert slow.ratio == 1.0  # never less energy per metre than the model


def test_planning_battery_divides_the_usable_energy() -> None:
    assert planning_battery_j(50e3, 14e3, 3.0) == pytest.approx(26e3)
    assert planning_battery_j(50e3, 14e3, 1.0) == pytest.approx(50e3)
    assert planning_battery_j(10e3, 14e3, 2.0) < 14e3  # below the reserve stays below it
