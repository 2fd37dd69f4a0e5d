"""What a run must never do, measured from the flown tracks: a UAV below its battery reserve, two
UAVs inside each other's anti-collision box (thesis 5.2: ``|p_i - p_j| >= d_col`` on some axis).

The tracks are the ground station's position fixes on the vehicles' own clock (one simulator
clock for the whole fleet), compared on a common time grid by linear interpolation: a fix every
0.1-2 s at speeds under 25 m/s, so a pass between fixes is missed by a few metres at most. A
UAV recovered at home (on the ground) is out of the airspace: separation counts only while both
UAVs of a pair fly.
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from ground_station.agent.telemetry import TrackPoint
from protocol.scenario import Scenario

GRID_S = 0.5  # the common time step the tracks are compared on


def safety_summary(sc: Scenario, tracks: Mapping[str, Sequence[TrackPoint]]) -> dict[str, Any]:
    """Per UAV its lowest propulsion battery fraction against its reserve; per UAV pair their
    least distance (m), when, and how long (s) they spent inside each other's anti-collision box."""
    box_ned_m = np.asarray(sc.planner.anti_collision_ned_m, dtype=float)
    batteries: dict[str, Any] = {}
    for uav in sc.uavs:
        track = tracks.get(uav.id, ())
        lowest_01 = min((p.battery_propulsion_j for p in track), default=uav.battery_propulsion_j)
        lowest_01 /= uav.battery_propulsion_j
        batteries[uav.id] = {"lowest_01": round(lowest_01, 4), "reserve_01": uav.battery_reserve_01,
                             "above_reserve": lowest_01 >= uav.battery_reserve_01}
    pairs: dict[str, Any] = {}
    for a, b in itertools.combinations(sorted(tracks), 2):
        times_s, pos_a, pos_b = _on_common_grid(tracks[a], tracks[b])
        if len(times_s) == 0:
            continue
        flying = _airborne(times_s, tracks[a]) & _airborne(times_s, tracks[b])
        times_s, pos_a, pos_b = times_s[flying], pos_a[flying], pos_b[flying]
        if len(times_s) == 0:
            continue
        offset = np.abs(pos_a - pos_b)
        dist_m = np.linalg.norm(offset, axis=1)
        k = int(np.argmin(dist_m))
        inside = np.all(offset < box_ned_m, axis=1)
        pairs[f"{a}-{b}"] = {
            "least_distance_m": round(float(dist_m[k]), 1),
            "at_s": round(float(times_s[k]), 1),
            "inside_anti_collision_box_s": round(float(np.count_nonzero(inside) * GRID_S), 1),
        }
    return {
        "batteries": batteries,
        "anti_collision_ned_m": box_ned_m.tolist(),
        "pairs": pairs,
        "every_uav_above_reserve": all(v["above_reserve"] for v in batteries.values()),
        "no_pair_inside_anti_collision_box": all(v["inside_anti_collision_box_s"] == 0.0
                                                 for v in pairs.values()),
    }


def _on_common_grid(a: Sequence[TrackPoint], b: Sequence[TrackPoint]
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Both tracks' positions on a ``GRID_S`` grid over the time both were tracked."""
    if len(a) < 2 or len(b) < 2:
        return np.zeros(0), np.zeros((0, 3)), np.zeros((0, 3))
    t_a = np.array([p.t_s for p in a])
    t_b = np.array([p.t_s for p in b])
    lo, hi = max(t_a[0], t_b[0]), min(t_a[-1], t_b[-1])
    if hi <= lo:
        return np.zeros(0), np.zeros((0, 3)), np.zeros((0, 3))
    grid = np.arange(lo, hi + 1e-9, GRID_S)
    return grid, _interp(grid, t_a, a), _interp(grid, t_b, b)


def _airborne(grid_s: np.ndarray, track: Sequence[TrackPoint]) -> np.ndarray:
    """Whether the UAV flew at each grid time: its state at the latest fix at or before it."""
    t_s = np.array([p.t_s for p in track])
    k = np.clip(np.searchsorted(t_s, grid_s, side="right") - 1, 0, len(track) - 1)
    return np.array([track[i].airborne for i in k], dtype=bool)


def _interp(grid_s: np.ndarray, t_s: np.ndarray, track: Sequence[TrackPoint]) -> np.ndarray:
    pos = np.array([p.pos_ned_m for p in track])
    return np.stack([np.interp(grid_s, t_s, pos[:, i]) for i in range(3)], axis=1)
