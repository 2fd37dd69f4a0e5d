"""The autopilot's telemetry folded into one :class:`~companion.daemon.timelines.VehicleState`.

MAVLink integer units become SI here and nowhere else in the daemon:

* ``GLOBAL_POSITION_INT`` (lat/lon e7, alt mm AMSL, velocity cm/s) -> NED through the
  scenario's tangent plane (the frame of the plan); ``LOCAL_POSITION_NED`` is used until a
  global fix arrives;
* ``ATTITUDE`` (rad, rad/s), ``VFR_HUD`` airspeed;
* ``BATTERY_STATUS`` id 0 (propulsion) and 1 (transceiver): ``energy_consumed`` in hJ;
* ``HEARTBEAT`` of the autopilot (custom mode, armed flag), ``MISSION_CURRENT`` (seq, total).

``time_boot_ms`` of ATTITUDE / GLOBAL_POSITION_INT is the autopilot's mission clock; the
latest one is kept so the daemon can align its own clock with it at start.
"""

from __future__ import annotations

from typing import Any

from companion.daemon.timelines import Vec3, VehicleState
from protocol.frames import LocalTangentPlane, from_alt_mm, from_lat_e7, from_lon_e7
from protocol.mission import MAV_MISSION_TYPE_MISSION

_MAV_TYPE_GCS = 6
_MAV_TYPE_ONBOARD_CONTROLLER = 18
_HJ_TO_J = 100.0
_MAV_MODE_FLAG_SAFETY_ARMED = 128


class TelemetryFold:
    """Latest known vehicle state from a stream of autopilot messages (agent thread only)."""

    def __init__(self, ltp: LocalTangentPlane, *, autopilot_sysid: int | None = None) -> None:
        self._ltp = ltp
        self.autopilot_sysid = autopilot_sysid
        self._pos: Vec3 | None = None
        self._vel: Vec3 = (0.0, 0.0, 0.0)
        self._global_fix = False
        self._att: tuple[float, float, float, Vec3] | None = None
        self.airspeed_m_s = 0.0
        self._used_j: dict[int, float] = {}
        self.mode: int | None = None
        self.armed = True  # until a heartbeat says otherwise
        self.mission_seq = -1
        self.mission_total = 0
        self.t_s: float | None = None  # companion time of the latest position or attitude
        self.boot_s: float | None = None  # autopilot time of the same message
        self.updated = False  # set by fold, cleared by whoever posts the state

    def fold(self, msg: Any, t_s: float) -> bool:
        """Take one message received at companion time ``t_s``; True if it was telemetry."""
        if self.autopilot_sysid is not None and msg.get_srcSystem() != self.autopilot_sysid:
            return False
        kind = msg.get_type()
        if kind == "GLOBAL_POSITION_INT":
            self._pos = self._ltp.geodetic_to_ned(
                from_lat_e7(msg.lat), from_lon_e7(msg.lon), from_alt_mm(msg.alt)
            )
            self._vel = (msg.vx / 100.0, msg.vy / 100.0, msg.vz / 100.0)
            self._global_fix = True
            self._stamp(t_s, msg.time_boot_ms)
        elif kind == "LOCAL_POSITION_NED":
            if not self._global_fix:
                self._pos = (float(msg.x), float(msg.y), float(msg.z))
                self._vel = (float(msg.vx), float(msg.vy), float(msg.vz))
                self._stamp(t_s, msg.time_boot_ms)
        elif kind == "ATTITUDE":
            self._att = (
                float(msg.roll),
                float(msg.pitch),
                float(msg.yaw),
                (float(msg.rollspeed), float(msg.pitchspeed), float(msg.yawspeed)),
            )
            self._stamp(t_s, msg.time_boot_ms)
        elif kind == "VFR_HUD":
            self.airspeed_m_s = float(msg.airspeed)
        elif kind == "BATTERY_STATUS":
            if msg.energy_consumed >= 0:
                self._used_j[int(msg.id)] = msg.energy_consumed * _HJ_TO_J
        elif kind == "HEARTBEAT":
            if msg.type in (_MAV_TYPE_GCS, _MAV_TYPE_ONBOARD_CONTROLLER):
                return False
            self.mode = int(msg.custom_mode)
            self.armed = bool(msg.base_mode & _MAV_MODE_FLAG_SAFETY_ARMED)
        elif kind == "MISSION_CURRENT":
            if getattr(msg, "mission_type", MAV_MISSION_TYPE_MISSION) == MAV_MISSION_TYPE_MISSION:
                self.mission_seq = int(msg.seq)
                self.mission_total = int(getattr(msg, "total", 0))
        else:
            return False
        self.updated = True
        return True

    def _stamp(self, t_s: float, time_boot_ms: int) -> None:
        self.t_s = t_s
        self.boot_s = time_boot_ms / 1000.0

    def state(self) -> VehicleState | None:
        """The folded state, ``None`` until both a position and an attitude have arrived."""
        if self._pos is None or self._att is None or self.t_s is None:
            return None
        roll, pitch, yaw, rates = self._att
        return VehicleState(
            t_s=self.t_s,
            pos_ned_m=self._pos,
            vel_ned_m_s=self._vel,
            roll_rad=roll,
            pitch_rad=pitch,
            yaw_rad=yaw,
            rates_frd_rad_s=rates,
            airspeed_m_s=self.airspeed_m_s,
            propulsion_used_j=self._used_j.get(0),
            transceiver_used_j=self._used_j.get(1),
            mode=self.mode,
            mission_seq=self.mission_seq,
            mission_total=self.mission_total,
            armed=self.armed,
        )
