"""The relay's loop releases each frame at the time the link model gives, on a fake clock.

The relay's kernel wait (``select``) is replaced by one that jumps a :class:`ManualClock`
forward by exactly the timeout it is handed, or to the next scripted datagram if that comes
first; the sockets are real loopback UDP. So the release times seen here are the relay's
own scheduling: the waits it asks for and what it sends when it wakes.
"""

from __future__ import annotations

import select
import socket
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from types import SimpleNamespace
from typing import Any

import pytest

from protocol.clock import ManualClock
from sim_bridge.link import relay as relay_module
from sim_bridge.link.params import DirectionParams, LinkProfile
from sim_bridge.link.relay import LinkRelay, RelayAddresses

DELAY_S = 0.0100
ARRIVALS_S = [0.0, 0.0003, 0.0011, 0.0250]  # ground station sends at these (fake) times


class _ScriptedWait:
    """Stands in for ``select.select``: fake time moves by the timeout, or to the next send."""

    def __init__(self, clock: ManualClock, relay: LinkRelay, ground: socket.socket) -> None:
        self.clock = clock
        self.relay = relay
        self.ground = ground
        self.to_send = [(t_s, f"frame {i}".encode()) for i, t_s in enumerate(ARRIVALS_S)]
        self.timeouts_s: list[float] = []
        self.released: list[tuple[float, bytes]] = []  # (fake time, datagram) sent to the vehicle

    def select(self, rlist: list[Any], wlist: list[Any], xlist: list[Any], timeout_s: float) -> Any:
        self.timeouts_s.append(timeout_s)
        if len(self.released) == len(ARRIVALS_S):
            self.relay.request_stop()
            return [], [], []
        wake_s = self.clock.now_s() + timeout_s
        if self.to_send and self.to_send[0][0] <= wake_s:
            t_s, datagram = self.to_send.pop(0)
            self.clock.advance(max(0.0, t_s - self.clock.now_s()))
            self.ground.sendto(datagram, ("127.0.0.1", self.relay.ground_port))
            return select.select(rlist, wlist, xlist, 5.0)  # the datagram is there: returns at once
        self.clock.advance(timeout_s)
        return [], [], []


@contextmanager
def _rig() -> Iterator[tuple[ManualClock, LinkRelay, socket.socket, socket.socket]]:
    fixed = DirectionParams(delay_s=DELAY_S)  # no rate, jitter or loss: due = arrival + delay
    link = LinkProfile(name="fixed", up=fixed, down=fixed)
    with (
        socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as ground,
        socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as vehicle,
    ):
        ground.bind(("127.0.0.1", 0))
        vehicle.bind(("127.0.0.1", 0))
        clock = ManualClock()
        relay = LinkRelay(
            link_profile=link,
            addresses=RelayAddresses(vehicle_peer=vehicle.getsockname()),
            seed=1,
            clock=clock,
        )
        try:
            yield clock, relay, ground, vehicle
        finally:
            relay.stop()


def test_each_frame_leaves_when_due_and_waits_are_not_rounded(monkeypatch: pytest.MonkeyPatch) -> None:
    with _rig() as (clock, relay, ground, _vehicle):
        wait = _ScriptedWait(clock, relay, ground)
        monkeypatch.setattr(relay_module, "select", SimpleNamespace(select=wait.select))
        vehicle_side = relay._vehicle  # the release times are what is under test
        send_to_vehicle = vehicle_side.send

        def record_and_send(datagram: bytes) -> None:
            wait.released.append((clock.now_s(), datagram))
            send_to_vehicle(datagram)

        monkeypatch.setattr(vehicle_side, "send", record_and_send)
        thread = threading.Thread(target=relay.serve, daemon=True)
        thread.start()
        thread.join(timeout=30.0)  # a guard against a hang, not a timing assertion
        assert not thread.is_alive(), "the relay loop did not stop"

    assert [datagram for _, datagram in wait.released] == [f"frame {i}".encode() for i in range(4)]
    released_s = [t_s for t_s, _ in wait.released]
    assert released_s == pytest.approx([t_s + DELAY_S for t_s in ARRIVALS_S], abs=1e-12)
    # Between the frames due at 10.0, 10.3 and 11.1 ms the relay asks for waits of 0.3 and
    # 0.8 ms: exactly the gaps, not rounded up to whole milliseconds.
    assert any(t_s == pytest.approx(0.0003, abs=1e-12) for t_s in wait.timeouts_s)
    assert any(t_s == pytest.approx(0.0008, abs=1e-12) for t_s in wait.timeouts_s)
    assert all(t_s <= relay_module._IDLE_POLL_S for t_s in wait.timeouts_s)
