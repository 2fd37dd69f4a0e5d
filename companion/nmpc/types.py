"""What the NMPCs read (the aircraft state estimate) and what they produce (attitude setpoints)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from protocol.flight_log import Channel

Vec3 = tuple[float, float, float]


@dataclass(frozen=True, kw_only=True)
class AircraftState:
    """The state estimate the NMPC feeds back on (from the autopilot's telemetry).

    ``vel_air_ned_m_s`` is the velocity relative to the air mass in NED (ground velocity minus
    wind); ``rates_frd_rad_s`` are the body rates p, q, r.
    """

    pos_ned_m: Vec3
    vel_air_ned_m_s: Vec3
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    rates_frd_rad_s: Vec3 = (0.0, 0.0, 0.0)


@dataclass(frozen=True, kw_only=True)
class AttitudeSetpoint:
    """One NMPC output, shaped for SET_ATTITUDE_TARGET (and SET_POSITION_TARGET for the LOS point).

    Fields a formulation does not produce are ``None``: the guidance NMPC gives an airspeed
    and flight-path command instead of thrust; the thesis NMPC gives thrust and body rates.
    ``fallback`` names why the watchdog replaced the solver's answer, if it did.
    """

    t_s: float
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    body_rates_frd_rad_s: Vec3 | None = None
    thrust_01: float | None = None
    airspeed_m_s: float | None = None
    flight_path_rad: float | None = None
    los_target_ned_m: Vec3 | None = None
    inputs: tuple[float, ...] = ()  # the formulation's input vector u as applied (for the flight log)
    fallback: str | None = None

    def quaternion_wxyz(self) -> tuple[float, float, float, float]:
        """The attitude as a unit quaternion ``(w, x, y, z)``, FRD to NED (MAVLink's ``q``)."""
        cr, sr = np.cos(self.roll_rad / 2), np.sin(self.roll_rad / 2)
        cp, sp_ = np.cos(self.pitch_rad / 2), np.sin(self.pitch_rad / 2)
        cy, sy = np.cos(self.yaw_rad / 2), np.sin(self.yaw_rad / 2)
        return (
            float(cr * cp * cy + sr * sp_ * sy),
            float(sr * cp * cy - cr * sp_ * sy),
            float(cr * sp_ * cy + sr * cp * sy),
            float(cr * cp * sy - sr * sp_ * cy),
        )


LOGGED_STATES = (
    "airspeed_m_s", "roll_rad", "pitch_rad", "altitude_m", "tracking_error_m", "ahead_of_reference_s",
)
"""What the flight log records of the UAV per NMPC step, whatever the formulation: the state
estimate fed back on, and how far it is from the timed reference (horizontally, and ahead of it
along its course in seconds; < 0 behind)."""


def logged_state_values(state: AircraftState, tracking_error_m: float,
                        ahead_s: float) -> tuple[float, float, float, float, float, float]:
    """:data:`LOGGED_STATES` of a state estimate (altitude is ``-D`` of the NED origin)."""
    return (math.hypot(*state.vel_air_ned_m_s), state.roll_rad, state.pitch_rad, -state.pos_ned_m[2],
            tracking_error_m, ahead_s)


def logged_state_channels(*, airspeed_m_s: tuple[float, float], roll_max_rad: float,
                          pitch_max_rad: float | None, trim_airspeed_m_s: float,
                          trim_pitch_rad: float) -> tuple[Channel, ...]:
    """:data:`LOGGED_STATES` with a formulation's bounds on them (soft or enforced through its
    commands) and its trim; altitude and the tracking errors have neither."""
    pitch_lo = None if pitch_max_rad is None else -pitch_max_rad
    bounds: tuple[tuple[float | None, float | None, float | None], ...] = (  # (lo, hi, trim), in order
        (airspeed_m_s[0], airspeed_m_s[1], trim_airspeed_m_s),
        (-roll_max_rad, roll_max_rad, 0.0),
        (pitch_lo, pitch_max_rad, trim_pitch_rad),
        (None, None, None),
        (None, None, None),
        (None, None, 0.0),
    )
    return tuple(Channel(name=name, lo=lo, hi=hi, trim=trim)
                 for name, (lo, hi, trim) in zip(LOGGED_STATES, bounds, strict=True))
