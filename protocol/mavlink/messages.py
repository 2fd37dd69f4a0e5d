"""Typed builders and readers for the AMPE_* messages: the one place where their SI values
become wire integers (seconds -> ms, plan method names -> AMPE_PLAN_METHOD, data message
names -> 32-bit ids), so no caller converts units by hand."""

from __future__ import annotations

import zlib
from collections.abc import Sequence
from enum import IntEnum
from types import ModuleType
from typing import Any

from protocol.mission import MissionItem, WaypointTime, mission_crc32

_UINT32_MAX = 2**32 - 1


class CustodyEvent(IntEnum):
    """AMPE_CUSTODY_EVENT values (ampe.xml)."""

    COLLECTED = 0
    HANDED_OVER = 1
    ACKNOWLEDGED = 2
    REFUSED_FULL = 3
    TAKEN_EARLIER = 4


class PlanMethod(IntEnum):
    """AMPE_PLAN_METHOD values (ampe.xml)."""

    UNKNOWN = 0
    MILP = 1
    TEMPORAL = 2
    COMBINED = 3
    MANUAL = 4


_METHOD_BY_NAME = {
    "milp": PlanMethod.MILP,
    "fast": PlanMethod.TEMPORAL,
    "temporal": PlanMethod.TEMPORAL,
    "combined": PlanMethod.COMBINED,
    "manual": PlanMethod.MANUAL,
}


def plan_method(name: str) -> PlanMethod:
    """The wire value for a :attr:`protocol.plan.Plan.method` name (``UNKNOWN`` if not listed)."""
    return _METHOD_BY_NAME.get(name.lower(), PlanMethod.UNKNOWN)


def data_message_id(message_id: str) -> int:
    """The 32-bit wire id of a data message name: CRC-32 (IEEE) of its UTF-8 bytes."""
    return zlib.crc32(message_id.encode("utf-8"))


def _ms(t_s: float, what: str) -> int:
    value = round(t_s * 1000.0)
    if not 0 <= value <= _UINT32_MAX:
        raise ValueError(f"{what} = {t_s} s does not fit an unsigned 32-bit millisecond count")
    return value


def waypoint_time_messages(dialect: ModuleType, *, plan_id: int, times: Sequence[WaypointTime],
                           target_system: int, target_component: int) -> list[Any]:
    """One AMPE_WAYPOINT_TIME per timed mission item."""
    return [dialect.MAVLink_ampe_waypoint_time_message(
        target_system=target_system, target_component=target_component, plan_id=plan_id, seq=t.seq,
        arrival_time_ms=_ms(t.arrival_s, f"seq {t.seq} arrival"),
        hold_time_ms=_ms(t.hold_s, f"seq {t.seq} hold"),
    ) for t in times]


def waypoint_time_from_message(msg: Any) -> WaypointTime:
    """The timing an AMPE_WAYPOINT_TIME carries."""
    return WaypointTime(seq=msg.seq, arrival_s=msg.arrival_time_ms / 1000.0, hold_s=msg.hold_time_ms / 1000.0)


def plan_summary_message(dialect: ModuleType, *, plan_id: int, items: Sequence[MissionItem],
                         makespan_s: float, method: str, target_system: int, target_component: int) -> Any:
    """AMPE_PLAN_SUMMARY of a mission: item count and :func:`~protocol.mission.mission_crc32`."""
    return dialect.MAVLink_ampe_plan_summary_message(
        target_system=target_system, target_component=target_component, plan_id=plan_id,
        item_count=len(items), mission_crc32=mission_crc32(items), makespan_ms=_ms(makespan_s, "makespan"),
        method=int(plan_method(method)))


def custody_report_message(dialect: ModuleType, *, message_id: str, node_index: int, holder_system_id: int,
                           event: CustodyEvent, bits: float, time_s: float) -> Any:
    """AMPE_CUSTODY_REPORT of one custody event; ``bits`` rounds to a whole number of bits."""
    wire_bits = round(bits)
    if not 0 <= wire_bits <= _UINT32_MAX:
        raise ValueError(f"bits = {bits} does not fit an unsigned 32-bit count")
    return dialect.MAVLink_ampe_custody_report_message(
        message_id=data_message_id(message_id), node_index=node_index, holder_system_id=holder_system_id,
        event=int(event), bits=wire_bits, time_ms=_ms(time_s, "time"))
