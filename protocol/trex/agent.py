"""The agent: ticks its reactors at a fixed period on a :class:`~protocol.clock.Clock`.

Every tick ``k`` (at ``start_s + k * period_s``) runs four phases, each over the
reactors in the order they were given, all on the thread that calls :meth:`Agent.step`:

1. **collect**: deliberations due at ``k`` (started at ``k - latency_ticks``) hand their
   results to :meth:`Reactor.collect`;
2. **synchronize**: :meth:`Reactor.synchronize` posts the observations of tick ``k``;
3. **dispatch**: every post made since the previous dispatch, in posting order:
   observations update their timeline and go to its subscribers, goals go to the
   timeline's owner (posts made by handlers in this phase wait for the next tick);
4. **deliberate**: reactors with no deliberation in flight and :meth:`Reactor.has_work`
   start one on a worker thread.

Results are collected exactly ``latency_ticks`` after they start, even if the worker
finished earlier, so what happens at a tick never depends on machine speed. A
deliberation still running at its deadline has *overrun*: the agent waits for it up to
``deliberation_wait_s`` wall seconds (``None``: as long as it takes, which together with a
simulation clock keeps runs deterministic; ``0``: not at all, real-time behaviour); past
that, the overrun is reported (log, :attr:`Agent.overruns`, ``on_overrun``) and the result
is collected at the first tick after it arrives. ``deliberation_waits_s`` sets that wait per
reactor name: a pure computation (a planner) may hold a simulation clock while a deliberation
that needs the world to move on (an upload to a simulated vehicle) must not.
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import logging
import threading
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

from protocol.clock import Clock
from protocol.keys import validate_id
from protocol.trex.reactor import Reactor
from protocol.trex.timeline import Timeline, TimelineError
from protocol.trex.token import Token

_log = logging.getLogger(__name__)


class DeliberationError(RuntimeError):
    """A reactor's deliberation raised; the original exception is chained."""


@dataclass(frozen=True, kw_only=True)
class DeliberationOverrun:
    """A deliberation not finished at its deadline tick; ``delivered_tick`` set once collected."""

    reactor: str
    started_tick: int
    deadline_tick: int
    detected_tick: int
    delivered_tick: int | None = None


@dataclass(kw_only=True)
class _InFlight:
    future: concurrent.futures.Future[object]
    started_tick: int
    deadline_tick: int
    overrun_index: int | None = None  # index in Agent._overruns once reported


class Agent:
    """A T-REX agent (see the module docstring).

    ``start_s`` defaults to the clock's time at construction. ``on_overrun`` is called
    on the agent thread when an overrun is detected.
    """

    def __init__(self, name: str, clock: Clock, *, period_s: float, reactors: Sequence[Reactor],
                 start_s: float | None = None, deliberation_wait_s: float | None = 0.0,
                 deliberation_waits_s: Mapping[str, float | None] | None = None,
                 on_overrun: Callable[[DeliberationOverrun], None] | None = None) -> None:
        self.name = validate_id("agent", name)
        if not period_s > 0:
            raise ValueError(f"agent {name!r}: period_s must be > 0, got {period_s}")
        self._clock = clock
        self.period_s = period_s
        self.start_s = clock.now_s() if start_s is None else start_s
        self._deliberation_wait_s = deliberation_wait_s
        self._deliberation_waits_s = dict(deliberation_waits_s or {})
        self._on_overrun = on_overrun
        self._reactors = tuple(reactors)
        self._timelines = self._build_timelines(self._reactors)
        self._reactor_by_name = {r.name: r for r in self._reactors}
        unknown = sorted(set(self._deliberation_waits_s) - set(self._reactor_by_name))
        if unknown:
            raise ValueError(f"agent {name!r}: deliberation_waits_s names no reactor: {unknown}")
        self._outbox: list[tuple[str, Reactor, Token]] = []
        self._in_flight: dict[str, _InFlight] = {}
        self._overruns: list[DeliberationOverrun] = []
        self._executor: concurrent.futures.ThreadPoolExecutor | None = None
        self._agent_thread: int | None = None
        self.tick = 0
        for reactor in self._reactors:
            reactor.attach(self._post, self.time_of)

    @staticmethod
    def _build_timelines(reactors: Sequence[Reactor]) -> dict[str, Timeline]:
        names = [r.name for r in reactors]
        duplicates = sorted({n for n in names if names.count(n) > 1})
        if duplicates:
            raise TimelineError(f"reactor names must be unique, repeated: {duplicates}")
        timelines: dict[str, Timeline] = {}
        for reactor in reactors:
            for name in reactor.internal_timelines:
                if name in timelines:
                    raise TimelineError(
                        f"timeline {name!r} owned by both {timelines[name].owner!r} and {reactor.name!r}")
                timelines[name] = Timeline(name=name, owner=reactor.name)
        for reactor in reactors:
            for name in reactor.external_timelines:
                if name not in timelines:
                    raise TimelineError(f"reactor {reactor.name!r} uses timeline {name!r} that no reactor "
                                        f"owns (a remote timeline needs a BusTimelineProxy)")
                timelines[name].subscribers.append(reactor.name)
        return timelines

    # --- queries ----------------------------------------------------------------------------------

    def time_of(self, tick: int) -> float:
        """Mission seconds at which ``tick`` runs."""
        return self.start_s + tick * self.period_s

    def timeline(self, name: str) -> Timeline:
        try:
            return self._timelines[name]
        except KeyError:
            raise TimelineError(f"agent {self.name!r} has no timeline {name!r}") from None

    @property
    def overruns(self) -> tuple[DeliberationOverrun, ...]:
        return tuple(self._overruns)

    # --- running ----------------------------------------------------------------------------------

    def run(self, *, ticks: int | None = None, until_s: float | None = None) -> None:
        """Sleep on the clock until each tick is due and :meth:`step` it.

        Runs ``ticks`` more ticks, or up to and including the last tick at or before
        ``until_s``; at least one bound is required.
        """
        if ticks is None and until_s is None:
            raise ValueError("Agent.run needs ticks or until_s")
        last_tick = None if ticks is None else self.tick + ticks
        while last_tick is None or self.tick < last_tick:
            t_s = self.time_of(self.tick)
            if until_s is not None and t_s > until_s + 1e-9 * self.period_s:
                return
            self._clock.sleep_until(t_s)
            self.step()

    def step(self) -> int:
        """Run the current tick now (without waiting on the clock); returns its number."""
        tick = self.tick
        self._agent_thread = threading.get_ident()
        self._collect(tick)
        for reactor in self._reactors:
            reactor.synchronize(tick)
        self._dispatch()
        self._start_deliberations(tick)
        self.tick = tick + 1
        return tick

    def close(self) -> None:
        """Close every reactor and stop the worker pool (running deliberations finish first)."""
        for reactor in self._reactors:
            reactor.close()
        if self._executor is not None:
            self._executor.shutdown(wait=True, cancel_futures=True)
            self._executor = None

    def __enter__(self) -> Agent:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --- phases -----------------------------------------------------------------------------------

    def _post(self, kind: str, reactor: Reactor, token: Token) -> None:
        if self._agent_thread is not None and threading.get_ident() != self._agent_thread:
            raise TimelineError(
                f"reactor {reactor.name!r} posted from a foreign thread; queue it and post in synchronize()")
        if token.timeline not in self._timelines:
            raise TimelineError(f"agent {self.name!r} has no timeline {token.timeline!r}")
        self._outbox.append((kind, reactor, token))

    def _dispatch(self) -> None:
        posts, self._outbox = self._outbox, []
        by_name = self._reactor_by_name
        for kind, _poster, token in posts:
            timeline = self._timelines[token.timeline]
            if kind == "obs":
                timeline.observe(token)
                for subscriber in timeline.subscribers:
                    by_name[subscriber].handle_observation(token)
            else:
                by_name[timeline.owner].handle_goal(token)

    def _collect(self, tick: int) -> None:
        for reactor in self._reactors:
            job = self._in_flight.get(reactor.name)
            if job is None or tick < job.deadline_tick:
                continue
            if not job.future.done() and job.overrun_index is None:
                try:
                    job.future.result(timeout=self._wait_s(reactor))
                except concurrent.futures.TimeoutError:
                    self._report_overrun(reactor, job, tick)
                except Exception:
                    pass  # re-raised below as DeliberationError
            if not job.future.done():
                continue
            del self._in_flight[reactor.name]
            error = job.future.exception()
            if error is not None:
                raise DeliberationError(
                    f"deliberation of reactor {reactor.name!r} started at tick {job.started_tick} "
                    f"failed: {error}") from error
            if job.overrun_index is not None:
                overrun = dataclasses.replace(self._overruns[job.overrun_index], delivered_tick=tick)
                self._overruns[job.overrun_index] = overrun
                _log.warning("agent %s: late deliberation of %s delivered at tick %d (deadline %d)",
                             self.name, reactor.name, tick, job.deadline_tick)
            reactor.collect(job.future.result(), tick)

    def _wait_s(self, reactor: Reactor) -> float | None:
        return self._deliberation_waits_s.get(reactor.name, self._deliberation_wait_s)

    def _report_overrun(self, reactor: Reactor, job: _InFlight, tick: int) -> None:
        overrun = DeliberationOverrun(reactor=reactor.name, started_tick=job.started_tick,
                                      deadline_tick=job.deadline_tick, detected_tick=tick)
        job.overrun_index = len(self._overruns)
        self._overruns.append(overrun)
        _log.warning("agent %s: deliberation of %s started at tick %d overran its latency of %d tick(s)",
                     self.name, reactor.name, job.started_tick, reactor.latency_ticks)
        if self._on_overrun is not None:
            self._on_overrun(overrun)

    def _start_deliberations(self, tick: int) -> None:
        for reactor in self._reactors:
            if reactor.name in self._in_flight or not reactor.has_work():
                continue
            snapshot = reactor.snapshot(tick)
            if self._executor is None:
                self._executor = concurrent.futures.ThreadPoolExecutor(
                    max_workers=len(self._reactors), thread_name_prefix=f"{self.name}-deliberate")
            future = self._executor.submit(reactor.deliberate, tick, snapshot)
            self._in_flight[reactor.name] = _InFlight(future=future, started_tick=tick,
                                                      deadline_tick=tick + reactor.latency_ticks)
