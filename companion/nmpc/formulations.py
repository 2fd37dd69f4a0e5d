"""The two NMPC formulations: the thesis' X-8 NMPC and the guidance NMPC.

A formulation turns a model into an :class:`~companion.nmpc.ocp.OcpSpec` (cost, bounds, soft
constraints), maps the aircraft state estimate to the model state, builds the stage parameters
(wind and the timed reference), and turns the solution into an attitude setpoint.

Both track position *and* ground velocity of the timed reference: position alone makes the
tracking error feed straight into the controls when it grows (the erratic amplitudes the
thesis reports in 9.3); the velocity term lets the solver trade them off.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from companion.model import pointmass
from companion.model.pointmass import PointMassParams, pointmass_dynamics, pointmass_ground_velocity
from companion.model.thesis_model import ThesisModel
from companion.model.x8 import rotation_frd_to_ned
from companion.nmpc.ocp import OcpSpec, rk4_substeps
from companion.nmpc.rti import RtiResult
from companion.nmpc.types import AircraftState, AttitudeSetpoint, logged_state_channels
from protocol.flight_log import Channel

FloatArray = NDArray[np.float64]
N_PARAMS = 9  # wind_ned (3), pos_ref_ned (3), vel_ref_ned (3)


class Formulation(Protocol):
    """What :class:`~companion.nmpc.controller.NmpcController` needs from a formulation."""

    spec: OcpSpec
    input_channels: tuple[Channel, ...]  # the inputs u, in order, with their hard bounds and trim
    state_channels: tuple[Channel, ...]  # :data:`LOGGED_STATES`, with the soft bounds and trim

    def state_vector(self, state: AircraftState) -> FloatArray: ...

    def initial_input(self, x: FloatArray) -> FloatArray: ...

    def setpoint(self, t_s: float, result: RtiResult) -> AttitudeSetpoint: ...


def stage_params(wind_ned_m_s: FloatArray, pos_ref: FloatArray, vel_ref: FloatArray) -> FloatArray:
    """Stage parameters (9, K) from the wind (3) and the reference samples (K, 3) each.

    Column-major, as the solver reads them stage by stage.
    """
    params = np.empty((N_PARAMS, pos_ref.shape[0]), order="F")
    params[0:3] = np.asarray(wind_ned_m_s, dtype=float)[:, None]
    params[3:6] = pos_ref.T
    params[6:9] = vel_ref.T
    return params


def _wrap_near(angle_rad: float, near_rad: float) -> float:
    """``angle_rad`` plus the multiple of 2 pi that brings it closest to ``near_rad``."""
    return float(near_rad + (angle_rad - near_rad + np.pi) % (2 * np.pi) - np.pi)


@dataclass(frozen=True, kw_only=True)
class GuidanceSettings:
    """Horizon, weights and limits of the guidance NMPC (state ``[N,E,D,psi,gamma,V_a,phi]``)."""

    horizon: int = 40
    dt_s: float = 0.1
    model: PointMassParams = field(default_factory=PointMassParams)
    cruise_airspeed_m_s: float = 18.0
    alpha_trim_rad: float = 0.045
    w_pos: tuple[float, float, float] = (0.5, 0.5, 0.5)
    w_vel: tuple[float, float, float] = (1.0, 1.0, 1.0)
    w_roll: float = 2.0
    w_input: tuple[float, float, float] = (1.0, 10.0, 0.05)
    terminal_factor: float = 5.0
    roll_max_rad: float = np.deg2rad(30.0)
    gamma_max_rad: float = np.deg2rad(12.0)
    airspeed_range_m_s: tuple[float, float] = (13.0, 25.0)
    du_max_per_s: tuple[float, float, float] = (np.deg2rad(45.0), np.deg2rad(20.0), 2.0)
    du_weight: tuple[float, float, float] = (20.0, 50.0, 0.5)
    slew_weight: tuple[float, float, float] = (5.0, 5.0, 0.1)
    los_lookahead_s: float = 2.0


class GuidanceFormulation:
    """Point-mass guidance NMPC: commands roll, flight-path angle and airspeed (thesis 9.3, done right)."""

    def __init__(self, settings: GuidanceSettings) -> None:
        self.settings = settings
        s = settings
        params = s.model

        def dynamics(x: ca.SX, u: ca.SX, p: ca.SX) -> ca.SX:
            return pointmass_dynamics(params, x, u, p[0:3])

        def residual(x: ca.SX, u: ca.SX, p: ca.SX) -> ca.SX:
            vel = pointmass_ground_velocity(x, p[0:3])
            u_nom = ca.vertcat(0, 0, s.cruise_airspeed_m_s)
            return ca.vertcat(x[0:3] - p[3:6], vel - p[6:9], x[6], u - u_nom)

        def terminal(x: ca.SX, p: ca.SX) -> ca.SX:
            return ca.vertcat(x[0:3] - p[3:6], pointmass_ground_velocity(x, p[0:3]) - p[6:9])

        tf = s.terminal_factor
        v_lo, v_hi = s.airspeed_range_m_s
        self.spec = OcpSpec(
            name="guidance",
            nx=pointmass.NX,
            nu=pointmass.NU,
            n_params=N_PARAMS,
            horizon=s.horizon,
            dt_s=s.dt_s,
            substeps=rk4_substeps(1.0 / min(params.tau_roll_s, params.tau_gamma_s), s.dt_s),
            dynamics=dynamics,
            residual=residual,
            terminal_residual=terminal,
            weights=(*s.w_pos, *s.w_vel, s.w_roll, *s.w_input),
            terminal_weights=tuple(tf * w for w in (*s.w_pos, *s.w_vel)),
            u_lo=(-s.roll_max_rad, -s.gamma_max_rad, v_lo),
            u_hi=(s.roll_max_rad, s.gamma_max_rad, v_hi),
            du_max_per_s=s.du_max_per_s,
            du_weight=s.du_weight,
            slew_weight=s.slew_weight,
            # No state bounds: roll, flight-path angle and airspeed are first-order lags of
            # commands that are hard-bounded to the same limits, so they stay inside them (and
            # a state that starts outside decays back); slacks would only enlarge the QP.
            soft_state_index=(),
            soft_lo=(),
            soft_hi=(),
            slack_linear=0.0,
            slack_quadratic=0.0,
        )
        self._last_psi = 0.0
        self.input_channels: tuple[Channel, ...] = (
            Channel(name="roll_cmd_rad", lo=-s.roll_max_rad, hi=s.roll_max_rad, trim=0.0),
            Channel(name="flight_path_cmd_rad", lo=-s.gamma_max_rad, hi=s.gamma_max_rad, trim=0.0),
            Channel(name="airspeed_cmd_m_s", lo=v_lo, hi=v_hi, trim=s.cruise_airspeed_m_s),
        )
        self.state_channels = logged_state_channels(
            airspeed_m_s=(v_lo, v_hi), roll_max_rad=s.roll_max_rad, pitch_max_rad=None,
            trim_airspeed_m_s=s.cruise_airspeed_m_s, trim_pitch_rad=s.alpha_trim_rad,
        )

    def state_vector(self, state: AircraftState) -> FloatArray:
        vn, ve, vd = state.vel_air_ned_m_s
        va = float(np.sqrt(vn * vn + ve * ve + vd * vd))
        # Heading is unwrapped against the last one so the prediction never jumps by 2 pi.
        psi = _wrap_near(float(np.arctan2(ve, vn)), self._last_psi)
        self._last_psi = psi
        gamma = float(np.arcsin(np.clip(-vd / max(va, 1e-3), -1.0, 1.0)))
        return np.array([*state.pos_ned_m, psi, gamma, va, state.roll_rad], dtype=float)

    def initial_input(self, x: FloatArray) -> FloatArray:
        return np.array([x[6], x[4], x[5]], dtype=float)

    def setpoint(self, t_s: float, result: RtiResult) -> AttitudeSetpoint:
        s = self.settings
        roll_cmd, gamma_cmd, airspeed_cmd = (float(v) for v in result.u_applied)
        k_los = min(self.spec.horizon, max(1, round(s.los_lookahead_s / s.dt_s)))
        los = result.x_pred[0:3, k_los]
        return AttitudeSetpoint(
            t_s=t_s,
            roll_rad=roll_cmd,
            pitch_rad=gamma_cmd + s.alpha_trim_rad,
            yaw_rad=float(result.x_pred[3, 1]),
            airspeed_m_s=airspeed_cmd,
            flight_path_rad=gamma_cmd,
            los_target_ned_m=(float(los[0]), float(los[1]), float(los[2])),
            inputs=tuple(float(v) for v in result.u_applied),
            fallback=result.fallback,
        )


@dataclass(frozen=True, kw_only=True)
class ThesisSettings:
    """Horizon, weights and limits of the thesis NMPC (thesis 5.3.4-5.3.6).

    The input and attitude limits default to the airframe's (:class:`~companion.model.aero.X8Limits`,
    from :class:`protocol.airframe.X8Params`): ``None`` means "the airframe's value", a number
    overrides it. For the X-8 that is +-0.3 rad on elevator and aileron, throttle 0..1, surface
    rates 4 rad/s and throttle rate 2 /s (hard bounds), and roll and pitch soft-bounded to
    +-30 deg; ``attitude_max_rad`` overrides roll and pitch together. The forward body speed is
    soft-bounded to ``u_range_m_s``.
    """

    horizon: int = 40
    dt_s: float = 0.1
    w_pos: tuple[float, float, float] = (0.2, 0.2, 0.5)
    w_vel: tuple[float, float, float] = (1.0, 1.0, 1.0)
    w_body: tuple[float, float, float, float] = (0.5, 0.5, 1.0, 0.5)
    w_input: tuple[float, float, float] = (5.0, 5.0, 1.0)
    terminal_factor: float = 5.0
    surface_max_rad: float | None = None
    throttle_range_01: tuple[float, float] | None = None
    attitude_max_rad: float | None = None
    u_range_m_s: tuple[float, float] = (12.0, 28.0)
    du_max_per_s: tuple[float, float, float] | None = None
    du_weight: tuple[float, float, float] = (20.0, 20.0, 2.0)
    slew_weight: tuple[float, float, float] = (2.0, 2.0, 0.5)
    slack_linear: float = 100.0
    slack_quadratic: float = 1000.0


class ThesisFormulation:
    """The thesis NMPC: linear X-8 about trim with the nonlinear rotation and wind; surfaces and throttle."""

    def __init__(self, model: ThesisModel, settings: ThesisSettings) -> None:
        self.model = model
        self.settings = settings
        s = settings
        u_trim = model.trim.u_trim

        def dynamics(x: ca.SX, u: ca.SX, p: ca.SX) -> ca.SX:
            return model.dynamics(x, u, p[0:3])

        def ground_velocity(x: ca.SX, p: ca.SX) -> ca.SX:
            return rotation_frd_to_ned(x[3], x[4], x[5]) @ x[0:3] + p[0:3]

        def residual(x: ca.SX, u: ca.SX, p: ca.SX) -> ca.SX:
            return ca.vertcat(
                x[9:12] - p[3:6], ground_velocity(x, p) - p[6:9], x[1], x[6], x[7], x[8], u - ca.DM(u_trim)
            )

        def terminal(x: ca.SX, p: ca.SX) -> ca.SX:
            return ca.vertcat(x[9:12] - p[3:6], ground_velocity(x, p) - p[6:9])

        tf = s.terminal_factor
        lim = model.limits
        elevator_max, aileron_max = (
            (lim.delta_e_max_rad, lim.delta_a_max_rad)
            if s.surface_max_rad is None
            else (s.surface_max_rad, s.surface_max_rad)
        )
        t_lo, t_hi = (
            (lim.delta_t_min_01, lim.delta_t_max_01) if s.throttle_range_01 is None else s.throttle_range_01
        )
        roll_max, pitch_max = (
            (lim.roll_max_rad, lim.pitch_max_rad)
            if s.attitude_max_rad is None
            else (s.attitude_max_rad, s.attitude_max_rad)
        )
        du_max = (
            (lim.delta_e_rate_max_rad_s, lim.delta_a_rate_max_rad_s, lim.delta_t_rate_max_01_s)
            if s.du_max_per_s is None
            else s.du_max_per_s
        )
        self.spec = OcpSpec(
            name="thesis",
            nx=12,
            nu=3,
            n_params=N_PARAMS,
            horizon=s.horizon,
            dt_s=s.dt_s,
            substeps=rk4_substeps(model.fastest_rate_1_s, s.dt_s),
            dynamics=dynamics,
            residual=residual,
            terminal_residual=terminal,
            weights=(*s.w_pos, *s.w_vel, *s.w_body, *s.w_input),
            terminal_weights=tuple(tf * w for w in (*s.w_pos, *s.w_vel)),
            u_lo=(-elevator_max, -aileron_max, t_lo),
            u_hi=(elevator_max, aileron_max, t_hi),
            du_max_per_s=du_max,
            du_weight=s.du_weight,
            slew_weight=s.slew_weight,
            soft_state_index=(0, 3, 4),
            soft_lo=(s.u_range_m_s[0], -roll_max, -pitch_max),
            soft_hi=(s.u_range_m_s[1], roll_max, pitch_max),
            slack_linear=s.slack_linear,
            slack_quadratic=s.slack_quadratic,
        )
        self._last_psi = 0.0
        self.input_channels: tuple[Channel, ...] = (
            Channel(name="elevator_rad", lo=-elevator_max, hi=elevator_max, trim=float(u_trim[0])),
            Channel(name="aileron_rad", lo=-aileron_max, hi=aileron_max, trim=float(u_trim[1])),
            Channel(name="throttle_01", lo=t_lo, hi=t_hi, trim=float(u_trim[2])),
        )
        self.state_channels = logged_state_channels(
            airspeed_m_s=s.u_range_m_s, roll_max_rad=roll_max, pitch_max_rad=pitch_max,
            trim_airspeed_m_s=model.trim.airspeed_m_s, trim_pitch_rad=model.trim.alpha_rad,
        )
        # The body-frame air velocity of a state estimate ``[phi, theta, psi, vel_air_ned (3)]``:
        # one casadi evaluation on bound buffers per feedback (no per-call conversions).
        att_vel = ca.SX.sym("att_vel", 6)
        air_velocity_frd = ca.Function(
            "air_velocity_frd",
            [att_vel],
            [rotation_frd_to_ned(att_vel[0], att_vel[1], att_vel[2]).T @ att_vel[3:6]],
        )
        self._att_vel = np.zeros(6)
        self._uvw = np.zeros(3)
        self._uvw_buffer, self._eval_uvw = air_velocity_frd.buffer()
        # casadi's stubs declare an explicit byte size its Python binding rejects: hence the ignores.
        self._uvw_buffer.set_arg(0, memoryview(self._att_vel))  # type: ignore[call-arg, arg-type]
        self._uvw_buffer.set_res(0, memoryview(self._uvw))  # type: ignore[call-arg, arg-type]

    def state_vector(self, state: AircraftState) -> FloatArray:
        psi = _wrap_near(state.yaw_rad, self._last_psi)
        self._last_psi = psi
        self._att_vel[:] = (state.roll_rad, state.pitch_rad, state.yaw_rad, *state.vel_air_ned_m_s)
        self._eval_uvw()
        return np.array(
            [*self._uvw, state.roll_rad, state.pitch_rad, psi, *state.rates_frd_rad_s, *state.pos_ned_m],
            dtype=float,
        )

    def initial_input(self, x: FloatArray) -> FloatArray:
        return np.asarray(self.model.trim.u_trim, dtype=float).copy()

    def setpoint(self, t_s: float, result: RtiResult) -> AttitudeSetpoint:
        x1 = result.x_pred[:, 1]
        return AttitudeSetpoint(
            t_s=t_s,
            roll_rad=float(x1[3]),
            pitch_rad=float(x1[4]),
            yaw_rad=float(x1[5]),
            body_rates_frd_rad_s=(float(x1[6]), float(x1[7]), float(x1[8])),
            thrust_01=float(result.u_applied[2]),
            inputs=tuple(float(v) for v in result.u_applied),
            fallback=result.fallback,
        )
