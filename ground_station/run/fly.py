"""``ampe fly``: one whole simulated mission, from the scenario file to the run folder.

Step by step:

1. load the scenario; claim the run folder (``runs/<scenario>-<UTC timestamp>/`` by default, a
   new one per run even when two start in the same second; a folder that holds another run is
   refused, see :func:`claim_run_dir`);
2. open a zenoh router on loopback and start the lock-step clock's master (see "The clock"
   below); make the run's signing key (``keys/link.key``);
3. start one ``ampe-link`` per UAV with the UAV's ``link`` profile, towards the port that
   vehicle will listen on, on the clock (or, on the wall clock, with its delays and rates put
   on mission time, see :mod:`ground_station.run.link_control`);
4. start ``ampe-sim run`` hosting every UAV of the scenario, its world (node positions, the
   short-range radio) connected to the router; the vehicles' ground-station failsafe continues
   the mission (a data-collection mission flies out of radio range, and must survive the
   ground station going down);
5. start one companion daemon per UAV (``ampe-companion run``, :data:`COMPANION_PROGRAM`) on
   its vehicle's companion link, with the router and the clock; the companions build their
   NMPC side by side and say ready (on the wall clock, once aligned with their autopilot's).
   Each takes the plan's timing the uplink sends after an upload, verifies the mission and
   flies it in GUIDED; the vehicle flies the mission in AUTO whenever its companion lets go;
6. open the ground station (:class:`~ground_station.run.station.Station`, the clock's last
   participant: signed MAVLink links logged to ``tlogs/<uav>.tlog``, its zenoh session, the
   data ledger ``ledger.jsonl``,
   the base radio endpoint, the common agent), wait for every vehicle's first position,
   align mission time to it and tick the agent (telemetry, nodes, base station, planner,
   uplink reactors) until the mission is complete (every node collected, every UAV at the
   end of its mission), ``--until-s`` or the scenario's duration, or Ctrl-C/SIGTERM;
7. stop everything (children by process group, terminated then killed, always reaped) and
   return what happened; :mod:`ground_station.run.report` writes the summary, plots and
   mission exports.

Faults on demand (:class:`FaultSettings`, mission seconds after the mission start): the
ground station crashed and restarted ``restart_after_s`` later (it then runs in its own
process, :mod:`ground_station.run.station_process`, from the start until it is killed by
SIGKILL; the station started again here recovers from the run folder and the vehicles, see
:mod:`ground_station.run.station`; the live progress shows from the restart), and UAVs lost for good
(their link emulator and companion killed: the ground station hears nothing more of them,
and the vehicle's data goes down with it).

The clock (``FlySettings.clock``). ``lockstep`` (the default): one
:class:`~protocol.clock.LockstepClockMaster` here, paced at the real-time factor, and ``ampe-sim``,
every link emulator, every companion and the ground station as its participants (``sim``,
``link.<uav>``, ``companion.<uav>``, ``station``). Nothing moves until all of them have joined,
the simulator never falls behind the companions' or the station's mission time, the links
delay frames in mission seconds, and a machine too slow for the factor slows the mission clock
(:attr:`FlyRun.pace_01` says how far it kept the pace) instead of the simulator lagging it. The
planner's wall time does not count in mission time: its plan is collected
``planner_latency_ticks`` after it started, the clock waiting for it if it overran
(``CommonAgentSettings.planner_wait_s``). ``wall``: the simulator paces itself at the real-time
factor, the station and companions count mission time on the wall clock scaled by it, and the
link emulators, which delay frames in wall time, are rescaled by the factor to be honest in
mission seconds; the planner's wall time then counts ``real_time_factor`` times over (as in the
thesis' ch. 9). Either way the mission-protocol timers (the vehicles' and the uplink's) are
wall timers, set for the factor and following the round trip they measure.
"""

from __future__ import annotations

import contextlib
import itertools
import json
import logging
import math
import os
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from ground_station.agent.common import CommonAgent, CommonAgentSettings
from ground_station.ledger import DataLedger
from ground_station.run.children import Child, ChildError, ChildGroup
from ground_station.run.clock import LockstepMissionClock, MissionClock, ScaledWallClock
from ground_station.run.custody import node_custody_from_events
from ground_station.run.link_control import scale_to_mission_time
from ground_station.run.ports import HeldUdpBlocks, free_tcp_port
from ground_station.run.station import Recovery, Station, StationError, StationWiring
from ground_station.run.station_process import MODULE as STATION_MODULE
from ground_station.run.station_process import STATION_PARTICIPANT, StationProcessConfig, write_config
from ground_station.uplink.holding import holding_loiter_radius_m
from protocol.bus import ZenohBus, ZenohSettings
from protocol.clock import (
    ClockError,
    ClockStopped,
    LockstepClockMaster,
    LockstepClockParticipant,
    LockstepSettings,
)
from protocol.errors import InputError
from protocol.mavlink import generate_key_file
from protocol.scenario import Scenario, load_scenario

_log = logging.getLogger(__name__)

VEHICLE_SIGNING_LINK_ID = 1
SIM_SYSID_BASE = 1
SIM_PORT_STRIDE = 10  # ampe-sim's per-vehicle port offset
# SIGTERM to SIGKILL for ampe-sim: its last event carries the nodes' custody, the run's witness
# of what each node handed over, so it gets longer than the others to finish its step and say it.
SIM_STOP_TIMEOUT_S = 20.0
COMPANION_PROGRAM = "ampe-companion"
"""The per-UAV companion daemon (:mod:`companion.cli`)."""
STATION_PROCESS_START_S = 30.0
"""Wall seconds the ground station's own process may take to start, on top of the first fix."""
COMPANION_READY_TIMEOUT_S = 120.0  # it builds its NMPC first (and compiles it on a cold cache)
SIM_STEP_S = 0.02
"""ampe-sim's step (its default), the lock-step clock's grid."""
SIM_PARTICIPANT = "sim"
LOCKSTEP_PARTICIPANT_TIMEOUT_S = 30.0
"""Wall seconds a released participant may hold the lock-step clock before it is dropped: more
than the station needs to wait for its planner (its budget is far less)."""
CLOCK_STOP_EXIT_S = 10.0
"""Wall seconds the lock-step participants get to end on the clock's stop before the SIGTERM."""
CLOCKS = ("lockstep", "wall")
DEFAULT_REAL_TIME_FACTOR = {"lockstep": 20.0, "wall": 10.0}
"""Per clock, the real-time factor of a run that names none. On the lock-step clock the factor is
a ceiling and the run goes as fast as the machine allows (a two-core host keeps 9-12x of it
with the thesis missions); on the wall clock every process must keep it, and 10x is what the
static mission was measured to keep there (it flies 216-222 s of mission against 211 s on the
lock-step clock, the planner's wall time counting ten times over)."""
PLANNER_BUDGET_MAX_RTF = 10.0
"""On the lock-step clock the planner's wall budget is that of a run at this factor when the
clock is faster (see :func:`agent_settings_for`)."""
COMPANION_SETPOINT_RATE_HZ = 20.0
"""The companions' agent tick and setpoint rate, in mission time: the lowest they accept. At a
real-time factor of 10 that is still 200 ticks per wall second each; at their 40 Hz default two
companions starve the simulator on a two-core host, and it falls behind the mission clock."""


class FlyError(RuntimeError):
    """The run could not start (a child failed, no telemetry); the message says which and why."""


@dataclass(frozen=True, kw_only=True)
class FaultSettings:
    """Faults to inject, in mission seconds after the mission start (see the module docstring):
    ``kill_station_at_s`` crashes the ground station, restarted ``restart_after_s`` later;
    ``lose_uavs`` maps UAV ids to when each is lost for good."""

    kill_station_at_s: float | None = None
    restart_after_s: float = 30.0
    lose_uavs: dict[str, float] = field(default_factory=dict)


@dataclass(frozen=True, kw_only=True)
class FlySettings:
    """Options of ``ampe fly``."""

    out_dir: Path
    real_time_factor: float = DEFAULT_REAL_TIME_FACTOR["lockstep"]  # the clock's default
    clock: str = "lockstep"  # one of CLOCKS (see the module docstring)
    until_s: float | None = None
    seed: int | None = None
    first_fix_timeout_s: float = 20.0
    agent: CommonAgentSettings | None = None
    faults: FaultSettings = field(default_factory=FaultSettings)


@dataclass(kw_only=True)
class FlyRun:
    """What a run produced, for the report."""

    scenario: Scenario
    scenario_path: Path
    settings: FlySettings
    agent: CommonAgent | None = None
    station: Station | None = None
    end_reason: str = ""
    started_s: float = math.nan
    ended_s: float = math.nan
    wall_s: float = 0.0
    link_stats: dict[str, Any] = field(default_factory=dict)
    link_params: dict[str, Any] = field(default_factory=dict)
    endpoint_stats: dict[str, Any] = field(default_factory=dict)
    children: list[str] = field(default_factory=list)
    companions: dict[str, Any] = field(default_factory=dict)
    ledger: DataLedger | None = None
    station_crashes: list[float] = field(default_factory=list)  # mission times the station was killed
    recoveries: list[Recovery] = field(default_factory=list)  # what each restart recovered
    uavs_lost: dict[str, float] = field(default_factory=dict)  # UAV -> mission time it was lost
    link_time_scale: float = 1.0  # mission seconds per link-emulator second
    node_custody: dict[str, Any] | None = None  # each node's custody, as ampe-sim said at its end
    pace_01: float | None = None  # lock-step clock: its mission time over real_time_factor x wall time


RUN_CLAIM_FILE = "run.pid"
"""Made exclusively in a run folder by the run that writes there (holding its process id): two
runs never share a folder, its ledger, plans, station state or signing key."""


def default_run_dir(scenario_path: Path, root: Path = Path("runs")) -> Path:
    """A new, empty run folder ``<root>/<scenario>-<UTC timestamp>``, made here; ``-2``, ``-3``, ...
    is appended when another run made that folder first (two runs started in the same second)."""
    stem = f"{scenario_path.stem}-{datetime.now(UTC).strftime('%Y%m%dT%H%M%SZ')}"
    root.mkdir(parents=True, exist_ok=True)
    for k in itertools.count(1):
        path = root / (stem if k == 1 else f"{stem}-{k}")
        try:
            path.mkdir()
        except FileExistsError:
            continue
        return path
    raise AssertionError("unreachable")  # itertools.count never ends


def claim_run_dir(out: Path) -> None:
    """Make ``out`` this run's folder: :data:`RUN_CLAIM_FILE` created exclusively, or an
    :class:`InputError` when another run (finished or running) already writes there."""
    out.mkdir(parents=True, exist_ok=True)
    try:
        fd = os.open(out / RUN_CLAIM_FILE, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
    except FileExistsError:
        raise InputError(
            str(out), "--out", f"already holds a run ({RUN_CLAIM_FILE}); give a new folder"
        ) from None
    with os.fdopen(fd, "w") as claim:
        claim.write(f"{os.getpid()}\n")


def program(name: str) -> str:
    """The path of an AMPE program: beside this interpreter (its venv) first, then on PATH."""
    beside = Path(sys.executable).parent / name
    if beside.exists():
        return str(beside)
    found = shutil.which(name)
    if found is None:
        raise FlyError(f"{name}: program not found beside {sys.executable} nor on PATH")
    return found


def vehicle_link_params(real_time_factor: float) -> list[str]:
    """The vehicles' mission-transfer timers (kept on the wall clock by ``ampe-sim``) put on mission
    time, like the links, never below the parameters' lower limits; and the ground-station
    failsafe set to continue the mission (``AMPE_FS_GCS_ACT=0``): the fleet flies on when the
    ground station goes down, which comes back and takes over (:mod:`ground_station.run.station`).
    A UAV sent home (retired by the planner, or by a failsafe) is recovered there
    (``AMPE_RTL_AUTOLND=1``) instead of circling home until its battery is gone."""
    return [
        f"AMPE_MIS_RTRY_MS={max(50, round(1500 / real_time_factor))}",
        f"AMPE_MIS_TOUT_MS={max(100, round(10_000 / real_time_factor))}",
        "AMPE_FS_GCS_ACT=0",
        "AMPE_RTL_AUTOLND=1",
    ]


def default_real_time_factor(clock: str) -> float:
    """The real-time factor of a run on ``clock`` that names none (:data:`DEFAULT_REAL_TIME_FACTOR`)."""
    if clock not in DEFAULT_REAL_TIME_FACTOR:
        raise InputError("command line", "--clock", f"{clock!r} is not one of {', '.join(CLOCKS)}")
    return DEFAULT_REAL_TIME_FACTOR[clock]


def agent_settings_for(
    scenario: Scenario, real_time_factor: float, *, lockstep: bool = False
) -> CommonAgentSettings:
    """Agent settings for a run at ``real_time_factor``.

    The planner's latency is half a replan period of mission time, and it may compute for
    60 % of that (in wall seconds, the rest is margin for the collection tick). On the
    lock-step clock a tick waits for a planner that overran (see the module docstring), so its
    budget is that of a run at no more than :data:`PLANNER_BUDGET_MAX_RTF`: a faster clock
    would cut the plans' quality, not their timing (at 20x with half the budget, 0.15 s, the
    wind mission's plans left UAV 1 12-28 s behind eight times and it took 278 s; with 0.3 s,
    241 s and none).
    The holding circles are sized for a loiter radius the vehicles can hold in the scenario's
    wind, and the vehicles are given that radius (``AMPE_LOIT_RAD``, in :func:`fly`).
    """
    period_s = 1.0
    latency_mission_s = 0.5 * scenario.planner.replan_period_s
    budget_rtf = min(real_time_factor, PLANNER_BUDGET_MAX_RTF) if lockstep else real_time_factor
    budget_wall_s = min(scenario.planner.milp_time_limit_s, 0.6 * latency_mission_s / budget_rtf)
    return CommonAgentSettings(
        period_s=period_s,
        planner_budget_wall_s=budget_wall_s,
        planner_latency_ticks=max(1, math.ceil(latency_mission_s / period_s)),
        acceptance_radius_m=2.0 * scenario.planner.d_wp_m,
        planner_wait_s=None if lockstep else 0.0,
        loiter_radius_m=holding_loiter_radius_m(scenario),
    )


def fly(scenario_path: Path, settings: FlySettings, *, on_tick: Any = None) -> FlyRun:
    """Fly the scenario (see the module docstring); ``on_tick(run)`` is called after every tick."""
    scenario = load_scenario(scenario_path)
    if not settings.real_time_factor > 0:
        raise InputError(
            "command line", "--real-time-factor", f"must be > 0, got {settings.real_time_factor}"
        )
    if settings.clock not in CLOCKS:
        raise InputError("command line", "--clock", f"{settings.clock!r} is not one of {', '.join(CLOCKS)}")
    lockstep = settings.clock == "lockstep"
    _check_faults(scenario, settings.faults)
    until_s = scenario.scenario.duration_s if settings.until_s is None else settings.until_s
    kill_at_s = settings.faults.kill_station_at_s
    if kill_at_s is not None and kill_at_s >= until_s:
        raise InputError("command line", "--kill-station-at",
                         f"{kill_at_s:g} s is not before the end of the run at {until_s:g} s")
    out = settings.out_dir
    claim_run_dir(out)
    run = FlyRun(scenario=scenario, scenario_path=scenario_path, settings=settings)
    handler = logging.FileHandler(out / "ground_station.log")
    handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s"))
    root = logging.getLogger()
    root.addHandler(handler)
    root.setLevel(logging.INFO)
    children = ChildGroup()
    bus: ZenohBus | None = None
    master: LockstepClockMaster | None = None
    clock: MissionClock | None = None
    wall0 = time.monotonic()
    loop_wall0 = math.nan
    previous_sigterm = signal.signal(signal.SIGTERM, _raise_interrupt)
    # ampe-sim's ports, held until it starts (the link emulators start first and bind port 0).
    vehicle_ports = HeldUdpBlocks(2, len(scenario.uavs), SIM_PORT_STRIDE)
    try:
        seed = scenario.scenario.seed if settings.seed is None else settings.seed
        rtf = settings.real_time_factor
        # Everything the vehicles talk to is up before the simulator starts, so no mission time
        # passes while the ground station gets ready.
        gcs_port, companion_port = vehicle_ports.bases
        # The long-range link is signed MAVLink 2: one key for the run, made here (mode 0600).
        keys = out / "keys"
        keys.mkdir(mode=0o700, exist_ok=True)
        key_path = keys / "link.key"
        if not key_path.exists():
            generate_key_file(key_path)
        (out / "links").mkdir(exist_ok=True)
        ground_ports: dict[str, int] = {}
        zenoh_endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
        bus = ZenohBus.open(ZenohSettings(mode="router", listen_endpoints=(zenoh_endpoint,)))
        if lockstep:
            master = _start_master(bus, scenario, rtf, settings.first_fix_timeout_s)
        for k, uav in enumerate(scenario.uavs):
            relay = children.start(
                f"link-{uav.id}",
                [
                    program("ampe-link"),
                    "--profile",
                    uav.link,
                    "--seed",
                    str(seed + k),
                    "--vehicle",
                    f"127.0.0.1:{gcs_port + SIM_PORT_STRIDE * k}",
                    "--stats-out",
                    str(out / "links" / f"{uav.id}.json"),
                    *(_link_clock_args(uav.id, zenoh_endpoint) if lockstep else []),
                ],
                log_path=out / "logs" / f"link-{uav.id}.log",
            )
            if not lockstep:  # on the lock-step clock the emulator's seconds are mission seconds
                run.link_params[uav.id] = scale_to_mission_time(int(relay.ready["control_port"]), rtf)
            ground_ports[uav.id] = int(relay.ready["ground_port"])
        run.link_time_scale = 1.0 if lockstep else rtf
        vehicle_ports.release()
        agent_settings = settings.agent or agent_settings_for(scenario, rtf, lockstep=lockstep)
        sim = children.start(
            "sim",
            [
                program("ampe-sim"),
                "run",
                str(scenario_path),
                *[a for u in scenario.uavs for a in ("--uav", u.id)],
                "--sysid-base",
                str(SIM_SYSID_BASE),
                "--gcs-port",
                str(gcs_port),
                "--companion-port",
                str(companion_port),
                *(["--fast", "--lockstep", SIM_PARTICIPANT] if lockstep else ["--speed", f"{rtf:g}"]),
                "--duration-s",
                f"{until_s + 60.0:g}",
                *[a for param in vehicle_link_params(rtf) for a in ("--param", param)],
                "--param",
                f"AMPE_LOIT_RAD={agent_settings.loiter_radius_m:g}",
                "--zenoh-connect",
                zenoh_endpoint,
                "--signing-key",
                str(key_path),
                "--signing-link-id",
                str(VEHICLE_SIGNING_LINK_ID),
            ],
            log_path=out / "logs" / "sim.log",
            stop_timeout_s=SIM_STOP_TIMEOUT_S,
        )
        announced = {v["uav"]: int(v["sysid"]) for v in sim.ready["vehicles"]}
        for k, uav in enumerate(scenario.uavs):
            if announced.get(uav.id) != SIM_SYSID_BASE + k:
                raise FlyError(
                    f"ampe-sim gave {uav.id} system id {announced.get(uav.id)}, expected {SIM_SYSID_BASE + k}"
                )
        _start_companions(
            children, scenario_path, sim.ready["vehicles"], zenoh_endpoint, out,
            ["--clock", "lockstep"] if lockstep else ["--time-scale", f"{rtf:g}"],
        )
        run.children = [c.name for c in children.children]
        wiring = StationWiring(
            ground_ports=ground_ports,
            target_systems=announced,
            key_path=key_path,
            zenoh_endpoint=zenoh_endpoint,
        )
        if settings.faults.kill_station_at_s is None:
            station, clock = Station.open(
                scenario,
                wiring,
                out,
                settings=agent_settings,
                first_fix_timeout_s=settings.first_fix_timeout_s,
                clock=None if master is None else _join_as_station(bus, rtf),
                real_time_factor=rtf,
            )
            run.started_s = station.agent.next_tick_s
        else:
            config = StationProcessConfig(
                scenario_path=scenario_path,
                run_dir=out,
                wiring=wiring,
                settings=agent_settings,
                real_time_factor=rtf,
                first_fix_timeout_s=settings.first_fix_timeout_s,
                until_s=until_s,
                lockstep=lockstep,
            )
            clock = _station_process_until_killed(run, children, config, bus, master)
            station, _ = Station.open(
                scenario,
                wiring,
                out,
                settings=agent_settings,
                first_fix_timeout_s=settings.first_fix_timeout_s,
                clock=clock,
                recover=True,
            )
            if station.recovery is not None:
                run.recoveries.append(station.recovery)
        run.station, run.agent, run.ledger = station, station.agent, station.ledger
        loop_wall0 = time.monotonic()
        run.end_reason = _fly_loop(run, clock, children, sim, until_s, on_tick, master)
    except KeyboardInterrupt:
        run.end_reason = "interrupted"
    except ChildError as exc:
        raise FlyError(str(exc)) from None
    except StationError as exc:
        raise FlyError(str(exc)) from None
    except ClockError as exc:  # the station could not join the lock-step clock
        raise FlyError(str(exc)) from None
    finally:
        vehicle_ports.release()
        previous_sigint = signal.signal(signal.SIGINT, signal.SIG_IGN)  # cleanup must not be cut short
        try:
            if clock is not None:
                run.ended_s = clock.now_s()
                clock.interrupt()
                if master is not None and math.isfinite(loop_wall0):
                    mission_s = run.ended_s - run.started_s
                    run.pace_01 = mission_s / (rtf * max(time.monotonic() - loop_wall0, 1e-9))
            if run.station is not None and not run.station.closed:
                run.endpoint_stats = run.station.endpoint_stats()
                run.station.close()
            if isinstance(clock, LockstepMissionClock):
                clock.close()
            if master is not None:
                # Stopped before the children are: each ends its run on the clock's stop (the
                # simulator then reports the nodes' custody) instead of waiting to be released.
                master.stop()
                try:
                    master.join(timeout_s=10.0)
                except ClockError as exc:  # it never started (a participant did not join): said here
                    _log.warning("lock-step clock: %s", exc)
                _await_own_exits(children, CLOCK_STOP_EXIT_S)
            children.stop_all()
            _read_link_stats(run, out / "links")
            run.companions = _companion_outcomes(children, out, scenario.companion.controller)
            sim_events = next((c.events for c in children.children if c.name == "sim"), [])
            run.node_custody = node_custody_from_events(sim_events)
            if master is not None:
                master.close()
            if bus is not None:
                bus.close()
            run.wall_s = time.monotonic() - wall0
            root.removeHandler(handler)
            handler.close()
        finally:
            signal.signal(signal.SIGINT, previous_sigint)
            signal.signal(signal.SIGTERM, previous_sigterm)
    return run


def _start_master(bus: ZenohBus, scenario: Scenario, real_time_factor: float,
                  first_fix_timeout_s: float) -> LockstepClockMaster:
    """The run's lock-step clock, on ampe-sim's step, paced at ``real_time_factor``: time moves
    once the simulator, every companion and the station have joined (the companions build
    their NMPC first, and the station joins after them)."""
    expected = (
        SIM_PARTICIPANT,
        *[f"{kind}.{u.id}" for u in scenario.uavs for kind in ("link", "companion")],
        STATION_PARTICIPANT,
    )
    master = LockstepClockMaster(
        bus,
        LockstepSettings(
            step_s=SIM_STEP_S,
            real_time_factor=real_time_factor,
            participant_timeout_s=LOCKSTEP_PARTICIPANT_TIMEOUT_S,
            expected_participants=expected,
            start_timeout_s=COMPANION_READY_TIMEOUT_S + first_fix_timeout_s + STATION_PROCESS_START_S,
            stop_when_empty=False,
        ),
        on_drop=lambda d: _log.warning("lock-step clock dropped %s at %.2f s", d.participant_id, d.t_s),
    )
    master.start()
    return master


def _link_clock_args(uav_id: str, zenoh_endpoint: str) -> list[str]:
    """``ampe-link``'s flags to relay on the run's lock-step clock."""
    return ["--lockstep", f"link.{uav_id}", "--zenoh-connect", zenoh_endpoint, "--step-s", f"{SIM_STEP_S:g}"]


def _join_as_station(bus: ZenohBus, real_time_factor: float) -> LockstepMissionClock:
    """The ground station's participant of the run's lock-step clock (joined: the call returns
    once the master has released it)."""
    participant = LockstepClockParticipant(
        bus, STATION_PARTICIPANT, join_timeout_s=COMPANION_READY_TIMEOUT_S + STATION_PROCESS_START_S
    )
    return LockstepMissionClock(participant, real_time_factor)


def _start_companions(
    children: ChildGroup,
    scenario_path: Path,
    vehicles: list[dict[str, Any]],
    zenoh_endpoint: str,
    out: Path,
    clock_args: list[str],
) -> None:
    """One ``ampe-companion run`` per vehicle ``ampe-sim`` announced, on its companion port,
    on the clock ``clock_args`` give it, started side by side (each builds its NMPC before it
    says ready; on the wall clock the simulator runs meanwhile, and mission time starts only
    once all of them are up)."""
    (out / "companions").mkdir(exist_ok=True)

    def start(vehicle: dict[str, Any]) -> Child:
        uav_id = str(vehicle["uav"])
        return children.start(
            f"companion-{uav_id}",
            [
                program(COMPANION_PROGRAM),
                "run",
                "--scenario",
                str(scenario_path),
                "--uav",
                uav_id,
                "--system-id",
                str(vehicle["sysid"]),
                "--autopilot",
                f"udp:127.0.0.1:{vehicle['companion_port']}",
                "--zenoh",
                zenoh_endpoint,
                *clock_args,
                "--setpoint-rate-hz",
                f"{COMPANION_SETPOINT_RATE_HZ:g}",
                "--state-dir",
                str(out / "companions" / uav_id),
                "--status-file",
                str(out / "companions" / f"{uav_id}.status.json"),
                "--flight-log",
                str(flight_log_path(out, uav_id)),
            ],
            log_path=out / "logs" / f"companion-{uav_id}.log",
            ready_timeout_s=COMPANION_READY_TIMEOUT_S,
        )

    with ThreadPoolExecutor(max_workers=len(vehicles)) as pool:
        list(pool.map(start, vehicles))  # the first ChildError is raised here


def flight_log_path(out: Path, uav_id: str) -> Path:
    """Where the companion of ``uav_id`` writes its flight log (:mod:`protocol.flight_log`)."""
    return out / "companions" / f"{uav_id}.flight.jsonl"


def _companion_outcomes(children: ChildGroup, out: Path, controller: str) -> dict[str, Any]:
    """Per UAV: how its companion started and ended, and its last status file. The companion
    flies the plan with the scenario's ``[companion] controller`` in GUIDED; whenever it lets
    go (NMPC failing, plan finished, daemon stopped) the vehicle flies its mission in AUTO."""
    outcomes: dict[str, Any] = {}
    for child in children.children:
        if not child.name.startswith("companion-"):
            continue
        uav_id = child.name.removeprefix("companion-")
        status_path = out / "companions" / f"{uav_id}.status.json"
        try:
            status: Any = json.loads(status_path.read_text())
        except (OSError, json.JSONDecodeError) as exc:
            status = {"error": f"{status_path}: {exc}"}
        outcomes[uav_id] = {
            "program": COMPANION_PROGRAM,
            "controller": controller,
            "fallback": "AUTO: the uploaded mission",
            "ready": child.ready,
            "stopped": next((e for e in child.events if e.get("event") == "stopped"), None),
            "exit_code": child.proc.returncode,
            "log": str(child.log_path),
            "status": status,
        }
    return outcomes


def _await_own_exits(children: ChildGroup, timeout_s: float) -> None:
    """Wait (``timeout_s`` in all) for the simulator, the link emulators and the companions,
    which end their runs when the lock-step clock stops, to exit by themselves: a SIGTERM that
    reaches a process already past its own shutdown kills it with no exit code to show for a
    clean end."""
    deadline_s = time.monotonic() + timeout_s
    for child in children.children:
        if child.name == "sim" or child.name.startswith(("companion-", "link-")):
            with contextlib.suppress(subprocess.TimeoutExpired):
                child.proc.wait(timeout=max(0.0, deadline_s - time.monotonic()))


def _raise_interrupt(_signum: int, _frame: object) -> None:
    raise KeyboardInterrupt


def _read_link_stats(run: FlyRun, links_dir: Path) -> None:
    """Each emulator's final statistics and the parameters it ended with, from the file it wrote
    as it stopped (a lost UAV's emulator, killed, wrote none)."""
    for uav in run.scenario.uavs:
        path = links_dir / f"{uav.id}.json"
        try:
            stats: dict[str, Any] = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError) as exc:
            if uav.id not in run.uavs_lost:
                run.link_stats[uav.id] = {"error": f"{path}: {exc}"}
            continue
        run.link_stats[uav.id] = stats
        run.link_params[uav.id] = stats["params"]


def parse_lose_uav(text: str) -> tuple[str, float]:
    """``UAV@S`` of ``--lose-uav``: the UAV id and the mission seconds after the start."""
    uav_id, sep, at = text.partition("@")
    try:
        at_s = float(at)
    except ValueError:
        at_s = math.nan
    if not sep or not uav_id or not math.isfinite(at_s):
        raise InputError("command line", "--lose-uav", f"{text!r} is not UAV@SECONDS")
    return uav_id, at_s


def _check_faults(scenario: Scenario, faults: FaultSettings) -> None:
    uav_ids = {u.id for u in scenario.uavs}
    for uav_id, at_s in faults.lose_uavs.items():
        if uav_id not in uav_ids:
            raise InputError("command line", "--lose-uav", f"no UAV {uav_id!r} in the scenario")
        if not at_s >= 0.0:
            raise InputError("command line", "--lose-uav", f"{uav_id}: time must be >= 0, got {at_s}")
    if len(faults.lose_uavs) >= len(uav_ids):
        raise InputError("command line", "--lose-uav", "at least one UAV must be left to fly the mission")
    if faults.kill_station_at_s is not None and not faults.kill_station_at_s >= 0.0:
        raise InputError("command line", "--kill-station-at", f"must be >= 0, got {faults.kill_station_at_s}")
    if not faults.restart_after_s >= 0.0:
        raise InputError("command line", "--restart-after", f"must be >= 0, got {faults.restart_after_s}")


def _lose_uav(
    run: FlyRun, children: ChildGroup, uav_id: str, t_s: float, master: LockstepClockMaster | None
) -> None:
    """The UAV is lost for good: its link emulator and companion are killed, so the ground
    station hears nothing more of it and what its companion holds goes down with it (and the
    lock-step clock no longer waits for that companion)."""
    for child in children.children:
        if child.name in (f"link-{uav_id}", f"companion-{uav_id}"):
            child.kill()
    if master is not None:
        master.remove(f"link.{uav_id}")
        master.remove(f"companion.{uav_id}")
    run.uavs_lost[uav_id] = t_s
    _log.warning("fault: %s lost for good at %.1f s", uav_id, t_s)


def _station_process_until_killed(
    run: FlyRun,
    children: ChildGroup,
    config: StationProcessConfig,
    bus: ZenohBus | None,
    master: LockstepClockMaster | None,
) -> MissionClock:
    """The ground station in its own process (:mod:`ground_station.run.station_process`) from the
    start until the fault: killed by SIGKILL ``kill_station_at_s`` in (UAVs due to be lost
    before then are lost on time meanwhile), then ``restart_after_s`` of mission time with no
    station at all. Returns the run's mission clock for the restarted station: rebuilt from the
    one the process announced, or, on the lock-step clock, this process joined in its place."""
    faults = run.settings.faults
    assert faults.kill_station_at_s is not None  # the caller's condition
    config_path = config.run_dir / "station" / "process.json"
    write_config(config_path, config)
    child = children.start(
        "station",
        [sys.executable, "-m", STATION_MODULE, "--config", str(config_path)],
        log_path=config.run_dir / "logs" / "station.log",
        ready_timeout_s=config.first_fix_timeout_s + STATION_PROCESS_START_S,
    )
    run.children.append(child.name)
    rtf = config.real_time_factor
    now_s: Callable[[], float]  # mission time, read without holding the clock
    if master is None:
        origin = child.ready["clock"]
        wall_clock = ScaledWallClock(
            float(origin["real_time_factor"]), now_s=float(origin["t0_s"]), epoch_s=float(origin["epoch_s"])
        )
        now_s = wall_clock.now_s
    else:
        now_s = master.now_s
    run.started_s = float(child.ready["next_tick_s"])
    kill_s = run.started_s + faults.kill_station_at_s
    due = sorted((run.started_s + at_s, uav_id) for uav_id, at_s in faults.lose_uavs.items())
    for at_s, uav_id in [*[d for d in due if d[0] < kill_s], (kill_s, None)]:
        while (left_s := at_s - now_s()) > 0.0:
            try:
                child.proc.wait(timeout=left_s / rtf)
            except subprocess.TimeoutExpired:
                continue
            raise FlyError(
                f"the ground station's process ended with code {child.proc.returncode} before the fault "
                f"at {kill_s:.1f} s: see {child.log_path}"
            )
        if uav_id is not None:
            _lose_uav(run, children, uav_id, now_s(), master)
    child.kill()
    if master is not None:
        master.remove(STATION_PARTICIPANT)
    run.station_crashes.append(now_s())
    _log.warning("fault: ground station process %d killed (SIGKILL) at %.1f s", child.proc.pid, now_s())
    clock: MissionClock
    if master is None:
        clock = wall_clock
    else:
        assert bus is not None  # the master runs on it
        clock = _join_as_station(bus, rtf)
    clock.sleep_until(run.station_crashes[-1] + faults.restart_after_s)
    return clock


def _fly_loop(
    run: FlyRun,
    clock: MissionClock,
    children: ChildGroup,
    sim: Child,
    until_s: float,
    on_tick: Any,
    master: LockstepClockMaster | None,
) -> str:
    station = run.station
    assert station is not None  # invariant: fly() opened it
    to_lose = {
        u: run.started_s + at_s for u, at_s in run.settings.faults.lose_uavs.items() if u not in run.uavs_lost
    }
    while True:
        t_s = station.agent.next_tick_s
        if t_s > until_s:
            return f"reached {until_s:g} s of mission time"
        try:
            clock.sleep_until(t_s)
        except ClockStopped as stopped:
            return f"the lock-step clock stopped: {stopped.reason}"
        except ClockError as exc:  # this station was dropped: it held the clock too long
            return str(exc)
        for uav_id, at_s in list(to_lose.items()):
            if t_s >= at_s:
                _lose_uav(run, children, uav_id, clock.now_s(), master)
                del to_lose[uav_id]
        station.step()
        if on_tick is not None:
            on_tick(run)
        if station.agent.mission_over():
            abandoned = station.agent.planner.abandoned
            return f"mission over, out of reach: {', '.join(abandoned)}" if abandoned else "mission complete"
        if not sim.running:
            return "the simulator stopped"
