"""The companion daemon's reactors in one agent on a ManualClock, with in-memory MAVLink and bus.

* plan goals in -> NMPC ``Control`` goals at the NMPC's rate and SET_ATTITUDE_TARGET at every
  agent tick once the autopilot is in GUIDED (the real guidance NMPC, interpreted);
* an NMPC that keeps failing -> ``Release`` and a mode command back to AUTO;
* a battery that cannot finish the plan -> a resource report to the ground station (and none
  when it can);
* plan intake against the emulated autopilot: a compact plan (chunks) uploaded, verified and
  timed; a summary whose CRC the autopilot's mission does not match refused with a report;
* custody over the radio: a node's message is stored and acknowledged, offered to the base and
  deleted only after the base acknowledges; a full buffer refuses new data with a report and
  keeps what it holds; a restarted reactor comes back with its buffer from the state directory.
"""

from __future__ import annotations

import math
from collections import deque
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np
import pytest

from companion.daemon.data import CUSTODY_ADAPTER, DataReactor, DataSettings, RadioNode, message_name
from companion.daemon.mpc import MpcReactor, MpcSettings
from companion.daemon.navigator import NavigatorReactor
from companion.daemon.plan_model import PLAN_ADAPTER, PlanWaypoint, TimedPlan, plan_observation_params
from companion.daemon.plan_reactor import PlanReactor
from companion.daemon.ports import AutopilotLink
from companion.daemon.resources import NodeData, ResourceReactor, ResourceSettings
from companion.daemon.state_store import JsonRecord
from companion.daemon.telemetry import TelemetryFold
from companion.daemon.timelines import (
    CONTROL,
    DATA,
    P_CONTROL,
    P_PLAN,
    P_STATE,
    PLAN,
    STATE,
    VehicleState,
    observation,
)
from companion.nmpc.codegen import CodegenSettings
from companion.nmpc.controller import NmpcController
from companion.nmpc.factory import guidance_controller
from companion.nmpc.formulations import GuidanceSettings
from companion.nmpc.reference import Reference
from companion.nmpc.rti import RtiSettings
from companion.nmpc.types import LOGGED_STATES, AircraftState, AttitudeSetpoint
from protocol.bus import InMemoryBus
from protocol.clock import ManualClock
from protocol.codec import Codec, RadioFrame
from protocol.flight_log import Channel, read_flight_log
from protocol.frames import LocalTangentPlane, to_lat_e7, to_lon_e7
from protocol.keys import radio_tx_key
from protocol.mavlink import ampe_dialect
from protocol.mavlink.messages import CustodyEvent, custody_report_message, data_message_id
from protocol.mavlink.modes import PlaneMode, heartbeat_base_mode
from protocol.plan import UavPlan
from protocol.trex import Agent, Reactor, Token

LTP = LocalTangentPlane(63.4305, 10.3951, 0.0)
DT_S = 0.1  # NMPC step
TICKS = 4  # agent ticks per NMPC step: 40 Hz
PERIOD_S = DT_S / TICKS
FRAMES = Codec(RadioFrame)


class FakeAutopilot:
    """An in-memory autopilot: flies north at 18 m/s, streams telemetry, obeys mode commands;
    armed (airborne) until ``armed`` is cleared (recovered)."""

    def __init__(self, mode: int = PlaneMode.AUTO) -> None:
        self.dialect: ModuleType = ampe_dialect()
        self.mav: Any = self.dialect.MAVLink(None, srcSystem=1, srcComponent=191)  # the companion's side
        self._own = self.dialect.MAVLink(None, srcSystem=1, srcComponent=1)
        self._parser = self.dialect.MAVLink(None)
        self._inbox: deque[Any] = deque()
        self.sent: list[Any] = []
        self.mode = mode
        self.armed = True
        self.pos_ned_m = (0.0, 0.0, -100.0)
        self.mode_commands: list[int] = []

    # MavPort, companion side
    def send(self, msg: Any) -> bytes:
        data = bytes(msg.pack(self.mav))
        self.sent.append(msg)
        if msg.get_type() == "COMMAND_LONG" and msg.command == 176:
            self.mode_commands.append(int(msg.param2))
            self.mode = int(msg.param2)
        return data

    def recv(self, timeout_s: float) -> Any | None:
        return self._inbox.popleft() if self._inbox else None

    # the autopilot's own stream
    def _emit(self, msg: Any) -> None:
        parsed = self._parser.parse_buffer(bytes(msg.pack(self._own)))
        self._inbox.extend(parsed or [])

    def step(self, t_s: float) -> None:
        self.pos_ned_m = (18.0 * t_s, 0.0, -100.0)
        lat, lon, alt = LTP.ned_to_geodetic(self.pos_ned_m)
        ms = int(t_s * 1000)
        base_mode = heartbeat_base_mode(self.mode, armed=self.armed)
        self._emit(self._own.heartbeat_encode(1, 3, base_mode, self.mode, 4))
        self._emit(self._own.attitude_encode(ms, 0.0, 0.05, 0.0, 0.0, 0.0, 0.0))
        self._emit(self._own.global_position_int_encode(ms, to_lat_e7(lat), to_lon_e7(lon), int(alt * 1000),
                                                        int(alt * 1000), 1800, 0, 0, 0))
        self._emit(self._own.vfr_hud_encode(18.0, 18.0, 0, 40, alt, 0.0))

    def count(self, kind: str) -> int:
        return sum(1 for m in self.sent if m.get_type() == kind)


class FixedIntake:
    """A plan intake that hands over one plan at the first tick (the MAVLink one is tested over UDP)."""

    def __init__(self, plan: TimedPlan) -> None:
        self._plan: TimedPlan | None = plan
        self.status = "fixed"

    def tick(self, now_s: float, pos_ned_m: object) -> TimedPlan | None:
        plan, self._plan = self._plan, None
        return plan

    def reverify(self, plan: TimedPlan, now_s: float) -> None:
        self._plan = plan


class FlakyController:
    """The real NMPC for ``good_steps`` feedbacks, then every feedback fails (a diverged solver)."""

    def __init__(self, inner: NmpcController, good_steps: int) -> None:
        self.inner = inner
        self.good_steps = good_steps

    def set_reference(self, plan: UavPlan, t_s: float, state: AircraftState) -> None:
        self.inner.set_reference(plan, t_s, state)

    def prepare(self, t_s: float) -> None:
        self.inner.prepare(t_s)

    @property
    def reference(self) -> Reference | None:
        return self.inner.reference

    @property
    def name(self) -> str:
        return self.inner.name

    @property
    def log_channels(self) -> tuple[tuple[Channel, ...], tuple[Channel, ...]]:
        return self.inner.log_channels

    def feedback(self, t_s: float, state: AircraftState) -> AttitudeSetpoint:
        self.good_steps -= 1
        if self.good_steps < 0:
            raise FloatingPointError("QP diverged")
        return self.inner.feedback(t_s, state)


def straight_plan(plan_id: int = 3) -> TimedPlan:
    """North along E = 0 at 18 m/s: waypoints at 900 m and 1800 m (mission items 1 and 2)."""
    return TimedPlan(plan_id=plan_id, mission_crc32=0x1234, item_count=3, start_s=0.0,
                     start_pos_ned_m=(0.0, 0.0, -100.0),
                     waypoints=(PlanWaypoint(seq=1, pos_ned_m=(900.0, 0.0, -100.0), arrival_s=50.0),
                                PlanWaypoint(seq=2, pos_ned_m=(1800.0, 0.0, -100.0), arrival_s=100.0)))


def guidance(tmp_path: Path) -> NmpcController:
    return guidance_controller(GuidanceSettings(horizon=10, dt_s=DT_S),
                               RtiSettings(codegen=CodegenSettings(enabled=False, cache_dir=tmp_path),
                                           feedback_deadline_s=10.0))


def flight_agent(autopilot: FakeAutopilot, make_controller: Any, clock: ManualClock,
                 flight_log: Path | None = None, *, plan: TimedPlan | None = None,
                 waypoint_served: Any = None) -> tuple[Agent, NavigatorReactor, MpcReactor]:
    link = AutopilotLink(autopilot, system_id=1)
    nav = NavigatorReactor(link, TelemetryFold(LTP, autopilot_sysid=1))
    mpc = MpcReactor("uav1", make_controller, MpcSettings(ticks_per_step=TICKS, dt_s=DT_S, max_failures=3),
                     flight_log_path=flight_log, waypoint_served=waypoint_served)
    planner = PlanReactor(FixedIntake(plan or straight_plan()), None)
    agent = Agent("uav1", clock, period_s=PERIOD_S, reactors=[nav, planner, mpc], start_s=0.0,
                  deliberation_wait_s=None)
    return agent, nav, mpc


def fly(agent: Agent, autopilot: FakeAutopilot, clock: ManualClock, ticks: int) -> None:
    for _ in range(ticks):
        t_s = agent.time_of(agent.tick)
        clock.sleep_until(t_s)
        autopilot.step(t_s)
        agent.step()


def test_plan_goals_give_nmpc_setpoints_at_the_nmpc_rate_and_attitude_targets_every_tick(
    tmp_path: Path,
) -> None:
    clock = ManualClock()
    autopilot = FakeAutopilot(mode=PlaneMode.AUTO)
    agent, _nav, mpc = flight_agent(autopilot, lambda: guidance(tmp_path), clock)
    with agent:
        fly(agent, autopilot, clock, 10 * TICKS)
        assert autopilot.mode_commands[:1] == [PlaneMode.GUIDED]  # taken from AUTO once the plan flies
        assert autopilot.mode == PlaneMode.GUIDED
        sent_before = autopilot.count("SET_ATTITUDE_TARGET")
        steps_before = mpc.stats.steps
        fly(agent, autopilot, clock, 20 * TICKS)
    # One NMPC step per NMPC dt; one setpoint per agent tick (40 Hz >= 20 Hz).
    assert mpc.stats.steps - steps_before == 20
    assert autopilot.count("SET_ATTITUDE_TARGET") - sent_before == 20 * TICKS
    assert mpc.stats.failures == 0 and len(mpc.stats.prepare_wall_s) >= 20
    last = [m for m in autopilot.sent if m.get_type() == "SET_ATTITUDE_TARGET"][-1]
    assert last.target_system == 1 and last.target_component == 1
    w, x, y, z = last.q
    assert abs(math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))) < 0.3  # heading north
    assert 0.0 < last.thrust <= 1.0
    # The plan heads for mission item 1: the autopilot's current item is set to it.
    current = [m for m in autopilot.sent if m.get_type() == "COMMAND_LONG" and m.command == 224]
    assert current and current[0].param1 == 1.0
    assert any(m.get_type() == "HEARTBEAT" and m.type == 18 for m in autopilot.sent)  # ONBOARD_CONTROLLER
    applied = agent.timeline(CONTROL).current
    assert applied is not None and applied.predicate == P_CONTROL
    assert applied.params["mode"] == PlaneMode.GUIDED


def dog_leg_plan() -> TimedPlan:
    """North at about 19 m/s, via a waypoint 300 m east of the straight line (item 1) at 50 s."""
    return TimedPlan(plan_id=4, mission_crc32=0x1234, item_count=3, start_s=0.0,
                     start_pos_ned_m=(0.0, 0.0, -100.0),
                     waypoints=(PlanWaypoint(seq=1, pos_ned_m=(900.0, 300.0, -100.0), arrival_s=50.0,
                                             hold_s=4.0),
                                PlanWaypoint(seq=2, pos_ned_m=(1800.0, 0.0, -100.0), arrival_s=100.0)))


@pytest.mark.parametrize("served", [False, True])
def test_a_waypoint_whose_node_data_is_taken_is_not_flown(tmp_path: Path, served: bool) -> None:
    """A plan that still visits a node whose data the UAV has taken (it was made before the
    collection): the NMPC's reference leaves that waypoint and its hold out and goes straight
    to the next waypoint, at its planned time; the last waypoint is flown even when it, too, is
    said to be served. Without the collection the reference passes the waypoint."""
    clock = ManualClock()
    autopilot = FakeAutopilot(mode=PlaneMode.AUTO)
    asked: list[tuple[float, float]] = []

    def waypoint_served(pos_ned_m: tuple[float, float, float], arrival_s: float) -> bool:
        asked.append((pos_ned_m[1], arrival_s))
        return served

    agent, _nav, mpc = flight_agent(autopilot, lambda: guidance(tmp_path), clock, plan=dog_leg_plan(),
                                    waypoint_served=waypoint_served)
    with agent:
        fly(agent, autopilot, clock, 4 * TICKS)
        reference = mpc.reference
        assert reference is not None
        pos, _vel = reference.sample(np.array([50.0]))
    assert asked == [(300.0, 50.0)]  # the last waypoint is not even asked about
    legs = [tk for tk in mpc.reference_plan(1.0).tokens if tk.predicate.value == "Going"]
    if served:
        assert [(tk.start_s, tk.end_s, tk.to_ned_m) for tk in legs] == [(0.0, 100.0, (1800.0, 0.0, -100.0))]
        assert abs(pos[0, 1]) < 1.0 and abs(pos[0, 0] - 900.0) < 1.0  # halfway along the straight line
    else:
        assert [tk.end_s for tk in legs] == [50.0, 100.0]
        assert abs(pos[0, 1] - 300.0) < 1.0  # over the waypoint


def test_the_flight_log_has_a_row_per_nmpc_step_with_the_inputs_applied_within_their_bounds(
    tmp_path: Path,
) -> None:
    """The guidance NMPC flying the straight plan: one log row per good step, in the header's
    channel order (roll, flight-path and airspeed commands with the formulation's hard bounds and
    trim), states from the telemetry it fed back on; a step that failed is not logged."""
    clock = ManualClock()
    autopilot = FakeAutopilot(mode=PlaneMode.AUTO)
    flaky = FlakyController(guidance(tmp_path), good_steps=12)
    path = tmp_path / "log" / "uav1.jsonl"
    agent, _nav, mpc = flight_agent(autopilot, lambda: flaky, clock, flight_log=path)
    with agent:
        fly(agent, autopilot, clock, 14 * TICKS)  # twelve good steps, then failures
    log = read_flight_log(path)
    assert (log.uav_id, log.formulation, log.dt_s) == ("uav1", "guidance", DT_S)
    assert [c.name for c in log.inputs] == ["roll_cmd_rad", "flight_path_cmd_rad", "airspeed_cmd_m_s"]
    assert [c.name for c in log.states] == list(LOGGED_STATES)
    settings = GuidanceSettings()
    assert log.inputs[0].hi == pytest.approx(settings.roll_max_rad)
    assert log.inputs[2].trim == settings.cruise_airspeed_m_s
    assert mpc.stats.failures > 0 and log.t_s.size == 12 == mpc.stats.steps
    assert np.allclose(np.diff(log.t_s), DT_S)
    lo = np.array([c.lo for c in log.inputs])
    hi = np.array([c.hi for c in log.inputs])
    assert np.all(log.input_values >= lo - 1e-9) and np.all(log.input_values <= hi + 1e-9)
    assert np.all(np.abs(log.state_values[:, 3] - 100.0) < 5.0)  # the fake autopilot holds 100 m
    # The fake autopilot flies the NMPC's commands along the plan: close to the reference, on time.
    assert np.all(log.state_values[:, 4] < 30.0) and np.all(np.abs(log.state_values[:, 5]) < 2.0)
    assert np.all(log.feedback_ms > 0.0) and np.isfinite(log.prepare_ms[1:]).all()


def test_a_flight_log_that_cannot_be_written_does_not_stop_the_nmpc(tmp_path: Path) -> None:
    """The log's folder cannot be made (a file is in the way, as a full disk refuses a write):
    the NMPC flies on, every step good, with nothing logged."""
    (tmp_path / "not_a_dir").write_text("")
    clock = ManualClock()
    autopilot = FakeAutopilot(mode=PlaneMode.AUTO)
    agent, _nav, mpc = flight_agent(autopilot, lambda: guidance(tmp_path), clock,
                                    flight_log=tmp_path / "not_a_dir" / "uav1.jsonl")
    with agent:
        fly(agent, autopilot, clock, 10 * TICKS)
    assert mpc.stats.steps >= 8 and mpc.stats.failures == 0 and mpc.healthy
    assert autopilot.mode == PlaneMode.GUIDED


def test_a_disarmed_vehicle_is_not_flown(tmp_path: Path) -> None:
    """The vehicle is recovered (its heartbeat says disarmed) mid-plan: the companion lets go
    and runs no more NMPC steps on it."""
    clock = ManualClock()
    autopilot = FakeAutopilot(mode=PlaneMode.AUTO)
    agent, nav, mpc = flight_agent(autopilot, lambda: guidance(tmp_path), clock)
    with agent:
        fly(agent, autopilot, clock, 6 * TICKS)
        assert autopilot.mode == PlaneMode.GUIDED and mpc.stats.steps > 0
        autopilot.armed = False
        fly(agent, autopilot, clock, 2 * TICKS)
        steps = mpc.stats.steps
        fly(agent, autopilot, clock, 6 * TICKS)
    assert nav.release_reason == "vehicle disarmed"
    assert mpc.stats.steps == steps


def test_a_failing_nmpc_hands_the_vehicle_back_to_auto(tmp_path: Path) -> None:
    clock = ManualClock()
    autopilot = FakeAutopilot(mode=PlaneMode.AUTO)
    flaky = FlakyController(guidance(tmp_path), good_steps=6)
    agent, nav, mpc = flight_agent(autopilot, lambda: flaky, clock)
    with agent:
        fly(agent, autopilot, clock, 8 * TICKS)  # no telemetry yet at tick 0; six good steps; a failure
        assert autopilot.mode_commands == [PlaneMode.GUIDED] and autopilot.mode == PlaneMode.GUIDED
        assert mpc.healthy and mpc.stats.failures == 1
        setpoints = autopilot.count("SET_ATTITUDE_TARGET")
        fly(agent, autopilot, clock, 2 * TICKS)  # three failures in a row: unhealthy
        fly(agent, autopilot, clock, 4 * TICKS)
    assert not mpc.healthy
    assert autopilot.mode_commands == [PlaneMode.GUIDED, PlaneMode.AUTO]
    assert autopilot.mode == PlaneMode.AUTO and nav.release_reason == "nmpc unhealthy"
    # Setpoints continued (the last good one) until the release, then stopped.
    assert setpoints < autopilot.count("SET_ATTITUDE_TARGET") <= setpoints + 3 * TICKS


class Source(Reactor):
    """Posts given observations on timelines it owns (stands in for navigator, planner, data)."""

    def __init__(self, timelines: tuple[str, ...]) -> None:
        super().__init__("source", internal_timelines=timelines)
        self.pending: list[Token] = []

    def synchronize(self, tick: int) -> None:
        for token in self.pending:
            self.post_observation(token)
        self.pending = []


def vehicle_state(t_s: float, used_j: float) -> VehicleState:
    return VehicleState(t_s=t_s, pos_ned_m=(0.0, 0.0, -100.0), vel_ned_m_s=(18.0, 0.0, 0.0), roll_rad=0.0,
                        pitch_rad=0.0, yaw_rad=0.0, rates_frd_rad_s=(0.0, 0.0, 0.0), airspeed_m_s=18.0,
                        propulsion_used_j=used_j, transceiver_used_j=0.0, mode=PlaneMode.GUIDED,
                        mission_seq=1, mission_total=3)


@pytest.mark.parametrize(("used_j", "expect_report"), [(315.0e3, True), (300.0e3, False)])
def test_resource_report_when_the_battery_cannot_finish_the_plan(used_j: float, expect_report: bool) -> None:
    # 1800 m at 5 J/m x 1.1 needs 9.9 kJ; 400 kJ with a 20 % reserve leaves 320 kJ minus what is used.
    settings = ResourceSettings(propulsion_capacity_j=400.0e3, reserve_01=0.2, propulsion_j_per_m=5.0,
                                buffer_capacity_bits=100.0e6, r_con_m=200.0)
    reports: list[tuple[str, int]] = []
    source = Source((STATE, PLAN, DATA))
    resources = ResourceReactor(settings, lambda text, sev: reports.append((text, sev)), uav_id="uav1")
    clock = ManualClock()
    plan = straight_plan()
    with Agent("uav1", clock, period_s=0.5, reactors=[source, resources], start_s=0.0) as agent:
        source.pending = [observation(PLAN, P_PLAN, 0.0, **plan_observation_params(plan)),
                          vehicle_state(0.0, used_j).to_token()]
        agent.step()
        for _ in range(4):
            source.pending = [vehicle_state(agent.time_of(agent.tick), used_j).to_token()]
            agent.step()
    assert resources.last is not None
    assert resources.last.energy_needed_j == pytest.approx(1800.0 * 5.0 * 1.1, rel=0.02)
    assert resources.last.energy_ok is not expect_report
    if expect_report:
        assert len(reports) == 1  # once per plan and cause, not every check
        text, severity = reports[0]
        assert "energy short" in text and "plan 3" in text and severity == 4
    else:
        assert reports == []


def test_buffer_shortfall_is_reported_for_the_nodes_ahead() -> None:
    settings = ResourceSettings(propulsion_capacity_j=400.0e3, reserve_01=0.2, propulsion_j_per_m=5.0,
                                buffer_capacity_bits=15.0e6, r_con_m=200.0,
                                nodes=(NodeData(node_id="n1", message_id="msg-n1",
                                                pos_ned_m=(900.0, 50.0, -100.0), data_bits=10.0e6),
                                       NodeData(node_id="n2", message_id="msg-n2",
                                                pos_ned_m=(1800.0, 0.0, -100.0), data_bits=10.0e6)))
    reports: list[str] = []
    source = Source((STATE, PLAN, DATA))
    resources = ResourceReactor(settings, lambda text, sev: reports.append(text), uav_id="uav1")
    with Agent("uav1", ManualClock(), period_s=0.5, reactors=[source, resources], start_s=0.0) as agent:
        source.pending = [observation(PLAN, P_PLAN, 0.0, **plan_observation_params(straight_plan())),
                          vehicle_state(0.0, 0.0).to_token()]
        agent.step()  # observations reach the reactor at this tick's dispatch: checked at the next
        agent.step()
    assert resources.last is not None and resources.last.buffer_needed_bits == 20.0e6
    assert reports == ["uav1 plan 3: buffer short 5.0 Mbit"]


class Station:
    """A radio station of the test (a sensor node or the base) answering per a rule."""

    def __init__(self, bus: InMemoryBus, address: str, pos_ned_m: tuple[float, float, float]) -> None:
        self.bus, self.address, self.pos_ned_m = bus, address, pos_ned_m
        self.dialect = ampe_dialect()
        self.mav = self.dialect.MAVLink(None, srcSystem=200, srcComponent=1)
        self.received: list[tuple[RadioFrame, list[Any]]] = []
        self.ack = True
        self.data_bits = 10.0e6
        self.node_index = 0
        self.taken_by: int | None = None  # a node: the system id of the UAV that took its message
        self._seq = 0
        bus.subscribe(radio_tx_key("uav1"), self._on_frame)

    def send(self, report: Any, dest: str = "uav1") -> None:
        self._seq += 1
        self.bus.publish(radio_tx_key(self.address), FRAMES.encode(RadioFrame(
            sender_id=self.address, seq=self._seq, t_s=0.0, pos_ned_m=self.pos_ned_m,
            payload=bytes(report.pack(self.mav)), dest_id=dest)))

    def report(self, event: CustodyEvent, name: str, holder_system_id: int = 200, time_s: float = 0.0) -> Any:
        return custody_report_message(self.dialect, message_id=name, node_index=self.node_index,
                                      holder_system_id=holder_system_id, event=event, bits=self.data_bits,
                                      time_s=time_s)

    def _on_frame(self, key: str, payload: bytes) -> None:
        frame = FRAMES.decode(payload, key=key)
        if frame.dest_id != self.address:
            return
        msgs = self.dialect.MAVLink(None).parse_buffer(frame.payload) or [] if frame.payload else []
        self.received.append((frame, msgs))
        if not frame.payload and self.address.startswith("n"):  # a poll: hand the node's data over
            if self.taken_by is None:
                self.send(self.report(CustodyEvent.HANDED_OVER, message_name(self.address)))
            else:
                self.send(self.report(CustodyEvent.TAKEN_EARLIER, message_name(self.address),
                                      holder_system_id=self.taken_by, time_s=42.0))
        for m in msgs:
            if m.get_type() == "AMPE_CUSTODY_REPORT" and m.event == CustodyEvent.HANDED_OVER and self.ack:
                self.send(self.report(CustodyEvent.ACKNOWLEDGED, message_name(f"n{m.node_index + 1}")))

    def events(self) -> list[int]:
        return [m.event for _f, ms in self.received for m in ms]


class Mover(Reactor):
    """Owns ``state`` and posts the UAV at a scripted position each tick."""

    def __init__(self) -> None:
        super().__init__("navigator", internal_timelines=(STATE,))
        self.pos_ned_m = (0.0, 0.0, -100.0)

    def synchronize(self, tick: int) -> None:
        t_s = self.time_of(tick)
        state = vehicle_state(t_s, 0.0)
        self.post_observation(observation(STATE, P_STATE, t_s, **{**state.to_token().params,
                                                                   "pos_ned_m": self.pos_ned_m}))


def data_agent(bus: InMemoryBus, tmp_path: Path, capacity_bits: float,
               reports: list[Any]) -> tuple[Agent, Mover, DataReactor]:
    def fixed(pos_ned_m: tuple[float, float, float]) -> Any:
        return lambda _t_s: pos_ned_m

    nodes = [RadioNode(node_id=f"n{k + 1}", index=k, position_at=fixed((1000.0 * (k + 1), 0.0, -100.0)))
             for k in range(2)]
    settings = DataSettings(address="uav1", system_id=1, capacity_bits=capacity_bits, r_con_m=200.0,
                            base_address="base", base_pos_ned_m=(0.0, 0.0, -100.0))
    mover = Mover()
    record = JsonRecord(tmp_path, "custody.json", CUSTODY_ADAPTER)
    data = DataReactor(bus, settings, nodes, record, reports.append)
    return Agent("uav1", ManualClock(), period_s=0.1, reactors=[mover, data], start_s=0.0), mover, data


def run_ticks(agent: Agent, n: int) -> None:
    for _ in range(n):
        agent.step()


def test_custody_a_message_is_deleted_only_after_the_receiver_acknowledges(tmp_path: Path) -> None:
    bus = InMemoryBus()
    node = Station(bus, "n1", (1000.0, 0.0, -100.0))
    base = Station(bus, "base", (0.0, 0.0, -100.0))
    base.ack = False
    reports: list[Any] = []
    agent, mover, data = data_agent(bus, tmp_path, 100.0e6, reports)
    with agent:
        mover.pos_ned_m = (950.0, 0.0, -100.0)  # within R_con of n1 only
        run_ticks(agent, 3)
        assert [m.message_id for m in data.custody.held] == ["msg-n1"]
        assert node.events() == [CustodyEvent.ACKNOWLEDGED]  # stored, then acknowledged to the node
        stored = JsonRecord(tmp_path, "custody.json", CUSTODY_ADAPTER).load()
        assert stored is not None and [m.message_id for m in stored.held] == ["msg-n1"]

        mover.pos_ned_m = (100.0, 0.0, -100.0)  # near the base, which does not answer
        run_ticks(agent, 35)  # 3.5 s: offered again every second, never dropped
        assert base.events().count(CustodyEvent.HANDED_OVER) >= 3
        assert [m.message_id for m in data.custody.held] == ["msg-n1"]
        intruder = Station(bus, "uav2", (100.0, 0.0, -100.0))  # in range, but not offered the message
        intruder.send(intruder.report(CustodyEvent.ACKNOWLEDGED, "msg-n1"))
        run_ticks(agent, 2)
        assert [m.message_id for m in data.custody.held] == ["msg-n1"]

        base.ack = True
        run_ticks(agent, 12)
    assert data.custody.held == () and data.custody.settled_ids == ("msg-n1",)
    stored = JsonRecord(tmp_path, "custody.json", CUSTODY_ADAPTER).load()
    assert stored is not None and stored.held == ()
    events = [int(r.event) for r in reports]
    assert events[0] == CustodyEvent.COLLECTED and events[-1] == CustodyEvent.ACKNOWLEDGED


def test_custody_a_full_buffer_refuses_new_data_and_keeps_the_old(tmp_path: Path) -> None:
    bus = InMemoryBus()
    n1 = Station(bus, "n1", (1000.0, 0.0, -100.0))
    n2 = Station(bus, "n2", (2000.0, 0.0, -100.0))
    n2.node_index = 1
    reports: list[Any] = []
    agent, mover, data = data_agent(bus, tmp_path, 15.0e6, reports)
    with agent:
        mover.pos_ned_m = (1000.0, 0.0, -100.0)
        run_ticks(agent, 3)
        mover.pos_ned_m = (2000.0, 0.0, -100.0)  # n1 out of range, n2 in range
        run_ticks(agent, 3)
    assert [m.message_id for m in data.custody.held] == ["msg-n1"]
    assert n1.events() == [CustodyEvent.ACKNOWLEDGED]
    assert CustodyEvent.REFUSED_FULL in n2.events() and CustodyEvent.ACKNOWLEDGED not in n2.events()
    refused = [r for r in reports if r.event == CustodyEvent.REFUSED_FULL]
    assert len(refused) == 1 and refused[0].node_index == 1
    # A restarted reactor comes back with the same buffer (custody survives a kill).
    again: list[Any] = []
    agent2, _mover2, data2 = data_agent(InMemoryBus(), tmp_path, 15.0e6, again)
    with agent2:
        assert [m.message_id for m in data2.custody.held] == ["msg-n1"]


def test_a_held_message_is_reported_collected_again_until_it_is_handed_on(tmp_path: Path) -> None:
    """The ground station does not acknowledge custody reports: n1's COLLECTED (at 0.2 s) goes
    again every 10 s, the same report, while the UAV holds the message, and no more once the base
    has acknowledged it."""
    bus = InMemoryBus()
    Station(bus, "n1", (1000.0, 0.0, -100.0))
    Station(bus, "base", (0.0, 0.0, -100.0))
    reports: list[Any] = []
    agent, mover, data = data_agent(bus, tmp_path, 100.0e6, reports)

    def collected() -> list[tuple[int, int]]:
        return [(r.message_id, r.time_ms) for r in reports if r.event == CustodyEvent.COLLECTED]

    with agent:
        mover.pos_ned_m = (950.0, 0.0, -100.0)  # within R_con of n1 only
        run_ticks(agent, 215)  # to 21.4 s
        assert collected() == [(data_message_id("msg-n1"), 200)] * 3  # at 0.2 s, 10 s and 20 s
        mover.pos_ned_m = (100.0, 0.0, -100.0)  # near the base, which acknowledges
        run_ticks(agent, 200)
    assert data.custody.held == () and len(collected()) == 3


def test_a_node_another_uav_emptied_is_reported_to_the_ground_once_and_polled_no_more(tmp_path: Path) -> None:
    """n1 answers polls with TAKEN_EARLIER (system id 7 took its message at 42 s): the ground
    station gets one report naming holder 7 and that time, the buffer stays empty, and n1 is not
    polled again; a TAKEN_EARLIER about n1 sent by another station is not believed."""
    bus = InMemoryBus()
    n1 = Station(bus, "n1", (1000.0, 0.0, -100.0))
    n1.taken_by = 7
    reports: list[Any] = []
    agent, mover, data = data_agent(bus, tmp_path, 100.0e6, reports)
    with agent:
        mover.pos_ned_m = (950.0, 0.0, -100.0)
        run_ticks(agent, 1)
        n2 = Station(bus, "n2", (1000.0, 0.0, -100.0))  # in range, and claims to speak for n1
        n2.send(n2.report(CustodyEvent.TAKEN_EARLIER, "msg-n1", holder_system_id=9))
        run_ticks(agent, 100)  # 10 s in range: a poll every poll period if it kept polling
    polls = [f for f, _msgs in n1.received if not f.payload]
    assert len(polls) == 1 and data.custody.held == ()
    (told,) = [r for r in reports if r.event == CustodyEvent.TAKEN_EARLIER]
    assert (told.holder_system_id, told.time_ms, told.message_id) == (7, 42_000, data_message_id("msg-n1"))


def test_the_data_reactor_knows_the_nodes_it_has_taken_data_from(tmp_path: Path) -> None:
    """After n1's message is in the buffer, a waypoint within the served radius (50 m) of n1 is
    served and one 80 m from it, or at n2, is not; a node another UAV emptied is served too."""
    bus = InMemoryBus()
    Station(bus, "n1", (1000.0, 0.0, -100.0))
    n2 = Station(bus, "n2", (2000.0, 0.0, -100.0))
    n2.node_index, n2.taken_by = 1, 7
    agent, mover, data = data_agent(bus, tmp_path, 100.0e6, [])
    with agent:
        assert not data.has_taken_data_near((1000.0, 0.0, -100.0), 1.0)
        mover.pos_ned_m = (1000.0, 0.0, -100.0)
        run_ticks(agent, 3)
        assert [m.message_id for m in data.custody.held] == ["msg-n1"]
        assert not data.has_taken_data_near((2000.0, 0.0, -100.0), 1.0)
        mover.pos_ned_m = (1900.0, 0.0, -100.0)  # n2 answers: another UAV took its message
        run_ticks(agent, 3)
    assert data.has_taken_data_near((1030.0, 30.0, -100.0), 1.0)
    assert not data.has_taken_data_near((1080.0, 0.0, -100.0), 1.0)
    assert data.has_taken_data_near((2000.0, 20.0, -120.0), 1.0)


def test_plan_record_round_trip_and_frames_out_of_range_are_ignored(tmp_path: Path) -> None:
    record = JsonRecord(tmp_path, "plan.json", PLAN_ADAPTER)
    record.store(straight_plan(9))
    assert record.load() == straight_plan(9)
    (tmp_path / "plan.json").write_text("{not json")
    assert record.load() is None  # an unreadable record is treated as absent
    bus = InMemoryBus()
    Station(bus, "n1", (1000.0, 0.0, -100.0))
    agent, mover, data = data_agent(bus, tmp_path, 100.0e6, [])
    with agent:
        mover.pos_ned_m = (500.0, 0.0, -100.0)  # 500 m from n1: out of R_con = 200 m
        run_ticks(agent, 20)
    assert data.custody.held == () and data.stats.polls == 0


# --- plan intake against the emulated autopilot's mission server (in-memory MAVLink) -------------


class Pipe:
    """One end of an in-memory MAVLink link: what is sent is packed and parsed by the other end."""

    def __init__(self, dialect: ModuleType, system_id: int, component_id: int) -> None:
        self.dialect = dialect
        self.mav: Any = dialect.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
        self._parser = dialect.MAVLink(None)
        self.inbox: deque[Any] = deque()
        self.peer: Pipe | None = None
        self.sent: list[Any] = []

    def send(self, msg: Any) -> bytes:
        data = bytes(msg.pack(self.mav))
        self.sent.append(msg)
        if self.peer is not None:
            self.peer.inbox.extend(self.peer._parser.parse_buffer(data) or [])
        return data

    def recv(self, timeout_s: float) -> Any | None:
        return self.inbox.popleft() if self.inbox else None



class VehicleLink:
    """A :class:`Pipe` end as the emulated vehicle's ``Link``."""

    def __init__(self, pipe: Pipe) -> None:
        self.pipe = pipe

    def receive(self) -> list[Any]:
        out = list(self.pipe.inbox)
        self.pipe.inbox.clear()
        return out

    def send(self, msg: Any) -> None:
        self.pipe.send(msg)


def intake_rig(tmp_path: Path, *, routed: bool = False) -> tuple[Any, Any, Pipe, Any, list[float]]:
    """Plan intake, its autopilot link to an emulated vehicle and its ground port; ``routed``:
    no ground port, the ground station's messages come (and go) through the autopilot link."""
    from pymavlink.dialects.v20 import common

    from companion.daemon.plan_intake import MavlinkPlanIntake
    from companion.daemon.ports import GroundLink
    from protocol.scenario import load_scenario
    from sim_bridge.vehicle.factory import vehicle_config, vehicle_model
    from sim_bridge.vehicle.vehicle import Vehicle
    from sim_bridge.vehicle.x8 import X8Design

    scenario = load_scenario(Path(__file__).resolve().parents[2] / "scenarios" / "thesis_static.toml")
    companion_end, vehicle_end = Pipe(ampe_dialect(), 1, 191), Pipe(common, 1, 1)
    companion_end.peer, vehicle_end.peer = vehicle_end, companion_end
    ground = Pipe(ampe_dialect(), 1, 191)  # the companion's ground port (sends recorded)
    now = [0.0]
    config = vehicle_config(scenario, "uav1", sysid=1)
    vehicle = Vehicle(config, ltp=scenario.ltp, link=VehicleLink(vehicle_end), link_now_s=lambda: now[0],
                      model=vehicle_model(config, X8Design.build()))
    link = AutopilotLink(companion_end, system_id=1)
    intake = MavlinkPlanIntake(link, GroundLink(link, None if routed else ground), scenario.ltp, retry_s=0.2)
    return intake, link, companion_end if routed else ground, vehicle, now


def run_intake(intake: Any, link: AutopilotLink, vehicle: Any, now: list[float], seconds: float) -> Any:
    plan = None
    for _ in range(round(seconds / 0.025)):
        now[0] += 0.025
        vehicle.poll()
        vehicle.step(0.025)
        link.pump()
        plan = intake.tick(now[0], (0.0, 0.0, -100.0)) or plan
    return plan


@pytest.mark.parametrize("routed", [False, True], ids=["own-ground-link", "routed-by-autopilot"])
def test_compact_plan_is_uploaded_to_the_autopilot_verified_and_timed(tmp_path: Path, routed: bool) -> None:
    from protocol.compact_plan import CompactPlan, chunk_to_message, encode_compact_plan, split_into_chunks
    from protocol.mission import TimedWaypoint, mission_crc32, waypoints_to_mission_items

    intake, link, ground, vehicle, now = intake_rig(tmp_path, routed=routed)
    wps = tuple(TimedWaypoint(pos_ned_m=(300.0 * k, 100.0, -100.0), arrival_s=20.0 * k,
                              hold_s=5.0 if k == 2 else 0.0, speed_m_s=15.0) for k in range(1, 4))
    compact = CompactPlan(plan_id=11, origin=LTP, home_ned_m=(-60.0, -60.0, 0.0), waypoints=wps)
    chunks = split_into_chunks(11, encode_compact_plan(compact))
    sender = ampe_dialect().MAVLink(None, srcSystem=255, srcComponent=190)
    parser = ampe_dialect().MAVLink(None)
    for chunk in reversed(chunks):  # any order
        msg = chunk_to_message(ampe_dialect(), chunk, target_system=1, target_component=191)
        ground.inbox.extend(parser.parse_buffer(bytes(msg.pack(sender))) or [])
    plan = run_intake(intake, link, vehicle, now, 5.0)
    assert plan is not None and plan.plan_id == 11, intake.status
    expected = waypoints_to_mission_items(wps, LTP, home_ned_m=(-60.0, -60.0, 0.0), acceptance_radius_m=30.0)
    assert plan.mission_crc32 == mission_crc32(expected.items) and plan.item_count == len(expected.items)
    timing = [(round(w.arrival_s, 1), w.hold_s) for w in plan.waypoints]
    assert timing == [(20.0, 0.0), (40.0, 5.0), (60.0, 0.0)]
    assert all(math.dist(w.pos_ned_m, t.pos_ned_m) < 0.5 for w, t in zip(plan.waypoints, wps, strict=True))
    assert len(vehicle.mission.items) == len(expected.items)  # the autopilot holds the expanded mission
    kinds = [m.get_type() for m in ground.sent]
    assert "AMPE_PLAN_CHUNK_ACK" in kinds
    summary = next(m for m in ground.sent if m.get_type() == "AMPE_PLAN_SUMMARY")
    assert summary.plan_id == 11 and summary.mission_crc32 == plan.mission_crc32


def test_a_plan_whose_crc_the_autopilot_mission_does_not_match_is_refused(tmp_path: Path) -> None:
    from protocol.mavlink.messages import plan_summary_message

    intake, link, ground, vehicle, now = intake_rig(tmp_path)
    from protocol.mission import MissionItem

    sender = ampe_dialect().MAVLink(None, srcSystem=255, srcComponent=190)
    # The vehicle holds no mission: whatever the summary says, the download cannot match it.
    item = MissionItem(seq=0, frame=0, command=16)
    msg = plan_summary_message(ampe_dialect(), plan_id=5, items=[item, item], makespan_s=10.0,
                               method="manual", target_system=1, target_component=191)
    ground.inbox.extend(ampe_dialect().MAVLink(None).parse_buffer(bytes(msg.pack(sender))) or [])
    plan = run_intake(intake, link, vehicle, now, 5.0)
    assert plan is None and intake.status.startswith("plan 5 refused")
    texts = [m.text.decode() if isinstance(m.text, bytes) else m.text for m in ground.sent
             if m.get_type() == "STATUSTEXT"]
    assert any("plan 5 refused" in t for t in texts)


def test_the_scaled_wall_clock_runs_on_mission_time_at_the_simulation_speed() -> None:
    from companion.daemon.clock import ScaledWallClock

    wall = [100.0]
    slept: list[float] = []

    def sleep(dt_s: float) -> None:
        slept.append(dt_s)
        wall[0] += dt_s

    clock = ScaledWallClock(origin_s=42.0, origin_monotonic_s=100.0, time_scale=4.0,
                            monotonic=lambda: wall[0], sleep=sleep)
    assert clock.now_s() == 42.0
    clock.sleep_until(50.0)  # 8 mission seconds: 2 wall seconds at 4x
    assert clock.now_s() == pytest.approx(50.0) and sum(slept) == pytest.approx(2.0)
    clock.sleep_until(49.0)  # already past: returns at once
    assert sum(slept) == pytest.approx(2.0)
    with pytest.raises(ValueError, match="time_scale"):
        ScaledWallClock(origin_s=0.0, origin_monotonic_s=0.0, time_scale=0.0)
