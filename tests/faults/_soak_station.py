"""The soak's ground station: the common agent on the lock-step clock, talking MAVLink to ``ampe-sim``.

``python -m tests.faults._soak_station SCENARIO --zenoh EP --vehicle UAV:SYSID:PORT ... --out FILE``

It runs what ``ampe fly`` runs at the base (telemetry, nodes, planner replanning every
``replan_period_s``, one uplink per UAV, the base radio endpoint and its ledger) with a
:class:`~protocol.clock.LockstepClockParticipant` as its clock instead of the scaled wall clock,
so hours of mission time pass as fast as the simulator and the planner allow. It ticks until the
clock stops, then writes what it did (ticks, replans, uploads) to ``--out`` as JSON.

``--inject-leak`` is a fault for the soak's own check (:mod:`tests.faults.test_soak` shows it is
caught): the station keeps every telemetry message it takes from its links, with its fields as a
dict and as a line of text, in a list that is never emptied, as a forgotten debug log would.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from ground_station.agent.base_radio import BaseRadio
from ground_station.agent.common import CommonAgent, CommonAgentSettings
from ground_station.agent.link import UavLink
from ground_station.ledger import DataLedger
from protocol.bus import ZenohBus, ZenohSettings
from protocol.clock import ClockStopped, LockstepClockParticipant
from protocol.mavlink import open_udp_endpoint
from protocol.scenario import load_scenario

PARTICIPANT_ID = "station"
GCS_SYSTEM_ID = 255
GCS_COMPONENT_ID = 190


def _vehicle(text: str) -> tuple[str, int, int]:
    uav_id, sysid, port = text.split(":")
    return uav_id, int(sysid), int(port)


def _keep_every_message(link: UavLink, kept: list[Any]) -> None:
    """The injected leak: ``link``'s telemetry, as the agent drains it, also appended to ``kept``
    with each message's fields and its text."""
    drain = link.drain_telemetry

    def drain_and_keep() -> list[Any]:
        messages = drain()
        kept.extend((msg, msg.to_dict(), str(msg)) for msg in messages)
        return messages

    link.drain_telemetry = drain_and_keep  # type: ignore[method-assign]


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="soak-station", description=__doc__)
    parser.add_argument("scenario", type=Path)
    parser.add_argument("--zenoh", required=True, help="zenoh router endpoint (the clock and the radio)")
    parser.add_argument("--vehicle", type=_vehicle, action="append", required=True,
                        help="UAV:SYSID:GCS_PORT of a vehicle ampe-sim hosts (repeatable)")
    parser.add_argument("--ledger", type=Path, required=True, help="the base's data ledger file")
    parser.add_argument("--planner-budget-wall-s", type=float, default=1.0)
    parser.add_argument("--out", type=Path, required=True, help="JSON file written at the end")
    parser.add_argument("--inject-leak", action="store_true",
                        help="fault: keep every telemetry message received, forever")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    logging.basicConfig(level=logging.WARNING, stream=sys.stderr)
    scenario = load_scenario(args.scenario)
    bus = ZenohBus.open(ZenohSettings(mode="client", connect_endpoints=(args.zenoh,)))
    links = {
        uav_id: UavLink(uav_id, open_udp_endpoint(connect=("127.0.0.1", port), system_id=GCS_SYSTEM_ID,
                                                  component_id=GCS_COMPONENT_ID), target_system=sysid)
        for uav_id, sysid, port in args.vehicle
    }
    leaked: list[Any] = []
    if args.inject_leak:
        for link in links.values():
            _keep_every_message(link, leaked)
    ledger = DataLedger(args.ledger)
    clock = LockstepClockParticipant(bus, PARTICIPANT_ID, join_timeout_s=60.0)
    radio = BaseRadio(bus, ledger, node_ids=[n.id for n in scenario.nodes], pos_ned_m=scenario.base.pos_ned_m,
                      now_s=clock.now_s)
    settings = CommonAgentSettings(planner_budget_wall_s=args.planner_budget_wall_s,
                                   acceptance_radius_m=2.0 * scenario.planner.d_wp_m)
    agent = CommonAgent(scenario, links, clock=clock, bus=bus, ledger=ledger, settings=settings, start_s=1.0)
    ticks = 0
    stopped = ""
    try:
        while True:
            clock.sleep_until(agent.next_tick_s)
            agent.step()
            ticks += 1
    except ClockStopped as stop:
        stopped = stop.reason
    finally:
        agent.close()
        radio.close()
        for link in links.values():
            link.close()
        clock.close()
        bus.close()
        ledger.close()
    records = agent.planner.records
    result = {
        "ticks": ticks,
        "stopped": stopped,
        "t_s": clock.now_s(),
        "replans": len(records),
        "replans_adopted": sum(1 for r in records if r.adopted),
        "uploads": {u: sum(1 for r in up.records if r.result == "success")
                    for u, up in agent.uplinks.items()},
        "uploads_failed": {u: sum(1 for r in up.records if r.result != "success")
                           for u, up in agent.uplinks.items()},
        "telemetry_messages": {u: t.messages for u, t in agent.telemetry.uavs.items()},
        "delivered": list(ledger.delivered_ids()),
        "track_points": {u: len(h) for u, h in agent.telemetry.history.items()},
        "messages_leaked": len(leaked),
    }
    args.out.write_text(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
