"""Clocks: wall and manual basics; the lock-step protocol over the in-memory bus, threads as participants."""

import math
import threading
from collections.abc import Callable

import pytest

from protocol.bus import InMemoryBus
from protocol.clock import (
    ClockDropped,
    ClockError,
    ClockJoin,
    ClockRelease,
    ClockStopped,
    DroppedParticipant,
    LockstepClockMaster,
    LockstepClockParticipant,
    LockstepSettings,
    LockstepSummary,
    ManualClock,
    WallClock,
)
from protocol.codec import decode, encode
from protocol.keys import CLOCK_HEARTBEAT_KEY, ClockRole, clock_key

JOIN_TIMEOUT_S = 10.0


def test_wall_clock_is_monotonic_and_sleeps_until_the_target() -> None:
    clock = WallClock()
    t0 = clock.now_s()
    clock.sleep_until(t0 + 0.02)
    assert clock.now_s() >= t0 + 0.02
    clock.sleep_until(t0)  # already past: returns at once
    assert clock.now_s() >= t0 + 0.02


def test_wall_clock_epoch() -> None:
    clock = WallClock(epoch_monotonic_s=0.0)
    assert clock.now_s() > WallClock().now_s()


def test_manual_clock_jumps_and_never_goes_back() -> None:
    clock = ManualClock(start_s=5.0)
    clock.sleep_until(7.5)
    assert clock.now_s() == 7.5
    clock.sleep_until(1.0)
    assert clock.now_s() == 7.5
    clock.advance(0.5)
    assert clock.now_s() == 8.0
    with pytest.raises(ValueError, match="dt_s"):
        clock.advance(-1.0)


@pytest.mark.parametrize(
    "kwargs",
    [{"step_s": 0.0}, {"step_s": math.inf}, {"real_time_factor": 0.0}, {"participant_timeout_s": 0.0}],
)
def test_settings_are_validated(kwargs: dict[str, float]) -> None:
    with pytest.raises(ValueError, match=next(iter(kwargs))):
        LockstepSettings(**kwargs)  # type: ignore[arg-type]


# --- lock-step ---------------------------------------------------------------------------------


def _periodic(period_s: float) -> Callable[[LockstepClockParticipant], None]:
    def loop(clock: LockstepClockParticipant) -> None:
        while True:
            clock.sleep_until(clock.now_s() + period_s)
    return loop


class _Run:
    """A master and participant threads on one in-memory bus; records the times each participant sees."""

    def __init__(self, settings: LockstepSettings,
                 loops: dict[str, Callable[[LockstepClockParticipant], None]], *,
                 on_drop: Callable[[DroppedParticipant], None] | None = None,
                 bus: InMemoryBus | None = None) -> None:
        self.bus = bus or InMemoryBus()
        self.master = LockstepClockMaster(self.bus, settings, on_drop=on_drop)
        self.times: dict[str, list[float]] = {pid: [] for pid in loops}
        self.ends: dict[str, BaseException] = {}
        self._threads = [threading.Thread(target=self._participant, args=(pid, loop), daemon=True)
                         for pid, loop in loops.items()]

    def _participant(self, pid: str, loop: Callable[[LockstepClockParticipant], None]) -> None:
        clock = LockstepClockParticipant(self.bus, pid, join_timeout_s=JOIN_TIMEOUT_S)
        times = self.times[pid]
        times.append(clock.now_s())
        original = clock.sleep_until

        def recording_sleep(t_s: float) -> None:
            original(t_s)
            times.append(clock.now_s())

        clock.sleep_until = recording_sleep  # type: ignore[method-assign]
        try:
            loop(clock)
        except ClockError as exc:
            self.ends[pid] = exc
        finally:
            clock.close()

    def start(self) -> None:
        self.master.start()
        for t in self._threads:
            t.start()

    def run(self) -> LockstepSummary:
        self.start()
        summary = self.master.join(timeout_s=30.0)
        for t in self._threads:
            t.join(timeout=10.0)
            assert not t.is_alive(), "participant did not end after the master stopped"
        self.master.close()
        return summary


def test_participants_see_grid_times_and_the_master_skips_steps_nobody_needs() -> None:
    settings = LockstepSettings(step_s=0.01, until_s=1.0, expected_participants=("fast", "slow"))
    run = _Run(settings, {"fast": _periodic(0.05), "slow": _periodic(0.1)})
    summary = run.run()
    assert run.times["fast"] == [pytest.approx(0.05 * k, abs=1e-12) for k in range(21)]
    assert run.times["slow"] == [pytest.approx(0.1 * k, abs=1e-12) for k in range(11)]
    # Only the 20 multiples of 0.05 s were visited, not the 100 grid steps.
    assert summary.advances == 20
    assert summary.t_s == pytest.approx(1.0)
    assert "until_s" in summary.reason
    assert all(isinstance(e, ClockStopped) for e in run.ends.values())


def test_off_grid_wake_times_round_up_to_the_grid() -> None:
    def loop(clock: LockstepClockParticipant) -> None:
        clock.sleep_until(0.015)
        clock.sleep_until(0.03 + 1e-15)  # float noise above a grid point: not rounded up
        clock.sleep_until(0.031)

    run = _Run(LockstepSettings(step_s=0.01, expected_participants=("p",)), {"p": loop})
    summary = run.run()
    assert run.times["p"] == pytest.approx([0.0, 0.02, 0.03, 0.04])
    assert summary.reason == "no participants left"


def _scenario_times(real_time_factor: float | None) -> tuple[dict[str, list[float]], LockstepSummary]:
    def irregular(clock: LockstepClockParticipant) -> None:
        k = 0
        while True:
            k += 1
            clock.sleep_until(clock.now_s() + 0.01 * (1 + k % 3))

    settings = LockstepSettings(step_s=0.01, until_s=0.2, real_time_factor=real_time_factor,
                                expected_participants=("a", "b", "c"))
    run = _Run(settings, {"a": _periodic(0.01), "b": irregular, "c": _periodic(0.07)})
    summary = run.run()
    return run.times, summary


def test_same_sim_times_as_fast_as_possible_and_in_real_time() -> None:
    fast_times, fast = _scenario_times(None)
    paced_times, paced = _scenario_times(1.0)
    assert fast_times == paced_times
    assert fast.advances == paced.advances == 20
    # Pacing at real time cannot finish 0.2 s of sim time in less than 0.2 s of wall time.
    assert paced.wall_s >= 0.19


def test_nobody_is_released_before_all_expected_participants_join() -> None:
    bus = InMemoryBus()
    master = LockstepClockMaster(bus, LockstepSettings(expected_participants=("a", "b"), until_s=0.05))
    master.start()
    joined_a, woke_a = threading.Event(), threading.Event()
    first: list[LockstepClockParticipant] = []

    def participant_a() -> None:
        clock = LockstepClockParticipant(bus, "a", join_timeout_s=JOIN_TIMEOUT_S)
        first.append(clock)
        joined_a.set()
        clock.sleep_until(0.05)
        woke_a.set()
        clock.close()

    thread = threading.Thread(target=participant_a, daemon=True)
    thread.start()
    assert not joined_a.wait(0.3), "a was released while b had not joined"
    assert master.participants == ("a",)
    second = LockstepClockParticipant(bus, "b", join_timeout_s=JOIN_TIMEOUT_S)
    assert joined_a.wait(5.0)
    assert second.now_s() == first[0].now_s() == 0.0
    with pytest.raises(ClockStopped):
        second.sleep_until(1.0)
    assert woke_a.wait(5.0)
    assert first[0].now_s() == pytest.approx(0.05)
    summary = master.join(timeout_s=5.0)
    assert summary.t_s == pytest.approx(0.05)
    master.close()


def test_a_silent_participant_is_dropped_and_reported() -> None:
    bus = InMemoryBus()
    drops: list[DroppedParticipant] = []
    broadcasts: list[ClockDropped] = []
    bus.subscribe(clock_key(ClockRole.DROPPED, "zombie"),
                  lambda k, p: broadcasts.append(decode(p, ClockDropped, key=k)))
    settings = LockstepSettings(until_s=0.1, participant_timeout_s=0.3,
                                expected_participants=("zombie", "ok"))
    run = _Run(settings, {"ok": _periodic(0.01)}, on_drop=drops.append, bus=bus)
    # "zombie" joins by hand and then never acknowledges its release.
    bus.publish(clock_key(ClockRole.JOIN, "zombie"), encode(ClockJoin(participant_id="zombie")))
    summary = run.run()
    assert [d.participant_id for d in summary.dropped] == ["zombie"]
    assert drops == list(summary.dropped)
    assert drops[0].t_s == 0.0 and drops[0].waited_s >= 0.3
    assert [b.participant_id for b in broadcasts] == ["zombie"]
    assert run.times["ok"][-1] == pytest.approx(0.1)


def test_a_removed_participant_no_longer_holds_the_clock() -> None:
    """``remove``: the owner of a participant it knows is gone (here one that joined and never
    acks) frees the clock at once, with no drop recorded; the others run on to ``until_s``."""
    bus = InMemoryBus()
    settings = LockstepSettings(until_s=0.1, participant_timeout_s=60.0,
                                expected_participants=("gone", "ok"))
    run = _Run(settings, {"ok": _periodic(0.01)}, bus=bus)
    released = threading.Event()  # the clock has started: "gone" now holds it, running
    bus.subscribe(clock_key(ClockRole.RELEASE, "gone"), lambda k, p: released.set())
    bus.publish(clock_key(ClockRole.JOIN, "gone"), encode(ClockJoin(participant_id="gone")))
    run.start()
    assert released.wait(10.0), "the master never started"
    run.master.remove("gone")
    summary = run.master.join(timeout_s=10.0)  # well before the 60 s timeout would drop it
    run.master.close()
    assert summary.dropped == () and summary.t_s == pytest.approx(0.1)
    assert run.times["ok"][-1] == pytest.approx(0.1)


def test_dropped_participant_learns_it_was_dropped() -> None:
    bus = InMemoryBus()
    master = LockstepClockMaster(bus, LockstepSettings(participant_timeout_s=0.2, stop_when_empty=False))
    master.start()
    slow = LockstepClockParticipant(bus, "slow", join_timeout_s=JOIN_TIMEOUT_S)
    # It holds sim time (never acks) past the timeout, then tries to continue.
    master_dropped = threading.Event()
    bus.subscribe(clock_key(ClockRole.DROPPED, "slow"), lambda k, p: master_dropped.set())
    assert master_dropped.wait(5.0)
    with pytest.raises(ClockError, match="dropped"):
        slow.sleep_until(1.0)
    master.close()


def test_sleeping_forever_stops_the_clock_and_garbage_is_ignored() -> None:
    bus = InMemoryBus()
    master = LockstepClockMaster(bus, LockstepSettings(expected_participants=("p",)))
    master.start()
    clock = LockstepClockParticipant(bus, "p", join_timeout_s=JOIN_TIMEOUT_S)
    bus.publish(clock_key(ClockRole.ACK, "p"), b"not json")
    bus.publish(clock_key(ClockRole.ACK, "p"), b'{"participant_id":"p","seq":99,"wake_s":5.0}')  # stale seq
    clock.sleep_until(0.03)
    assert clock.now_s() == pytest.approx(0.03)
    with pytest.raises(ClockStopped) as info:
        clock.sleep_until(math.inf)
    assert "sleeps" in info.value.reason
    assert master.join(timeout_s=5.0).advances == 1
    master.close()


def test_join_without_master_times_out() -> None:
    with pytest.raises(ClockError, match="no lock-step master"):
        LockstepClockParticipant(InMemoryBus(), "alone", join_timeout_s=0.3, rejoin_interval_s=0.05)


def test_a_participant_notices_a_dead_master() -> None:
    bus = InMemoryBus()
    # A stand-in master that lets "p" join and then falls silent for good.
    bus.subscribe(clock_key(ClockRole.JOIN, "p"), lambda k, p: bus.publish(
        clock_key(ClockRole.RELEASE, "p"), encode(ClockRelease(participant_id="p", seq=1, t_s=0.0))))
    clock = LockstepClockParticipant(bus, "p", join_timeout_s=JOIN_TIMEOUT_S, master_timeout_s=0.3)
    with pytest.raises(ClockError, match="nothing from the lock-step master"):
        clock.sleep_until(1.0)


def test_heartbeats_keep_a_long_wait_alive() -> None:
    bus = InMemoryBus()
    heartbeats: list[bytes] = []
    bus.subscribe(CLOCK_HEARTBEAT_KEY, lambda k, p: heartbeats.append(p))
    master = LockstepClockMaster(bus, LockstepSettings(expected_participants=("hog", "waiter"), until_s=0.1,
                                                       heartbeat_interval_s=0.05))
    master.start()
    hog_done = threading.Event()

    def hog() -> None:
        clock = LockstepClockParticipant(bus, "hog", join_timeout_s=JOIN_TIMEOUT_S)
        # Holds sim time for 0.6 s of wall time, twice the waiter's master timeout.
        hog_done.wait(0.6)
        clock.close()

    thread = threading.Thread(target=hog, daemon=True)
    thread.start()
    waiter = LockstepClockParticipant(bus, "waiter", join_timeout_s=JOIN_TIMEOUT_S, master_timeout_s=0.3)
    waiter.sleep_until(0.05)
    assert waiter.now_s() == pytest.approx(0.05)
    assert len(heartbeats) >= 5
    with pytest.raises(ClockStopped):
        waiter.sleep_until(1.0)
    thread.join(5.0)
    master.close()
