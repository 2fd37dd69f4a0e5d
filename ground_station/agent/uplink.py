"""The uplink reactor of one UAV: an adopted plan -> mission items -> on the vehicle, confirmed.

It uses the ``plan`` timeline and the UAV's ``state.<uav>``, and owns ``mission.<uav>``.
When a new plan arrives, the UAV's part becomes mission items: its timed waypoints
(:func:`protocol.mission.timed_waypoints`) less those the plan puts before the upload can
be done (``lead_s`` from now; the plan starts where the UAV was when planning began, which
it has left by then, and flying back there would undo the plan) or that the UAV will have
reached by then, followed, after the base, by the UAV's holding point (``holding``, see
:mod:`ground_station.uplink.holding`: where it circles once done, clear of the others), then
:func:`protocol.mission.waypoints_to_mission_items`. The deliberation (on a worker thread, as
the link is slow) makes the vehicle hold them with
:meth:`~ground_station.uplink.MissionUplinkClient.replan` (a partial write when only a tail
changed, a full upload otherwise; verified by download either way), then points the
vehicle at the first waypoint still ahead in time (MISSION_SET_CURRENT), sends the plan's
timing to the UAV's companion (AMPE_WAYPOINT_TIME per timed item, then AMPE_PLAN_SUMMARY,
to component 191 through the same link: the companion downloads the mission from its
autopilot, checks it against the summary and flies it timed, in GUIDED), and switches the
vehicle to AUTO if it is in neither. A vehicle in GUIDED is the companion's: it takes the new
mission itself once verified, flying the old one until then, so the ground station leaves the
mode alone (handing it to AUTO would have the autopilot fly the mission untimed until the
companion takes it back, and a late AUTO would leave it there). A companion that has not
confirmed the plan half ``COMPANION_TAKEOVER_S`` later gets its timing again, whatever the
mode (a lost AMPE_WAYPOINT_TIME makes it refuse the plan, a lost summary leaves it unaware
of it); one in GUIDED that has not confirmed it after ``COMPANION_TAKEOVER_S`` loses the
vehicle to AUTO. A transfer
that fails leaves the vehicle on its previous mission (the
mission protocol commits only a complete transfer) and nothing else is sent; the plan is
tried again at the next tick, up to ``max_attempts``. The outcome of every attempt is
posted as a ``Mission`` observation.

On an Iridium-class link (``compact`` settings given, see :mod:`ground_station.uplink.link_class`)
the same waypoints go instead as a compact plan to the companion
(:class:`~ground_station.uplink.CompactPlanUplink`: a few AMPE_PLAN_CHUNK frames, verified by
the companion's AMPE_PLAN_SUMMARY, whose CRC-32 must be that of the ground station's own
expansion); the companion installs the mission on its autopilot over the local link and
keeps the current item on the plan, so the ground station only switches the vehicle to AUTO
if it is not. Each attempt of a plan goes under its own id on the wire
(``plan_id * COMPACT_IDS_PER_PLAN + attempt``): the companion never mixes the chunks of a
failed attempt with those of the next. Given ``stream_intervals_s``, the reactor also sets
the vehicle's telemetry rates on its link (SET_MESSAGE_INTERVAL, repeated every
``STREAM_REFRESH_S``).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any

from ground_station.agent.link import UavLink
from ground_station.agent.planner import PLAN_TIMELINE, mission_timeline, plan_of
from ground_station.agent.telemetry import state_timeline
from ground_station.uplink import (
    CompactPlanUplink,
    CompactUplinkSettings,
    MissionResult,
    MissionUplinkClient,
    TransferReport,
    UplinkSettings,
)
from ground_station.uplink.holding import HoldingRule
from protocol.clock import Clock, WallClock
from protocol.frames import LocalTangentPlane
from protocol.mavlink.messages import plan_summary_message, waypoint_time_messages
from protocol.mavlink.modes import MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, PlaneMode
from protocol.mission import (
    MAV_CMD_NAV_WAYPOINT,
    MissionConversion,
    MissionItem,
    TimedWaypoint,
    mission_crc32,
    timed_waypoints,
    waypoints_to_mission_items,
)
from protocol.plan import Plan
from protocol.trex import Interval, Reactor, Token

MISSION_PREDICATE = "Mission"
_CMD_DO_SET_MODE = 176  # MAV_CMD_DO_SET_MODE
_CMD_RETURN_TO_LAUNCH = 20  # MAV_CMD_NAV_RETURN_TO_LAUNCH
_RESULT_ACCEPTED = 0  # MAV_RESULT_ACCEPTED
_AUTO_FROM = frozenset({"LOITER", "MANUAL", "?"})  # modes the uplink switches to AUTO from
COMPANION_TAKEOVER_S = 10.0  # mission s the companion has to confirm a plan sent in GUIDED
_CORNER_SKIP_M = 100.0  # a path corner this close to where the mission lands is already behind
COMPANION_COMPONENT_ID = 191  # MAV_COMP_ID_ONBOARD_COMPUTER: the UAV's companion daemon
COMPACT_IDS_PER_PLAN = 8  # wire ids per plan on the compact path: one per attempt
STREAM_REFRESH_S = 60.0  # mission seconds between repeats of the stream-rate requests


@dataclass(frozen=True, kw_only=True)
class UplinkRecord:
    """One attempt to put a plan on a vehicle."""

    uav_id: str
    plan_id: int
    started_s: float
    finished_s: float
    result: str
    operation: str
    items: int
    mission_crc32: int
    start_seq: int | None
    mode_set: bool
    frames_sent: int
    retransmissions: int
    detail: str
    visits: tuple[str, ...] = ()
    companion_takeover: bool = False  # timing sent: the companion is to confirm and fly the plan
    bytes_sent: int = 0  # compact path: every frame the ground station put on the link
    chunks: int = 0  # compact path: AMPE_PLAN_CHUNKs the plan took
    transfer_s: float | None = None  # mission seconds to the end of the transfer (before verifying)
    vehicle_plan_id: int | None = None  # the id the plan went under (compact path: per attempt)


@dataclass(frozen=True, kw_only=True)
class _Job:
    plan_id: int
    conversion: MissionConversion | None  # None: the vehicle's mission already flies the plan
    started_s: float
    mode: str
    visits: tuple[str, ...]
    vehicle_t_s: float = math.nan  # the vehicle's time at started_s (plans are timed on it)
    retire: bool = False  # the plan leaves this UAV out: send it home
    hand_back: bool = False  # the companion did not take the plan over: AUTO
    resend_timing: bool = False  # the companion has not confirmed the plan yet: its timing again
    attempt: int = 1
    waypoints: tuple[TimedWaypoint, ...] = ()  # what the mission flies (the compact path sends these)
    home_ned_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    method: str = "unknown"  # the planner that made the plan (for AMPE_PLAN_SUMMARY)


@dataclass(frozen=True, kw_only=True)
class _Takeover:
    """A plan uploaded with its timing, not yet confirmed by the companion."""

    upload: _Job  # the upload (its timing goes again once)
    due_s: float  # mission time of the next step: the timing again, then AUTO
    resent: bool = False


class UplinkReactor(Reactor):
    """See the module docstring.

    ``clock`` is mission time (thread-safe; the worker reads it). ``protocol_clock`` times the
    mission protocol (default: wall time, the time the link and the vehicle's mission server
    keep; its timers follow the round trip it measures). ``compact``: use the compact plan
    uplink with these settings (on ``protocol_clock``), for an Iridium-class link;
    ``time_scale`` is mission seconds per ``protocol_clock`` second (for the records).
    ``stream_intervals_s``: telemetry rates to set on the link (message id -> mission s).
    """

    def __init__(
        self,
        uav_id: str,
        link: UavLink,
        *,
        ltp: LocalTangentPlane,
        acceptance_radius_m: float,
        clock: Clock,
        protocol_clock: Clock | None = None,
        settings: UplinkSettings | None = None,
        lead_s: float = 5.0,
        max_attempts: int = 3,
        latency_ticks: int = 1,
        compact: CompactUplinkSettings | None = None,
        time_scale: float = 1.0,
        stream_intervals_s: Mapping[int, float] | None = None,
        holding: HoldingRule | None = None,
    ) -> None:
        if compact is not None and not 1 <= max_attempts < COMPACT_IDS_PER_PLAN:
            raise ValueError(f"max_attempts: must be 1..{COMPACT_IDS_PER_PLAN - 1} on the compact path")
        super().__init__(
            f"uplink.{uav_id}",
            internal_timelines=(mission_timeline(uav_id),),
            external_timelines=(PLAN_TIMELINE, state_timeline(uav_id)),
            latency_ticks=latency_ticks,
        )
        self.uav_id = uav_id
        self._link = link
        self._ltp = ltp
        self._pos_ned_m: tuple[float, float, float] | None = None
        self._vel_ned_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
        self._vehicle_t_s: float | None = None  # the vehicle's time of its latest fix (plans run on it)
        self._flying: tuple[str, ...] | None = None  # visits of the plan the vehicle flies
        self._collected: tuple[str, ...] = ()
        self._acceptance_radius_m = acceptance_radius_m
        self._holding = holding
        self._now_s = clock.now_s
        self._lead_s = lead_s
        self._max_attempts = max_attempts
        self._protocol_clock: Clock = protocol_clock or WallClock()
        self.client = MissionUplinkClient(
            link.mission_port,
            target_system=link.target_system,
            target_component=link.target_component,
            settings=settings,
            clock=self._protocol_clock,
        )
        self.compact = (
            None
            if compact is None
            else CompactPlanUplink(
                link.mission_port,
                target_system=link.target_system,
                target_component=COMPANION_COMPONENT_ID,
                settings=compact,
                clock=self._protocol_clock,
            )
        )
        self._time_scale = time_scale
        self._stream_intervals_s = dict(stream_intervals_s or {})
        self._next_streams_s = -math.inf
        self._pending: Plan | None = None
        self._attempts = 0
        self._companion_plan_id = -1  # the latest plan the companion confirmed
        self._takeover: _Takeover | None = None
        self._upload: _Job | None = None  # the latest upload started
        self._mode = "?"
        self.records: list[UplinkRecord] = []
        self.missions: dict[int, tuple[MissionItem, ...]] = {}  # plan id -> items confirmed on the vehicle

    def handle_observation(self, token: Token) -> None:
        if token.timeline == PLAN_TIMELINE:
            self._pending = plan_of(token)
            self._attempts = 0
            collected = token.params.get("collected", ())
            self._collected = tuple(str(c) for c in collected) if isinstance(collected, tuple) else ()
        elif token.timeline == state_timeline(self.uav_id):
            self._mode = str(token.params.get("mode", "?"))
            pos = token.params.get("pos_ned_m")
            if isinstance(pos, tuple) and len(pos) == 3:
                self._pos_ned_m = (float(pos[0]), float(pos[1]), float(pos[2]))
            vel = token.params.get("vel_ned_m_s")
            if isinstance(vel, tuple) and len(vel) == 3:
                self._vel_ned_m_s = (float(vel[0]), float(vel[1]), float(vel[2]))
            t_fix = token.params.get("t_s")
            if isinstance(t_fix, int | float) and math.isfinite(t_fix):
                self._vehicle_t_s = float(t_fix)
            confirmed = token.params.get("companion_plan_id", -1)
            if isinstance(confirmed, int | float):
                self._companion_plan_id = int(confirmed)
            if self._takeover is not None and self._companion_plan_id == self._takeover.upload.plan_id:
                self._takeover = None

    def synchronize(self, tick: int) -> None:
        t_s = self.time_of(tick)
        if self._stream_intervals_s and t_s >= self._next_streams_s:
            self._next_streams_s = t_s + STREAM_REFRESH_S
            self._link.request_stream_intervals(self._stream_intervals_s)

    def has_work(self) -> bool:
        return self._pending is not None or (
            self._takeover is not None and self._now_s() >= self._takeover.due_s
        )

    def snapshot(self, tick: int) -> _Job | None:
        plan = self._pending
        if plan is None and self._takeover is not None:
            takeover = self._takeover
            if not takeover.resent:
                due_s = self._now_s() + COMPANION_TAKEOVER_S / 2
                self._takeover = replace(takeover, resent=True, due_s=due_s)
                return replace(takeover.upload, resend_timing=True)
            self._takeover = None
            return _Job(
                plan_id=takeover.upload.plan_id,
                conversion=None,
                started_s=self.time_of(tick),
                mode=self._mode,
                visits=self._flying or (),
                hand_back=True,
            )
        if plan is None:
            return None
        self._attempts += 1
        if self._attempts >= self._max_attempts:
            self._pending = None
        if self.uav_id not in {u.uav_id for u in plan.uavs}:
            return _Job(
                plan_id=plan.plan_id,
                conversion=None,
                started_s=self.time_of(tick),
                mode=self._mode,
                visits=(),
                retire=True,
            )
        uav_plan = plan.uav(self.uav_id)
        if (
            self._flying is not None
            and self._mode == "AUTO"
            and uav_plan.visits == _remaining(self._flying, self._collected)
        ):
            # Same nodes in the same order: the vehicle's mission already flies this plan.
            return _Job(
                plan_id=plan.plan_id,
                conversion=None,
                started_s=self.time_of(tick),
                mode=self._mode,
                visits=uav_plan.visits,
            )
        targets = [t.to_ned_m for t in uav_plan.tokens if t.target_id in uav_plan.visits]
        lands_ned_m = None
        if self._pos_ned_m is not None:
            lands_ned_m = tuple(
                p + v * self._lead_s for p, v in zip(self._pos_ned_m, self._vel_ned_m_s, strict=True)
            )
        ahead = _still_ahead(
            timed_waypoints(uav_plan), lands_ned_m, self._vehicle_now_s(tick), self._lead_s, targets
        )
        if self._holding is not None:
            ahead = self._holding.extend(ahead, plan, self.uav_id)
        # Item 0 (home) is where the UAV will be when the mission lands: the simulated autopilot
        # starts a new mission at item 0 and takes it as the origin of the first leg, so a
        # distant home would pull the UAV back onto the line from home (and down to its altitude).
        home = lands_ned_m if lands_ned_m is not None else uav_plan.path[0].pos_ned_m
        conversion = waypoints_to_mission_items(
            ahead,
            self._ltp,
            home_ned_m=(home[0], home[1], home[2]),
            acceptance_radius_m=self._acceptance_radius_m,
        )
        self._upload = _Job(
            plan_id=plan.plan_id,
            conversion=conversion,
            started_s=self.time_of(tick),
            vehicle_t_s=self._vehicle_now_s(tick),
            mode=self._mode,
            visits=uav_plan.visits,
            method=plan.method,
            attempt=self._attempts,
            waypoints=tuple(ahead),
            home_ned_m=(home[0], home[1], home[2]),
        )
        return self._upload

    def _vehicle_now_s(self, tick: int) -> float:
        """The vehicle's time now, the clock its plan is timed on: its latest fix (the agent's
        tick time before any came). A simulator that falls behind the agent's clock keeps its
        plan's waypoints ahead of it."""
        return self.time_of(tick) if self._vehicle_t_s is None else self._vehicle_t_s

    def deliberate(self, tick: int, snapshot: Any) -> UplinkRecord | None:
        job: _Job | None = snapshot
        if job is None:
            return None
        if job.retire:
            sent = job.mode == "RTL" or self._command(_CMD_RETURN_TO_LAUNCH, ())
            return self._no_transfer_record(
                job, "retire", mode_set=sent, items=0, visits=(), finished_s=self._now_s(),
                detail=f"left out of plan {job.plan_id}: return to launch",
            )  # fmt: skip
        if job.resend_timing:
            if job.conversion is not None:
                self._send_timing(job.plan_id, job.conversion, job.method)
            return None
        if job.hand_back:
            if job.mode != "GUIDED":
                return None  # out of GUIDED already: the companion handed the vehicle back itself
            sent = self._set_auto()
            return self._no_transfer_record(
                job, "hand_back", mode_set=sent, items=self._held_items(), visits=job.visits,
                finished_s=self._now_s(),
                detail=f"companion silent on plan {job.plan_id} for {COMPANION_TAKEOVER_S:.0f} s: AUTO",
            )  # fmt: skip
        if job.conversion is None:
            return self._no_transfer_record(
                job, "unchanged", mode_set=True, items=self._held_items(), visits=job.visits,
                finished_s=job.started_s, mission_crc=mission_crc32(self._vehicle_mission() or ()),
                detail="same visits as the mission flown",
            )  # fmt: skip
        if self.compact is not None:
            return self._upload_compact(job, self.compact)
        items = job.conversion.items
        crc = mission_crc32(items)
        self._link.mission_port.clear()
        report = self.client.replan(items)
        start_seq: int | None = None
        mode_set = False
        detail = report.detail
        if report.ok and job.conversion.waypoint_times:
            self._send_timing(job.plan_id, job.conversion, job.method)
            start_seq = _start_seq(job.conversion, job.vehicle_t_s + self._now_s() - job.started_s)
            current = self.client.set_current(start_seq)
            if not current.ok:
                detail += f" set_current({start_seq}): {current.result}"
            mode_set, mode_detail = self._fly_mission(job.mode)
            detail += mode_detail
        return self._transfer_record(
            job, report, items=len(items), mission_crc=crc, start_seq=start_seq, mode_set=mode_set,
            detail=detail, vehicle_plan_id=job.plan_id, companion_takeover=report.ok,
        )  # fmt: skip

    def _no_transfer_record(
        self,
        job: _Job,
        operation: str,
        *,
        mode_set: bool,
        items: int,
        visits: tuple[str, ...],
        finished_s: float,
        detail: str,
        mission_crc: int = 0,
    ) -> UplinkRecord:
        """The record of a job that sent no mission items (retire, hand back, unchanged plan).

        Its result is the mode command's: ``success`` when ``mode_set``, else ``timeout``."""
        return UplinkRecord(
            uav_id=self.uav_id,
            plan_id=job.plan_id,
            started_s=job.started_s,
            finished_s=finished_s,
            result=str(MissionResult.SUCCESS if mode_set else MissionResult.TIMEOUT),
            operation=operation,
            items=items,
            mission_crc32=mission_crc,
            start_seq=None,
            mode_set=mode_set,
            frames_sent=0,
            retransmissions=0,
            detail=detail,
            visits=visits,
        )

    def _transfer_record(
        self,
        job: _Job,
        report: TransferReport,
        *,
        items: int,
        mission_crc: int,
        start_seq: int | None,
        mode_set: bool,
        detail: str,
        vehicle_plan_id: int,
        companion_takeover: bool = False,
        bytes_sent: int = 0,
        chunks: int = 0,
    ) -> UplinkRecord:
        """The record of a job that sent the plan (mission protocol or compact path): the
        transfer's result, operation, frame counts and time (mission s) from ``report``."""
        return UplinkRecord(
            uav_id=self.uav_id,
            plan_id=job.plan_id,
            started_s=job.started_s,
            finished_s=self._now_s(),
            result=str(report.result),
            operation=report.operation,
            items=items,
            mission_crc32=mission_crc,
            start_seq=start_seq,
            mode_set=mode_set,
            frames_sent=report.frames_sent,
            retransmissions=report.retransmissions,
            detail=detail.strip(),
            visits=job.visits,
            companion_takeover=companion_takeover,
            bytes_sent=bytes_sent,
            chunks=chunks,
            transfer_s=self._mission_s(report.transfer_s),
            vehicle_plan_id=vehicle_plan_id,
        )

    def _upload_compact(self, job: _Job, compact: CompactPlanUplink) -> UplinkRecord:
        """The plan's waypoints as a compact plan to the companion, which installs and verifies
        them; then AUTO if the vehicle is not flying its mission (the companion takes GUIDED
        from there and keeps the current item on its plan)."""
        wire_id = job.plan_id * COMPACT_IDS_PER_PLAN + job.attempt
        self._link.mission_port.clear()
        report = compact.send(job.waypoints, wire_id, ltp=self._ltp, home_ned_m=job.home_ned_m)
        mode_set, detail = False, report.detail
        if report.ok:
            mode_set, mode_detail = self._fly_mission(job.mode)
            detail += mode_detail
        stats = compact.last_stats
        held = compact.installed if report.ok else None
        return self._transfer_record(
            job, report, items=0 if held is None else len(held.items),
            mission_crc=0 if held is None else held.mission_crc32, start_seq=None, mode_set=mode_set,
            detail=detail, vehicle_plan_id=wire_id,
            bytes_sent=0 if stats is None else stats.bytes, chunks=0 if stats is None else stats.chunks,
        )  # fmt: skip

    def _mission_s(self, protocol_s: float | None) -> float | None:
        return None if protocol_s is None else protocol_s * self._time_scale

    def _fly_mission(self, mode: str) -> tuple[bool, str]:
        """After a confirmed upload: AUTO unless the vehicle flies it already; ``(mode_set, detail)``."""
        if mode == "AUTO":
            return True, ""
        if mode == "GUIDED":  # the companion's: it takes the new mission once verified
            return True, " GUIDED: the companion takes it over"
        if mode in _AUTO_FROM:
            return self._set_auto(), ""
        # RTL: a failsafe or an operator chose it; the ground station does not override
        return False, f" vehicle in {mode}: mode left as it is"

    def _vehicle_mission(self) -> tuple[MissionItem, ...] | None:
        """The mission last confirmed on the vehicle, by whichever path put it there."""
        if self.compact is not None:
            installed = self.compact.installed
            return None if installed is None else installed.items
        return self.client.vehicle_mission

    def _send_timing(self, plan_id: int, conversion: MissionConversion, method: str) -> None:
        """The plan's timing to the companion, once per confirmed upload: the times first, so
        they are there when the summary makes the companion verify the mission. The companion
        answers with its own AMPE_PLAN_SUMMARY once it has (the telemetry reactor counts them).

        The last waypoint's stay (at the base, up to the plan's horizon) goes as no stay: the
        companion's plan ends on arrival there and hands the vehicle back to its mission, whose
        end (complete, loitering there) is what the mission's completion is judged by."""
        dialect = self._link.endpoint.dialect
        times = conversion.waypoint_times
        times = (*times[:-1], replace(times[-1], hold_s=0.0))
        target_system, target_component = self._link.target_system, COMPANION_COMPONENT_ID
        for msg in waypoint_time_messages(
            dialect,
            plan_id=plan_id,
            times=times,
            target_system=target_system,
            target_component=target_component,
        ):
            self._link.send(msg)
        self._link.send(
            plan_summary_message(
                dialect,
                plan_id=plan_id,
                items=conversion.items,
                makespan_s=max(t.arrival_s for t in times),
                method=method,
                target_system=target_system,
                target_component=target_component,
            )
        )

    def _held_items(self) -> int:
        held = self._vehicle_mission()
        return 0 if held is None else len(held)

    def _set_auto(self) -> bool:
        """DO_SET_MODE(AUTO), confirmed by its COMMAND_ACK."""
        mode_params = (float(MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(PlaneMode.AUTO))
        return self._command(_CMD_DO_SET_MODE, mode_params)

    def _command(self, command: int, params: tuple[float, ...]) -> bool:
        """COMMAND_LONG until its COMMAND_ACK comes (retried on the uplink's RTO); True if accepted.

        Each attempt waits one RTO in all: other messages on the mission port (MISSION_CURRENT,
        the ACKs of stream-rate requests) do not extend the wait."""
        mav = self._link.endpoint.mav
        port = self._link.mission_port
        p = (*params, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)[:7]
        rtt = self.client.rtt if self.compact is None else self.compact.rtt
        for attempt in range(4):
            self._link.send(
                mav.command_long_encode(
                    self._link.target_system, self._link.target_component, command, attempt, *p
                )
            )
            deadline_s = self._protocol_clock.now_s() + rtt.rto_s()
            while (left_s := deadline_s - self._protocol_clock.now_s()) > 0.0:
                msg = port.recv(left_s)
                if msg is None:
                    break
                if msg.get_type() == "COMMAND_ACK" and msg.command == command:
                    return bool(msg.result == _RESULT_ACCEPTED)
        return False

    def collect(self, result: Any, tick: int) -> None:
        record: UplinkRecord | None = result
        if record is None:
            return
        self.records.append(record)
        t_s = self.time_of(tick)
        upload = self._upload
        if record.companion_takeover and record.result == str(MissionResult.SUCCESS) and upload is not None:
            self._takeover = _Takeover(upload=upload, due_s=self._now_s() + COMPANION_TAKEOVER_S / 2)
        if record.result == str(MissionResult.SUCCESS):
            if self._pending is not None and self._pending.plan_id == record.plan_id:
                self._pending = None
            self._flying = record.visits
            held = self._vehicle_mission()
            if held is not None:
                self.missions[record.plan_id] = held
        self.post_observation(
            Token(
                timeline=mission_timeline(self.uav_id),
                predicate=MISSION_PREDICATE,
                start=Interval.singleton(t_s),
                end=Interval.from_s(t_s),
                params={
                    "plan_id": record.plan_id,
                    "result": record.result,
                    "items": record.items,
                    "mission_crc32": record.mission_crc32,
                    "start_seq": -1 if record.start_seq is None else record.start_seq,
                },
            )
        )


def _remaining(flying: Sequence[str], collected: Sequence[str]) -> tuple[str, ...]:
    """The visits of the mission flown still ahead: without the leading ones already collected.
    A node collected further on (by another UAV) stays, so the mission no longer matches."""
    k = 0
    while k < len(flying) and flying[k] in collected:
        k += 1
    return tuple(flying[k:])


def _still_ahead(
    waypoints: Sequence[TimedWaypoint],
    lands_ned_m: Sequence[float] | None,
    now_s: float,
    lead_s: float,
    targets_ned_m: Sequence[Sequence[float]],
) -> list[TimedWaypoint]:
    """The waypoints left once the mission lands ``lead_s`` from now, at ``lands_ned_m``: those
    the plan puts later, less leading path corners within ``lead_s`` of flight of the UAV (a
    mission that starts behind the UAV would turn it around). Visit targets are kept: they
    are where the data is. Never empty if any waypoints are given."""
    ahead = [w for w in waypoints if w.arrival_s >= now_s + lead_s]
    if lands_ned_m is not None:
        while (
            len(ahead) > 1
            and math.dist(ahead[0].pos_ned_m[:2], lands_ned_m[:2]) <= _CORNER_SKIP_M
            and not any(math.dist(ahead[0].pos_ned_m, t) < 1.0 for t in targets_ned_m)
        ):
            ahead.pop(0)
    return ahead or list(waypoints[-1:])


def _start_seq(conversion: MissionConversion, now_s: float) -> int:
    """Where the vehicle should start: the first waypoint still ahead in time (the last one if
    none is), or the speed change just before it, so the leg is flown at the planned speed."""
    times = conversion.waypoint_times
    target = next((t.seq for t in times if t.arrival_s >= now_s), times[-1].seq)
    before = conversion.items[target - 1]
    return target - 1 if target > 1 and before.command != MAV_CMD_NAV_WAYPOINT else target
