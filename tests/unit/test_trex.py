"""The teleo-reactive executive, in memory: dispatch timing, latency, overruns, determinism, bus proxies."""

import random
import threading
from typing import Any

import pytest

from protocol.bus import InMemoryBus
from protocol.clock import ManualClock
from protocol.keys import TimelineChannel, timeline_key
from protocol.trex import (
    Agent,
    BusTimelineProxy,
    DeliberationError,
    DeliberationOverrun,
    Interval,
    Reactor,
    TimelineError,
    Token,
)

Log = list[tuple[Any, ...]]


def _token(timeline: str, predicate: str, t_s: float, **params: Any) -> Token:
    return Token(timeline=timeline, predicate=predicate, start=Interval.singleton(t_s),
                 end=Interval.from_s(t_s), params=params)


class Navigator(Reactor):
    """Owns ``state``: observes ``State(tick)`` every tick, records the goals it is given."""

    def __init__(self, log: Log, name: str = "nav") -> None:
        super().__init__(name, internal_timelines=("state",))
        self.log = log

    def synchronize(self, tick: int) -> None:
        self.post_observation(_token("state", "State", self.time_of(tick), tick=tick))

    def handle_goal(self, token: Token) -> None:
        self.log.append(("goal", self.name, token.predicate, dict(token.params), token.source))


class Follower(Reactor):
    """Uses ``state``: records observations, answers each with a ``Control`` goal (sent next tick)."""

    def __init__(self, log: Log, name: str = "mpc") -> None:
        super().__init__(name, external_timelines=("state",))
        self.log = log

    def handle_observation(self, token: Token) -> None:
        self.log.append(("obs", self.name, token.param("tick")))
        self.post_goal(_token("state", "Control", token.start.earliest_s, reply_to=token.param("tick")))


class Planner(Reactor):
    """Uses ``state``; deliberates on each new observation; the result becomes a ``Plan`` goal."""

    def __init__(self, log: Log, *, latency_ticks: int, work: Any = None) -> None:
        super().__init__("planner", external_timelines=("state",), latency_ticks=latency_ticks)
        self.log = log
        self.work = work
        self.latest: int | None = None
        self.planned: int | None = None

    def handle_observation(self, token: Token) -> None:
        tick = token.param("tick")
        assert isinstance(tick, int)
        self.latest = tick

    def has_work(self) -> bool:
        return self.latest is not None and self.latest != self.planned

    def snapshot(self, tick: int) -> int:
        assert self.latest is not None
        self.planned = self.latest
        self.log.append(("start", tick, self.latest))
        return self.latest

    def deliberate(self, tick: int, snapshot: int) -> int:
        if self.work is not None:
            self.work(snapshot)
        return snapshot * 10

    def collect(self, result: int, tick: int) -> None:
        self.log.append(("collect", tick, result))
        self.post_goal(_token("state", "Plan", self.time_of(tick), value=result))


def test_observation_reaches_subscribers_at_the_sync_that_posts_it_and_updates_the_timeline() -> None:
    log: Log = []
    agent = Agent("uav1", ManualClock(), period_s=0.1, reactors=[Navigator(log), Follower(log)])
    assert agent.step() == 0
    assert log == [("obs", "mpc", 0)]
    current = agent.timeline("state").current
    assert current is not None and current.param("tick") == 0 and current.source == "nav"


def test_goal_posted_by_a_handler_reaches_the_owner_at_the_next_sync() -> None:
    log: Log = []
    agent = Agent("uav1", ManualClock(), period_s=0.1, reactors=[Navigator(log), Follower(log)])
    agent.step()
    assert not [e for e in log if e[0] == "goal"]
    agent.step()
    assert log == [("obs", "mpc", 0), ("goal", "nav", "Control", {"reply_to": 0}, "mpc"), ("obs", "mpc", 1)]


def test_deliberation_with_latency_two_delivers_two_ticks_after_it_starts() -> None:
    log: Log = []
    agent = Agent("uav1", ManualClock(), period_s=0.1, deliberation_wait_s=None,
                  reactors=[Navigator(log), Planner(log, latency_ticks=2)])
    for _ in range(5):
        agent.step()
    plan_goals = [e for e in log if e[0] == "goal" and e[2] == "Plan"]
    starts = [e for e in log if e[0] == "start"]
    collects = [e for e in log if e[0] == "collect"]
    # Started at tick 0 on observation 0, collected at tick 2; next one started at 2 on observation 2.
    assert starts == [("start", 0, 0), ("start", 2, 2), ("start", 4, 4)]
    assert collects == [("collect", 2, 0), ("collect", 4, 20)]
    assert plan_goals == [("goal", "nav", "Plan", {"value": 0}, "planner"),
                          ("goal", "nav", "Plan", {"value": 20}, "planner")]
    assert agent.overruns == ()
    agent.close()


def test_overrun_is_reported_and_the_late_result_still_delivered() -> None:
    log: Log = []
    release = threading.Event()
    collected = threading.Event()
    reports: list[DeliberationOverrun] = []

    class Blocking(Planner):
        def collect(self, result: int, tick: int) -> None:
            super().collect(result, tick)
            collected.set()

    planner = Blocking(log, latency_ticks=1, work=lambda _s: release.wait(10.0))
    agent = Agent("uav1", ManualClock(), period_s=0.1, deliberation_wait_s=0.0, on_overrun=reports.append,
                  reactors=[Navigator(log), planner])
    agent.step()  # tick 0: starts deliberating
    agent.step()  # tick 1: deadline, still blocked
    assert reports == [DeliberationOverrun(reactor="planner", started_tick=0, deadline_tick=1,
                                           detected_tick=1)]
    release.set()
    for _ in range(500):
        agent.step()
        if collected.wait(0.01):
            break
    assert collected.is_set(), "late deliberation never collected"
    late = agent.overruns[0]
    assert late.delivered_tick is not None and late.delivered_tick > 1
    assert ("collect", late.delivered_tick, 0) in log
    agent.close()


def test_waiting_policy_collects_slow_deliberations_on_time() -> None:
    log: Log = []
    release = threading.Event()
    timer = threading.Timer(0.1, release.set)
    agent = Agent("uav1", ManualClock(), period_s=0.1, deliberation_wait_s=None,
                  reactors=[Navigator(log),
                            Planner(log, latency_ticks=1, work=lambda _s: release.wait(10.0))])
    timer.start()
    agent.step()
    agent.step()
    assert ("collect", 1, 0) in log
    assert agent.overruns == ()
    agent.close()


def test_a_per_reactor_wait_holds_the_tick_for_that_reactor_only() -> None:
    """``deliberation_waits_s``: the planner named there is waited for at its deadline, while the
    agent's default (no wait) still reports an overrun for a second slow reactor."""
    log: Log = []
    release = threading.Event()
    release_uplink = threading.Event()
    timer = threading.Timer(0.1, release.set)

    class Uplink(Planner):
        def __init__(self) -> None:
            super().__init__(log, latency_ticks=1, work=lambda _s: release_uplink.wait(10.0))
            self.name = "uplink"

    agent = Agent("uav1", ManualClock(), period_s=0.1, deliberation_wait_s=0.0,
                  deliberation_waits_s={"planner": None},
                  reactors=[Navigator(log), Planner(log, latency_ticks=1, work=lambda _s: release.wait(10.0)),
                            Uplink()])
    timer.start()
    agent.step()
    agent.step()
    # The planner was waited for (collected on time); the uplink overran and was not.
    assert ("collect", 1, 0) in log
    assert [o.reactor for o in agent.overruns] == ["uplink"]
    release_uplink.set()
    agent.close()


def test_a_per_reactor_wait_must_name_a_reactor() -> None:
    with pytest.raises(ValueError, match="names no reactor: \\['planer'\\]"):
        Agent("uav1", ManualClock(), period_s=0.1, deliberation_waits_s={"planer": None},
              reactors=[Navigator([]), Planner([], latency_ticks=1)])


def _event_log(seed: int) -> Log:
    log: Log = []
    rng = random.Random(seed)
    sizes = [rng.randrange(1, 200_000) for _ in range(64)]

    def uneven_work(snapshot: int) -> None:
        sum(range(sizes[snapshot % len(sizes)]))

    clock = ManualClock()
    agent = Agent("uav1", clock, period_s=0.05, deliberation_wait_s=None,
                  reactors=[Navigator(log), Follower(log), Planner(log, latency_ticks=3, work=uneven_work)])
    agent.run(until_s=1.0)
    assert clock.now_s() == pytest.approx(1.0)
    agent.close()
    return log


def test_same_events_whatever_the_deliberation_durations() -> None:
    first = _event_log(seed=1)
    assert first == _event_log(seed=2)
    assert len([e for e in first if e[0] == "collect"]) == 6  # ticks 3, 6, ..., 18 of 0..20


def test_run_ticks_on_the_clock() -> None:
    seen: list[float] = []
    clock = ManualClock(start_s=2.0)

    class Stamp(Reactor):
        def synchronize(self, tick: int) -> None:
            seen.append(clock.now_s())

    agent = Agent("a", clock, period_s=0.25, reactors=[Stamp("s")])
    agent.run(ticks=4)
    assert seen == [2.0, 2.25, 2.5, 2.75]
    assert agent.tick == 4
    with pytest.raises(ValueError, match="ticks or until_s"):
        agent.run()


def test_wiring_errors_are_named() -> None:
    log: Log = []
    with pytest.raises(TimelineError, match="owned by both"):
        Agent("a", ManualClock(), period_s=1.0, reactors=[Navigator(log, "n1"), Navigator(log, "n2")])
    with pytest.raises(TimelineError, match="no reactor owns"):
        Agent("a", ManualClock(), period_s=1.0, reactors=[Follower(log)])
    with pytest.raises(TimelineError, match="unique"):
        Agent("a", ManualClock(), period_s=1.0, reactors=[Navigator(log), Follower(log, "nav")])
    with pytest.raises(TimelineError, match="both owns and uses"):
        Reactor("r", internal_timelines=("x",), external_timelines=("x",))
    with pytest.raises(ValueError, match="latency_ticks"):
        Reactor("r", latency_ticks=0)


def test_posting_rules() -> None:
    log: Log = []
    nav, mpc = Navigator(log), Follower(log)
    with pytest.raises(TimelineError, match="before joining"):
        nav.post_observation(_token("state", "State", 0.0))
    agent = Agent("a", ManualClock(), period_s=1.0, reactors=[nav, mpc])
    with pytest.raises(TimelineError, match="does not own"):
        mpc.post_observation(_token("state", "State", 0.0))
    with pytest.raises(TimelineError, match="does not use"):
        nav.post_goal(_token("state", "Control", 0.0))
    agent.step()
    errors: list[BaseException] = []

    def from_elsewhere() -> None:
        try:
            nav.post_observation(_token("state", "State", 5.0, tick=5))
        except TimelineError as exc:
            errors.append(exc)

    thread = threading.Thread(target=from_elsewhere)
    thread.start()
    thread.join()
    assert len(errors) == 1 and "foreign thread" in str(errors[0])


def test_observations_cannot_go_back_in_time() -> None:
    class Backwards(Reactor):
        def synchronize(self, tick: int) -> None:
            self.post_observation(_token("x", "S", 10.0 - tick))

    agent = Agent("a", ManualClock(), period_s=1.0, reactors=[Backwards("b", internal_timelines=("x",))])
    agent.step()
    with pytest.raises(TimelineError, match="before the current"):
        agent.step()


def test_failing_deliberation_raises_with_the_reactor_named() -> None:
    def broken(_snapshot: int) -> None:
        raise ZeroDivisionError("bad model")

    log: Log = []
    agent = Agent("a", ManualClock(), period_s=1.0, deliberation_wait_s=None,
                  reactors=[Navigator(log), Planner(log, latency_ticks=1, work=broken)])
    agent.step()
    with pytest.raises(DeliberationError, match="planner") as info:
        agent.step()
    assert isinstance(info.value.__cause__, ZeroDivisionError)
    agent.close()


def test_timelines_cross_agents_through_bus_proxies() -> None:
    bus = InMemoryBus()
    uav_log: Log = []
    gs_log: Log = []
    uav = Agent("uav1", ManualClock(), period_s=0.1,
                reactors=[Navigator(uav_log),
                          BusTimelineProxy.exporting(bus, agent="uav1", timeline="state")])
    gs = Agent("gs", ManualClock(), period_s=0.1,
               reactors=[BusTimelineProxy.importing(bus, agent="gs", owner_agent="uav1", timeline="state"),
                         Follower(gs_log)])
    # Garbage on the keys is dropped, not raised.
    bus.publish(timeline_key("uav1", "state", TimelineChannel.GOAL), b"\x00garbage")
    for _ in range(4):
        # Both agents tick at the same instants, the owner first: what one sends at t is seen
        # by the other at its first tick after t, whichever of them runs first.
        uav.step()
        gs.step()
    # State(k), sent at tick k, seen at gs tick k+1.
    assert gs_log == [("obs", "mpc", 0), ("obs", "mpc", 1), ("obs", "mpc", 2)]
    gs_current = gs.timeline("state").current
    assert gs_current is not None and gs_current.source == "nav" and gs_current.param("tick") == 2
    # The answer to State(0) (gs tick 1) is sent at gs tick 2 and reaches the navigator at uav tick 3.
    assert [e for e in uav_log if e[0] == "goal"] == [("goal", "nav", "Control", {"reply_to": 0}, "mpc")]
    uav.close()
    gs.close()


def test_without_causal_hold_messages_are_posted_at_the_next_sync() -> None:
    bus = InMemoryBus()
    gs_log: Log = []
    uav = Agent("uav1", ManualClock(), period_s=0.1,
                reactors=[Navigator([]), BusTimelineProxy.exporting(bus, agent="uav1", timeline="state")])
    gs = Agent("gs", ManualClock(), period_s=0.1,
               reactors=[BusTimelineProxy.importing(bus, agent="gs", owner_agent="uav1", timeline="state",
                                                    causal_hold=False),
                         Follower(gs_log)])
    uav.step()
    gs.step()
    assert gs_log == [("obs", "mpc", 0)]
    uav.close()
    gs.close()


def test_goals_from_several_agents_at_one_instant_arrive_in_sender_order() -> None:
    bus = InMemoryBus()
    owner_log: Log = []

    class Asker(Reactor):
        def synchronize(self, tick: int) -> None:
            if tick == 0:
                self.post_goal(_token("state", "Control", 0.0, asker=self.name))

    export = BusTimelineProxy.exporting(bus, agent="uav1", timeline="state")
    owner = Agent("uav1", ManualClock(), period_s=0.1, reactors=[Navigator(owner_log), export])
    users = [
        Agent(name, ManualClock(), period_s=0.1,
              reactors=[BusTimelineProxy.importing(bus, agent=name, owner_agent="uav1", timeline="state"),
                        Asker(f"asker_{name}", external_timelines=("state",))])
        for name in ("gs_b", "gs_a")
    ]
    owner.step()
    for user in users:  # gs_b publishes first
        user.step()
    owner.step()
    assert [e[3]["asker"] for e in owner_log] == ["asker_gs_a", "asker_gs_b"]
    for agent in (owner, *users):
        agent.close()
