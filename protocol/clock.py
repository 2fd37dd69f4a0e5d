"""Clocks: where every component reads time from, wall or simulated.

:class:`Clock` is two calls: ``now_s()`` and a blocking ``sleep_until(t_s)``.

* :class:`WallClock`: monotonic seconds since an epoch.
* :class:`ManualClock`: single-threaded tests; ``sleep_until`` jumps straight to ``t_s``.
* The lock-step simulation clock, shared over a :class:`~protocol.bus.Bus` by several
  processes: one :class:`LockstepClockMaster` and any number of
  :class:`LockstepClockParticipant` (each a :class:`Clock`).

Lock-step protocol (keys in :mod:`protocol.keys`, payloads via :mod:`protocol.codec`)
-------------------------------------------------------------------------------------
Sim time lives on a grid ``start_s + k * step_s``. A participant is either *running*
(it holds sim time still) or *blocked until* a wake time. ``sleep_until(t)`` publishes
an :class:`ClockAck` "done with release ``seq``, block me until ``t``" and waits. When no
participant is running, the master jumps straight to the earliest requested wake step
(no message for steps nobody needs), optionally paced at a real-time factor, and sends
a :class:`ClockRelease` only to the participants whose wake step has come; it waits for
their acks before moving again. So:

* the sequence of sim times each participant sees depends only on the participants'
  own requests, never on machine speed or the real-time factor (determinism);
* the master's cost per step is one release and one ack per participant woken, which
  is what lets a 100 Hz integrator and a few slower agents run thousands of steps/s.

A participant joins by repeating :class:`ClockJoin` until released (publishes made before
zenoh has propagated the subscriptions are lost, so joining retries); it leaves with
:class:`ClockLeave`. Nobody is released before every expected participant has joined,
so a participant that subscribes to what it needs before joining misses nothing.

A running participant that does not ack within ``participant_timeout_s`` wall seconds is
dropped: the master logs it, records it in
:attr:`LockstepClockMaster.dropped`, calls ``on_drop`` and publishes :class:`ClockDropped`.
A participant blocked far ahead is not waited on, so it is only noticed when due.

Participants that exchange data over the bus see it deterministically as long as a
message published before an ack is delivered before the next release (causal order; see
:mod:`protocol.bus` for the star topology that guarantees it with zenoh).
"""

from __future__ import annotations

import logging
import math
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol, TypeVar

from protocol.bus import Bus, Subscription
from protocol.codec import WIRE_CONFIG, Codec, PayloadError
from protocol.keys import (
    CLOCK_HEARTBEAT_KEY,
    CLOCK_STOP_KEY,
    ClockKey,
    ClockRole,
    clock_expr,
    clock_key,
    parse_key,
)

_log = logging.getLogger(__name__)

_T = TypeVar("_T")

_FOREVER = sys.maxsize
"""Wake step of a participant that sleeps until the clock stops (``sleep_until(inf)``)."""


class Clock(Protocol):
    """A source of time in seconds; all components read time only from one of these."""

    def now_s(self) -> float:
        """Current time, seconds."""
        ...

    def sleep_until(self, t_s: float) -> None:
        """Block until ``now_s() >= t_s`` (returns at once if already past)."""
        ...


class WallClock:
    """Real time: ``time.monotonic()`` seconds since ``epoch_monotonic_s`` (default: construction)."""

    def __init__(self, *, epoch_monotonic_s: float | None = None) -> None:
        self._epoch_s = time.monotonic() if epoch_monotonic_s is None else epoch_monotonic_s

    def now_s(self) -> float:
        return time.monotonic() - self._epoch_s

    def sleep_until(self, t_s: float) -> None:
        while (remaining_s := t_s - self.now_s()) > 0:
            time.sleep(remaining_s)


class ManualClock:
    """Time that moves only when told: for single-threaded deterministic tests.

    ``sleep_until`` jumps to ``t_s`` (time never moves backwards), so code under test
    runs as fast as it can while seeing exactly the times it asked for.
    """

    def __init__(self, start_s: float = 0.0) -> None:
        self._t_s = start_s

    def now_s(self) -> float:
        return self._t_s

    def sleep_until(self, t_s: float) -> None:
        self._t_s = max(self._t_s, t_s)

    def advance(self, dt_s: float) -> None:
        """Move time forward by ``dt_s`` >= 0."""
        if not dt_s >= 0:
            raise ValueError(f"dt_s must be >= 0, got {dt_s}")
        self._t_s += dt_s


# --- lock-step wire messages -------------------------------------------------------------------


@dataclass(frozen=True, kw_only=True)
class ClockJoin:
    """Participant -> master: register me (repeated until released)."""

    participant_id: str


@dataclass(frozen=True, kw_only=True)
class ClockRelease:
    """Master -> participant: run; sim time is ``t_s``. ``seq`` counts releases of this participant."""

    participant_id: str
    seq: int
    t_s: float


@dataclass(frozen=True, kw_only=True)
class ClockAck:
    """Participant -> master: finished with release ``seq``; block me until ``wake_s`` (may be inf)."""

    __pydantic_config__ = WIRE_CONFIG

    participant_id: str
    seq: int
    wake_s: float


@dataclass(frozen=True, kw_only=True)
class ClockLeave:
    """Participant -> master: deregister me."""

    participant_id: str


@dataclass(frozen=True, kw_only=True)
class ClockDropped:
    """Master -> anyone: ``participant_id`` was dropped at sim time ``t_s``."""

    participant_id: str
    t_s: float
    reason: str


@dataclass(frozen=True, kw_only=True)
class ClockHeartbeat:
    """Master -> everyone, every ``heartbeat_interval_s`` wall seconds: alive, sim time ``t_s``."""

    t_s: float


@dataclass(frozen=True, kw_only=True)
class ClockStop:
    """Master -> everyone: the clock has stopped at ``t_s`` and will not advance again."""

    __pydantic_config__ = WIRE_CONFIG

    t_s: float
    reason: str


_JOIN = Codec(ClockJoin)
_RELEASE = Codec(ClockRelease)
_ACK = Codec(ClockAck)
_LEAVE = Codec(ClockLeave)
_DROPPED = Codec(ClockDropped)
_STOP = Codec(ClockStop)
_HEARTBEAT = Codec(ClockHeartbeat)


class ClockError(RuntimeError):
    """The lock-step clock cannot continue (dropped, timed out, master gone)."""


class ClockStopped(ClockError):
    """The master stopped; ``t_s`` is the final sim time."""

    def __init__(self, t_s: float, reason: str) -> None:
        super().__init__(f"lock-step clock stopped at t={t_s:.6f} s: {reason}")
        self.t_s = t_s
        self.reason = reason


# --- master ------------------------------------------------------------------------------------


@dataclass(frozen=True, kw_only=True)
class LockstepSettings:
    """Settings of the lock-step master.

    ``real_time_factor`` is sim seconds per wall second (``None`` or ``inf``: as fast as
    the participants allow). ``until_s`` stops the clock before passing that sim time.
    ``expected_participants`` must all have joined before time moves (joins later than
    the start happen at whatever sim time the master has reached, which is not
    reproducible). With ``stop_when_empty`` the master stops once every participant that
    joined has left or been dropped. ``heartbeat_interval_s`` paces the
    :class:`ClockHeartbeat` by which participants know the master is alive.
    """

    step_s: float = 0.01
    real_time_factor: float | None = None
    start_s: float = 0.0
    until_s: float | None = None
    participant_timeout_s: float = 5.0
    expected_participants: tuple[str, ...] = ()
    start_timeout_s: float = 30.0
    stop_when_empty: bool = True
    heartbeat_interval_s: float = 1.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.step_s) and self.step_s > 0):
            raise ValueError(f"LockstepSettings.step_s must be finite and > 0, got {self.step_s}")
        if self.real_time_factor is not None and not self.real_time_factor > 0:
            raise ValueError(
                f"LockstepSettings.real_time_factor must be > 0 or None, got {self.real_time_factor}")
        for name in ("participant_timeout_s", "start_timeout_s", "heartbeat_interval_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"LockstepSettings.{name} must be > 0, got {getattr(self, name)}")


@dataclass(frozen=True, kw_only=True)
class DroppedParticipant:
    """A participant the master gave up on, at sim time ``t_s`` after ``waited_s`` wall seconds."""

    participant_id: str
    t_s: float
    waited_s: float


@dataclass(kw_only=True)
class _Peer:
    release_seq: int
    wake_step: int | None  # None while running (released, no ack yet)
    deadline_wall_s: float


@dataclass(frozen=True, kw_only=True)
class LockstepSummary:
    """What a master run did: final time, number of advances, releases sent, drops, why it stopped.

    ``wall_s`` is the wall time from the start (every expected participant in) to the stop.
    """

    t_s: float
    advances: int
    releases: int
    dropped: tuple[DroppedParticipant, ...]
    reason: str
    wall_s: float = 0.0


class LockstepClockMaster:
    """The authority of the lock-step simulation clock (see the module docstring).

    :meth:`run` blocks until the clock stops; :meth:`start` runs it in a thread, and
    :meth:`stop` / :meth:`join` end it. Its own ``now_s()`` is the master's sim time.

    Messages are handled on the bus's delivery thread, and when the last awaited ack
    arrives the next release goes out from there too: a step costs no thread switch in
    the master. The run loop's thread only paces real time, watches deadlines, starts
    and stops. One lock guards all state.
    """

    def __init__(self, bus: Bus, settings: LockstepSettings, *,
                 on_drop: Callable[[DroppedParticipant], None] | None = None,
                 wall_s: Callable[[], float] = time.monotonic) -> None:
        self._bus = bus
        self._settings = settings
        self._on_drop = on_drop
        self._wall_s = wall_s
        self._cond = threading.Condition()
        self._peers: dict[str, _Peer] = {}
        self._step = 0
        self._started = False  # set once every expected participant has joined
        self._ever_joined = False
        self._created_wall_s = wall_s()
        self._started_wall_s = self._created_wall_s
        self._pace_origin: tuple[float, float] | None = None  # (wall_s, sim_s) when pacing began
        self._loop_wakes_at_s = math.inf  # when the run loop will next look, wall seconds
        self._advances = 0
        self._releases = 0
        self._dropped: list[DroppedParticipant] = []
        self._stop_requested = False
        self._running_loop = False
        self._thread: threading.Thread | None = None
        self._summary: LockstepSummary | None = None
        self._error: BaseException | None = None
        self._subscriptions: list[Subscription] = [
            bus.subscribe(clock_expr(role), self._on_message)
            for role in (ClockRole.JOIN, ClockRole.ACK, ClockRole.LEAVE)
        ]

    # public state -------------------------------------------------------------------------

    def now_s(self) -> float:
        """The master's current sim time."""
        return self._time_of(self._step)

    @property
    def dropped(self) -> tuple[DroppedParticipant, ...]:
        with self._cond:
            return tuple(self._dropped)

    @property
    def participants(self) -> tuple[str, ...]:
        with self._cond:
            return tuple(sorted(self._peers))

    def remove(self, participant_id: str) -> None:
        """Stop waiting for ``participant_id`` at once, as if it had left (thread-safe): for the
        owner of a participant it knows is gone (a killed process), which would otherwise hold
        the clock for ``participant_timeout_s`` when next due."""
        with self._cond:
            if self._peers.pop(participant_id, None) is not None:
                self._cond.notify_all()

    # running -------------------------------------------------------------------------------

    def start(self) -> None:
        """Run :meth:`run` in a background thread."""
        if self._thread is not None:
            raise ClockError("lock-step master already started")
        self._thread = threading.Thread(target=self._run_in_thread, name="lockstep-master", daemon=True)
        self._thread.start()

    def _run_in_thread(self) -> None:
        try:
            self.run()
        except BaseException as exc:
            self._error = exc

    def stop(self) -> None:
        """Ask the clock to stop at the next opportunity (thread-safe)."""
        with self._cond:
            self._stop_requested = True
            self._cond.notify_all()

    def join(self, timeout_s: float | None = None) -> LockstepSummary:
        """Wait for a :meth:`start`-ed master to finish; re-raises its error."""
        if self._thread is None:
            raise ClockError("lock-step master was not started")
        self._thread.join(timeout_s)
        if self._thread.is_alive():
            raise ClockError(f"lock-step master still running after {timeout_s} s")
        if self._error is not None:
            raise self._error
        if self._summary is None:
            raise ClockError("lock-step master thread ended without a summary")
        return self._summary

    def close(self) -> None:
        """Stop (if running) and unsubscribe."""
        self.stop()
        if self._thread is not None:
            self._thread.join()
        for sub in self._subscriptions:
            sub.close()
        self._subscriptions = []

    def __enter__(self) -> LockstepClockMaster:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def run(self) -> LockstepSummary:
        """Drive the clock until it stops; returns what happened (raises if it could not start)."""
        with self._cond:
            if self._running_loop:
                raise ClockError("lock-step master already running")
            self._running_loop = True
            next_heartbeat_s = -math.inf
            while self._summary is None:
                wait_s = self._poll()
                if wait_s is None:
                    break
                now_wall_s = self._wall_s()
                if now_wall_s >= next_heartbeat_s:
                    heartbeat = _HEARTBEAT.encode(ClockHeartbeat(t_s=self.now_s()))
                    self._bus.publish(CLOCK_HEARTBEAT_KEY, heartbeat)
                    next_heartbeat_s = now_wall_s + self._settings.heartbeat_interval_s
                wait_s = min(wait_s, next_heartbeat_s - now_wall_s)
                self._loop_wakes_at_s = now_wall_s + wait_s
                self._cond.wait(wait_s)
                self._loop_wakes_at_s = -math.inf  # awake: callbacks need not notify
        if self._error is not None:
            raise self._error
        if self._summary is None:
            raise ClockError("lock-step master stopped without a summary")
        return self._summary

    # the state machine (always under self._cond) ---------------------------------------------

    def _poll(self) -> float | None:
        """Advance as far as possible now; how long to wait before looking again (None: stopped)."""
        settings = self._settings
        while self._summary is None:
            now_wall_s = self._wall_s()
            if self._stop_requested:
                self._finish("stop requested")
                return None
            if not self._started:
                if set(settings.expected_participants).issubset(self._peers) and self._peers:
                    self._started = True
                    self._started_wall_s = now_wall_s
                    self._release_due()
                    continue
                if now_wall_s - self._created_wall_s > settings.start_timeout_s:
                    missing = sorted(set(settings.expected_participants) - set(self._peers))
                    self._error = ClockError(f"expected participants never joined: {missing}")
                    self._finish(str(self._error))
                    return None
                return 0.1
            running = [p.deadline_wall_s for p in self._peers.values() if p.wake_step is None]
            if running:
                if min(running) < now_wall_s:
                    self._drop_overdue(now_wall_s)
                    continue
                return min(running) - now_wall_s
            if not self._peers:
                if self._ever_joined and settings.stop_when_empty:
                    self._finish("no participants left")
                    return None
                return 0.1
            next_step = min(p.wake_step for p in self._peers.values() if p.wake_step is not None)
            if next_step == _FOREVER:
                self._finish("every participant sleeps until the clock stops")
                return None
            t_next_s = self._time_of(next_step)
            if settings.until_s is not None and t_next_s > settings.until_s + 1e-9 * settings.step_s:
                self._finish(f"reached until_s={settings.until_s}")
                return None
            rtf = settings.real_time_factor
            if rtf is not None and math.isfinite(rtf):
                if self._pace_origin is None:
                    self._pace_origin = (now_wall_s, self.now_s())
                due_wall_s = self._pace_origin[0] + (t_next_s - self._pace_origin[1]) / rtf
                if due_wall_s > now_wall_s:
                    return due_wall_s - now_wall_s
            self._advance(next_step)
        return None

    def _finish(self, reason: str) -> None:
        self._publish_stop(reason)
        self._summary = LockstepSummary(
            t_s=self.now_s(), advances=self._advances, releases=self._releases,
            dropped=tuple(self._dropped), reason=reason, wall_s=self._wall_s() - self._started_wall_s,
        )
        self._cond.notify_all()

    def _on_message(self, key: str, payload: bytes) -> None:
        with self._cond:
            if self._summary is not None:
                return
            self._handle(key, payload)
            if not self._running_loop:
                return  # not started yet: run() will look at the state first thing
            wait_s = self._poll()
            # Wake the run loop only if it would otherwise look too late (pacing, deadlines).
            if wait_s is None or self._wall_s() + wait_s < self._loop_wakes_at_s:
                self._cond.notify_all()

    # internals -----------------------------------------------------------------------------

    def _time_of(self, step: int) -> float:
        return self._settings.start_s + step * self._settings.step_s

    def _step_at_or_after(self, t_s: float) -> int:
        # The tolerance absorbs float noise such as 0.1 * 3 = 0.30000000000000004.
        steps = (t_s - self._settings.start_s) / self._settings.step_s - 1e-9
        # A huge finite t_s can make the quotient overflow to inf: beyond the last step the
        # clock can reach is "never", as for an ack with wake_s = inf.
        if steps >= _FOREVER:
            return _FOREVER
        return math.ceil(max(steps, -_FOREVER))

    def _handle(self, key: str, payload: bytes) -> None:
        try:
            parsed = parse_key(key)
            if not isinstance(parsed, ClockKey):
                return
            message: ClockAck | ClockJoin | ClockLeave
            if parsed.role is ClockRole.ACK:
                message = _ACK.decode(payload, key=key)
            elif parsed.role is ClockRole.JOIN:
                message = _JOIN.decode(payload, key=key)
            elif parsed.role is ClockRole.LEAVE:
                message = _LEAVE.decode(payload, key=key)
            else:
                return
            # The key space validated the key's participant id, not the payload's; and answers
            # go to the key of the id in the payload. A payload naming another participant
            # would act for it (or carry an id no key can hold): refuse it.
            if message.participant_id != parsed.participant:
                raise ValueError(f"payload names participant {message.participant_id!r}, "
                                 f"the key {parsed.participant!r}")
            if isinstance(message, ClockAck):
                self._on_ack(message)
            elif isinstance(message, ClockJoin):
                self._on_join(message.participant_id)
            else:
                self._peers.pop(message.participant_id, None)
        except (PayloadError, ValueError) as exc:
            _log.warning("lock-step master ignores a message on %s: %s", key, exc)

    def _on_join(self, participant_id: str) -> None:
        self._ever_joined = True
        peer = self._peers.get(participant_id)
        if peer is not None and peer.wake_step is None:
            # A repeated join while its first release is in flight: resend, same seq.
            self._send_release(participant_id, peer)
            return
        if peer is not None and peer.release_seq == 0:
            return  # a repeated join before the start: its release comes with everyone's
        if not self._started:
            # Hold everyone until all expected participants are in: their subscriptions,
            # declared before they joined, are then known, so no first-step message is lost.
            self._peers[participant_id] = _Peer(release_seq=0, wake_step=self._step, deadline_wall_s=math.inf)
            return
        seq = 1 if peer is None else peer.release_seq + 1
        peer = _Peer(release_seq=seq, wake_step=None,
                     deadline_wall_s=self._wall_s() + self._settings.participant_timeout_s)
        self._peers[participant_id] = peer
        self._send_release(participant_id, peer)

    def _on_ack(self, ack: ClockAck) -> None:
        peer = self._peers.get(ack.participant_id)
        if peer is None or peer.wake_step is not None or ack.seq != peer.release_seq:
            return  # stale, duplicate or from a dropped participant
        if math.isinf(ack.wake_s) and ack.wake_s > 0:
            peer.wake_step = _FOREVER
        elif math.isfinite(ack.wake_s):
            peer.wake_step = max(self._step + 1, self._step_at_or_after(ack.wake_s))
        else:
            _log.warning("lock-step master ignores an ack with wake_s=%r from %s",
                         ack.wake_s, ack.participant_id)

    def _advance(self, step: int) -> None:
        self._step = step
        self._advances += 1
        self._release_due()

    def _release_due(self) -> None:
        step = self._step
        deadline_s = self._wall_s() + self._settings.participant_timeout_s
        for participant_id in sorted(self._peers):
            peer = self._peers[participant_id]
            if peer.wake_step is not None and peer.wake_step <= step:
                peer.wake_step = None
                peer.release_seq += 1
                peer.deadline_wall_s = deadline_s
                self._send_release(participant_id, peer)

    def _send_release(self, participant_id: str, peer: _Peer) -> None:
        self._releases += 1
        release = ClockRelease(participant_id=participant_id, seq=peer.release_seq, t_s=self.now_s())
        self._bus.publish(clock_key(ClockRole.RELEASE, participant_id), _RELEASE.encode(release))

    def _drop_overdue(self, now_wall_s: float) -> None:
        for participant_id in sorted(self._peers):
            peer = self._peers[participant_id]
            if peer.wake_step is None and now_wall_s > peer.deadline_wall_s:
                del self._peers[participant_id]
                waited_s = now_wall_s - peer.deadline_wall_s + self._settings.participant_timeout_s
                dropped = DroppedParticipant(participant_id=participant_id, t_s=self.now_s(),
                                             waited_s=waited_s)
                self._dropped.append(dropped)
                _log.warning("lock-step clock dropped %s at t=%.6f s: no ack for %.1f s wall",
                             participant_id, dropped.t_s, waited_s)
                message = ClockDropped(participant_id=participant_id, t_s=dropped.t_s,
                                       reason=f"no ack within {self._settings.participant_timeout_s} s wall")
                self._bus.publish(clock_key(ClockRole.DROPPED, participant_id), _DROPPED.encode(message))
                if self._on_drop is not None:
                    self._on_drop(dropped)

    def _publish_stop(self, reason: str) -> None:
        self._bus.publish(CLOCK_STOP_KEY, _STOP.encode(ClockStop(t_s=self.now_s(), reason=reason)))


# --- participant -------------------------------------------------------------------------------


class LockstepClockParticipant:
    """A :class:`Clock` whose time is the lock-step master's.

    Construction joins (blocking until the master releases it, at most
    ``join_timeout_s`` wall seconds). ``now_s()`` is the sim time of the latest release
    (what this participant was woken at; it does not move while the participant runs).
    ``sleep_until`` raises :class:`ClockStopped` once the master has stopped, and
    :class:`ClockError` if this participant was dropped or, with ``master_timeout_s``,
    when nothing (release or heartbeat) has come from the master for that many wall
    seconds: the master has died. Call ``sleep_until`` from one thread at a time.
    """

    def __init__(self, bus: Bus, participant_id: str, *, join_timeout_s: float = 30.0,
                 rejoin_interval_s: float = 0.2, master_timeout_s: float | None = None) -> None:
        self._bus = bus
        self.participant_id = participant_id
        self._master_timeout_s = master_timeout_s
        self._last_heard_s = time.monotonic()
        self._cond = threading.Condition()
        self._seq = 0
        self._t_s = math.nan
        self._stop: ClockStop | None = None
        self._dropped: ClockDropped | None = None
        self._subscriptions = [
            bus.subscribe(clock_key(ClockRole.RELEASE, participant_id), self._on_release),
            bus.subscribe(clock_key(ClockRole.DROPPED, participant_id), self._on_dropped),
            bus.subscribe(CLOCK_STOP_KEY, self._on_stop),
            bus.subscribe(CLOCK_HEARTBEAT_KEY, self._on_heartbeat),
        ]
        join_key = clock_key(ClockRole.JOIN, participant_id)
        join_payload = _JOIN.encode(ClockJoin(participant_id=participant_id))
        deadline_s = time.monotonic() + join_timeout_s
        joined = False
        while not joined:
            if time.monotonic() > deadline_s:
                self._close_subscriptions()
                raise ClockError(f"{participant_id}: no lock-step master answered within {join_timeout_s} s")
            bus.publish(join_key, join_payload)
            with self._cond:
                joined = self._cond.wait_for(lambda: self._seq > 0 or self._stop is not None,
                                             timeout=rejoin_interval_s)
        if self._stop is not None and self._seq == 0:
            self._close_subscriptions()
            raise ClockStopped(self._stop.t_s, self._stop.reason)

    def now_s(self) -> float:
        return self._t_s

    def sleep_until(self, t_s: float) -> None:
        if math.isnan(t_s):
            raise ValueError(f"{self.participant_id}: sleep_until(nan)")
        with self._cond:
            self._raise_if_finished()
            if t_s <= self._t_s:
                return
            seq = self._seq
            ack = ClockAck(participant_id=self.participant_id, seq=seq, wake_s=t_s)
        self._bus.publish(clock_key(ClockRole.ACK, self.participant_id), _ACK.encode(ack))
        def woken() -> bool:
            return self._seq > seq or self._stop is not None or self._dropped is not None

        with self._cond:
            limit_s = self._master_timeout_s
            if limit_s is None:
                self._cond.wait_for(woken)
            else:
                while not self._cond.wait_for(woken, timeout=limit_s):
                    silent_s = time.monotonic() - self._last_heard_s
                    if silent_s > limit_s:
                        raise ClockError(f"{self.participant_id}: nothing from the lock-step master for "
                                         f"{silent_s:.1f} s while waiting for t={t_s} s")
            if self._seq > seq:
                return
            self._raise_if_finished()

    def _raise_if_finished(self) -> None:
        if self._dropped is not None:
            raise ClockError(f"{self.participant_id} was dropped by the lock-step master at "
                             f"t={self._dropped.t_s} s: {self._dropped.reason}")
        if self._stop is not None:
            raise ClockStopped(self._stop.t_s, self._stop.reason)

    def _on_release(self, key: str, payload: bytes) -> None:
        release = _decode_or_log(_RELEASE, key, payload)
        if release is None:
            return
        with self._cond:
            self._last_heard_s = time.monotonic()
            if release.seq > self._seq:
                self._seq = release.seq
                self._t_s = release.t_s
                self._cond.notify_all()

    def _on_heartbeat(self, key: str, payload: bytes) -> None:
        with self._cond:
            self._last_heard_s = time.monotonic()

    def _on_dropped(self, key: str, payload: bytes) -> None:
        dropped = _decode_or_log(_DROPPED, key, payload)
        if dropped is None:
            return
        with self._cond:
            self._dropped = dropped
            self._cond.notify_all()

    def _on_stop(self, key: str, payload: bytes) -> None:
        stop = _decode_or_log(_STOP, key, payload)
        if stop is None:
            return
        with self._cond:
            self._stop = stop
            self._cond.notify_all()

    def _close_subscriptions(self) -> None:
        for sub in self._subscriptions:
            sub.close()
        self._subscriptions = []

    def close(self) -> None:
        """Leave the clock (the master stops waiting for this participant) and unsubscribe."""
        if self._subscriptions:
            self._close_subscriptions()
            if self._stop is None:
                leave = ClockLeave(participant_id=self.participant_id)
                self._bus.publish(clock_key(ClockRole.LEAVE, self.participant_id), _LEAVE.encode(leave))

    def __enter__(self) -> LockstepClockParticipant:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _decode_or_log(codec: Codec[_T], key: str, payload: bytes) -> _T | None:
    try:
        return codec.decode(payload, key=key)
    except PayloadError as exc:
        _log.warning("lock-step participant ignores %s", exc)
        return None
