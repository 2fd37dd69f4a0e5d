"""The navigator reactor: the agent's interface to the autopilot (thesis 4.2.2, 5.4).

It owns two timelines:

* ``state``: every tick in which telemetry arrived, a ``State`` observation of the vehicle
  (:class:`~companion.daemon.timelines.VehicleState`);
* ``control``: goals ``Control`` (an NMPC setpoint, with the mission item the plan is
  heading for) and ``Release`` (let the autopilot fly its uploaded mission); observations
  ``Offboard`` when the autopilot enters GUIDED, ``Control`` for each setpoint as applied
  (thrust included), ``Autopilot`` (with its mode) when it leaves GUIDED.

What it sends, on the agent thread, each tick:

* with a fresh ``Control`` goal: GUIDED is requested (only from AUTO or GUIDED: a mode an
  operator or a failsafe chose, RTL or LOITER, is left alone), and SET_ATTITUDE_TARGET is
  sent every tick (so at the agent rate, >= 20 Hz) with the latest setpoint. The thesis
  NMPC gives thrust; for the guidance NMPC's airspeed command the thrust is the airframe's
  trim thrust at that airspeed (``thrust_trim_table``, from the companion's model) plus a
  slow PI correction on the measured airspeed. The autopilot's current mission item is kept
  at the item the plan heads for, so that the autopilot resumes the mission from there if
  the companion stops;
* after ``Release`` (or when the last ``Control`` is older than ``control_timeout_s``):
  AUTO is requested if this navigator took GUIDED; the autopilot flies its mission.

It also sends its HEARTBEAT (MAV_TYPE_ONBOARD_CONTROLLER) at 1 Hz and asks the autopilot to
stream attitude and position at the agent rate.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from companion.daemon.ports import AutopilotLink
from companion.daemon.telemetry import TelemetryFold
from companion.daemon.timelines import (
    CONTROL,
    P_AUTOPILOT,
    P_CONTROL,
    P_OFFBOARD,
    P_RELEASE,
    STATE,
    num,
    observation,
    opt_num,
)
from protocol.mavlink.modes import MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, PlaneMode
from protocol.trex import Reactor, Token

_MAV_CMD_DO_SET_MODE = 176
_MAV_CMD_DO_SET_MISSION_CURRENT = 224
_MAV_CMD_SET_MESSAGE_INTERVAL = 511
_MAV_TYPE_ONBOARD_CONTROLLER = 18
_MAV_AUTOPILOT_INVALID = 8
_MAV_STATE_ACTIVE = 4
_TYPEMASK_IGNORE_RATES = 0b0000_0111
_STREAMED = (30, 33)  # ATTITUDE, GLOBAL_POSITION_INT: at the agent rate
_STREAMED_SLOW = (74, 147, 42)  # VFR_HUD, BATTERY_STATUS, MISSION_CURRENT: 10 Hz / 1 Hz / 1 Hz


@dataclass(frozen=True, kw_only=True)
class NavigatorSettings:
    """Rates, timeouts and the airspeed-to-thrust loop of the navigator."""

    control_timeout_s: float = 1.0
    mode_retry_s: float = 1.0
    mission_current_retry_s: float = 1.0
    heartbeat_period_s: float = 1.0
    stream_retry_s: float = 10.0
    thrust_trim_table: tuple[tuple[float, float], ...] = ((18.0, 0.23),)  # (airspeed m/s, thrust 0..1)
    thrust_kp_per_m_s: float = 0.02
    thrust_ki_per_m: float = 0.005
    thrust_integral_max_01: float = 0.15

    def trim_thrust_01(self, airspeed_m_s: float) -> float:
        """Trim thrust at ``airspeed_m_s``, interpolated in the table (held beyond its ends)."""
        speeds = [v for v, _t in self.thrust_trim_table]
        thrusts = [t for _v, t in self.thrust_trim_table]
        return float(np.interp(airspeed_m_s, speeds, thrusts))


@dataclass(frozen=True, kw_only=True)
class Setpoint:
    """A ``Control`` goal as the navigator uses it."""

    t_s: float
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    thrust_01: float | None
    airspeed_m_s: float | None
    body_rates_frd_rad_s: tuple[float, float, float] | None
    mission_seq: int | None

    @classmethod
    def from_token(cls, token: Token) -> Setpoint:
        p = token.params
        rates = p.get("body_rates_frd_rad_s")
        seq = p.get("mission_seq")
        return cls(t_s=token.start.earliest_s, roll_rad=num(p["roll_rad"]), pitch_rad=num(p["pitch_rad"]),
                   yaw_rad=num(p["yaw_rad"]), thrust_01=opt_num(p.get("thrust_01")),
                   airspeed_m_s=opt_num(p.get("airspeed_m_s")),
                   body_rates_frd_rad_s=None if not isinstance(rates, tuple) else
                   (num(rates[0]), num(rates[1]), num(rates[2])),
                   mission_seq=None if seq is None else int(num(seq)))

    def quaternion_wxyz(self) -> tuple[float, float, float, float]:
        cr, sr = math.cos(self.roll_rad / 2), math.sin(self.roll_rad / 2)
        cp, sp = math.cos(self.pitch_rad / 2), math.sin(self.pitch_rad / 2)
        cy, sy = math.cos(self.yaw_rad / 2), math.sin(self.yaw_rad / 2)
        return (cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
                cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy)


class AirspeedThrust:
    """Thrust for an airspeed command: the trim thrust at that airspeed plus a PI on the error.

    Also used offline (the NMPC benchmark) to fly the guidance NMPC's airspeed commands the way
    the navigator does.
    """

    def __init__(self, settings: NavigatorSettings) -> None:
        self.settings = settings
        self._integral_01 = 0.0
        self._last_t_s: float | None = None

    def thrust_01(self, airspeed_cmd_m_s: float, airspeed_m_s: float, t_s: float) -> float:
        s = self.settings
        error = airspeed_cmd_m_s - airspeed_m_s
        dt = 0.0 if self._last_t_s is None else min(0.2, t_s - self._last_t_s)
        self._last_t_s = t_s
        lim = s.thrust_integral_max_01
        self._integral_01 = min(lim, max(-lim, self._integral_01 + s.thrust_ki_per_m * error * dt))
        trim = s.trim_thrust_01(airspeed_cmd_m_s)
        return min(1.0, max(0.0, trim + s.thrust_kp_per_m_s * error + self._integral_01))


class NavigatorReactor(Reactor):
    """See the module docstring."""

    def __init__(self, link: AutopilotLink, telemetry: TelemetryFold,
                 settings: NavigatorSettings | None = None, *, name: str = "navigator") -> None:
        super().__init__(name, internal_timelines=(STATE, CONTROL))
        self.link = link
        self.telemetry = telemetry
        self.settings = settings or NavigatorSettings()
        self.period_s: float | None = None
        self._setpoint: Setpoint | None = None
        self._released = True
        self.release_reason = "start"
        self._last_mode_obs: int | str | None = "unset"
        self._observed_setpoint: Setpoint | None = None
        self._next_heartbeat_s = -math.inf
        self._next_stream_s = -math.inf
        self._next_mode_cmd_s = -math.inf
        self._next_current_cmd_s = -math.inf
        self._airspeed_thrust = AirspeedThrust(self.settings)
        self.mode_requests: list[tuple[float, int]] = []  # (t_s, mode) of each mode command sent
        self._took_guided = False  # GUIDED is ours to give back

    # --- goals ------------------------------------------------------------------------------------

    def handle_goal(self, token: Token) -> None:
        if token.predicate == P_CONTROL:
            self._setpoint = Setpoint.from_token(token)
            self._released = False
        elif token.predicate == P_RELEASE:
            self._setpoint = None
            self._released = True
            self.release_reason = str(token.params.get("reason", ""))

    @property
    def wants_offboard(self) -> bool:
        return not self._released and self._setpoint is not None

    def hand_back(self) -> None:
        """On shutdown: give the autopilot its mission back (AUTO) if this navigator took GUIDED."""
        if self.telemetry.mode == PlaneMode.GUIDED and self._took_guided:
            self._command(_MAV_CMD_DO_SET_MODE, float(MAV_MODE_FLAG_CUSTOM_MODE_ENABLED),
                          float(PlaneMode.AUTO))

    # --- tick -------------------------------------------------------------------------------------

    def synchronize(self, tick: int) -> None:
        t_s = self.time_of(tick)
        if self.period_s is None:
            self.period_s = self.time_of(tick + 1) - t_s
        for msg in self.link.pump():
            self.telemetry.fold(msg, t_s)
        if self.telemetry.updated:
            self.telemetry.updated = False
            state = self.telemetry.state()
            if state is not None:
                self.post_observation(state.to_token())
        self._observe_mode(t_s)
        self._heartbeat(t_s)
        self._streams(t_s)
        sp = self._setpoint
        if sp is not None and t_s - sp.t_s > self.settings.control_timeout_s:
            self._setpoint, self._released, self.release_reason = None, True, "setpoints stale"
        if self.wants_offboard and self._setpoint is not None:
            self._fly(self._setpoint, t_s)
        elif self.telemetry.mode == PlaneMode.GUIDED and self._took_guided:
            self._request_mode(PlaneMode.AUTO, t_s)
        elif self.telemetry.mode != PlaneMode.GUIDED:
            self._took_guided = False

    def _observe_mode(self, t_s: float) -> None:
        mode = self.telemetry.mode
        if mode == self._last_mode_obs:
            return
        self._last_mode_obs = mode
        if mode == PlaneMode.GUIDED:
            self.post_observation(observation(CONTROL, P_OFFBOARD, t_s, mode=mode))
        else:
            self.post_observation(observation(CONTROL, P_AUTOPILOT, t_s, mode=mode))

    def _heartbeat(self, t_s: float) -> None:
        if t_s < self._next_heartbeat_s:
            return
        self._next_heartbeat_s = t_s + self.settings.heartbeat_period_s
        self.link.send(self.link.mav.heartbeat_encode(_MAV_TYPE_ONBOARD_CONTROLLER, _MAV_AUTOPILOT_INVALID,
                                                      0, 0, _MAV_STATE_ACTIVE))

    def _streams(self, t_s: float) -> None:
        if t_s < self._next_stream_s or self.period_s is None:
            return
        self._next_stream_s = t_s + self.settings.stream_retry_s
        fast_us = max(self.period_s, 0.02) * 1e6
        for mid in _STREAMED:
            self._command(_MAV_CMD_SET_MESSAGE_INTERVAL, float(mid), fast_us)
        for mid, interval_us in zip(_STREAMED_SLOW, (100_000.0, 1_000_000.0, 1_000_000.0), strict=True):
            self._command(_MAV_CMD_SET_MESSAGE_INTERVAL, float(mid), interval_us)

    def _command(self, command: int, *params: float) -> None:
        p = [*params, *([0.0] * (7 - len(params)))]
        self.link.send(self.link.mav.command_long_encode(self.link.system_id, self.link.autopilot_component,
                                                         command, 0, *p))

    def _request_mode(self, mode: int, t_s: float) -> None:
        if t_s < self._next_mode_cmd_s:
            return
        self._next_mode_cmd_s = t_s + self.settings.mode_retry_s
        self.mode_requests.append((t_s, mode))
        self._command(_MAV_CMD_DO_SET_MODE, float(MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(mode))

    def _fly(self, sp: Setpoint, t_s: float) -> None:
        mode = self.telemetry.mode
        if mode == PlaneMode.AUTO:
            self._took_guided = True
            self._request_mode(PlaneMode.GUIDED, t_s)
        elif mode != PlaneMode.GUIDED:
            return  # RTL, LOITER, MANUAL: chosen by someone else, not ours to override
        else:
            self._next_mode_cmd_s = -math.inf
            self._took_guided = True  # streaming setpoints in GUIDED: ours (also after a restart)
        self._send_attitude(sp, t_s)
        if (sp.mission_seq is not None and sp.mission_seq != self.telemetry.mission_seq
                and t_s >= self._next_current_cmd_s):
            self._next_current_cmd_s = t_s + self.settings.mission_current_retry_s
            self._command(_MAV_CMD_DO_SET_MISSION_CURRENT, float(sp.mission_seq))

    def _thrust(self, sp: Setpoint, t_s: float) -> float:
        if sp.thrust_01 is not None:
            return min(1.0, max(0.0, sp.thrust_01))
        if sp.airspeed_m_s is None:
            return self.settings.trim_thrust_01(self.telemetry.airspeed_m_s)
        return self._airspeed_thrust.thrust_01(sp.airspeed_m_s, self.telemetry.airspeed_m_s, t_s)

    def _send_attitude(self, sp: Setpoint, t_s: float) -> None:
        rates = sp.body_rates_frd_rad_s
        mask = 0 if rates is not None else _TYPEMASK_IGNORE_RATES
        r = rates or (0.0, 0.0, 0.0)
        time_boot_ms = int(max(0.0, t_s) * 1000.0) & 0xFFFFFFFF
        thrust = self._thrust(sp, t_s)
        self.link.send(self.link.mav.set_attitude_target_encode(
            time_boot_ms, self.link.system_id, self.link.autopilot_component, mask, sp.quaternion_wxyz(),
            r[0], r[1], r[2], thrust))
        if sp is not self._observed_setpoint:  # the controls as applied, once per NMPC setpoint
            self._observed_setpoint = sp
            self.post_observation(observation(CONTROL, P_CONTROL, t_s, roll_rad=sp.roll_rad,
                                              pitch_rad=sp.pitch_rad, yaw_rad=sp.yaw_rad, thrust_01=thrust,
                                              mode=self.telemetry.mode))
