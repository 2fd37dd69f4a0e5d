"""The UDP relay of one UAV link: two sockets, two :class:`DirectionModel`, a control port.

::

    ground station --> [ground socket] --up model-->   [vehicle socket] --> vehicle
    ground station <-- [ground socket] <--down model-- [vehicle socket] <-- vehicle

Each side has a bound socket and a peer: a fixed address, or (if unset) the last source
that sent to that socket, so either end may be ``udpin`` or ``udpout``. One thread waits in
``select(2)`` on the sockets and the control socket until the next scheduled delivery, so an
idle or RFD900-rate relay costs next to no CPU. ``select`` because its timeout has microsecond
resolution: ``epoll``/``poll`` (the default selector) round a timeout up to the next whole
millisecond, which released every frame 0-1 ms (about 0.6-0.75 ms on average) after the model
said it was due, on every hop.

The control socket takes one JSON object per datagram and answers with one (see
:meth:`LinkRelay.handle_command` for the commands).
"""

from __future__ import annotations

import contextlib
import ctypes
import json
import logging
import math
import select
import socket
import sys
import threading
from dataclasses import dataclass
from typing import Any

from protocol.clock import Clock, ClockError, WallClock
from sim_bridge.link.model import DirectionModel, DropRule
from sim_bridge.link.params import BlackoutMode, LinkProfile, profile

Address = tuple[str, int]
_log = logging.getLogger(__name__)

_MAX_DATAGRAM = 65_535
_IDLE_POLL_S = 0.2  # the longest the loop sleeps, so a stop request is seen promptly
_PR_SET_TIMERSLACK = 29  # prctl(2) option (linux/prctl.h)
_TIMER_SLACK_NS = 1_000  # the kernel's default lets a timed wait overrun by up to 50 us


def _tighten_timer_slack() -> None:
    """Let the calling thread's timed waits end within about 1 us of their timeout (Linux only).

    Best effort: without it a wait ends up to 50 us late (the default slack), once per hop.
    """
    if sys.platform != "linux":
        return
    with contextlib.suppress(OSError, AttributeError):
        ctypes.CDLL(None).prctl(_PR_SET_TIMERSLACK, _TIMER_SLACK_NS, 0, 0, 0)


@dataclass(frozen=True, kw_only=True)
class RelayAddresses:
    """Where the relay listens and whom it talks to; port 0 picks a free port.

    ``ground_peer`` / ``vehicle_peer`` of ``None`` means: reply to the last source seen on
    that side's socket.
    """

    ground_bind: Address = ("127.0.0.1", 0)
    vehicle_bind: Address = ("127.0.0.1", 0)
    control_bind: Address = ("127.0.0.1", 0)
    ground_peer: Address | None = None
    vehicle_peer: Address | None = None


class _Side:
    """One socket of the relay and the peer it sends to."""

    def __init__(self, bind: Address, peer: Address | None) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(bind)
        self.sock.setblocking(False)
        self.peer = peer
        self.learn_peer = peer is None
        self.undeliverable = 0

    @property
    def port(self) -> int:
        return int(self.sock.getsockname()[1])

    def send(self, datagram: bytes) -> None:
        if self.peer is None:
            self.undeliverable += 1
            return
        try:
            self.sock.sendto(datagram, self.peer)
        except OSError:
            self.undeliverable += 1


class LinkRelay:
    """A seeded, emulated radio link between a ground station and one vehicle."""

    def __init__(
        self,
        *,
        link_profile: LinkProfile,
        addresses: RelayAddresses,
        seed: int,
        clock: Clock | None = None,
    ) -> None:
        self._clock: Clock = clock if clock is not None else WallClock()
        self._profile_name = link_profile.name
        self._up = DirectionModel(link_profile.up, seed=2 * seed)
        self._down = DirectionModel(link_profile.down, seed=2 * seed + 1)
        self._ground = _Side(addresses.ground_bind, addresses.ground_peer)
        self._vehicle = _Side(addresses.vehicle_bind, addresses.vehicle_peer)
        self._control = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._control.bind(addresses.control_bind)
        self._control.setblocking(False)
        self._lock = threading.Lock()  # guards the models against in-process callers
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._t0_s = self._clock.now_s()

    @property
    def ground_port(self) -> int:
        """UDP port the ground station sends to."""
        return self._ground.port

    @property
    def vehicle_side_port(self) -> int:
        """UDP port of the relay's vehicle-side socket (what the vehicle sees as its peer)."""
        return self._vehicle.port

    @property
    def control_port(self) -> int:
        """UDP port of the JSON control socket."""
        return int(self._control.getsockname()[1])

    # -- control -----------------------------------------------------------------

    def _directions(self, name: str) -> list[DirectionModel]:
        if name == "up":
            return [self._up]
        if name == "down":
            return [self._down]
        if name == "both":
            return [self._up, self._down]
        raise ValueError(f"direction: {name!r} is not one of 'up', 'down', 'both'")

    def handle_command(self, command: dict[str, Any]) -> dict[str, Any]:
        """Run one control command; the reply has ``ok`` and either results or ``error``.

        Commands (``cmd`` key):

        - ``stats``: per-direction statistics and the parameters in force.
        - ``profile`` ``name``: switch both directions to a named profile.
        - ``blackout`` ``duration_s`` [``mode``: ``drop`` | ``hold``, ``direction``]: no
          traffic gets through for ``duration_s`` from now.
        - ``degrade`` ``set`` {field: value} [``direction``]: change parameters, e.g.
          ``loss_01``, ``delay_s``, ``jitter_s``, ``rate_bps``, ``duplicate_01``.
        - ``drop`` [``msgid``] ``count`` [``direction``]: drop the next ``count`` frames
          (carrying MAVLink message ``msgid``, if given).
        """
        try:
            with self._lock:
                return {"ok": True, **self._run_command(command)}
        except (KeyError, TypeError, ValueError, ArithmeticError) as error:
            # ArithmeticError: int()/float() of JSON's unbounded integers and of Infinity.
            return {"ok": False, "error": f"{type(error).__name__}: {error}"}

    def _run_command(self, command: dict[str, Any]) -> dict[str, Any]:
        cmd = command["cmd"]
        now_s = self._clock.now_s()
        if cmd == "stats":
            return {"stats": self._stats_locked(now_s)}
        if cmd == "profile":
            new = profile(str(command["name"]))
            self._up.set_params(new.up)
            self._down.set_params(new.down)
            self._profile_name = new.name
            return {"profile": new.to_dict()}
        directions = self._directions(str(command.get("direction", "both")))
        if cmd == "blackout":
            duration_s = float(command["duration_s"])
            if not (math.isfinite(duration_s) and duration_s >= 0.0):
                raise ValueError(f"duration_s: must be a finite number >= 0, got {duration_s}")
            mode = BlackoutMode(command.get("mode", "drop"))
            for model in directions:
                model.start_blackout(now_s, duration_s, mode)
            return {"blackout_until_s": now_s - self._t0_s + duration_s, "mode": mode.value}
        if cmd == "degrade":
            changes = dict(command["set"])
            for model in directions:
                model.set_params(model.params.degraded(**changes))
            self._profile_name = f"{self._profile_name.split('+')[0]}+degraded"
            return {"params": [model.params.to_dict() for model in directions]}
        if cmd == "drop":
            msgid = command.get("msgid")
            rule = DropRule(msgid=None if msgid is None else int(msgid), count=int(command["count"]))
            for model in directions:
                model.add_drop_rule(rule)
            return {}
        raise ValueError(f"cmd: unknown command {cmd!r}")

    def stats(self) -> dict[str, Any]:
        """Statistics of both directions now (thread-safe)."""
        with self._lock:
            return self._stats_locked(self._clock.now_s())

    def _stats_locked(self, now_s: float) -> dict[str, Any]:
        return {
            "profile": self._profile_name,
            "elapsed_s": now_s - self._t0_s,
            "ground_port": self.ground_port,
            "vehicle_side_port": self.vehicle_side_port,
            "up": {**self._up.stats.snapshot(), "undeliverable": self._vehicle.undeliverable},
            "down": {**self._down.stats.snapshot(), "undeliverable": self._ground.undeliverable},
            "params": {"up": self._up.params.to_dict(), "down": self._down.params.to_dict()},
        }

    # -- loop --------------------------------------------------------------------

    def _receive(self, side: _Side, model: DirectionModel) -> None:
        while True:
            try:
                datagram, source = side.sock.recvfrom(_MAX_DATAGRAM)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                continue  # e.g. ICMP port unreachable reported on a later recv
            if side.learn_peer:
                side.peer = (source[0], source[1])
            with self._lock:
                model.arrive(self._clock.now_s(), datagram)

    def _serve_control(self) -> None:
        # Traffic already queued in the data sockets was (most likely) sent before the command:
        # take it in first. Best effort only: loopback gives no order across sockets under load.
        self._receive(self._ground, self._up)
        self._receive(self._vehicle, self._down)
        while True:
            try:
                request, source = self._control.recvfrom(_MAX_DATAGRAM)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                continue
            try:
                command = json.loads(request)
                if not isinstance(command, dict):
                    raise ValueError("a control request is one JSON object")
                reply = self.handle_command(command)
            except (ValueError, RecursionError) as error:  # RecursionError: absurdly nested JSON
                reply = {"ok": False, "error": f"bad request: {type(error).__name__}: {error}"}
            with contextlib.suppress(OSError):  # the asker went away; nothing to report to
                self._control.sendto(json.dumps(reply).encode(), source)

    def _deliver_due(self) -> float:
        """Send every due frame; return seconds until the next one (capped)."""
        with self._lock:
            now_s = self._clock.now_s()
            up = self._up.pop_due(now_s)
            down = self._down.pop_due(now_s)
            pending = [t for t in (self._up.next_delivery_s(), self._down.next_delivery_s()) if t is not None]
        for _, datagram in up:
            self._vehicle.send(datagram)
        for _, datagram in down:
            self._ground.send(datagram)
        if not pending:
            return _IDLE_POLL_S
        return min(_IDLE_POLL_S, max(0.0, min(pending) - self._clock.now_s()))

    def _readable(self, timeout_s: float) -> list[socket.socket]:
        """The relay's sockets with data, waiting up to ``timeout_s`` (microsecond resolution).

        ``select(2)`` takes descriptors below 1024 only: fine for the ``ampe-link`` process,
        which opens three.
        """
        sockets = [self._ground.sock, self._vehicle.sock, self._control]
        readable, _, _ = select.select(sockets, [], [], timeout_s)
        return readable

    def serve(self) -> None:
        """Relay until :meth:`stop` is called (runs in the calling thread).

        Each pass sends what is due, then waits for the next due time or a datagram,
        whichever comes first: a frame leaves when the link model says it arrives.
        """
        _tighten_timer_slack()
        while not self._stop.is_set():
            timeout_s = self._deliver_due()
            self._take_in(self._readable(timeout_s))

    def serve_stepped(self, clock: Clock, step_s: float) -> None:
        """Relay on a stepped clock (a lock-step participant), in its time from now on, until
        :meth:`stop` or the clock's stop (:class:`~protocol.clock.ClockError`, returned from).

        Each step takes in what arrived since the last one, stamped with this step's time (as a
        simulated vehicle, which reads its socket once a step, does), and sends what is due; then
        it sleeps to the next step, or to the next delivery if that is sooner. A delay is
        therefore honest in the clock's seconds whatever the wall time, to within one step.
        """
        if not step_s > 0:
            raise ValueError(f"step_s must be > 0, got {step_s}")
        with self._lock:
            self._clock = clock
            self._t0_s = clock.now_s()
        try:
            while not self._stop.is_set():
                self._take_in(self._readable(0.0))
                wait_s = self._deliver_due()
                clock.sleep_until(clock.now_s() + min(step_s, wait_s))
        except ClockError as stopped:
            _log.info("link relay: %s", stopped)

    def _take_in(self, readable: list[socket.socket]) -> None:
        for sock in readable:
            if sock is self._ground.sock:
                self._receive(self._ground, self._up)
            elif sock is self._vehicle.sock:
                self._receive(self._vehicle, self._down)
            else:
                self._serve_control()

    def start(self) -> None:
        """Relay in a background thread."""
        self._thread = threading.Thread(target=self.serve, name="link-relay", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        """Stop relaying, join the thread if any, and close the sockets."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        for sock in (self._ground.sock, self._vehicle.sock, self._control):
            sock.close()

    def request_stop(self) -> None:
        """Ask the loop to end (safe from a signal handler)."""
        self._stop.set()
