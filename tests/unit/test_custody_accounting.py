"""The custody accounting of a run (ground_station.run.custody) on hand-made witness records."""

from __future__ import annotations

from typing import Any

from ground_station.run.custody import custody_accounting, node_custody_from_events

NODES = {
    "n1": {"message_id": "msg-n1", "holding": False, "handed_over_to": "uav1"},
    "n2": {"message_id": "msg-n2", "holding": False, "handed_over_to": "uav2"},
    "n3": {"message_id": "msg-n3", "holding": True, "handed_over_to": None},
}


def _status(held: list[str], settled: list[str]) -> dict[str, Any]:
    return {"mode": "GUIDED", "data": {"held": held, "settled": settled}}


def test_a_run_that_delivered_relayed_and_still_holds_balances() -> None:
    # n1: uav1 -> base; n2: uav2 relayed it to uav1, which still holds it.
    companions = {"uav1": _status(["msg-n2"], ["msg-n1"]), "uav2": _status([], ["msg-n2"])}
    custody = custody_accounting(NODES, companions, ["msg-n1"])
    assert custody["balanced"], custody
    assert custody["collected"] == ["msg-n1", "msg-n2"]
    assert custody["still_held"] == ["msg-n2"] and custody["nodes_still_hold"] == ["msg-n3"]
    assert custody["lost"] == [] and custody["acks_in_flight"] == []


def test_an_acknowledgement_still_in_flight_is_not_a_loss() -> None:
    companions = {"uav1": _status(["msg-n1"], []), "uav2": _status(["msg-n2"], [])}
    custody = custody_accounting(NODES, companions, ["msg-n1"])
    assert custody["balanced"] and custody["acks_in_flight"] == ["msg-n1"]


def test_a_settled_message_the_base_does_not_hold_is_lost() -> None:
    companions = {"uav1": _status([], ["msg-n1"]), "uav2": _status(["msg-n2"], [])}
    custody = custody_accounting(NODES, companions, [])
    assert custody["lost"] == ["msg-n1"] and not custody["balanced"]


def test_a_node_handover_the_uav_has_no_record_of_is_a_break() -> None:
    companions = {"uav1": _status([], []), "uav2": _status(["msg-n2"], [])}
    custody = custody_accounting(NODES, companions, [])
    assert custody["lost"] == ["msg-n1"]
    assert custody["node_handovers_unrecorded"] == ["n1 -> uav1: msg-n1"] and not custody["balanced"]


def test_a_missing_witness_leaves_the_accounting_incomplete() -> None:
    companions = {"uav1": {"error": "uav1.status.json: no such file"}, "uav2": _status(["msg-n2"], [])}
    custody = custody_accounting(NODES, companions, ["msg-n1"])
    assert custody["missing_witnesses"] == ["uav1: no custody in its companion's status"]
    assert not custody["balanced"] and custody["node_handovers_unrecorded"] == []
    assert not custody_accounting(None, {"uav2": _status([], [])}, [])["balanced"]


def test_the_nodes_come_from_the_simulators_stopped_event() -> None:
    events: list[dict[str, Any]] = [{"event": "ready"}, {"event": "stopped", "node_custody": NODES}]
    assert node_custody_from_events(events) == NODES
    assert node_custody_from_events([{"event": "ready"}]) is None
