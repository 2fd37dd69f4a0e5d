"""The no-data-lost check of whole-mission tests: collected = delivered + still held, by message id."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any


def assert_custody_balanced(summary: Mapping[str, Any]) -> None:
    """Fail unless the run's ``custody`` section (:mod:`ground_station.run.custody`) balances.

    Every witness (nodes, every companion, the ledger) must have reported; no message may be
    collected and then be neither delivered nor held; every node hand-over must be recorded by
    the UAV that took it; the base holds nothing no one collected.
    """
    custody = summary["custody"]
    brief = {k: custody[k] for k in ("collected", "delivered", "still_held", "uavs_held", "uavs_settled")}
    assert custody["missing_witnesses"] == [], f"custody not accounted: {custody['missing_witnesses']}"
    assert custody["lost"] == [], f"data messages lost in custody: {custody['lost']}; {brief}"
    assert custody["node_handovers_unrecorded"] == [], custody["node_handovers_unrecorded"]
    assert custody["delivered_never_collected"] == [], custody["delivered_never_collected"]
    collected = set(custody["collected"])
    assert collected == set(custody["delivered"]) | set(custody["still_held"]), brief
    assert custody["balanced"], brief
