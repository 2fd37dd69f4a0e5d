"""Mission time for the ground station when the simulator paces itself on the wall clock.

``ampe-sim`` and ``ampe-link`` keep wall time (their link timers are wall timers), and the
simulator holds its sim time to ``real_time_factor`` x wall time. The ground station then
counts mission seconds the same way, aligned once to the vehicles' own clock (the
``time_boot_ms`` of their first position report), so a plan's times and the telemetry's
times are on one time base.
"""

from __future__ import annotations

import threading
import time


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
