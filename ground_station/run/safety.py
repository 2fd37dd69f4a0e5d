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
from dataclasses import dataclass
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
    arrays = {uav_id: _TrackArrays.of(track) for uav_id, track in tracks.items() if len(track) >= 2}
    pairs: dict[str, Any] = {}
    for a, b in itertools.combinations(sorted(arrays), 2):
        ta, tb = arrays[a], arrays[b]
        lo, hi = max(ta.t_s[0], tb.t_s[0]), min(ta.t_s[-1], tb.t_s[-1])
        grid_s = np.arange(lo, hi + 1e-9, GRID_S) if hi > lo else np.zeros(0)
        grid_s = grid_s[ta.airborne_at(grid_s) & tb.airborne_at(grid_s)]
        if len(grid_s) == 0:
            continue
        offset = np.abs(ta.pos_at(grid_s) - tb.pos_at(grid_s))
        dist_m = np.linalg.norm(offset, axis=1)
        k = int(np.argmin(dist_m))
        inside = np.all(offset < box_ned_m, axis=1)
        pairs[f"{a}-{b}"] = {
            "least_distance_m": round(float(dist_m[k]), 1),
            "at_s": round(float(grid_s[k]), 1),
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


@dataclass(frozen=True, kw_only=True)
class _TrackArrays:
    """One UAV's fixes as arrays: times, NED positions, and whether it flew at each."""

    t_s: np.ndarray
    pos_ned_m: np.ndarray
    airborne: np.ndarray

    @classmethod
    def of(cls, track: Sequence[TrackPoint]) -> _TrackArrays:
        return cls(t_s=np.array([p.t_s for p in track]), pos_ned_m=np.array([p.pos_ned_m for p in track]),
                   airborne=np.array([p.airborne for p in track], dtype=bool))

    def pos_at(self, grid_s: np.ndarray) -> np.ndarray:
        """Positions interpolated linearly at ``grid_s``."""
        return np.stack([np.interp(grid_s, self.t_s, self.pos_ned_m[:, i]) for i in range(3)], axis=1)

    def airborne_at(self, grid_s: np.ndarray) -> np.ndarray:
        """Whether the UAV flew at each time: its state at the latest fix at or before it."""
        k = np.clip(np.searchsorted(self.t_s, grid_s, side="right") - 1, 0, len(self.t_s) - 1)
        return np.asarray(self.airborne[k], dtype=bool)
