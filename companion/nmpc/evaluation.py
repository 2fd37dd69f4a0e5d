"""Offline closed-loop evaluation of the NMPCs: plants, a crude-plan generator and tracking metrics.

Used by the benchmark and the tests before the SITL bridge flies them: a plant integrates a
model (the point mass with the autopilot's lags, or the full nonlinear X-8) with RK4 at a finer
step than the controller's and zero-order-held inputs; :func:`legs_plan` makes a planner-like
``UavPlan`` (straight legs at constant ground speed, sampled at the planner's dt, with ``At``
tokens at the nodes); :func:`tracking_metrics` measures cross-track error and timing against
the reference.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from companion.model.aero import X8Aero
from companion.model.pointmass import PointMassParams, pointmass_dynamics
from companion.model.x8 import rotation_frd_to_ned, x8_dynamics
from companion.nmpc.controller import NmpcController
from companion.nmpc.reference import Reference
from companion.nmpc.types import AircraftState
from protocol.plan import NavToken, PathSample, Predicate, UavPlan

FloatArray = NDArray[np.float64]


def _rk4_function(
    name: str, f: Callable[[ca.SX, ca.SX, ca.SX], ca.SX], nx: int, nu: int, h_s: float
) -> ca.Function:
    x = ca.SX.sym("x", nx)
    u = ca.SX.sym("u", nu)
    w = ca.SX.sym("w", 3)
    k1 = f(x, u, w)
    k2 = f(x + h_s / 2 * k1, u, w)
    k3 = f(x + h_s / 2 * k2, u, w)
    k4 = f(x + h_s * k3, u, w)
    return ca.Function(name, [x, u, w], [x + h_s / 6 * (k1 + 2 * k2 + 2 * k3 + k4)])


class PointMassPlant:
    """The point-mass model with its own (deliberately different) lags, standing in for autopilot + airframe.

    Inputs are the guidance commands ``[roll, flight_path, airspeed]``.
    """

    def __init__(
        self, params: PointMassParams, x0: FloatArray, wind_ned_m_s: FloatArray, h_s: float = 0.01
    ) -> None:
        self.x = np.asarray(x0, dtype=float).copy()
        self.wind = np.asarray(wind_ned_m_s, dtype=float)
        self.h_s = h_s
        self._step = _rk4_function("pm_plant", lambda x, u, w: pointmass_dynamics(params, x, u, w), 7, 3, h_s)
        self.alpha_rad = 0.045

    def advance(self, u: FloatArray, duration_s: float) -> None:
        for _ in range(round(duration_s / self.h_s)):
            self.x = np.asarray(self._step(self.x, u, self.wind)).ravel()

    @property
    def pos_ned_m(self) -> FloatArray:
        return self.x[0:3]

    def state(self) -> AircraftState:
        psi, gamma, va, phi = self.x[3], self.x[4], self.x[5], self.x[6]
        vel = (va * np.cos(gamma) * np.cos(psi), va * np.cos(gamma) * np.sin(psi), -va * np.sin(gamma))
        return AircraftState(
            pos_ned_m=(float(self.x[0]), float(self.x[1]), float(self.x[2])),
            vel_air_ned_m_s=(float(vel[0]), float(vel[1]), float(vel[2])),
            roll_rad=float(phi),
            pitch_rad=float(gamma + self.alpha_rad),
            yaw_rad=float(psi),
        )


class X8Plant:
    """The nonlinear X-8 model of :mod:`companion.model.x8`; inputs ``[delta_e, delta_a, delta_t]``."""

    def __init__(self, aero: X8Aero, x0: FloatArray, wind_ned_m_s: FloatArray, h_s: float = 0.005) -> None:
        self.x = np.asarray(x0, dtype=float).copy()
        self.wind = np.asarray(wind_ned_m_s, dtype=float)
        self.h_s = h_s
        self._step = _rk4_function("x8_plant", lambda x, u, w: x8_dynamics(aero, x, u, w), 12, 3, h_s)

    def advance(self, u: FloatArray, duration_s: float) -> None:
        for _ in range(round(duration_s / self.h_s)):
            self.x = np.asarray(self._step(self.x, u, self.wind)).ravel()

    @property
    def pos_ned_m(self) -> FloatArray:
        return self.x[9:12]

    def state(self) -> AircraftState:
        x = self.x
        rot = np.asarray(ca.DM(rotation_frd_to_ned(ca.DM(x[3]), ca.DM(x[4]), ca.DM(x[5]))))
        vel = rot @ x[0:3]
        return AircraftState(
            pos_ned_m=(float(x[9]), float(x[10]), float(x[11])),
            vel_air_ned_m_s=(float(vel[0]), float(vel[1]), float(vel[2])),
            roll_rad=float(x[3]),
            pitch_rad=float(x[4]),
            yaw_rad=float(x[5]),
            rates_frd_rad_s=(float(x[6]), float(x[7]), float(x[8])),
        )


def point_mass_plant_on(
    ref: Reference,
    params: PointMassParams,
    wind_ned_m_s: FloatArray,
    offset_east_m: float = 0.0,
    airspeed_m_s: float = 18.0,
) -> PointMassPlant:
    """A point-mass plant at the reference's start (``offset_east_m`` east of it), level, heading
    so that its ground track follows the reference's initial direction in the wind."""
    p0, v0 = ref.sample(np.array([0.0]))
    wind = np.asarray(wind_ned_m_s, dtype=float)
    psi = float(np.arctan2(v0[0, 1] - wind[1], v0[0, 0] - wind[0]))
    x0 = np.array([p0[0, 0], p0[0, 1] + offset_east_m, p0[0, 2], psi, 0.0, airspeed_m_s, 0.0])
    return PointMassPlant(params, x0, wind)


def fly_closed_loop(
    ctl: NmpcController, plant: PointMassPlant | X8Plant, t0_s: float, t1_s: float
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Fly ``plant`` under ``ctl.step`` from ``t0_s`` to ``t1_s``, one control period at a time.

    Returns the times after each step (K), the plant's positions then (K, 3) and the applied
    inputs (K, nu).
    """
    ts, ps, us = [], [], []
    t = t0_s
    while t < t1_s - 1e-9:
        ctl.step(t, plant.state())
        if ctl.last_result is None:
            raise RuntimeError("fly_closed_loop: the controller produced no result")
        u = ctl.last_result.u_applied
        plant.advance(u, ctl.spec.dt_s)
        t += ctl.spec.dt_s
        ts.append(t)
        ps.append(plant.pos_ned_m.copy())
        us.append(u.copy())
    return np.array(ts), np.array(ps), np.array(us)


def ground_speeds_in_wind(
    waypoints_ned_m: Sequence[tuple[float, float, float]], airspeed_m_s: float, wind_ned_m_s: FloatArray
) -> list[float]:
    """Per leg, the ground speed of flying it straight at ``airspeed_m_s`` in a steady wind
    (crab angle into the cross wind), as a wind-aware planner times its legs (thesis 6.2)."""
    wps = np.asarray(waypoints_ned_m, dtype=float)
    w = np.asarray(wind_ned_m_s, dtype=float)[0:2]
    out = []
    for a, b in itertools.pairwise(wps):
        d = (b - a)[0:2] / np.linalg.norm((b - a)[0:2])
        along, cross = float(w @ d), float(d[0] * w[1] - d[1] * w[0])
        out.append(along + float(np.sqrt(airspeed_m_s**2 - cross**2)))
    return out


def legs_plan(
    uav_id: str,
    waypoints_ned_m: Sequence[tuple[float, float, float]],
    ground_speed_m_s: float | Sequence[float],
    t0_s: float = 0.0,
    sample_dt_s: float = 5.0,
    node_ids: Sequence[str | None] | None = None,
) -> UavPlan:
    """A crude plan flying straight legs between waypoints at constant ground speed (per leg
    when ``ground_speed_m_s`` is a sequence).

    Path samples every ``sample_dt_s`` (the planner's grid) with the leg velocity (the mean of
    the two legs at a corner sample). Each waypoint after the first gets an ``At`` token at its
    planned arrival time, named by ``node_ids`` when given.
    """
    wps = np.asarray(waypoints_ned_m, dtype=float)
    seg = np.diff(wps, axis=0)
    seg_len = np.linalg.norm(seg, axis=1)
    speeds = np.broadcast_to(np.asarray(ground_speed_m_s, dtype=float), seg_len.shape)
    t_nodes = t0_s + np.concatenate([[0.0], np.cumsum(seg_len / speeds)])
    t_samples = np.arange(t0_s, t_nodes[-1] + 1e-9, sample_dt_s)
    samples: list[PathSample] = []
    for t in t_samples:
        i = int(np.clip(np.searchsorted(t_nodes, t, side="right") - 1, 0, len(seg) - 1))
        frac = (t - t_nodes[i]) / (t_nodes[i + 1] - t_nodes[i])
        pos = wps[i] + frac * seg[i]
        vel = seg[i] / seg_len[i] * speeds[i]
        if i > 0 and abs(t - t_nodes[i]) < 1e-9:
            vel = 0.5 * (vel + seg[i - 1] / seg_len[i - 1] * speeds[i - 1])
        samples.append(PathSample(t_s=float(t), pos_ned_m=tuple(pos), vel_ned_m_s=tuple(vel)))
    tokens: list[NavToken] = []
    for i in range(1, len(wps)):
        tid = node_ids[i] if node_ids is not None else None
        tokens.append(
            NavToken(
                predicate=Predicate.GOING,
                start_s=float(t_nodes[i - 1]),
                end_s=float(t_nodes[i]),
                from_ned_m=tuple(wps[i - 1]),
                to_ned_m=tuple(wps[i]),
            )
        )
        tokens.append(
            NavToken(
                predicate=Predicate.AT,
                start_s=float(t_nodes[i]),
                end_s=float(t_nodes[i]),
                from_ned_m=tuple(wps[i]),
                to_ned_m=tuple(wps[i]),
                target_id=tid,
            )
        )
    n = len(samples)
    return UavPlan(
        uav_id=uav_id,
        tokens=tuple(tokens),
        path=tuple(samples),
        visits=tuple(t for t in (node_ids or ()) if t is not None),
        finish_s=float(t_nodes[-1]),
        battery_propulsion_j=(0.0,) * n,
        battery_transceiver_j=(0.0,) * n,
        buffer_bits=(0.0,) * n,
    )


@dataclass(frozen=True, kw_only=True)
class TrackingMetrics:
    """Cross-track error (m) to the reference curve and timing error (s) along it.

    ``timing_error_s`` at a time is (time of the nearest reference point) minus (time): positive
    when the UAV is ahead of schedule. ``arrival_error_s`` per ``At`` token: time of closest
    approach to the reference's position at the token's planned time, minus that time;
    ``arrival_miss_m``: closest approach to the node itself.
    """

    cross_track_rms_m: float
    cross_track_max_m: float
    timing_rms_s: float
    timing_max_s: float
    arrival_error_s: tuple[float, ...]
    arrival_miss_m: tuple[float, ...]


def tracking_metrics(
    t_s: FloatArray,
    pos_ned_m: FloatArray,
    reference: Reference,
    at_tokens: Sequence[NavToken] = (),
    window_s: float = 15.0,
    resolution_s: float = 0.02,
    arrival_window_s: float = 5.0,
) -> TrackingMetrics:
    """Metrics of a flown trajectory (``t_s[K]``, ``pos_ned_m[K,3]``) against ``reference``.

    The nearest reference point is searched within ``+-window_s`` of each time; arrivals
    within ``+-arrival_window_s`` of the planned time, for tokens whose window was flown.
    """
    taus = np.arange(-window_s, window_s + resolution_s, resolution_s)
    xt, tim = [], []
    for t, p in zip(t_s, pos_ned_m, strict=True):
        ref_pos, _ = reference.sample(t + taus)
        d = np.linalg.norm(ref_pos - p[None, :], axis=1)
        k = int(np.argmin(d))
        xt.append(d[k])
        tim.append(taus[k])
    xt_a, tim_a = np.asarray(xt), np.asarray(tim)
    arr_err, arr_miss = [], []
    for tok in at_tokens:
        if not t_s[0] <= tok.start_s - arrival_window_s or not tok.start_s + arrival_window_s <= t_s[-1]:
            continue
        near = np.abs(t_s - tok.start_s) <= arrival_window_s
        # Timing is judged against the reference's own point at the planned time (a crude plan's
        # corner node is cut by the reference itself); the miss distance against the node.
        target = reference.sample(np.array([tok.start_s]))[0][0]
        k = int(np.argmin(np.linalg.norm(pos_ned_m[near] - target[None, :], axis=1)))
        arr_err.append(float(t_s[near][k] - tok.start_s))
        arr_miss.append(
            float(np.min(np.linalg.norm(pos_ned_m[near] - np.asarray(tok.to_ned_m)[None, :], axis=1)))
        )
    return TrackingMetrics(
        cross_track_rms_m=float(np.sqrt(np.mean(xt_a**2))),
        cross_track_max_m=float(np.max(xt_a)),
        timing_rms_s=float(np.sqrt(np.mean(tim_a**2))),
        timing_max_s=float(np.max(np.abs(tim_a))),
        arrival_error_s=tuple(arr_err),
        arrival_miss_m=tuple(arr_miss),
    )


def cross_track_to_polyline_m(pos_ned_m: FloatArray, polyline_ned_m: FloatArray) -> FloatArray:
    """Horizontal distance (K) of each position (K, 3) to the polyline (M, 3), ignoring time.

    The geometric cross-track error: to the nearest point of any segment of the path.
    """
    p = np.asarray(pos_ned_m, dtype=float)[:, None, 0:2]
    a = np.asarray(polyline_ned_m, dtype=float)[None, :-1, 0:2]
    ab = np.asarray(polyline_ned_m, dtype=float)[None, 1:, 0:2] - a
    frac = np.clip(np.sum((p - a) * ab, axis=2) / np.maximum(np.sum(ab * ab, axis=2), 1e-12), 0.0, 1.0)
    nearest = a + frac[:, :, None] * ab
    return np.asarray(np.min(np.linalg.norm(p - nearest, axis=2), axis=1))


@dataclass(frozen=True, kw_only=True)
class NodeArrival:
    """Closest horizontal approach to a node within ``+-window`` of its planned time."""

    planned_s: float
    arrival_s: float
    miss_m: float

    @property
    def error_s(self) -> float:
        """Arrival minus planned time: positive when late."""
        return self.arrival_s - self.planned_s


def node_arrivals(
    t_s: FloatArray,
    pos_ned_m: FloatArray,
    nodes: Sequence[tuple[tuple[float, float, float], float]],
    window_s: float = 20.0,
) -> tuple[NodeArrival, ...]:
    """Per node ``(pos_ned_m, planned_s)`` the time and distance of closest approach around the
    planned time; :class:`ValueError` when the flight does not cover a node's window."""
    t = np.asarray(t_s, dtype=float)
    p = np.asarray(pos_ned_m, dtype=float)
    out = []
    for node, planned in nodes:
        near = np.abs(t - planned) <= window_s
        if not np.any(near):
            raise ValueError(f"node_arrivals: no position within {window_s} s of the planned {planned:.1f} s")
        d = np.linalg.norm(p[near, 0:2] - np.asarray(node, dtype=float)[None, 0:2], axis=1)
        k = int(np.argmin(d))
        out.append(NodeArrival(planned_s=float(planned), arrival_s=float(t[near][k]), miss_m=float(d[k])))
    return tuple(out)
