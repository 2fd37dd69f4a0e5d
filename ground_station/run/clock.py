"""Mission time for the ground station: the scaled wall clock or the lock-step clock.

Either way the MAVLink protocol timers keep wall time, set for ``real_time_factor`` (mission
seconds per wall second), which both clocks carry.

* :class:`ScaledWallClock`: the simulator holds its sim time to ``real_time_factor`` x wall
  time, the link emulators are rescaled by it, and the ground station counts mission seconds
  the same way, aligned once to the
  vehicles' own clock (the ``time_boot_ms`` of their first position report), so a plan's
  times and the telemetry's times are on one time base.
* :class:`LockstepMissionClock`: the simulator, the link emulators, the companions and the
  station are participants of one lock-step clock (:mod:`protocol.clock`), whose master paces
  it at ``real_time_factor``; the vehicles' clock is the lock-step time itself.
"""

from __future__ import annotations

import threading
import time
from typing import Protocol

from protocol.clock import LockstepClockParticipant


class MissionClock(Protocol):
    """The station's mission clock: a :class:`~protocol.clock.Clock` with its pace and a way to
    end every wait at shutdown."""

    real_time_factor: float

    def now_s(self) -> float: ...

    def sleep_until(self, t_s: float) -> None: ...

    def interrupt(self) -> None: ...


class ScaledWallClock:
    """``now_s() = t0_s + real_time_factor * (monotonic - epoch_s)``; thread-safe.

    ``epoch_s`` defaults to now. The monotonic clock is the machine's (``CLOCK_MONOTONIC``), so
    a clock rebuilt in another process from :attr:`t0_s` and :attr:`epoch_s` counts the same
    mission time (the ground station's own process and ``ampe fly``).
    """

    def __init__(self, real_time_factor: float, *, now_s: float = 0.0, epoch_s: float | None = None) -> None:
        if not real_time_factor > 0:
            raise ValueError(f"real_time_factor must be > 0, got {real_time_factor}")
        self.real_time_factor = real_time_factor
        self.epoch_s = time.monotonic() if epoch_s is None else epoch_s
        self.t0_s = now_s
        self._stop = threading.Event()

    def now_s(self) -> float:
        return self.t0_s + self.real_time_factor * (time.monotonic() - self.epoch_s)

    def sleep_until(self, t_s: float) -> None:
        """Wait (on an event, so :meth:`interrupt` ends it early) until ``now_s() >= t_s``."""
        while (remaining_s := (t_s - self.now_s()) / self.real_time_factor) > 0:
            if self._stop.wait(remaining_s):
                return

    def interrupt(self) -> None:
        """Make every current and future :meth:`sleep_until` return at once (shutdown)."""
        self._stop.set()


class LockstepMissionClock:
    """The station's participant of the lock-step clock, paced by its master at ``real_time_factor``.

    A participant's time moves only when it is released, and other threads of the station read
    it (the uplink workers stamp their records, the base radio its ledger entries): so
    :meth:`sleep_until` waits in hops of at most ``resolution_s`` of mission time, and that is
    the most those stamps lag. :meth:`interrupt` ends every wait within one hop. When the master
    stops, :meth:`sleep_until` raises :class:`~protocol.clock.ClockStopped`.
    """

    def __init__(self, participant: LockstepClockParticipant, real_time_factor: float, *,
                 resolution_s: float = 0.1) -> None:
        if not real_time_factor > 0:
            raise ValueError(f"real_time_factor must be > 0, got {real_time_factor}")
        if not resolution_s > 0:
            raise ValueError(f"resolution_s must be > 0, got {resolution_s}")
        self.participant = participant
        self.real_time_factor = real_time_factor
        self.resolution_s = resolution_s
        self._stop = threading.Event()

    def now_s(self) -> float:
        return self.participant.now_s()

    def sleep_until(self, t_s: float) -> None:
        while not self._stop.is_set() and (now_s := self.participant.now_s()) < t_s:
            self.participant.sleep_until(min(t_s, now_s + self.resolution_s))

    def interrupt(self) -> None:
        """Make every current and future :meth:`sleep_until` return within one hop (shutdown)."""
        self._stop.set()

    def close(self) -> None:
        """Leave the lock-step clock."""
        self.interrupt()
        self.participant.close()
