"""Telemetry: the messages a vehicle streams, and when.

:class:`TelemetryView` is what the vehicle knows at one instant; the ``build_*`` functions turn
it into pymavlink message objects (MAVLink integer units are produced here and nowhere else in
the vehicle). :class:`StreamSchedule` holds the per-message intervals in simulated seconds,
changed by ``MAV_CMD_SET_MESSAGE_INTERVAL``. :class:`GeodeticCache` converts positions to
WGS84 once each: GLOBAL_POSITION_INT and GPS_RAW_INT due in the same step share one conversion,
and HOME_POSITION's fixed point is converted once.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from protocol.frames import LocalTangentPlane, to_lat_e7, to_lon_e7
from protocol.mavlink.modes import heartbeat_base_mode
from sim_bridge.vehicle.flight import NavFigures

Vec3 = tuple[float, float, float]

# Autopilot flavour: ArduPilotMega custom modes, ArduPlane's numbers (:mod:`protocol.mavlink.modes`).
CAPABILITIES = (
    mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
    | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
)
FLIGHT_SW_VERSION = (0 << 24) | (1 << 16) | (0 << 8) | 255  # 0.1.0, FIRMWARE_VERSION_TYPE_OFFICIAL


@dataclass(frozen=True, kw_only=True)
class TelemetryView:
    """One instant of the vehicle as telemetry reports it."""

    t_s: float
    sysid: int
    mode: int
    pos_ned_m: Vec3
    vel_ned_m_s: Vec3
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    rates_frd_rad_s: Vec3
    airspeed_m_s: float
    throttle_01: float
    home_ned_m: Vec3
    propulsion_remaining_01: float
    propulsion_used_j: float
    propulsion_power_w: float
    transceiver_remaining_01: float
    transceiver_used_j: float
    mission_seq: int
    mission_total: int
    mission_state: int
    nav: NavFigures
    landed: bool = False  # recovered at home (AMPE_RTL_AUTOLND): on the ground, disarmed


_FULL_V = 16.8  # a 4S pack: the voltage telemetry shows falls linearly with the energy left
_EMPTY_V = 13.2


def _voltage_v(remaining_01: float) -> float:
    return _EMPTY_V + (_FULL_V - _EMPTY_V) * max(0.0, min(1.0, remaining_01))


def _ms(t_s: float) -> int:
    return int(t_s * 1000.0) & 0xFFFFFFFF


def build_heartbeat(v: TelemetryView) -> Any:
    return mavlink.MAVLink_heartbeat_message(
        mavlink.MAV_TYPE_FIXED_WING,
        mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
        heartbeat_base_mode(v.mode, armed=not v.landed),  # airborne from the start until recovered
        v.mode,
        mavlink.MAV_STATE_STANDBY if v.landed else mavlink.MAV_STATE_ACTIVE,
        3,
    )


def build_sys_status(v: TelemetryView) -> Any:
    sensors = (
        mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO
        | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
        | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG
        | mavlink.MAV_SYS_STATUS_AHRS
        | mavlink.MAV_SYS_STATUS_SENSOR_GPS
        | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
        | mavlink.MAV_SYS_STATUS_SENSOR_DIFFERENTIAL_PRESSURE
        | mavlink.MAV_SYS_STATUS_SENSOR_BATTERY
    )
    volt = _voltage_v(v.propulsion_remaining_01)
    current_ca = int(v.propulsion_power_w / volt * 100.0)
    return mavlink.MAVLink_sys_status_message(
        sensors,
        sensors,
        sensors,
        100,
        int(volt * 1000.0),
        current_ca,
        round(max(0.0, min(1.0, v.propulsion_remaining_01)) * 100.0),
        0,
        0,
        0,
        0,
        0,
        0,
    )


def _battery(battery_id: int, remaining_01: float, used_j: float, power_w: float) -> Any:
    volt = _voltage_v(remaining_01)
    cells = [int(volt * 1000.0)] + [65535] * 9
    return mavlink.MAVLink_battery_status_message(
        battery_id,
        mavlink.MAV_BATTERY_FUNCTION_ALL if battery_id == 0 else mavlink.MAV_BATTERY_FUNCTION_PAYLOAD,
        mavlink.MAV_BATTERY_TYPE_LIPO,
        32767,
        cells,
        int(power_w / volt * 100.0),
        -1,
        int(used_j / 100.0),
        round(max(0.0, min(1.0, remaining_01)) * 100.0),
    )


def build_battery_status(v: TelemetryView) -> list[Any]:
    """Battery 0 is propulsion, battery 1 the transceiver (the thesis' two energy stores)."""
    return [
        _battery(0, v.propulsion_remaining_01, v.propulsion_used_j, v.propulsion_power_w),
        _battery(1, v.transceiver_remaining_01, v.transceiver_used_j, 0.0),
    ]


def build_attitude(v: TelemetryView) -> Any:
    p, q, r = v.rates_frd_rad_s
    return mavlink.MAVLink_attitude_message(_ms(v.t_s), v.roll_rad, v.pitch_rad, v.yaw_rad, p, q, r)


def build_local_position_ned(v: TelemetryView) -> Any:
    return mavlink.MAVLink_local_position_ned_message(_ms(v.t_s), *v.pos_ned_m, *v.vel_ned_m_s)


class GeodeticCache:
    """``ltp.ned_to_geodetic`` remembering the last :data:`SLOTS` distinct positions it converted.

    A WGS84 conversion costs far more than building a message (pymap3d works on arrays), and the
    telemetry converts the same point repeatedly: the vehicle's position for two messages in one
    step, home for every HOME_POSITION. Least recently used positions are forgotten first, so home
    (asked for every few seconds) outlives the positions streamed in between.
    """

    SLOTS = 32

    def __init__(self, ltp: LocalTangentPlane) -> None:
        self.ltp = ltp
        self._known: dict[Vec3, Vec3] = {}

    def ned_to_geodetic(self, pos_ned_m: Vec3) -> Vec3:
        """``(lat_deg, lon_deg, alt_amsl_m)`` of ``pos_ned_m``, exactly as the plane converts it."""
        known = self._known
        geo = known.pop(pos_ned_m, None)
        if geo is None:
            geo = self.ltp.ned_to_geodetic(pos_ned_m)
            if len(known) >= self.SLOTS:
                del known[next(iter(known))]  # dicts keep insertion order: the oldest use goes
        known[pos_ned_m] = geo
        return geo

    def remember(self, pos_ned_m: Vec3, geo: Vec3) -> None:
        """Store a conversion made elsewhere (:func:`prefetch_geodetic`)."""
        known = self._known
        known.pop(pos_ned_m, None)
        if len(known) >= self.SLOTS:
            del known[next(iter(known))]
        known[pos_ned_m] = geo


def prefetch_geodetic(requests: Sequence[tuple[GeodeticCache, Vec3]]) -> None:
    """Convert the positions several caches are about to be asked for, one array call per plane.

    pymap3d costs about the same for eight positions as for one. The array conversion gives the
    same floats as the scalar one (the same ufuncs, element by element), so a batched run sends
    the same bytes as an unbatched one. A plane with a single request is left to the cache.
    """
    by_plane: dict[LocalTangentPlane, list[tuple[GeodeticCache, Vec3]]] = {}
    for cache, pos in requests:
        by_plane.setdefault(cache.ltp, []).append((cache, pos))
    for ltp, group in by_plane.items():
        if len(group) < 2:
            continue
        geo = ltp.ned_to_geodetic_array(np.array([pos for _cache, pos in group], dtype=np.float64))
        for (cache, pos), (lat, lon, alt) in zip(group, geo.tolist(), strict=True):
            cache.remember(pos, (lat, lon, alt))


def build_vfr_hud(v: TelemetryView, geo: GeodeticCache) -> Any:
    vn, ve, vd = v.vel_ned_m_s
    heading_deg = int(math.degrees(v.yaw_rad)) % 360
    return mavlink.MAVLink_vfr_hud_message(
        v.airspeed_m_s,
        math.hypot(vn, ve),
        heading_deg,
        int(v.throttle_01 * 100.0),
        geo.ltp.alt_amsl_m - v.pos_ned_m[2],
        -vd,
    )


def build_global_position_int(v: TelemetryView, geo: GeodeticCache) -> Any:
    lat, lon, alt = geo.ned_to_geodetic(v.pos_ned_m)
    vn, ve, vd = v.vel_ned_m_s
    hdg = int(math.degrees(math.atan2(ve, vn)) * 100.0) % 36000
    rel_alt_m = v.home_ned_m[2] - v.pos_ned_m[2]
    return mavlink.MAVLink_global_position_int_message(
        _ms(v.t_s),
        to_lat_e7(lat),
        to_lon_e7(lon),
        int(alt * 1000.0),
        int(rel_alt_m * 1000.0),
        int(vn * 100.0),
        int(ve * 100.0),
        int(vd * 100.0),
        hdg,
    )


def build_gps_raw_int(v: TelemetryView, geo: GeodeticCache) -> Any:
    """A perfect 3-D fix (the simulator has no GNSS error model): the true position and track."""
    lat, lon, alt = geo.ned_to_geodetic(v.pos_ned_m)
    vn, ve, _vd = v.vel_ned_m_s
    cog_cdeg = int(math.degrees(math.atan2(ve, vn)) * 100.0) % 36000
    return mavlink.MAVLink_gps_raw_int_message(
        int(v.t_s * 1e6),
        mavlink.GPS_FIX_TYPE_3D_FIX,
        to_lat_e7(lat),
        to_lon_e7(lon),
        int(alt * 1000.0),
        80,
        120,
        int(math.hypot(vn, ve) * 100.0),
        cog_cdeg,
        16,
    )


def build_nav_controller_output(v: TelemetryView) -> Any:
    """The inner loops' demands and errors, in the message's degrees and metres."""
    n = v.nav
    return mavlink.MAVLink_nav_controller_output_message(
        math.degrees(n.roll_cmd_rad),
        math.degrees(n.pitch_cmd_rad),
        round(math.degrees(n.nav_bearing_rad)),
        round(math.degrees(n.target_bearing_rad)),
        max(0, min(65535, round(n.wp_dist_m))),
        n.alt_error_m,
        n.airspeed_error_m_s,
        n.crosstrack_m,
    )


def build_extended_sys_state(v: TelemetryView) -> Any:
    """Fixed wing, in the air (it starts airborne) until recovered at home."""
    return mavlink.MAVLink_extended_sys_state_message(
        mavlink.MAV_VTOL_STATE_UNDEFINED,
        mavlink.MAV_LANDED_STATE_ON_GROUND if v.landed else mavlink.MAV_LANDED_STATE_IN_AIR,
    )


def build_home_position(v: TelemetryView, geo: GeodeticCache) -> Any:
    lat, lon, alt = geo.ned_to_geodetic(v.home_ned_m)
    return mavlink.MAVLink_home_position_message(
        to_lat_e7(lat),
        to_lon_e7(lon),
        int(alt * 1000.0),
        *v.home_ned_m,
        [1.0, 0.0, 0.0, 0.0],
        0.0,
        0.0,
        0.0,
        int(v.t_s * 1e6),
    )


def build_mission_current(v: TelemetryView) -> Any:
    return mavlink.MAVLink_mission_current_message(max(v.mission_seq, 0), v.mission_total, v.mission_state, 0)


def build_autopilot_version(v: TelemetryView) -> Any:
    return mavlink.MAVLink_autopilot_version_message(
        CAPABILITIES, FLIGHT_SW_VERSION, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, v.sysid, [0] * 18
    )


Builder = Callable[[TelemetryView, GeodeticCache], list[Any]]


def _one(fn: Callable[[TelemetryView], Any]) -> Builder:
    return lambda v, _geo: [fn(v)]


def _geo(fn: Callable[[TelemetryView, GeodeticCache], Any]) -> Builder:
    return lambda v, geo: [fn(v, geo)]


# message id -> (builder, default interval in simulated seconds; 0 = only on request)
MESSAGES: dict[int, tuple[Builder, float]] = {
    mavlink.MAVLINK_MSG_ID_HEARTBEAT: (_one(build_heartbeat), 1.0),
    mavlink.MAVLINK_MSG_ID_SYS_STATUS: (_one(build_sys_status), 1.0),
    mavlink.MAVLINK_MSG_ID_BATTERY_STATUS: (lambda v, _geo: build_battery_status(v), 1.0),
    mavlink.MAVLINK_MSG_ID_ATTITUDE: (_one(build_attitude), 0.1),
    mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: (_geo(build_global_position_int), 0.25),
    mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: (_one(build_local_position_ned), 0.25),
    mavlink.MAVLINK_MSG_ID_VFR_HUD: (_geo(build_vfr_hud), 0.25),
    mavlink.MAVLINK_MSG_ID_MISSION_CURRENT: (_one(build_mission_current), 1.0),
    mavlink.MAVLINK_MSG_ID_HOME_POSITION: (_geo(build_home_position), 5.0),
    mavlink.MAVLINK_MSG_ID_GPS_RAW_INT: (_geo(build_gps_raw_int), 1.0),
    mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: (_one(build_extended_sys_state), 1.0),
    mavlink.MAVLINK_MSG_ID_NAV_CONTROLLER_OUTPUT: (_one(build_nav_controller_output), 1.0),
    mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION: (_one(build_autopilot_version), 0.0),
}


# The streams that convert the vehicle's position to WGS84 (see :func:`prefetch_geodetic`).
GEODETIC_STREAMS = (mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, mavlink.MAVLINK_MSG_ID_GPS_RAW_INT)


class StreamSchedule:
    """Which messages are due at a simulated time; intervals settable per message id."""

    def __init__(self) -> None:
        self._interval_s = {mid: interval for mid, (_b, interval) in MESSAGES.items()}
        self._next_s = dict.fromkeys(MESSAGES, 0.0)
        self._first_due_s = 0.0  # no stream is due before this (most steps send nothing)

    def interval_s(self, msg_id: int) -> float:
        """Current interval (0 = not streamed)."""
        return self._interval_s[msg_id]

    def set_interval(self, msg_id: int, interval_us: float, t_s: float) -> bool:
        """Apply SET_MESSAGE_INTERVAL semantics (-1 off, 0 default); False for an unknown id."""
        if msg_id not in MESSAGES:
            return False
        if interval_us < 0:
            self._interval_s[msg_id] = 0.0
        elif interval_us == 0:
            self._interval_s[msg_id] = MESSAGES[msg_id][1]
        else:
            self._interval_s[msg_id] = interval_us / 1e6
        self._next_s[msg_id] = t_s
        self._first_due_s = min(self._first_due_s, t_s)
        return True

    def any_due(self, msg_ids: Sequence[int], t_s: float) -> bool:
        """Whether one of ``msg_ids`` is due at ``t_s`` (the schedule is left as it is)."""
        if t_s < self._first_due_s:
            return False
        return any(self._interval_s[m] > 0.0 and t_s >= self._next_s[m] for m in msg_ids)

    def due(self, t_s: float) -> list[int]:
        """Ids due at ``t_s``; each is rescheduled one interval later (no catch-up bursts)."""
        if t_s < self._first_due_s:
            return []
        out = []
        first = math.inf
        next_s = self._next_s
        for mid, interval in self._interval_s.items():
            if interval > 0.0:
                if t_s >= next_s[mid]:
                    out.append(mid)
                    nxt = next_s[mid] + interval
                    next_s[mid] = nxt if nxt > t_s else t_s + interval
                first = min(first, next_s[mid])
        self._first_due_s = first
        return out
