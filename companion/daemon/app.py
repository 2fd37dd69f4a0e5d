"""Building and running the daemon: settings in, one T-REX agent ticking on the mission clock.

:func:`build_daemon` opens the links (autopilot, optional ground link, optional zenoh), sets
the clock (``wall``: aligned with the autopilot's ``time_boot_ms``, which is mission time,
so the plan's times mean the same on both, running ``time_scale`` times faster than real
time when the simulation does; ``lockstep``: the simulation clock over zenoh),
and wires the reactors of :mod:`companion.daemon`. :meth:`Daemon.run` ticks until stopped.
"""

from __future__ import annotations

import json
import logging
import math
import os
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from companion.daemon.clock import ScaledWallClock
from companion.daemon.data import CUSTODY_ADAPTER, DataReactor, DataSettings, RadioNode, message_name
from companion.daemon.link import EndpointAddress, open_port
from companion.daemon.mpc import MpcReactor, MpcSettings
from companion.daemon.navigator import NavigatorReactor, NavigatorSettings
from companion.daemon.nmpc_setup import controller_factory, thrust_trim_table
from companion.daemon.plan_intake import MavlinkPlanIntake
from companion.daemon.plan_model import PLAN_ADAPTER
from companion.daemon.plan_reactor import PlanReactor
from companion.daemon.ports import AutopilotLink, GroundLink
from companion.daemon.resources import NodeData, ResourceReactor, ResourceSettings
from companion.daemon.settings import CompanionSettings
from companion.daemon.state_store import JsonRecord
from companion.daemon.telemetry import TelemetryFold
from protocol.bus import Bus, ZenohBus
from protocol.clock import Clock, ClockStopped, LockstepClockParticipant, WallClock
from protocol.errors import InputError
from protocol.frames import LocalTangentPlane
from protocol.mavlink import MavEndpoint, SigningConfig
from protocol.scenario import Scenario, load_scenario
from protocol.trex import Agent, Reactor

_log = logging.getLogger(__name__)
BASE_RADIO_ADDRESS = "base"


class StartupError(RuntimeError):
    """The daemon cannot start (no autopilot answered, no lock-step master)."""


def ticks_per_step(dt_s: float, setpoint_rate_hz: float) -> int:
    """Agent ticks per NMPC step: the agent runs at least at ``setpoint_rate_hz``."""
    return max(1, math.ceil(dt_s * setpoint_rate_hz - 1e-9))


@dataclass(kw_only=True)
class Daemon:
    """A built daemon: the agent, its clock, its reactors and the transports to close."""

    settings: CompanionSettings
    scenario: Scenario
    clock: Clock
    agent: Agent
    navigator: NavigatorReactor
    planner: PlanReactor
    mpc: MpcReactor
    resources: ResourceReactor
    data: DataReactor | None
    ports: list[MavEndpoint]
    bus: Bus | None
    stop_event: threading.Event = field(default_factory=threading.Event)

    def status(self) -> dict[str, Any]:
        """Counters for the status file (and the tests that read it)."""
        nav = self.navigator
        plan = self.planner.plan
        out: dict[str, Any] = {
            "t_s": self.clock.now_s(), "tick": self.agent.tick, "period_s": self.agent.period_s,
            "mode": nav.telemetry.mode, "offboard_wanted": nav.wants_offboard,
            "release_reason": nav.release_reason,
            "setpoints_sent": nav.link.sent.get("SET_ATTITUDE_TARGET", 0),
            "mode_requests": [list(r) for r in nav.mode_requests],
            "plan_id": None if plan is None else plan.plan_id,
            "plan_resumed_from_state": self.planner.resumed_from_store,
            "intake": self.planner.intake_status,
            "nmpc_healthy": self.mpc.healthy, "nmpc": self.mpc.stats.summary(),
            "overruns": len(self.agent.overruns),
        }
        entry = self.mpc.reference_entry
        if entry is not None:
            out["reference_entry"] = {"t_s": entry.t_s, "pos_ned_m": list(entry.pos_ned_m),
                                      "vel_ned_m_s": list(entry.vel_ned_m_s)}
        if self.resources.last is not None:
            r = self.resources.last
            out["resources"] = {"energy_available_j": r.energy_available_j,
                                "energy_needed_j": r.energy_needed_j, "buffer_free_bits": r.buffer_free_bits}
        if self.data is not None:
            out["data"] = {"held": [m.message_id for m in self.data.custody.held],
                           "settled": list(self.data.custody.settled_ids)}
        return out

    def run(self) -> None:
        """Tick until :attr:`stop_event` is set, ``duration_s`` has passed or the lock-step clock
        stops; then hand the autopilot back its mission (AUTO) if the daemon held GUIDED."""
        s = self.settings
        end_s = math.inf if s.duration_s is None else self.agent.start_s + s.duration_s
        next_status_s = -math.inf
        try:
            while not self.stop_event.is_set():
                t_s = self.agent.time_of(self.agent.tick)
                if t_s > end_s:
                    break
                try:
                    self.clock.sleep_until(t_s)
                except ClockStopped as stopped:
                    _log.info("%s", stopped)
                    break
                self.agent.step()
                if s.status_file is not None and t_s >= next_status_s:
                    next_status_s = t_s + 1.0
                    _write_status(s.status_file, self.status())
        finally:
            self.navigator.hand_back()
            if s.status_file is not None:
                _write_status(s.status_file, self.status())

    def close(self) -> None:
        self.agent.close()
        if isinstance(self.clock, LockstepClockParticipant):
            self.clock.close()  # leave the lock-step clock
        for port in self.ports:
            port.close()
        if self.bus is not None:
            self.bus.close()


def _write_status(path: Path, status: dict[str, Any]) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps(status, default=str))
    os.replace(tmp, path)  # readers never see half a file


def _align_with_autopilot(link: AutopilotLink, ltp: LocalTangentPlane, timeout_s: float,
                          time_scale: float) -> ScaledWallClock:
    """A wall clock reading the autopilot's mission time: wait for a time-stamped message."""
    deadline = time.monotonic() + timeout_s
    probe = WallClock()
    telemetry = TelemetryFold(ltp, autopilot_sysid=link.system_id)
    while time.monotonic() < deadline:
        try:
            msg = link.port.recv(0.2)
        except ConnectionRefusedError:  # the autopilot is not listening yet
            msg = None
        if msg is None:
            # Heartbeats open the autopilot's return path (it answers whoever talks to it).
            link.send(link.mav.heartbeat_encode(18, 8, 0, 0, 4))
            continue
        telemetry.fold(msg, probe.now_s())
        if telemetry.boot_s is not None:
            return ScaledWallClock(origin_s=telemetry.boot_s, origin_monotonic_s=time.monotonic(),
                                   time_scale=time_scale)
    raise StartupError(f"no telemetry from the autopilot within {timeout_s} s")


def build_daemon(settings: CompanionSettings, *, before_join: Callable[[], None] | None = None) -> Daemon:
    """Build the daemon (see the module docstring); :class:`InputError` for bad settings.

    On the lock-step clock ``before_join`` is called once everything else is built, just before
    joining: the master releases no one before every participant has joined, so whoever starts
    the daemon must hear that it is ready before the join blocks."""
    logging.basicConfig(level=settings.log_level, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    scenario = load_scenario(settings.scenario)
    try:
        uav = scenario.uav(settings.uav)
    except KeyError:
        raise InputError(str(settings.scenario), "uavs", f"no UAV {settings.uav!r} in the scenario") from None
    if settings.state_dir is not None:
        settings.state_dir.mkdir(parents=True, exist_ok=True)
    ports: list[MavEndpoint] = []
    bus: Bus | None = None
    try:
        ap_port = open_port(EndpointAddress.parse(settings.autopilot), system_id=settings.system_id)
        ports.append(ap_port)
        ground_port = None
        if settings.ground is not None:
            signing = None
            if settings.ground_signing_key is not None:
                stamps = (settings.state_dir or settings.ground_signing_key.parent) / "ground.sigts"
                signing = SigningConfig(key_path=settings.ground_signing_key,
                                        link_id=settings.ground_signing_link_id, timestamp_path=stamps)
            ground_port = open_port(EndpointAddress.parse(settings.ground), system_id=settings.system_id,
                                    signing=signing)
            ports.append(ground_port)
        if settings.zenoh is not None:
            # A client: everything it talks to (the world's radio, the base, the clock) is
            # reached through the router it connects to; zenoh does not route between two
            # peers that reach each other only through a router.
            bus = ZenohBus.open(settings.zenoh_session(mode="client", connect_endpoints=(settings.zenoh,)))
        if settings.clock == "lockstep" and bus is None:
            raise InputError("settings", "zenoh", "the lock-step clock needs a zenoh endpoint")
        link = AutopilotLink(ap_port, system_id=settings.system_id)
        ground = GroundLink(link, ground_port)
        # The reactors first (building the NMPC takes a while): a lock-step master would drop a
        # participant that joined and then stayed silent that long.
        reactors = _reactors(settings, scenario, link, ground, bus)
        clock: Clock
        if bus is not None and settings.clock == "lockstep":
            if before_join is not None:
                before_join()
            clock = LockstepClockParticipant(bus, f"companion.{uav.id}")
        else:
            clock = _align_with_autopilot(link, scenario.ltp, settings.telemetry_timeout_s,
                                          settings.time_scale)
        n = ticks_per_step(scenario.companion.dt_s, settings.setpoint_rate_hz)
        period_s = scenario.companion.dt_s / n
        start_s = math.ceil(clock.now_s() / period_s) * period_s
        agent = Agent(uav.id, clock, period_s=period_s, reactors=reactors.all(), start_s=start_s,
                      deliberation_wait_s=0.01)
    except BaseException:  # (a SigningKeyError is an InputError naming the key file)
        for port in ports:
            port.close()
        if bus is not None:
            bus.close()
        raise
    return Daemon(settings=settings, scenario=scenario, clock=clock, agent=agent,
                  navigator=reactors.navigator, planner=reactors.planner, mpc=reactors.mpc,
                  resources=reactors.resources, data=reactors.data, ports=ports, bus=bus)


@dataclass(frozen=True, kw_only=True)
class Reactors:
    """The UAV agent's reactors; :meth:`all` in tick order."""

    navigator: NavigatorReactor
    planner: PlanReactor
    mpc: MpcReactor
    resources: ResourceReactor
    data: DataReactor | None

    def all(self) -> list[Reactor]:
        out: list[Reactor] = [self.navigator, self.planner, self.mpc, self.resources]
        return out if self.data is None else [*out, self.data]


def _reactors(settings: CompanionSettings, scenario: Scenario, link: AutopilotLink, ground: GroundLink,
              bus: Bus | None) -> Reactors:
    uav = scenario.uav(settings.uav)
    state_dir = settings.state_dir
    n = ticks_per_step(scenario.companion.dt_s, settings.setpoint_rate_hz)
    intake = MavlinkPlanIntake(link, ground, scenario.ltp, acceptance_radius_m=settings.acceptance_radius_m)
    plan_record = None if state_dir is None else JsonRecord(state_dir, "plan.json", PLAN_ADAPTER)
    telemetry = TelemetryFold(scenario.ltp, autopilot_sysid=settings.system_id)
    navigator = NavigatorReactor(link, telemetry, NavigatorSettings(thrust_trim_table=thrust_trim_table()))
    planner = PlanReactor(intake, plan_record)
    resources = ResourceReactor(ResourceSettings(
        propulsion_capacity_j=uav.battery_propulsion_j, reserve_01=uav.battery_reserve_01,
        propulsion_j_per_m=scenario.planner.propulsion_j_per_m, buffer_capacity_bits=uav.buffer_bits,
        r_con_m=scenario.planner.r_con_m,
        nodes=tuple(NodeData(node_id=nd.id, message_id=message_name(nd.id), pos_ned_m=nd.pos_ned_m,
                             data_bits=nd.data_bits) for nd in scenario.nodes)),
        ground.status, uav_id=uav.id, with_data=bus is not None)
    data = None
    if bus is not None:
        custody_record = None if state_dir is None else JsonRecord(state_dir, "custody.json", CUSTODY_ADAPTER)
        nodes = [RadioNode(node_id=nd.id, index=k, position_at=nd.pos_ned_at)
                 for k, nd in enumerate(scenario.nodes)]
        data = DataReactor(bus, DataSettings(
            address=uav.id, system_id=settings.system_id, capacity_bits=uav.buffer_bits,
            r_con_m=scenario.planner.r_con_m, base_address=BASE_RADIO_ADDRESS,
            base_pos_ned_m=scenario.base.pos_ned_m,
            peers=tuple(u.id for u in scenario.uavs if u.id != uav.id)),
            nodes, custody_record, ground.report)
    mpc = MpcReactor(uav.id, controller_factory(scenario, uav.id, cache_dir=settings.codegen_cache_dir),
                     MpcSettings(ticks_per_step=n, dt_s=scenario.companion.dt_s,
                                 max_failures=settings.nmpc_max_failures,
                                 recover_steps=settings.nmpc_recover_steps,
                                 wind_ned_m_s=scenario.wind.steady_ned_m_s),
                     flight_log_path=settings.flight_log,
                     waypoint_served=None if data is None else data.has_taken_data_near)
    return Reactors(navigator=navigator, planner=planner, mpc=mpc, resources=resources, data=data)
