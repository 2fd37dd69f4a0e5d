"""The ground station of a run: the part of ``ampe fly`` that can crash and be started again.

A :class:`Station` is everything the base station runs: one signed MAVLink link per UAV
(towards its ``ampe-link``), its own zenoh session (to the run's router), the data ledger,
the base radio endpoint and the common agent. The vehicles, their companions, the link
emulators and the router do not depend on it: when it dies the vehicles fly on with the
missions they hold (their ground-station failsafe is set to continue, see
:func:`ground_station.run.fly.vehicle_link_params`), the companions keep collecting, and
data that reaches the base radio while nobody listens is simply not acknowledged, so its
holder keeps it and offers it again (custody transfer).

:meth:`Station.open` starts fresh, or with ``recover=True`` rebuilds the station from the
run folder and the vehicles only:

* plans, plan ids, replan and upload records, nodes collected and nodes out of reach from
  ``station/state.json`` (:mod:`ground_station.run.station_state`, saved after every tick
  that changed any of them);
* the data ledger reopened from ``ledger.jsonl`` (duplicates are known by message id, so a
  message delivered again after the restart is recorded as a duplicate, never counted twice);
* each vehicle's mission downloaded and checked against the recorded one (length and
  CRC-32): the uplink then knows what the vehicle holds (so an unchanged plan is not sent
  again, a changed one may go as a partial write); a vehicle that does not hold the current
  plan's mission (the crash came between adopting a plan and uploading it, or mid-upload)
  gets it again;
* the fleet's positions, batteries and modes from fresh telemetry; a vehicle that does not
  answer within ``lost_after_s`` of mission time (lost while the station was down) starts
  from its last fix on record and is declared lost ``lost_after_s`` later, as in flight.

Not recovered: a node collected while the station was down is known only once its
companion's custody report or its delivery to the base comes in (the reports sent meanwhile
went nowhere); until then the planner counts it as still to visit.

The crash that this recovers from is a real one: ``ampe fly --kill-station-at`` runs the
station in its own process (:mod:`ground_station.run.station_process`) and kills it with
SIGKILL, so nothing is saved or closed on the way down.
"""

from __future__ import annotations

import logging
import math
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ground_station.agent.base_radio import BaseRadio
from ground_station.agent.common import CommonAgent, CommonAgentSettings
from ground_station.agent.link import TlogWriter, UavLink
from ground_station.agent.planner import PLAN_PREDICATE, PLAN_TIMELINE
from ground_station.agent.telemetry import UavTelemetry
from ground_station.ledger import DataLedger
from ground_station.run import station_state
from ground_station.run.clock import MissionClock, ScaledWallClock
from ground_station.run.station_state import HeldMission, StationState
from ground_station.uplink import TransferReport
from ground_station.uplink.link_class import link_class
from protocol.bus import ZenohBus, ZenohSettings
from protocol.mavlink import SigningConfig, open_udp_endpoint
from protocol.mission import mission_crc32
from protocol.plan import Plan, plan_to_json
from protocol.scenario import Scenario
from protocol.trex import Interval, Token

_log = logging.getLogger(__name__)

GCS_SYSTEM_ID = 255
GCS_COMPONENT_ID = 190  # MAV_COMP_ID_MISSIONPLANNER
GCS_SIGNING_LINK_ID = 0


VEHICLE_POLL_WALL_S = 0.05
"""While the station waits on the vehicles (their first fixes, a restart's mission downloads):
the wall seconds between two looks."""


class StationError(RuntimeError):
    """The station could not start (no telemetry from a vehicle); the message says which."""


@dataclass(frozen=True, kw_only=True)
class StationWiring:
    """Where the station connects: each UAV's link-emulator ground port and system id, the
    signing key, the zenoh router."""

    ground_ports: dict[str, int]
    target_systems: dict[str, int]
    key_path: Path
    zenoh_endpoint: str


@dataclass(kw_only=True)
class Recovery:
    """What a restarted station took back, and from where (for the run's summary)."""

    restarted_s: float
    plan_id: int | None
    plans: int
    replans: int
    uploads: int
    ledger_deliveries: int
    collected: dict[str, str]
    missions: dict[str, str] = field(default_factory=dict)  # uav -> how its mission checked out
    reuploads: list[str] = field(default_factory=list)  # UAVs not holding the current plan's mission
    silent: list[str] = field(default_factory=list)  # UAVs that did not answer the restart


class Station:
    """See the module docstring; build one with :meth:`open`."""

    def __init__(
        self,
        run_dir: Path,
        agent: CommonAgent,
        links: dict[str, UavLink],
        bus: ZenohBus,
        ledger: DataLedger,
        radio: BaseRadio,
    ) -> None:
        self.run_dir = run_dir
        self.agent = agent
        self.links = links
        self.ledger = ledger
        self._bus = bus
        self._radio = radio
        self._saved: StationState | None = None
        self.recovery: Recovery | None = None
        self.closed = False

    @classmethod
    def open(
        cls,
        scenario: Scenario,
        wiring: StationWiring,
        run_dir: Path,
        *,
        settings: CommonAgentSettings,
        first_fix_timeout_s: float,
        clock: MissionClock | None = None,
        real_time_factor: float = 1.0,
        recover: bool = False,
    ) -> tuple[Station, MissionClock]:
        """Open the station; without ``clock``, mission time starts at the vehicles' latest fix
        (a :class:`ScaledWallClock` at ``real_time_factor``). A given clock must be moving (the
        lock-step clock, or a restarted station's): the first fixes are awaited on it."""
        links = _open_links(scenario, wiring, run_dir)
        bus: ZenohBus | None = None
        ledger: DataLedger | None = None
        try:
            # A restarted station does not wait on a vehicle that stays silent (lost meanwhile)
            # longer than it takes to call one lost; a fresh start waits for every vehicle.
            wait_s = first_fix_timeout_s
            if recover and clock is not None:
                wait_s = min(wait_s, settings.lost_after_s / clock.real_time_factor)
            fresh = _fresh_telemetry(scenario, links, wait_s, all_needed=not recover, clock=clock)
            first_s = max(t.t_s for t in fresh.values() if _complete(t))
            if clock is None:
                clock = ScaledWallClock(real_time_factor, now_s=first_s)
            bus = ZenohBus.open(ZenohSettings(mode="client", connect_endpoints=(wiring.zenoh_endpoint,)))
            ledger = DataLedger(run_dir / "ledger.jsonl")
            radio = BaseRadio(
                bus,
                ledger,
                node_ids=[n.id for n in scenario.nodes],
                pos_ned_m=scenario.base.pos_ned_m,
                now_s=clock.now_s,
            )
            agent = CommonAgent(
                scenario,
                links,
                clock=clock,
                bus=bus,
                ledger=ledger,
                settings=settings,
                start_s=float(math.ceil(max(first_s, clock.now_s()))),
            )
        except BaseException:
            for link in links.values():
                link.close()
            if bus is not None:
                bus.close()
            if ledger is not None:
                ledger.close()
            raise
        station = cls(run_dir, agent, links, bus, ledger, radio)
        if recover:
            silent = sorted(u for u, t in fresh.items() if not _complete(t))
            station.recovery = station._recover(clock, silent)
        return station, clock

    # --- running ------------------------------------------------------------------------------

    def step(self) -> None:
        """Run the tick that is due, then save the state if the tick changed it."""
        self.agent.step()
        state = station_state.capture(self.agent)
        if state != self._saved:
            station_state.save(self.run_dir, self.agent.planner.plans, state, self._saved)
            self._saved = state

    def endpoint_stats(self) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for uav_id, link in self.links.items():
            stats = link.endpoint.stats()
            out[uav_id] = {
                "signed": link.endpoint.signed,
                "frames_sent": stats.frames_sent,
                "frames_accepted": stats.frames_accepted,
                "rejected": {str(reason): n for reason, n in stats.rejected.items()},
            }
        return out

    def close(self) -> None:
        """The end of a run: nothing to save (the state is saved after every tick already);
        links closed first, so a transfer still running on a worker fails instead of waiting."""
        if self.closed:
            return
        self.closed = True
        for link in self.links.values():
            link.close()
        self._radio.close()
        self._bus.close()
        self.ledger.close()
        self.agent.close()

    # --- recovery -----------------------------------------------------------------------------

    def _recover(self, clock: MissionClock, silent: list[str]) -> Recovery:
        now_s = clock.now_s()
        loaded = station_state.load(self.run_dir)
        agent = self.agent
        deliveries = len(self.ledger.deliveries())
        if loaded is None:
            _log.warning("restart: no saved station state in %s; starting afresh", self.run_dir)
            return Recovery(
                restarted_s=now_s, plan_id=None, plans=0, replans=0, uploads=0,
                ledger_deliveries=deliveries, collected={}, silent=silent,
            )  # fmt: skip
        state, plans = loaded
        _restore(agent, state, plans)
        recovery = Recovery(
            restarted_s=now_s,
            plan_id=state.current_plan_id,
            plans=len(plans),
            replans=len(state.replans),
            uploads=len(state.uplinks),
            ledger_deliveries=deliveries,
            collected=dict(state.collected_by),
            silent=silent,
        )
        for uav_id in silent:
            # Last known fix of a vehicle that did not answer: it counts as lost once silent for
            # ``lost_after_s`` from now, and the planner then gives its nodes to the others.
            fix = state.last_fixes.get(uav_id)
            if fix is not None:
                agent.fleet.observe_uav(fix, mode="?", mission_seq=-1, mission_state=0)
        uav_ids = [u for u in agent.uplinks if u not in silent]
        with ThreadPoolExecutor(max_workers=len(uav_ids)) as pool:
            futures = {u: pool.submit(agent.uplinks[u].client.download) for u in uav_ids}
            # The downloads need the vehicles to answer: the clock moves on meanwhile (a lock-step
            # clock would otherwise hold the simulator until this station is done).
            while not all(f.done() for f in futures.values()):
                _pause(clock)
            downloads = {u: f.result() for u, f in futures.items()}
        current = agent.planner.current
        for uav_id in uav_ids:
            uplink = agent.uplinks[uav_id]
            verdict = check_mission(state.missions.get(uav_id), downloads[uav_id])
            recovery.missions[uav_id] = verdict.text
            if verdict.held is not None:
                uplink.missions[verdict.held.plan_id] = downloads[uav_id].items
            if current is not None and (verdict.held is None or verdict.held.plan_id != current.plan_id):
                # The vehicle does not hold the current plan (the crash came between adopting
                # and uploading, or mid-upload): hand the plan to its uplink as the planner would.
                uplink.handle_observation(plan_token(current, now_s, tuple(agent.fleet.collected_by)))
                recovery.reuploads.append(uav_id)
        _log.info("restart recovered: %s", recovery)
        return recovery


@dataclass(frozen=True, kw_only=True)
class MissionVerdict:
    held: HeldMission | None  # the recorded mission, if the vehicle holds exactly it
    text: str


def check_mission(recorded: HeldMission | None, download: TransferReport) -> MissionVerdict:
    """Does the vehicle hold the mission the station recorded? By download and CRC-32."""
    if not download.ok:
        return MissionVerdict(held=None, text=f"download failed: {download.result} {download.detail}".strip())
    crc = mission_crc32(download.items)
    if recorded is None:
        return MissionVerdict(
            held=None, text=f"holds {len(download.items)} items (CRC 0x{crc:08x}), none recorded"
        )
    if crc != recorded.crc32 or len(download.items) != recorded.items:
        return MissionVerdict(
            held=None,
            text=(
                f"holds {len(download.items)} items (CRC 0x{crc:08x}), not plan {recorded.plan_id}'s "
                f"{recorded.items} (0x{recorded.crc32:08x})"
            ),
        )
    return MissionVerdict(
        held=recorded, text=f"verified: plan {recorded.plan_id}'s mission (CRC 0x{crc:08x})"
    )


def _restore(agent: CommonAgent, state: StationState, plans: dict[int, Plan]) -> None:
    """Put the saved memory back into a fresh agent (see the module docstring)."""
    planner = agent.planner
    planner.plans = [plans[k] for k in sorted(plans)]
    planner.current = None if state.current_plan_id is None else plans[state.current_plan_id]
    planner.abandoned = state.abandoned
    planner.records = list(state.replans)
    for record in state.uplinks:
        if record.uav_id in agent.uplinks:
            agent.uplinks[record.uav_id].records.append(record)
    fleet = agent.fleet
    for node_id, uav_id in state.collected_by.items():
        if node_id in fleet.nodes and uav_id in fleet.uavs and node_id not in fleet.collected_by:
            fleet.collected_by[node_id] = uav_id
            fleet.uavs[uav_id].collected.append(node_id)


def plan_token(plan: Plan, t_s: float, collected: tuple[str, ...]) -> Token:
    """The ``Plan`` observation the planner posts for an adopted plan (what an uplink reads)."""
    return Token(
        timeline=PLAN_TIMELINE,
        predicate=PLAN_PREDICATE,
        start=Interval.singleton(t_s),
        end=Interval.from_s(t_s),
        params={"plan_id": plan.plan_id, "plan_json": plan_to_json(plan).decode(), "collected": collected},
    )


def _open_links(scenario: Scenario, wiring: StationWiring, run_dir: Path) -> dict[str, UavLink]:
    keys = wiring.key_path.parent
    links: dict[str, UavLink] = {}
    for uav in scenario.uavs:
        endpoint = open_udp_endpoint(
            connect=("127.0.0.1", wiring.ground_ports[uav.id]),
            system_id=GCS_SYSTEM_ID,
            component_id=GCS_COMPONENT_ID,
            signing=SigningConfig(
                key_path=wiring.key_path,
                link_id=GCS_SIGNING_LINK_ID,
                timestamp_path=keys / f"gcs-{uav.id}.signing-ts",
            ),
        )
        links[uav.id] = UavLink(
            uav.id,
            endpoint,
            target_system=wiring.target_systems[uav.id],
            tlog=TlogWriter(run_dir / "tlogs" / f"{uav.id}.tlog"),
            stream_intervals_s=link_class(uav.link).stream_intervals_s,
        )
    return links


def _complete(t: UavTelemetry) -> bool:
    """The vehicle has reported its position and its mission item."""
    return t.pos_ned_m is not None and t.have_global and t.mission_seq >= 0


def _fresh_telemetry(
    scenario: Scenario,
    links: dict[str, UavLink],
    timeout_s: float,
    *,
    all_needed: bool,
    clock: MissionClock | None = None,
) -> dict[str, UavTelemetry]:
    """Heartbeat every link until each vehicle has reported its position and its mission item
    (for ``timeout_s`` wall at most: then at least one must have, or all if ``all_needed``);
    the telemetry so folded (the agent's telemetry reactor starts from the next messages).

    Between rounds it waits on each link for its next message, or, given a ``clock``, on that
    clock: a lock-step clock does not move (nor does the simulator) while the station runs."""
    deadline = time.monotonic() + timeout_s
    seen = {
        u.id: UavTelemetry(
            uav_id=u.id,
            capacity_propulsion_j=u.battery_propulsion_j,
            capacity_transceiver_j=u.battery_transceiver_j,
        )
        for u in scenario.uavs
    }
    while not all(_complete(t) for t in seen.values()):
        if time.monotonic() > deadline:
            missing = sorted(u for u, t in seen.items() if not _complete(t))
            if all_needed or len(missing) == len(seen):
                raise StationError(
                    f"no position and mission item from {', '.join(missing)} within {timeout_s:.0f} s wall"
                )
            break
        for uav_id, link in links.items():
            link.send(link.endpoint.mav.heartbeat_encode(6, 8, 0, 0, 4))  # GCS, no autopilot, active
            if clock is None:
                link.wait_received(link.received + 1, VEHICLE_POLL_WALL_S)
            for msg in link.drain_telemetry():
                seen[uav_id].apply(msg, scenario.ltp)
        if clock is not None:
            _pause(clock)
    return seen


def _pause(clock: MissionClock) -> None:
    """Let :data:`VEHICLE_POLL_WALL_S` pass on ``clock`` (the vehicles fly on meanwhile)."""
    clock.sleep_until(clock.now_s() + VEHICLE_POLL_WALL_S * clock.real_time_factor)
