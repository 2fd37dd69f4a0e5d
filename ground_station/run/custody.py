"""Custody accounting of a finished run: every data message by id, collected = delivered + still held.

Three independent witnesses, each the holder's own record:

* the **nodes** (``ampe-sim``'s last word, its ``stopped`` event: :func:`node_custody_from_events`):
  which message each node still holds, and to which UAV it handed its message over (a node
  deletes its copy only when the UAV acknowledged it; that UAV must have a record of it,
  held or settled, else ``node_handovers_unrecorded``);
* each **UAV**'s companion (its last status file, ``data``): ``held``, the messages still in its
  buffer, and ``settled``, those it handed on and the next holder acknowledged;
* the **base** ledger: the messages delivered.

*Collected* is every message that left a node or entered a UAV's buffer. A message is *lost* when
it was collected but is neither delivered nor held by any UAV at the end: a custody transfer
dropped it. A message both held and delivered is not lost: the base's acknowledgement had not
reached the UAV when the run stopped (``acks_in_flight``). A witness that is missing (no node
record from the simulator, a companion without a readable status) makes the accounting
incomplete rather than balanced.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from typing import Any


def node_custody_from_events(events: Iterable[Mapping[str, Any]]) -> dict[str, Any] | None:
    """The ``node_custody`` of ``ampe-sim``'s ``stopped`` event, or None if it never said."""
    stopped = next((e for e in events if e.get("event") == "stopped"), None)
    custody = None if stopped is None else stopped.get("node_custody")
    return dict(custody) if isinstance(custody, Mapping) else None


def custody_accounting(node_custody: Mapping[str, Any] | None, companion_status: Mapping[str, Any],
                       delivered_ids: Sequence[str]) -> dict[str, Any]:
    """The summary's ``custody`` section (see the module docstring).

    ``companion_status`` maps each UAV to its companion's last status (``{"data": {"held": [...],
    "settled": [...]}}``, or anything else when it is unreadable); ``delivered_ids`` are the
    ledger's message ids.
    """
    missing: list[str] = []
    nodes_gave: dict[str, dict[str, str | None]] = {}
    nodes_still_hold: list[str] = []
    if node_custody is None:
        missing.append("nodes: ampe-sim reported no node custody")
    else:
        for node_id, record in sorted(node_custody.items()):
            message_id = str(record["message_id"])
            if record.get("holding"):
                nodes_still_hold.append(message_id)
            else:
                to = record.get("handed_over_to")
                nodes_gave[node_id] = {"message_id": message_id, "to": None if to is None else str(to)}
    held: dict[str, list[str]] = {}
    settled: dict[str, list[str]] = {}
    for uav_id, status in sorted(companion_status.items()):
        data = status.get("data") if isinstance(status, Mapping) else None
        if not isinstance(data, Mapping):
            missing.append(f"{uav_id}: no custody in its companion's status")
            continue
        held[uav_id] = sorted(str(m) for m in data.get("held", ()))
        settled[uav_id] = sorted(str(m) for m in data.get("settled", ()))
    delivered = set(delivered_ids)
    still_held = {m for ids in held.values() for m in ids}
    given = {str(g["message_id"]) for g in nodes_gave.values()}
    collected = given | still_held | {m for ids in settled.values() for m in ids}
    lost = collected - delivered - still_held
    chain_breaks = []  # the first link of every chain: the UAV a node handed over to keeps a record
    for node_id, g in nodes_gave.items():
        receiver, given_id = g["to"], str(g["message_id"])
        if receiver is not None and receiver in held and given_id in (*held[receiver], *settled[receiver]):
            continue
        if receiver not in held and receiver in companion_status:
            continue  # that companion's status is missing: reported above
        chain_breaks.append(f"{node_id} -> {receiver}: {given_id}")
    return {
        "nodes_gave": nodes_gave,
        "nodes_still_hold": nodes_still_hold,
        "uavs_held": held,
        "uavs_settled": settled,
        "delivered": sorted(delivered),
        "collected": sorted(collected),
        "still_held": sorted(still_held - delivered),
        "acks_in_flight": sorted(still_held & delivered),
        "lost": sorted(lost),
        "node_handovers_unrecorded": chain_breaks,
        "delivered_never_collected": sorted(delivered - collected),
        "missing_witnesses": missing,
        "balanced": not (lost or chain_breaks or missing) and delivered <= collected,
    }
