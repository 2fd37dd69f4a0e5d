"""The MPC reactor: the NMPC on the agent's ticks, real-time iterations split along T-REX lines.

It owns ``nav``: goals are the plan's timed ``At`` / ``Going`` tokens (from the plan reactor);
observations report progress (the token the plan is in now, and the distance to its
target). It uses ``state`` (``State`` observations from the navigator) and ``control``
(it posts ``Control`` setpoints and ``Release``).

One NMPC step every ``ticks_per_step`` agent ticks (the NMPC's ``dt_s``):

* at the step's synchronization the **feedback** phase runs on the latest state
  (extrapolated to the tick time) and the setpoint is posted at once as a ``Control`` goal;
* the **preparation** for the next step (shift, linearise, load the QP) is the reactor's
  deliberation: it runs on a worker thread with a latency of ``ticks_per_step`` ticks, so it
  is collected just before the next feedback. The controller is handed to the worker and
  not touched on the agent thread until it is collected (a step whose preparation has not
  come back is skipped, and counts as a failure).

A new plan is tracked from the next step on. When ``waypoint_served`` says a waypoint still
ahead is for a node whose data is already taken (the plan was made before its collection,
which happened while the plan was on its way), the reference leaves that waypoint out and
goes straight on to the next one: flown as it is, the plan would turn the UAV back to a node
it has just passed.

Health: a step fails when the solver raises or its watchdog replaced the answer. After
``max_failures`` failures in a row the reactor posts ``Release`` (the autopilot flies its
mission in AUTO) and keeps solving in the background; after ``recover_steps`` good steps in
a row it posts setpoints again. Without a plan, before the plan's start window, after its
finish, without recent telemetry or once the vehicle is disarmed (recovered) it posts
``Release`` too.
"""

from __future__ import annotations

import logging
import math
import statistics
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from companion.daemon.plan_model import tokens_to_uav_plan, without_waypoints
from companion.daemon.timelines import (
    CONTROL,
    NAV,
    P_CONTROL,
    P_NO_PLAN,
    P_RELEASE,
    P_STATE,
    PLAN,
    STATE,
    Vec3,
    VehicleState,
    num,
    observation,
    vec3,
)
from companion.nmpc.flyable import EntryState
from companion.nmpc.reference import Reference, tracking_errors
from companion.nmpc.types import AircraftState, AttitudeSetpoint, logged_state_values
from protocol.flight_log import Channel, FlightLogWriter
from protocol.plan import NavToken, Predicate, UavPlan
from protocol.trex import Interval, Reactor, Token

_log = logging.getLogger(__name__)


class Controller(Protocol):
    """What the reactor needs of an NMPC (:class:`companion.nmpc.controller.NmpcController` fits)."""

    def set_reference(self, plan: UavPlan, t_s: float, state: AircraftState) -> None: ...

    def prepare(self, t_s: float) -> None: ...

    def feedback(self, t_s: float, state: AircraftState) -> AttitudeSetpoint: ...

    reference: Reference | None  # the timed reference being tracked, once one is set

    @property
    def name(self) -> str: ...

    @property
    def log_channels(self) -> tuple[tuple[Channel, ...], tuple[Channel, ...]]: ...


@dataclass(frozen=True, kw_only=True)
class MpcSettings:
    """Step rate, health thresholds and the plan window of the MPC reactor."""

    ticks_per_step: int
    dt_s: float
    max_failures: int = 5
    recover_steps: int = 10
    state_timeout_s: float = 1.0
    lead_in_s: float = 0.0  # start flying this long before the plan's first token
    wind_ned_m_s: Vec3 = (0.0, 0.0, 0.0)


@dataclass(kw_only=True)
class MpcStats:
    """What the reactor measured: steps, failures, and NMPC phase wall times."""

    steps: int = 0
    failures: int = 0
    skipped: int = 0
    feedback_wall_s: list[float] = field(default_factory=list)
    prepare_wall_s: list[float] = field(default_factory=list)

    def summary(self) -> dict[str, float]:
        def med_ms(xs: list[float]) -> float:
            return 1e3 * statistics.median(xs) if xs else math.nan

        def p99_ms(xs: list[float]) -> float:
            return 1e3 * float(np.percentile(xs, 99)) if xs else math.nan

        fb, prep = self.feedback_wall_s, self.prepare_wall_s
        return {"steps": float(self.steps), "failures": float(self.failures), "skipped": float(self.skipped),
                "feedback_median_ms": med_ms(fb), "feedback_p99_ms": p99_ms(fb),
                "prepare_median_ms": med_ms(prep), "prepare_p99_ms": p99_ms(prep)}


def aircraft_state(state: VehicleState, t_s: float, wind_ned_m_s: Vec3) -> AircraftState:
    """The NMPC's state estimate from telemetry: position extrapolated to ``t_s``, air velocity."""
    v, w = state.vel_ned_m_s, wind_ned_m_s
    return AircraftState(pos_ned_m=state.pos_at(t_s), vel_air_ned_m_s=(v[0] - w[0], v[1] - w[1], v[2] - w[2]),
                         roll_rad=state.roll_rad, pitch_rad=state.pitch_rad, yaw_rad=state.yaw_rad,
                         rates_frd_rad_s=state.rates_frd_rad_s)


class MpcReactor(Reactor):
    """See the module docstring. ``make_controller`` builds a fresh NMPC (again after an error)."""

    def __init__(self, uav_id: str, make_controller: Callable[[], Controller], settings: MpcSettings, *,
                 name: str = "mpc", flight_log_path: Path | None = None,
                 waypoint_served: Callable[[Vec3, float], bool] | None = None) -> None:
        super().__init__(name, internal_timelines=(NAV,), external_timelines=(STATE, CONTROL, PLAN),
                         latency_ticks=settings.ticks_per_step, lookahead_ticks=settings.ticks_per_step)
        self.uav_id = uav_id
        self.settings = settings
        self._make_controller = make_controller
        self._waypoint_served = waypoint_served  # (pos, arrival) -> its node's data is taken
        self._controller: Controller | None = make_controller()
        self._state: VehicleState | None = None
        self._incoming: dict[int, dict[int, Token]] = {}  # plan id -> index -> goal
        self._tokens: tuple[Token, ...] = ()
        self._plan_id: int | None = None
        self._reference_dirty = False
        self._first_tick: int | None = None
        self._in_flight = False
        self._prepare_for_s: float | None = None
        self._failures_in_row = 0
        self._good_in_row = 0
        self._healthy = True
        self._released_for: str | None = None
        self._progress_index: int | None = None
        self.reference_entry: EntryState | None = None
        self.stats = MpcStats()
        self._flight_log_path = flight_log_path
        self._flight_log: FlightLogWriter | None = None

    # --- inputs -------------------------------------------------------------------------------

    def handle_goal(self, token: Token) -> None:
        p = token.params
        plan_id, index, count = int(num(p["plan_id"])), int(num(p["index"])), int(num(p["count"]))
        if self._plan_id is not None and plan_id < self._plan_id:
            return
        held = self._incoming.setdefault(plan_id, {})
        held[index] = token
        if len(held) == count:
            self._tokens = tuple(held[i] for i in range(count))
            self._plan_id = plan_id
            self._reference_dirty = True
            self._incoming = {k: v for k, v in self._incoming.items() if k > plan_id}

    def handle_observation(self, token: Token) -> None:
        if token.timeline == STATE and token.predicate == P_STATE:
            self._state = VehicleState.from_token(token)
        elif token.timeline == PLAN and token.predicate == P_NO_PLAN and self._plan_id is None:
            self._tokens = ()

    # --- the step -----------------------------------------------------------------------------

    def synchronize(self, tick: int) -> None:
        if self._first_tick is None:
            self._first_tick = tick
        if (tick - self._first_tick) % self.settings.ticks_per_step:
            return
        t_s = self.time_of(tick)
        reason = self._why_not_fly(t_s)
        if reason is not None:
            self._release(t_s, reason)
            return
        if self._in_flight:
            self.stats.skipped += 1
            self._fail(t_s, "preparation late")
            return
        setpoint = self._feedback(t_s)
        if setpoint is None:
            return
        self._post_progress(t_s)
        if self._healthy:
            self._released_for = None
            seq = self._mission_seq(t_s)
            rates = setpoint.body_rates_frd_rad_s
            self.post_goal(Token(
                timeline=CONTROL, predicate=P_CONTROL, start=Interval.singleton(t_s),
                end=Interval.singleton(t_s + self.settings.dt_s),
                params={"roll_rad": setpoint.roll_rad, "pitch_rad": setpoint.pitch_rad,
                        "yaw_rad": setpoint.yaw_rad, "thrust_01": setpoint.thrust_01,
                        "airspeed_m_s": setpoint.airspeed_m_s, "body_rates_frd_rad_s": rates,
                        "mission_seq": seq, "plan_id": self._plan_id}))
        else:
            self._release(t_s, "nmpc unhealthy")

    def _why_not_fly(self, t_s: float) -> str | None:
        if not self._tokens:
            return "no plan"
        start = self._tokens[0].start.earliest_s - self.settings.lead_in_s
        finish = max(tk.end.latest_s for tk in self._tokens)
        if t_s < start:
            return "plan not started"
        if t_s > finish:
            return "plan finished"
        if self._state is None or t_s - self._state.t_s > self.settings.state_timeout_s:
            return "no telemetry"
        if not self._state.armed:
            return "vehicle disarmed"  # recovered: nothing to fly, and an NMPC on the ground only diverges
        return None

    def _feedback(self, t_s: float) -> AttitudeSetpoint | None:
        assert self._state is not None  # invariant: checked by _why_not_fly
        state = aircraft_state(self._state, t_s, self.settings.wind_ned_m_s)
        try:
            if self._controller is None:
                self._controller = self._make_controller()
                self._reference_dirty = True
            ctl = self._controller
            if self._reference_dirty:
                ctl.set_reference(self.reference_plan(t_s), t_s, state)
                self._reference_dirty = False
                # Where the refined path starts (an NMPC that refines reports it): for the status.
                entry = getattr(ctl, "last_entry", None)
                self.reference_entry = entry if isinstance(entry, EntryState) else None
            wall0 = time.perf_counter()
            setpoint = ctl.feedback(t_s, state)
            feedback_s = time.perf_counter() - wall0
            self.stats.feedback_wall_s.append(feedback_s)
        except Exception as exc:  # any solver or model error: the controller is rebuilt next step
            _log.warning("NMPC step at %.2f s failed: %s", t_s, exc)
            self._controller = None
            self._fail(t_s, f"nmpc error: {exc}")
            return None
        self.stats.steps += 1
        self._log_step(ctl, t_s, state, setpoint, feedback_s)
        self._prepare_for_s = t_s + self.settings.dt_s
        if setpoint.fallback is not None or not all(
                math.isfinite(v) for v in (setpoint.roll_rad, setpoint.pitch_rad, setpoint.yaw_rad)):
            self._fail(t_s, f"watchdog: {setpoint.fallback}")
            return None
        self._failures_in_row = 0
        self._good_in_row += 1
        if not self._healthy and self._good_in_row >= self.settings.recover_steps:
            _log.info("NMPC healthy again at %.2f s", t_s)
            self._healthy = True
        return setpoint

    def _log_step(self, ctl: Controller, t_s: float, state: AircraftState, setpoint: AttitudeSetpoint,
                  feedback_s: float) -> None:
        """One row of the flight log (opened at the first step, with this NMPC's channels). A log
        that cannot be written (a full disk) is given up, with a warning: it never stops the
        NMPC flying."""
        if self._flight_log_path is None:
            return
        ref = ctl.reference
        error_m, ahead_s = (math.nan, math.nan) if ref is None else tracking_errors(ref, t_s, state.pos_ned_m)
        prepare = self.stats.prepare_wall_s
        try:
            if self._flight_log is None:
                inputs, states = ctl.log_channels
                self._flight_log = FlightLogWriter(self._flight_log_path, uav_id=self.uav_id,
                                                   formulation=ctl.name, dt_s=self.settings.dt_s,
                                                   inputs=inputs, states=states)
            self._flight_log.record(t_s, logged_state_values(state, error_m, ahead_s), setpoint.inputs,
                                    feedback_s=feedback_s, prepare_s=prepare[-1] if prepare else None)
        except OSError as exc:
            _log.warning("flight log %s: %s; no more steps are logged", self._flight_log_path, exc)
            self._flight_log_path = None

    def close(self) -> None:
        """Close the flight log, if one is open."""
        if self._flight_log is not None:
            self._flight_log.close()
        super().close()

    def _fail(self, t_s: float, reason: str) -> None:
        self.stats.failures += 1
        self._failures_in_row += 1
        self._good_in_row = 0
        if self._healthy and self._failures_in_row >= self.settings.max_failures:
            _log.warning("NMPC unhealthy at %.2f s (%s): the autopilot flies the mission", t_s, reason)
            self._healthy = False
        if not self._healthy:
            self._release(t_s, "nmpc unhealthy")

    def _release(self, t_s: float, reason: str) -> None:
        if self._released_for == reason:
            return
        self._released_for = reason
        self.post_goal(Token(timeline=CONTROL, predicate=P_RELEASE, start=Interval.singleton(t_s),
                             end=Interval.from_s(t_s), params={"reason": reason}))

    @property
    def healthy(self) -> bool:
        return self._healthy

    # --- plan ---------------------------------------------------------------------------------

    def uav_plan(self) -> UavPlan:
        """The current plan's tokens as the NMPC's timed path."""
        return tokens_to_uav_plan(self.uav_id, self._nav_tokens())

    def _nav_tokens(self) -> tuple[NavToken, ...]:
        return tuple(NavToken(predicate=Predicate(tk.predicate), start_s=tk.start.earliest_s,
                              end_s=tk.end.latest_s, from_ned_m=vec3(tk.params["from_ned_m"]),
                              to_ned_m=vec3(tk.params["to_ned_m"])) for tk in self._tokens)

    @property
    def reference(self) -> Reference | None:
        """The timed reference the NMPC tracks (``None`` before it has one)."""
        return None if self._controller is None else self._controller.reference

    def reference_plan(self, t_s: float) -> UavPlan:
        """:meth:`uav_plan` from ``t_s`` on, less the waypoints ahead whose node's data is
        already taken (see the module docstring)."""
        nav = self._nav_tokens()
        served = self._waypoint_served
        if served is not None:
            kept = without_waypoints(nav, lambda pos, at_s: at_s > t_s and served(pos, at_s))
            if len(kept) < len(nav):
                _log.info("plan %s: %d waypoint(s) ahead left out, their nodes' data already taken",
                          self._plan_id, (len(nav) - len(kept)) // 2)
            nav = kept
        return tokens_to_uav_plan(self.uav_id, nav)

    def _current_index(self, t_s: float) -> int:
        for k, tk in enumerate(self._tokens):
            if t_s < tk.end.latest_s:
                return k
        return len(self._tokens) - 1

    def _mission_seq(self, t_s: float) -> int | None:
        seq = self._tokens[self._current_index(t_s)].params.get("mission_seq")
        return None if seq is None else int(num(seq))

    def _post_progress(self, t_s: float) -> None:
        k = self._current_index(t_s)
        if k == self._progress_index or self._state is None:
            return
        self._progress_index = k
        tk = self._tokens[k]
        target = vec3(tk.params["to_ned_m"])
        self.post_observation(observation(NAV, tk.predicate, t_s, plan_id=self._plan_id, index=k,
                                          to_ned_m=target,
                                          distance_m=math.dist(self._state.pos_at(t_s), target)))

    # --- deliberation: the RTI preparation ------------------------------------------------------

    def has_work(self) -> bool:
        return self._prepare_for_s is not None and self._controller is not None and not self._in_flight

    def snapshot(self, tick: int) -> Any:
        # Ownership of the controller passes to the worker until collect(): see the module doc.
        ctl, t_next = self._controller, self._prepare_for_s
        self._prepare_for_s = None
        self._in_flight = True
        return (ctl, t_next)

    def deliberate(self, tick: int, snapshot: Any) -> Any:
        ctl, t_next = snapshot
        wall0 = time.perf_counter()
        try:
            ctl.prepare(t_next)
        except Exception as exc:  # reported at collect; the controller is rebuilt
            return exc
        return time.perf_counter() - wall0

    def collect(self, result: Any, tick: int) -> None:
        self._in_flight = False
        if isinstance(result, Exception):
            _log.warning("NMPC preparation failed: %s", result)
            self._controller = None
            self._fail(self.time_of(tick), f"nmpc error: {result}")
            return
        self.stats.prepare_wall_s.append(float(result))
