"""The emulated autopilot: one MAVLink vehicle flying a :class:`FlightModel`.

It answers the command, parameter and mission protocols, streams telemetry, runs the modes
(MANUAL, AUTO, RTL, LOITER, GUIDED with ArduPlane's custom-mode numbers) and acts on the
failsafes of :mod:`.failsafes`:

* GUIDED offboard setpoints older than ``AMPE_FS_OFB_TOUT`` -> AUTO;
* no ground-station heartbeat for ``AMPE_FS_GCS_TOUT`` -> RTL when ``AMPE_FS_GCS_ACT`` = 1;
* propulsion energy below ``AMPE_FS_BATT_RES`` -> RTL (``AMPE_FS_BATT_ENA``);
* leaving the flight-area box (+ ``AMPE_FS_AREA_MRG``) -> RTL (``AMPE_FS_AREA_ENA``).

With ``AMPE_RTL_AUTOLND`` a vehicle in RTL is recovered once over home: it stops where it is,
reports itself on the ground and disarmed, and draws no more energy (a net or deck recovery at
the base, which the X-8 model does not fly). A vehicle done with its mission keeps circling its
last waypoint, ready for the next one.

On a :class:`~sim_bridge.vehicle.links.LinkGroup` (several telemetry links, as the ground
station's long-range radio and the companion's local link) the vehicle answers a request on the
link it came in on and keeps one telemetry schedule per link: ``MAV_CMD_SET_MESSAGE_INTERVAL``
sets the rate of the link it arrived on, as ArduPilot's per-port stream rates do, so a ground
station on a slow satellite link can thin its own streams without starving the companion's.
Spontaneous messages (STATUSTEXT, MISSION_ITEM_REACHED, a change of the current item) go on
every link.

Two clocks: flight, battery, mission progress and telemetry run on simulated time advanced by
:meth:`Vehicle.step`; the link timers (mission transfer retries, heartbeat and setpoint
timeouts) run on ``link_now_s``, the clock the peers on the wire live by (wall time when the
simulation runs faster than real time; the simulated clock in a lock-step run).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Protocol

from pymavlink.dialects.v20 import common as mavlink

from protocol.frames import LocalTangentPlane, from_lat_e7, from_lon_e7, wrap_pi
from protocol.mavlink.modes import PlaneMode, mode_name
from protocol.mission import MissionItem
from sim_bridge.vehicle import telemetry as tm
from sim_bridge.vehicle.failsafes import FailsafeInputs, FailsafeMonitor
from sim_bridge.vehicle.flight import (
    AttitudeHold,
    FlightModel,
    FlightState,
    FlyLine,
    GuidanceCommand,
    Orbit,
    Vec3,
)
from sim_bridge.vehicle.links import LinkGroup
from sim_bridge.vehicle.mission_engine import MissionCallbacks, MissionCommand, MissionEngine
from sim_bridge.vehicle.mission_server import FLOWN_FRAMES, MissionServer, item_params
from sim_bridge.vehicle.params import ParamError, ParamStore

# The ArduPlane modes this autopilot flies (see the package docstring; others are refused), as
# plain ints: each step compares the mode several times, and an enum member lookup costs about
# 1 us on Python 3.11.
_MANUAL, _AUTO, _RTL, _LOITER, _GUIDED = (
    int(m) for m in (PlaneMode.MANUAL, PlaneMode.AUTO, PlaneMode.RTL, PlaneMode.LOITER, PlaneMode.GUIDED)
)
FLOWN_MODES = frozenset({_MANUAL, _AUTO, _RTL, _LOITER, _GUIDED})

_RELATIVE_FRAMES = frozenset(
    {mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT}
)


class Link(Protocol):
    """Where the vehicle's MAVLink goes: a UDP endpoint, or an in-memory pipe in tests."""

    def receive(self) -> list[Any]:
        """Messages received since the last call."""
        ...

    def send(self, msg: Any) -> None:
        """Send one pymavlink message object."""
        ...


@dataclass(frozen=True, kw_only=True)
class AreaBox:
    """The flight-area box, NED metres (min, max) per axis."""

    north_m: tuple[float, float]
    east_m: tuple[float, float]
    down_m: tuple[float, float]

    def contains(self, pos_ned_m: Vec3, margin_m: float) -> bool:
        """Whether ``pos_ned_m`` is inside the box grown by ``margin_m``."""
        n, e, d = pos_ned_m  # checked every step: plain comparisons, no generator
        return (
            self.north_m[0] - margin_m <= n <= self.north_m[1] + margin_m
            and self.east_m[0] - margin_m <= e <= self.east_m[1] + margin_m
            and self.down_m[0] - margin_m <= d <= self.down_m[1] + margin_m
        )


EVENT_LOG_LENGTH = 1000
"""How many recent events :attr:`Vehicle.events` keeps (oldest dropped first)."""


@dataclass(frozen=True, kw_only=True)
class VehicleConfig:
    """Everything a vehicle needs from the scenario and the command line."""

    uav_id: str
    sysid: int
    compid: int = 1
    start_pos_ned_m: Vec3
    start_course_rad: float
    start_airspeed_m_s: float
    battery_propulsion_j: float
    battery_transceiver_j: float
    battery_reserve_01: float = 0.2
    drain_factor: float = 1.0
    area: AreaBox | None = None
    wind_ned_m_s: Vec3 = (0.0, 0.0, 0.0)
    start_mode: int = PlaneMode.LOITER
    param_path: Path | None = None
    param_overrides: dict[str, float] = field(default_factory=dict)


class Vehicle:
    """One emulated autopilot.

    Parameters
    ----------
    config:
        Identity, start state, batteries, area, wind.
    ltp:
        The scenario's local tangent plane (NED <-> WGS84).
    link:
        The MAVLink transport.
    link_now_s:
        The link clock (see the module docstring).
    model:
        The airframe with its inner loops (:class:`~sim_bridge.vehicle.x8.X8Airframe`), already
        at the configured start state; :func:`~sim_bridge.vehicle.factory.vehicle_model` builds it.
    """

    def __init__(
        self,
        config: VehicleConfig,
        *,
        ltp: LocalTangentPlane,
        link: Link,
        link_now_s: Callable[[], float],
        model: FlightModel,
    ) -> None:
        self.config = config
        self._ltp = ltp
        self._link = link
        self._link_now_s = link_now_s
        self._model = model
        self.params = ParamStore(
            path=config.param_path,
            overrides={"AMPE_FS_BATT_RES": config.battery_reserve_01, **config.param_overrides},
        )
        self._t_s = 0.0
        # Home: below the start point at the plane's datum (sea level), so relative altitude
        # is height above the sea and RTL returns over the launch point.
        self.home_ned_m: Vec3 = (config.start_pos_ned_m[0], config.start_pos_ned_m[1], 0.0)
        self._group = link if isinstance(link, LinkGroup) else None
        # One telemetry schedule per link (channel); a lone link is channel 0.
        self._streams = [tm.StreamSchedule() for _ in range(self._group.channels if self._group else 1)]
        self._reply_channel: int | None = None  # the link the message being handled came in on
        self._geodetic = tm.GeodeticCache(ltp)
        self._engine = MissionEngine(
            MissionCallbacks(
                start=self._cmd_start,
                verify=self._cmd_verify,
                reached=self._on_reached,
                current_changed=self._on_current_changed,
                complete=self._on_complete,
            )
        )
        self.mission = MissionServer(
            send=self._send,
            now_s=link_now_s,
            params=self.params,
            on_mission_changed=self._on_mission_changed,
            on_set_current=self._engine.set_current,
            current_seq=lambda: self._engine.current_index,
        )
        self.mode: int = _MANUAL  # the custom-mode number (PlaneMode)
        self._airspeed_cmd_m_s = self.params.get("AMPE_ARSPD_CRUIS")
        self._auto_cmd: GuidanceCommand | None = None
        self._auto_origin_ned_m: Vec3 = config.start_pos_ned_m
        self._loiter_progress: dict[str, float] = {}
        self._hold_ned_m: Vec3 = config.start_pos_ned_m
        self._guided_cmd: GuidanceCommand | None = None
        area = config.area
        self._failsafe = FailsafeMonitor(self.params, None if area is None else area.contains)
        self._mission_started = False
        self.propulsion_used_j = 0.0
        self.transceiver_used_j = 0.0
        self.landed = False  # recovered at home (AMPE_RTL_AUTOLND): it flies no more
        self.reached_log: list[tuple[int, float]] = []  # (seq, sim time) of every MISSION_ITEM_REACHED
        # (sim time, text) of mode changes, failsafes and refusals; bounded so that a flood of
        # refused requests on a link cannot grow the vehicle without limit.
        self.events: deque[tuple[float, str]] = deque(maxlen=EVENT_LOG_LENGTH)
        self._set_mode(config.start_mode, "start")

    # -- public state ---------------------------------------------------------------------------

    @property
    def link(self) -> Link:
        """The MAVLink transport given at construction."""
        return self._link

    @property
    def t_s(self) -> float:
        """Simulated time, s."""
        return self._t_s

    @property
    def state(self) -> FlightState:
        """The airframe state after the last step."""
        return self._model.state

    @property
    def mission_current(self) -> int:
        """The mission engine's current item."""
        return self._engine.current_index

    @property
    def propulsion_remaining_01(self) -> float:
        """Propulsion energy left, fraction of capacity."""
        return 1.0 - self.propulsion_used_j / self.config.battery_propulsion_j

    def draw_transceiver_j(self, energy_j: float) -> None:
        """Charge a radio transmission to the transceiver battery (the world's radio calls this)."""
        self.transceiver_used_j += energy_j

    # -- stepping -------------------------------------------------------------------------------

    def poll(self) -> None:
        """Handle every message waiting on the link."""
        if self._group is None:
            for msg in self._link.receive():
                self.handle(msg)
            return
        for channel, msg in self._group.receive_tagged():
            self._reply_channel = channel
            try:
                self.handle(msg)
            finally:
                self._reply_channel = None

    def step(self, dt_s: float) -> None:
        """Advance the vehicle ``dt_s`` simulated seconds: fly, verify, failsafes, telemetry."""
        self.advance(dt_s)
        self.send_telemetry()

    def advance(self, dt_s: float) -> None:
        """The first half of :meth:`step`: fly, verify, failsafes, mission timers (no streams)."""
        self._t_s += dt_s
        if not self.landed:
            self._model.step(dt_s, self._guidance())
            self.propulsion_used_j += self._model.state.propulsion_power_w * dt_s * self.config.drain_factor
            if self.mode == _AUTO:
                self._engine.update()
            self._failsafes()
            self._recover_at_home()
        self.mission.tick()

    def _recover_at_home(self) -> None:
        """With ``AMPE_RTL_AUTOLND``: a vehicle over home in RTL is recovered (a net or deck
        landing, not flown): it stops on the spot."""
        if not self.params.get_int("AMPE_RTL_AUTOLND") or self.mode != _RTL:
            return
        reach_m = self.params.get("AMPE_LOIT_RAD") + self.params.get("AMPE_WP_RADIUS")
        if _dist_2d(self._model.state.pos_ned_m, self.home_ned_m) <= reach_m:
            self.landed = True
            self._event("recovered at home: on the ground, disarmed", mavlink.MAV_SEVERITY_INFO)

    def geodetic_request(self) -> tuple[tm.GeodeticCache, Vec3] | None:
        """The position the telemetry due now will convert to WGS84, and the cache it will look in
        (``None``: no position message is due). Lets a host convert several vehicles' positions in
        one call before :meth:`send_telemetry`."""
        if any(streams.any_due(tm.GEODETIC_STREAMS, self._t_s) for streams in self._streams):
            return self._geodetic, self._model.state.pos_ned_m
        return None

    def send_telemetry(self) -> None:
        """The second half of :meth:`step`: send the streams due at the current simulated time."""
        if self._group is None:
            due = self._streams[0].due(self._t_s)
            if due:
                now = self._view()
                for mid in due:
                    for msg in tm.MESSAGES[mid][0](now, self._geodetic):
                        self._link.send(msg)
            return
        view: tm.TelemetryView | None = None
        built: dict[int, list[Any]] = {}  # a message due on several links is built once
        for channel, streams in enumerate(self._streams):
            for mid in streams.due(self._t_s):
                msgs = built.get(mid)
                if msgs is None:
                    view = view or self._view()
                    msgs = built[mid] = tm.MESSAGES[mid][0](view, self._geodetic)
                for msg in msgs:
                    self._group.send_on(channel, msg)

    def _send(self, msg: Any) -> None:
        """An answer: on the link the request came in on (every link outside a request)."""
        if self._group is not None and self._reply_channel is not None:
            self._group.send_on(self._reply_channel, msg)
        else:
            self._link.send(msg)

    def _broadcast(self, msg: Any) -> None:
        """A spontaneous message: on every link."""
        self._link.send(msg)

    @property
    def _request_streams(self) -> tm.StreamSchedule:
        """The telemetry schedule of the link the request being handled came in on."""
        return self._streams[self._reply_channel or 0]

    def _view(self) -> tm.TelemetryView:
        s = self._model.state
        if not self._engine.commands:
            state = mavlink.MISSION_STATE_NO_MISSION
        elif self._engine.complete:
            state = mavlink.MISSION_STATE_COMPLETE
        elif self.mode == _AUTO:
            state = mavlink.MISSION_STATE_ACTIVE
        else:
            state = (
                mavlink.MISSION_STATE_PAUSED if self._mission_started else mavlink.MISSION_STATE_NOT_STARTED
            )
        view = tm.TelemetryView(
            t_s=self._t_s,
            sysid=self.config.sysid,
            mode=self.mode,
            pos_ned_m=s.pos_ned_m,
            vel_ned_m_s=s.vel_ned_m_s,
            roll_rad=s.roll_rad,
            pitch_rad=s.pitch_rad,
            yaw_rad=s.yaw_rad,
            rates_frd_rad_s=s.rates_frd_rad_s,
            airspeed_m_s=s.airspeed_m_s,
            throttle_01=s.throttle_01,
            home_ned_m=self.home_ned_m,
            propulsion_remaining_01=self.propulsion_remaining_01,
            propulsion_used_j=self.propulsion_used_j,
            propulsion_power_w=s.propulsion_power_w,
            transceiver_remaining_01=1.0 - self.transceiver_used_j / self.config.battery_transceiver_j,
            transceiver_used_j=self.transceiver_used_j,
            mission_seq=self._engine.current_index,
            mission_total=len(self._engine.commands),
            mission_state=state,
            nav=self._model.nav,
        )
        if not self.landed:
            return view
        # Recovered: at rest where it came down, on the surface below (home's datum).
        n, e, _ = s.pos_ned_m
        return replace(
            view, pos_ned_m=(n, e, self.home_ned_m[2]), vel_ned_m_s=(0.0, 0.0, 0.0), roll_rad=0.0,
            pitch_rad=0.0, rates_frd_rad_s=(0.0, 0.0, 0.0), airspeed_m_s=0.0, throttle_01=0.0,
            propulsion_power_w=0.0, landed=True,
        )

    # -- guidance per mode ----------------------------------------------------------------------

    def _orbit(self, center_ned_m: Vec3, radius_m: float = 0.0) -> Orbit:
        radius = abs(radius_m) if radius_m else self.params.get("AMPE_LOIT_RAD")
        return Orbit(
            center_ned_m=center_ned_m,
            radius_m=radius,
            clockwise=radius_m >= 0.0,
            airspeed_m_s=self._airspeed_cmd_m_s,
        )

    def _rtl_target(self) -> Vec3:
        return (self.home_ned_m[0], self.home_ned_m[1], self.home_ned_m[2] - self.params.get("AMPE_RTL_ALT"))

    def _guidance(self) -> GuidanceCommand:
        if self.mode == _AUTO:
            return self._auto_cmd or self._orbit(self._hold_ned_m)
        if self.mode == _GUIDED:
            return self._guided_cmd or self._orbit(self._hold_ned_m)
        if self.mode == _RTL:
            return self._orbit(self._rtl_target())
        if self.mode == _LOITER:
            return self._orbit(self._hold_ned_m)
        return AttitudeHold(roll_rad=0.0, pitch_rad=0.0, thrust_01=0.5)

    def _set_mode(self, mode: int, reason: str) -> bool:
        if mode not in FLOWN_MODES:
            return False
        if self.mode == _AUTO and mode != _AUTO:
            self._engine.pause()
        pos = self._model.state.pos_ned_m
        self._hold_ned_m = pos
        if mode == _GUIDED and self.mode != _GUIDED:
            self._guided_cmd = None
            self._failsafe.forget_offboard()
        previous = self.mode
        self.mode = int(mode)
        if mode == _AUTO and previous != _AUTO:
            self._auto_origin_ned_m = pos
            self._mission_started = True
            self._engine.resume()
        if mode != previous:
            self._event(f"mode {mode_name(mode)} ({reason})", mavlink.MAV_SEVERITY_INFO)
        return True

    def _event(self, text: str, severity: int) -> None:
        self.events.append((self._t_s, text))
        self._broadcast(mavlink.MAVLink_statustext_message(severity, text[:50].encode()))

    # -- mission engine callbacks ---------------------------------------------------------------

    def _on_mission_changed(self, items: tuple[MissionItem, ...]) -> None:
        commands = [self._to_command(it) for it in items]
        self._engine.load(commands)
        if self.params.get_int("AMPE_MIS_HOME0") and len(commands) > 1:
            self._engine.set_current(1)  # item 0 is the home position, not a place to fly to
        self._auto_cmd = None
        if self.mode == _AUTO and commands:
            self._auto_origin_ned_m = self._model.state.pos_ned_m
            self._engine.resume()

    def _to_command(self, it: MissionItem) -> MissionCommand:
        target: Vec3 | None = None
        if it.frame in FLOWN_FRAMES and not (it.x_lat_e7 == 0 and it.y_lon_e7 == 0):
            alt_amsl = it.z_m + (
                self._ltp.alt_amsl_m - self.home_ned_m[2] if it.frame in _RELATIVE_FRAMES else 0.0
            )
            target = self._ltp.geodetic_to_ned(from_lat_e7(it.x_lat_e7), from_lon_e7(it.y_lon_e7), alt_amsl)
        p1, p2, p3, p4 = (0.0 if math.isnan(p) else p for p in item_params(it))  # NaN = unset = default
        return MissionCommand(
            index=it.seq, command_id=it.command, params=(p1, p2, p3, p4), target_ned_m=target
        )

    def _cmd_start(self, cmd: MissionCommand) -> None:
        c = cmd.command_id
        if c == mavlink.MAV_CMD_DO_CHANGE_SPEED:
            self._change_speed(cmd.params[1])
            return
        self._loiter_progress = {}
        if c == mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            self._auto_cmd = self._orbit(self._rtl_target())
            return
        target = cmd.target_ned_m or self._model.state.pos_ned_m
        if c in (mavlink.MAV_CMD_NAV_WAYPOINT, mavlink.MAV_CMD_NAV_TAKEOFF):
            self._auto_cmd = FlyLine(
                origin_ned_m=self._auto_origin_ned_m, target_ned_m=target, airspeed_m_s=self._airspeed_cmd_m_s
            )
        else:  # the loiter items: radius in param3 (sign = direction, 0 = AMPE_LOIT_RAD)
            self._auto_cmd = self._orbit(target, cmd.params[2])
        self._auto_origin_ned_m = target

    def _change_speed(self, speed_m_s: float) -> bool:
        if speed_m_s == -2.0:
            self._airspeed_cmd_m_s = self.params.get("AMPE_ARSPD_CRUIS")
        elif speed_m_s > 0.0:
            lo, hi = self.params.get("AMPE_ARSPD_MIN"), self.params.get("AMPE_ARSPD_MAX")
            if not lo <= speed_m_s <= hi:
                return False
            self._airspeed_cmd_m_s = speed_m_s
        # -1 leaves the speed as it is
        if isinstance(self._auto_cmd, FlyLine | Orbit):
            self._auto_cmd = _with_airspeed(self._auto_cmd, self._airspeed_cmd_m_s)
        return True

    def _cmd_verify(self, cmd: MissionCommand) -> bool:
        pos = self._model.state.pos_ned_m
        c = cmd.command_id
        line, orbit = self._auto_cmd, self._auto_cmd  # _cmd_start set the one this item needs
        if c in (mavlink.MAV_CMD_NAV_WAYPOINT, mavlink.MAV_CMD_NAV_TAKEOFF):
            radius = cmd.params[1] or self.params.get("AMPE_WP_RADIUS")
            return isinstance(line, FlyLine) and _reached_or_passed(line, pos, radius)
        if c == mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            return _dist_2d(pos, self._rtl_target()) <= self.params.get("AMPE_LOIT_RAD") + self.params.get(
                "AMPE_WP_RADIUS"
            )
        if c == mavlink.MAV_CMD_NAV_LOITER_UNLIM or not isinstance(orbit, Orbit):
            return False
        dist = _dist_2d(pos, orbit.center_ned_m)
        prog = self._loiter_progress
        if "t0_s" not in prog:
            if dist > orbit.radius_m + self.params.get("AMPE_WP_RADIUS"):
                return False  # the timer and the turn count start on the circle
            prog["t0_s"] = self._t_s
            prog["angle_rad"] = 0.0
            prog["bearing_rad"] = math.atan2(pos[1] - orbit.center_ned_m[1], pos[0] - orbit.center_ned_m[0])
        if c == mavlink.MAV_CMD_NAV_LOITER_TIME:
            return self._t_s - prog["t0_s"] >= cmd.params[0]
        bearing = math.atan2(pos[1] - orbit.center_ned_m[1], pos[0] - orbit.center_ned_m[0])
        prog["angle_rad"] += abs(wrap_pi(bearing - prog["bearing_rad"]))
        prog["bearing_rad"] = bearing
        return prog["angle_rad"] >= 2.0 * math.pi * cmd.params[0]

    def _on_reached(self, seq: int) -> None:
        self.reached_log.append((seq, self._t_s))
        self._broadcast(mavlink.MAVLink_mission_item_reached_message(seq))

    def _on_current_changed(self, seq: int) -> None:
        self._broadcast(tm.build_mission_current(self._view()))

    def _on_complete(self) -> None:
        # Mission done: keep circling the last navigation target (ArduPlane would RTL).
        self._hold_ned_m = self._auto_origin_ned_m
        self._auto_cmd = self._orbit(self._auto_origin_ned_m)

    # -- failsafes ------------------------------------------------------------------------------

    def _failsafes(self) -> None:
        inputs = FailsafeInputs(
            now_s=self._link_now_s(),
            guided=self.mode == _GUIDED,
            propulsion_remaining_01=self.propulsion_remaining_01,
            pos_ned_m=self._model.state.pos_ned_m,
        )
        for action in self._failsafe.check(inputs):
            severity = mavlink.MAV_SEVERITY_CRITICAL if action.critical else mavlink.MAV_SEVERITY_WARNING
            self._event(action.text, severity)
            if action.mode is not None:
                self._set_mode(action.mode, action.name)

    # -- message handling -----------------------------------------------------------------------

    def handle(self, msg: Any) -> None:
        """Process one received message addressed to this vehicle (or broadcast)."""
        target = getattr(msg, "target_system", 0)
        if target not in (0, self.config.sysid):
            return
        kind = msg.get_type()
        if kind == "HEARTBEAT":
            if msg.type == mavlink.MAV_TYPE_GCS:
                self._failsafe.heard_ground_station(self._link_now_s())
            return
        if self.mission.handle(msg):
            return
        handler = _HANDLERS.get(kind)
        if handler is not None:
            try:
                handler(self, msg)
            except (ValueError, OverflowError) as error:  # NaN/inf where a number must be: refuse
                self._event(f"rejected {kind}: {error}", mavlink.MAV_SEVERITY_WARNING)

    def _ack(self, msg: Any, command: int, result: int) -> None:
        self._send(
            mavlink.MAVLink_command_ack_message(
                command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
            )
        )

    def _on_command_long(self, msg: Any) -> None:
        params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
        self._answer(msg, params, mavlink.MAV_FRAME_GLOBAL)

    def _on_command_int(self, msg: Any) -> None:
        params = (
            msg.param1,
            msg.param2,
            msg.param3,
            msg.param4,
            from_lat_e7(msg.x),
            from_lon_e7(msg.y),
            msg.z,
        )
        self._answer(msg, params, msg.frame)

    def _answer(self, msg: Any, params: tuple[float, ...], frame: int) -> None:
        """Run a command, ACK it, then send what it asked for (the order the spec gives)."""
        replies: list[Any] = []
        try:
            result = self._command(msg.command, params, frame, replies)
        except (ValueError, OverflowError):  # a NaN or an infinity where an integer is meant
            result, replies = mavlink.MAV_RESULT_DENIED, []
        self._ack(msg, msg.command, result)
        for reply in replies:
            self._send(reply)

    def _command(self, command: int, p: tuple[float, ...], frame: int, replies: list[Any]) -> int:
        """Execute a COMMAND_LONG / COMMAND_INT; returns the MAV_RESULT and appends to ``replies``
        the messages to send after the ACK. ``p[4:6]`` are degrees."""
        ok, denied = mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_RESULT_DENIED
        if command == mavlink.MAV_CMD_DO_SET_MODE:
            if not int(p[0]) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                return denied
            return ok if self._set_mode(int(p[1]), "command") else denied
        if command == mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            return ok if self._set_mode(_RTL, "command") else denied
        if command == mavlink.MAV_CMD_NAV_LOITER_UNLIM:
            return ok if self._set_mode(_LOITER, "command") else denied
        if command == mavlink.MAV_CMD_MISSION_START:
            if not self._engine.commands:
                return denied
            if p[0] > 0 and not self._engine.set_current(int(p[0])):
                return denied
            self._set_mode(_AUTO, "mission start")
            return ok
        if command == mavlink.MAV_CMD_DO_SET_MISSION_CURRENT:
            seq = int(p[0])
            if seq == -1 or not self._engine.set_current(seq):
                return denied
            self._send(tm.build_mission_current(self._view()))
            return ok
        if command == mavlink.MAV_CMD_DO_CHANGE_SPEED:
            return ok if self._change_speed(p[1]) else denied
        if command == mavlink.MAV_CMD_DO_REPOSITION:
            if not math.isfinite(p[4]) or not math.isfinite(p[5]):
                return denied
            if self.mode != _GUIDED:
                if not int(p[1]) & mavlink.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE:
                    return denied
                self._set_mode(_GUIDED, "reposition")
            if p[0] > 0:
                self._change_speed(p[0])
            alt = p[6] if math.isfinite(p[6]) else self._ltp.alt_amsl_m - self._model.state.pos_ned_m[2]
            self._guided_cmd = self._orbit(
                self._geo_to_ned(p[4], p[5], alt, frame), p[2] if math.isfinite(p[2]) else 0.0
            )
            return ok
        if command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            return ok if p[0] == 1.0 else denied  # airborne from the start: always armed
        if command == mavlink.MAV_CMD_REQUEST_MESSAGE:
            mid = int(p[0])
            if mid not in tm.MESSAGES:
                return mavlink.MAV_RESULT_UNSUPPORTED
            replies.extend(tm.MESSAGES[mid][0](self._view(), self._geodetic))
            return ok
        if command == mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            replies.append(tm.build_autopilot_version(self._view()))
            return ok
        if command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            return (
                ok
                if self._request_streams.set_interval(int(p[0]), p[1], self._t_s)
                else mavlink.MAV_RESULT_UNSUPPORTED
            )
        if command == mavlink.MAV_CMD_GET_MESSAGE_INTERVAL:
            mid = int(p[0])
            if mid not in tm.MESSAGES:
                return mavlink.MAV_RESULT_UNSUPPORTED
            interval = self._request_streams.interval_s(mid)
            replies.append(
                mavlink.MAVLink_message_interval_message(mid, int(interval * 1e6) if interval else -1)
            )
            return ok
        return mavlink.MAV_RESULT_UNSUPPORTED

    def _geo_to_ned(self, lat_deg: float, lon_deg: float, alt_m: float, frame: int) -> Vec3:
        alt_amsl = alt_m + (self._ltp.alt_amsl_m - self.home_ned_m[2] if frame in _RELATIVE_FRAMES else 0.0)
        return self._ltp.geodetic_to_ned(lat_deg, lon_deg, alt_amsl)

    def _on_set_mode(self, msg: Any) -> None:
        ok = bool(msg.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED) and self._set_mode(
            msg.custom_mode, "set_mode"
        )
        self._ack(
            msg,
            mavlink.MAVLINK_MSG_ID_SET_MODE,
            mavlink.MAV_RESULT_ACCEPTED if ok else mavlink.MAV_RESULT_DENIED,
        )

    def _on_set_attitude_target(self, msg: Any) -> None:
        if self.mode != _GUIDED:
            return
        w, x, y, z = msg.q
        if not all(math.isfinite(c) for c in (w, x, y, z, msg.thrust)):
            raise ValueError("non-finite attitude quaternion or thrust")
        roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
        pitch = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
        ignore_thrust = bool(msg.type_mask & mavlink.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE)
        thrust = 0.5 if ignore_thrust else max(0.0, min(1.0, msg.thrust))
        self._guided_cmd = AttitudeHold(roll_rad=roll, pitch_rad=pitch, thrust_01=thrust)
        self._failsafe.offboard_setpoint(self._link_now_s())

    def _on_set_position_target_global_int(self, msg: Any) -> None:
        if self.mode != _GUIDED:
            return
        if msg.type_mask & 0b111 == 0b111:
            return  # no position in it: velocity/acceleration targets are not supported
        if not math.isfinite(msg.alt):
            raise ValueError("non-finite altitude")
        target = self._geo_to_ned(
            from_lat_e7(msg.lat_int), from_lon_e7(msg.lon_int), msg.alt, msg.coordinate_frame
        )
        self._guided_cmd = self._orbit(target)
        self._failsafe.offboard_setpoint(self._link_now_s())

    def _param_value(self, name: str) -> Any:
        spec = self.params.spec(name)
        return mavlink.MAVLink_param_value_message(
            name.encode(),
            self.params.get(name),
            spec.mav_type,
            len(self.params.names),
            self.params.index_of(name),
        )

    def _on_param_request_list(self, msg: Any) -> None:
        for name in self.params.names:
            self._send(self._param_value(name))

    def _on_param_request_read(self, msg: Any) -> None:
        name = _param_name(msg.param_id)
        if msg.param_index >= 0:
            if msg.param_index >= len(self.params.names):
                return
            name = self.params.names[msg.param_index]
        if self.params.index_of(name) >= 0:
            self._send(self._param_value(name))

    def _on_param_set(self, msg: Any) -> None:
        name = _param_name(msg.param_id)
        if self.params.index_of(name) < 0:
            self._event(f"param: unknown {name}", mavlink.MAV_SEVERITY_WARNING)
            return
        try:
            self.params.set(name, msg.param_value, mav_type=msg.param_type)
        except ParamError as error:
            self._event(f"param: {error}", mavlink.MAV_SEVERITY_WARNING)
        self._send(self._param_value(name))  # the value now held, changed or not


def _param_name(param_id: Any) -> str:
    raw = param_id.decode(errors="replace") if isinstance(param_id, bytes) else str(param_id)
    return raw.split("\x00", 1)[0]


def _dist_2d(a: Vec3, b: Vec3) -> float:
    return math.hypot(a[0] - b[0], a[1] - b[1])


def _reached_or_passed(line: FlyLine, pos_ned_m: Vec3, radius_m: float) -> bool:
    """Inside the acceptance radius, or past the line through the target square to the track."""
    if _dist_2d(pos_ned_m, line.target_ned_m) <= radius_m:
        return True
    dn = line.target_ned_m[0] - line.origin_ned_m[0]
    de = line.target_ned_m[1] - line.origin_ned_m[1]
    length = math.hypot(dn, de)
    if length < 1.0:
        return False
    along = ((pos_ned_m[0] - line.origin_ned_m[0]) * dn + (pos_ned_m[1] - line.origin_ned_m[1]) * de) / length
    return along >= length


def _with_airspeed(cmd: FlyLine | Orbit, airspeed_m_s: float) -> GuidanceCommand:
    if isinstance(cmd, FlyLine):
        return FlyLine(
            origin_ned_m=cmd.origin_ned_m, target_ned_m=cmd.target_ned_m, airspeed_m_s=airspeed_m_s
        )
    return Orbit(
        center_ned_m=cmd.center_ned_m,
        radius_m=cmd.radius_m,
        clockwise=cmd.clockwise,
        airspeed_m_s=airspeed_m_s,
    )


_HANDLERS: dict[str, Callable[[Vehicle, Any], None]] = {
    "COMMAND_LONG": Vehicle._on_command_long,
    "COMMAND_INT": Vehicle._on_command_int,
    "SET_MODE": Vehicle._on_set_mode,
    "SET_ATTITUDE_TARGET": Vehicle._on_set_attitude_target,
    "SET_POSITION_TARGET_GLOBAL_INT": Vehicle._on_set_position_target_global_int,
    "PARAM_REQUEST_LIST": Vehicle._on_param_request_list,
    "PARAM_REQUEST_READ": Vehicle._on_param_request_read,
    "PARAM_SET": Vehicle._on_param_set,
}
