"""The relay on a stepped clock (``LinkRelay.serve_stepped``, ``ampe-link --lockstep``).

A fake stepped clock stands in for the lock-step participant; the sockets are real loopback
UDP. The ground station's datagram is sent between two steps, so the relay takes it in at the
next step, stamps it with that step's time and sends it on exactly the link's delay later in
the clock's time, never sleeping more than one step at a time.
"""

from __future__ import annotations

import select
import socket

import pytest

from protocol.clock import ClockStopped
from sim_bridge.link.params import DirectionParams, LinkProfile
from sim_bridge.link.relay import LinkRelay, RelayAddresses

STEP_S = 0.02
DELAY_S = 0.05
SEND_AT_S = 0.013  # between the steps at 0 and 0.02


class _SteppedClock:
    """``sleep_until`` first looks at what reached the vehicle (stamping it with the time now),
    sends the scripted ground datagram once its time has come, then moves time on."""

    def __init__(self, relay: LinkRelay, ground: socket.socket, vehicle: socket.socket) -> None:
        self.t_s = 0.0
        self.relay = relay
        self.ground = ground
        self.vehicle = vehicle
        self.sent = False
        self.wakes_s: list[float] = []
        self.received: list[tuple[float, bytes]] = []

    def now_s(self) -> float:
        return self.t_s

    def sleep_until(self, t_s: float) -> None:
        readable, _, _ = select.select([self.vehicle], [], [], 0.05 if self.sent else 0.0)
        if readable:
            self.received.append((self.t_s, self.vehicle.recv(2048)))
            raise ClockStopped(self.t_s, "the frame is through")
        if not self.sent and t_s >= SEND_AT_S:
            self.ground.sendto(b"frame", ("127.0.0.1", self.relay.ground_port))
            self.sent = True
        if t_s > 1.0:
            raise ClockStopped(self.t_s, "no frame came through")
        self.wakes_s.append(t_s)
        self.t_s = t_s


def test_a_frame_is_taken_in_at_the_next_step_and_leaves_its_delay_later_in_clock_time() -> None:
    fixed = DirectionParams(delay_s=DELAY_S)  # no rate, jitter or loss: due = taken in + delay
    with (
        socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as ground,
        socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as vehicle,
    ):
        ground.bind(("127.0.0.1", 0))
        vehicle.bind(("127.0.0.1", 0))
        relay = LinkRelay(link_profile=LinkProfile(name="fixed", up=fixed, down=fixed),
                          addresses=RelayAddresses(vehicle_peer=vehicle.getsockname()), seed=1)
        try:
            clock = _SteppedClock(relay, ground, vehicle)
            relay.serve_stepped(clock, STEP_S)  # returns on the clock's stop
            stats = relay.stats()
        finally:
            relay.stop()
    assert [data for _, data in clock.received] == [b"frame"]
    taken_in_s = STEP_S  # the first step after SEND_AT_S
    assert clock.received[0][0] == pytest.approx(taken_in_s + DELAY_S)
    gaps_s = [b - a for a, b in zip([0.0, *clock.wakes_s], clock.wakes_s, strict=False)]
    assert max(gaps_s) <= STEP_S + 1e-12  # it looks at its sockets every step
    # The statistics are in the clock's seconds too: the frame's one-way latency is the delay.
    assert stats["up"]["latency_median_s"] == pytest.approx(DELAY_S)
    assert stats["elapsed_s"] == pytest.approx(clock.t_s)


def test_a_step_must_be_positive() -> None:
    fixed = DirectionParams(delay_s=DELAY_S)
    relay = LinkRelay(link_profile=LinkProfile(name="fixed", up=fixed, down=fixed),
                      addresses=RelayAddresses(), seed=1)
    try:
        with (
            socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as ground,
            pytest.raises(ValueError, match="step_s"),
        ):
            relay.serve_stepped(_SteppedClock(relay, ground, ground), 0.0)
    finally:
        relay.stop()
