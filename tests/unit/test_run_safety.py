"""The run summary's safety section: lowest battery against the reserve, least separation per pair."""

from __future__ import annotations

from pathlib import Path

import pytest

from ground_station.agent.telemetry import TrackPoint
from ground_station.run.safety import safety_summary
from protocol.scenario import load_scenario

SCENARIO = Path(__file__).resolve().parents[2] / "scenarios" / "thesis_static.toml"


def _track(t0_s: float, n: int, start: tuple[float, float, float], vel: tuple[float, float, float],
           battery_j: tuple[float, float]) -> list[TrackPoint]:
    """A straight track sampled every second with the battery draining linearly."""
    drain_j = battery_j[1] - battery_j[0]
    return [TrackPoint(t_s=t0_s + k,
                       pos_ned_m=(start[0] + vel[0] * k, start[1] + vel[1] * k, start[2] + vel[2] * k),
                       battery_propulsion_j=battery_j[0] + drain_j * k / (n - 1), mode="AUTO")
            for k in range(n)]


def test_crossing_tracks_inside_the_box_and_a_drained_battery_are_reported() -> None:
    sc = load_scenario(SCENARIO)  # two UAVs, 400 kJ, reserve 0.2, anti-collision box 50 m
    # uav1 flies north along E = 0, uav2 east along N = 100, both through (100, 0) at t = 10 s.
    tracks = {"uav1": _track(0.0, 21, (0.0, 0.0, -100.0), (10.0, 0.0, 0.0), (400e3, 60e3)),
              "uav2": _track(0.5, 21, (100.0, -105.0, -100.0), (0.0, 10.0, 0.0), (400e3, 300e3))}
    out = safety_summary(sc, tracks)
    assert out["batteries"]["uav1"] == {"lowest_01": 0.15, "reserve_01": 0.2, "above_reserve": False}
    assert out["batteries"]["uav2"]["above_reserve"]
    pair = out["pairs"]["uav1-uav2"]
    assert pair["least_distance_m"] < 10.0 and pair["at_s"] == pytest.approx(10.25, abs=0.5)
    # |dN| = |100 - 10 t| < 50 for 5 < t < 15, |dE| = |10 t - 110| < 50 for 6 < t < 16: 9 s inside.
    assert pair["inside_anti_collision_box_s"] == pytest.approx(9.0, abs=0.6)
    assert not out["every_uav_above_reserve"] and not out["no_pair_inside_anti_collision_box"]


def test_parallel_tracks_outside_the_box_pass() -> None:
    sc = load_scenario(SCENARIO)
    tracks = {"uav1": _track(0.0, 30, (0.0, 0.0, -100.0), (18.0, 0.0, 0.0), (400e3, 350e3)),
              "uav2": _track(0.0, 30, (0.0, 60.0, -100.0), (18.0, 0.0, 0.0), (400e3, 350e3))}
    out = safety_summary(sc, tracks)
    assert out["pairs"]["uav1-uav2"]["least_distance_m"] == pytest.approx(60.0)
    assert out["every_uav_above_reserve"] and out["no_pair_inside_anti_collision_box"]


def test_a_uav_recovered_at_home_is_out_of_the_airspace() -> None:
    sc = load_scenario(SCENARIO)
    # Both end at the same spot, but uav1 was recovered there (on the ground) before uav2 came
    # (its last fix, height included, held: a pair counted flying would be inside the box).
    parked = [TrackPoint(t_s=float(t), pos_ned_m=(0.0, 0.0, -100.0), battery_propulsion_j=300e3, mode="AUTO",
                         airborne=t < 5) for t in range(30)]
    arriving = _track(0.0, 30, (300.0, 0.0, -100.0), (-10.0, 0.0, 0.0), (400e3, 350e3))
    out = safety_summary(sc, {"uav1": parked, "uav2": arriving})
    assert out["no_pair_inside_anti_collision_box"]
    assert out["pairs"]["uav1-uav2"]["least_distance_m"] > 200.0  # only the first 5 s count
