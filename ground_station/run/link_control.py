"""The link emulator's JSON control port, as the ground station uses it (one datagram each way).

Used to put the emulator's time constants on mission time when it keeps wall time (``ampe fly
--clock wall``; on the lock-step clock it keeps mission time itself): when the simulation runs at
``real_time_factor`` x wall time, every delay the emulator applies in wall seconds is
divided by the factor and every rate multiplied by it, so that measured in mission seconds
the link is exactly its profile (bandwidth, latency, jitter; losses are per frame and do
not scale).
"""

from __future__ import annotations

import json
import socket
from typing import Any

_SCALED_DELAYS = ("delay_s", "jitter_s", "reorder_hold_s")


class LinkControlError(RuntimeError):
    """The emulator refused a command or did not answer."""


def link_command(port: int, cmd: str, *, timeout_s: float = 2.0, **fields: Any) -> dict[str, Any]:
    """Send ``{"cmd": cmd, **fields}`` to ``127.0.0.1:port``; the reply, or :class:`LinkControlError`."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.settimeout(timeout_s)
        sock.sendto(json.dumps({"cmd": cmd, **fields}).encode(), ("127.0.0.1", port))
        try:
            data, _ = sock.recvfrom(65_535)
        except TimeoutError as error:
            raise LinkControlError(f"no answer from the link emulator's control port {port}") from error
    reply: dict[str, Any] = json.loads(data)
    if not reply.get("ok"):
        raise LinkControlError(f"link emulator refused {cmd!r}: {reply.get('error')}")
    return reply


def scale_to_mission_time(port: int, real_time_factor: float) -> dict[str, dict[str, Any]]:
    """Rescale both directions' delays and rates by ``real_time_factor``; returns the new parameters."""
    params: dict[str, dict[str, Any]] = link_command(port, "stats")["stats"]["params"]
    out: dict[str, dict[str, Any]] = {}
    for direction in ("up", "down"):
        current = params[direction]
        changes: dict[str, Any] = {name: float(current[name]) / real_time_factor for name in _SCALED_DELAYS}
        if current.get("rate_bps") is not None:
            changes["rate_bps"] = float(current["rate_bps"]) * real_time_factor
        reply = link_command(port, "degrade", direction=direction, set=changes)
        out[direction] = reply["params"][0]
    return out
