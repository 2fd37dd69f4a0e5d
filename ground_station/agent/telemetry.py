"""The telemetry reactor: MAVLink from each UAV's link in, ``State`` observations out.

It owns one timeline per UAV, ``state.<uav_id>``. Every tick it drains each link, folds
the messages into the UAV's latest known state and, when anything arrived, posts a
``State`` token (start = the tick) carrying it. It also sends the ground station's
HEARTBEAT on each link every tick, which keeps the vehicles' lost-GCS failsafe quiet and
opens the return path of links that learn their peer from the first datagram.

Messages read (units are converted here, nowhere else in the agent):

* ``GLOBAL_POSITION_INT`` (lat/lon e7, alt mm AMSL, velocity cm/s) -> NED through the
  scenario's local tangent plane; ``LOCAL_POSITION_NED`` is used until a global fix comes;
* ``BATTERY_STATUS`` id 0 (propulsion) and 1 (transceiver): ``energy_consumed`` in hJ,
  subtracted from the scenario's capacities;
* ``HEARTBEAT`` custom mode (ArduPlane numbering) and armed flag (disarmed: recovered, on the
  ground) of the autopilot only (the companion's
  heartbeat, routed through the vehicle, carries no flight mode), ``MISSION_CURRENT`` (seq,
  total, mission state), ``MISSION_ITEM_REACHED`` (every seq reached since the last post);
* ``AMPE_PLAN_SUMMARY`` from the companion (component 191): the plan it verified against
  its autopilot's mission and flies (kept in :attr:`UavTelemetry.companion_plans`; the latest
  goes out in the ``State`` token's ``companion_plan_id``, -1 before any);
* ``AMPE_CUSTODY_REPORT`` event ``COLLECTED`` from the companion: the UAV took custody of a
  data message (read over the radio anywhere within R_con of the node, so the UAV need not
  pass close to it); the message's wire id is mapped to its node, and the nodes newly
  collected go out in the ``State`` token's ``collected_nodes``; event ``TAKEN_EARLIER``: a node
  the UAV polled said another vehicle (``holder_system_id``, mapped to its UAV by the links'
  system ids) took its message earlier; out in ``taken_earlier_nodes`` and ``taken_earlier_by``.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from ground_station.agent.base_radio import message_name
from ground_station.agent.link import UavLink
from protocol.frames import LocalTangentPlane, from_alt_mm, from_lat_e7, from_lon_e7
from protocol.mavlink.messages import CustodyEvent, data_message_id
from protocol.mavlink.modes import mode_name
from protocol.trex import Interval, Reactor, Token

_log = logging.getLogger(__name__)
STATE_PREDICATE = "State"

# ArduPlane custom modes (the vehicles report ArduPilot's plane numbering).
MISSION_STATE_COMPLETE = 5  # MISSION_STATE_COMPLETE (common.xml)

_GCS_TYPE = 6  # MAV_TYPE_GCS
_AUTOPILOT_INVALID = 8  # MAV_AUTOPILOT_INVALID
_ARMED_FLAG = 128  # MAV_MODE_FLAG_SAFETY_ARMED
_STATE_ACTIVE = 4  # MAV_STATE_ACTIVE
_COMPANION_COMPONENT_ID = 191  # MAV_COMP_ID_ONBOARD_COMPUTER


def state_timeline(uav_id: str) -> str:
    return f"state.{uav_id}"


@dataclass(kw_only=True)
class UavTelemetry:
    """What the ground station knows of one UAV from its telemetry (mutable, agent thread only)."""

    uav_id: str
    capacity_propulsion_j: float
    capacity_transceiver_j: float
    t_s: float = math.nan  # vehicle time of the latest position
    pos_ned_m: tuple[float, float, float] | None = None
    vel_ned_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    battery_propulsion_j: float = math.nan
    battery_transceiver_j: float = math.nan
    mode: int | None = None
    mission_seq: int = -1
    mission_total: int = 0
    mission_state: int = 0
    landed: bool = False  # the autopilot's heartbeat says disarmed: recovered, flying no more
    reached: list[int] = field(default_factory=list)
    reached_log: list[tuple[float, int]] = field(default_factory=list)  # (vehicle time, seq)
    messages: int = 0
    have_global: bool = False
    companion_plans: list[tuple[float, int]] = field(default_factory=list)  # (vehicle time, plan id)
    node_of_wire_id: Mapping[int, str] = field(default_factory=dict)  # data message wire id -> node id
    collected: list[str] = field(default_factory=list)  # nodes whose data the companion reported taking
    taken_earlier: list[tuple[str, int]] = field(default_factory=list)  # (node, holder's system id)

    def __post_init__(self) -> None:
        self.battery_propulsion_j = self.capacity_propulsion_j
        self.battery_transceiver_j = self.capacity_transceiver_j

    @property
    def mode_name(self) -> str:
        return "?" if self.mode is None else mode_name(self.mode)

    def apply(self, msg: Any, ltp: LocalTangentPlane) -> None:
        """Fold one MAVLink message in."""
        kind = msg.get_type()
        self.messages += 1
        if kind == "GLOBAL_POSITION_INT":
            self.have_global = True
            self.t_s = msg.time_boot_ms / 1000.0
            self.pos_ned_m = ltp.geodetic_to_ned(
                from_lat_e7(msg.lat), from_lon_e7(msg.lon), from_alt_mm(msg.alt)
            )
            self.vel_ned_m_s = (msg.vx / 100.0, msg.vy / 100.0, msg.vz / 100.0)
        elif kind == "LOCAL_POSITION_NED" and not self.have_global:
            self.t_s = msg.time_boot_ms / 1000.0
            self.pos_ned_m = (float(msg.x), float(msg.y), float(msg.z))
            self.vel_ned_m_s = (float(msg.vx), float(msg.vy), float(msg.vz))
        elif kind == "BATTERY_STATUS" and msg.energy_consumed >= 0:
            used_j = msg.energy_consumed * 100.0  # hJ on the wire
            if msg.id == 0:
                self.battery_propulsion_j = self.capacity_propulsion_j - used_j
            elif msg.id == 1:
                self.battery_transceiver_j = self.capacity_transceiver_j - used_j
        elif kind == "HEARTBEAT" and msg.autopilot != _AUTOPILOT_INVALID:
            self.mode = int(msg.custom_mode)
            self.landed = not msg.base_mode & _ARMED_FLAG
        elif kind == "AMPE_PLAN_SUMMARY" and msg.get_srcComponent() == _COMPANION_COMPONENT_ID:
            if not any(plan_id == msg.plan_id for _t, plan_id in self.companion_plans):
                self.companion_plans.append((self.t_s, int(msg.plan_id)))
                _log.info("%s: companion accepted plan %d", self.uav_id, msg.plan_id)
        elif kind == "AMPE_CUSTODY_REPORT" and msg.event == CustodyEvent.COLLECTED:
            node_id = self.node_of_wire_id.get(int(msg.message_id))
            if node_id is not None and node_id not in self.collected:
                self.collected.append(node_id)
                _log.info("%s: companion collected %s", self.uav_id, node_id)
        elif kind == "AMPE_CUSTODY_REPORT" and msg.event == CustodyEvent.TAKEN_EARLIER:
            node_id = self.node_of_wire_id.get(int(msg.message_id))
            if node_id is not None and all(n != node_id for n, _h in self.taken_earlier):
                self.taken_earlier.append((node_id, int(msg.holder_system_id)))
        elif kind == "MISSION_CURRENT":
            self.mission_seq = int(msg.seq)
            self.mission_total = int(getattr(msg, "total", 0))
            self.mission_state = int(getattr(msg, "mission_state", 0))
        elif kind == "MISSION_ITEM_REACHED":
            self.reached.append(int(msg.seq))
            self.reached_log.append((self.t_s, int(msg.seq)))


@dataclass(frozen=True, kw_only=True)
class TrackPoint:
    """One sample of a UAV's flown track, for the run's plots and figures."""

    t_s: float
    pos_ned_m: tuple[float, float, float]
    battery_propulsion_j: float
    mode: str
    airborne: bool = True


class TelemetryReactor(Reactor):
    """See the module docstring. ``links`` maps UAV ids to their links; ``history`` keeps tracks;
    ``node_ids`` names the scenario's nodes, whose custody reports are read."""

    def __init__(
        self,
        links: Mapping[str, UavLink],
        *,
        ltp: LocalTangentPlane,
        capacities_j: Mapping[str, tuple[float, float]],
        name: str = "telemetry",
        heartbeat: bool = True,
        node_ids: Sequence[str] = (),
    ) -> None:
        super().__init__(name, internal_timelines=[state_timeline(u) for u in links])
        self._links = dict(links)
        self._ltp = ltp
        self._heartbeat = heartbeat
        wire_ids = {data_message_id(message_name(n)): n for n in node_ids}
        self.uavs = {
            u: UavTelemetry(
                uav_id=u,
                capacity_propulsion_j=capacities_j[u][0],
                capacity_transceiver_j=capacities_j[u][1],
                node_of_wire_id=wire_ids,
            )
            for u in links
        }
        self.history: dict[str, list[TrackPoint]] = {u: [] for u in links}
        self._uav_of_system = {link.target_system: uav_id for uav_id, link in self._links.items()}

    def synchronize(self, tick: int) -> None:
        t_s = self.time_of(tick)
        for uav_id, link in self._links.items():
            if self._heartbeat:
                mav = link.endpoint.mav
                link.send(mav.heartbeat_encode(_GCS_TYPE, _AUTOPILOT_INVALID, 0, 0, _STATE_ACTIVE))
            messages = link.drain_telemetry()
            if not messages:
                continue
            state = self.uavs[uav_id]
            reached_before = len(state.reached)
            collected_before = len(state.collected)
            taken_earlier_before = len(state.taken_earlier)
            for msg in messages:
                state.apply(msg, self._ltp)
                if msg.get_type() == "GLOBAL_POSITION_INT" and state.pos_ned_m is not None:
                    self.history[uav_id].append(
                        TrackPoint(
                            t_s=state.t_s,
                            pos_ned_m=state.pos_ned_m,
                            battery_propulsion_j=state.battery_propulsion_j,
                            mode=state.mode_name,
                            airborne=not state.landed,
                        )
                    )
            if state.pos_ned_m is not None:
                self.post_observation(
                    state_token(
                        state,
                        state.pos_ned_m,
                        t_s,
                        state.reached[reached_before:],
                        collected=state.collected[collected_before:],
                        taken_earlier=self._holders(state.taken_earlier[taken_earlier_before:]),
                    )
                )

    def _holders(self, reports: Sequence[tuple[str, int]]) -> list[tuple[str, str]]:
        """``(node, holder system id)`` -> ``(node, holder UAV)``; a system id no link flies is
        dropped with a warning."""
        out = []
        for node_id, system_id in reports:
            if system_id in self._uav_of_system:
                out.append((node_id, self._uav_of_system[system_id]))
            else:
                _log.warning("node %s: taken earlier by system %d, which no link flies", node_id, system_id)
        return out


def state_token(
    state: UavTelemetry,
    pos_ned_m: tuple[float, float, float],
    t_s: float,
    reached: Sequence[int],
    *,
    collected: Sequence[str] = (),
    taken_earlier: Sequence[tuple[str, str]] = (),
) -> Token:
    """The ``State`` observation of one UAV at tick time ``t_s`` (``pos_ned_m``: its latest fix;
    ``collected``: nodes whose data the companion reported taking since the last one;
    ``taken_earlier``: ``(node, holder UAV)`` a node told it of since the last one)."""
    return Token(
        timeline=state_timeline(state.uav_id),
        predicate=STATE_PREDICATE,
        start=Interval.singleton(t_s),
        end=Interval.from_s(t_s),
        params={
            "uav_id": state.uav_id,
            "t_s": state.t_s,
            "pos_ned_m": pos_ned_m,
            "vel_ned_m_s": state.vel_ned_m_s,
            "battery_propulsion_j": state.battery_propulsion_j,
            "battery_transceiver_j": state.battery_transceiver_j,
            "mode": state.mode_name,
            "mission_seq": state.mission_seq,
            "mission_total": state.mission_total,
            "mission_state": state.mission_state,
            "landed": state.landed,
            "reached_seqs": tuple(float(s) for s in reached),
            "collected_nodes": tuple(collected),
            "taken_earlier_nodes": tuple(n for n, _u in taken_earlier),
            "taken_earlier_by": tuple(u for _n, u in taken_earlier),
            "companion_plan_id": state.companion_plans[-1][1] if state.companion_plans else -1,
        },
    )
