"""The message bus: publish bytes on a key, subscribe a callback to a key expression.

Two implementations of one :class:`Bus` protocol:

* :class:`InMemoryBus` for tests and single-process runs: synchronous and deterministic
  (a publish calls the matching callbacks, in subscription order, before it returns;
  publishes made from inside a callback are queued and delivered after it, so every
  subscriber sees messages in causal FIFO order, as on a real network).
* :class:`ZenohBus` over an eclipse-zenoh session (:func:`open_zenoh_session`).

Key expressions follow zenoh: chunks separated by ``/``; ``*`` matches exactly one
chunk, ``**`` matches any number of chunks (including none). Keys themselves come from
:mod:`protocol.keys`.

Zenoh sessions are configured by :class:`ZenohSettings`. Leaving the machine is a
matter of settings only: ``tls`` (certificates for ``tls/`` endpoints, optional mutual
TLS) and ``auth`` (user/password authentication) map onto zenoh's
``transport/link/tls/*`` and ``transport/auth/usrpwd/*`` configuration keys. A session
refuses to open on an endpoint off this machine (any host but loopback) unless the
endpoint is ``tls/`` or user/password authentication is configured: nobody else may read
the fleet's traffic or command it by joining the bus. Left at their defaults, sessions
listen nowhere unless told, never scout by multicast and therefore stay on the endpoints
they are given (tests use ``tcp/127.0.0.1:<port>`` only). ``tests/integration/
test_zenoh_security.py`` runs a TLS router and a user/password router and shows who gets in.

Deterministic multi-process runs want causal delivery order (a message published before
a clock acknowledgement reaches its subscribers before the clock's next release): use a
star, one ``router`` session listening and every other session a ``client`` connected
to it, and the default priority for every message.
"""

from __future__ import annotations

import ipaddress
import json
import logging
import threading
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from functools import lru_cache
from typing import Literal, Protocol

import zenoh

_log = logging.getLogger(__name__)

Callback = Callable[[str, bytes], None]
"""A subscriber callback: ``callback(key, payload)``."""


class BusError(RuntimeError):
    """A bus operation failed: bad key expression, closed bus, session that won't open."""


class Subscription(Protocol):
    """A live subscription; :meth:`close` stops deliveries (idempotent)."""

    def close(self) -> None: ...


class Bus(Protocol):
    """Publish/subscribe transport for AMPE messages."""

    def publish(self, key: str, payload: bytes) -> None:
        """Send ``payload`` to every subscriber whose key expression matches ``key``."""
        ...

    def subscribe(self, key_expr: str, callback: Callback) -> Subscription:
        """Call ``callback(key, payload)`` for every message matching ``key_expr``."""
        ...

    def close(self) -> None:
        """Stop all subscriptions and release the transport (idempotent)."""
        ...


# --- key expressions ---------------------------------------------------------------------------


def validate_key_expr(key_expr: str, *, concrete: bool = False) -> tuple[str, ...]:
    """Split a key expression into chunks, raising :class:`BusError` if it is invalid.

    With ``concrete=True`` wildcards are refused (a key one can publish on).
    """
    if not isinstance(key_expr, str) or not key_expr:
        raise BusError(f"key expression must be a non-empty string, got {key_expr!r}")
    chunks = tuple(key_expr.split("/"))
    for chunk in chunks:
        if not chunk:
            raise BusError(f"key expression {key_expr!r} has an empty chunk")
        if chunk in ("*", "**"):
            if concrete:
                raise BusError(f"key {key_expr!r} must not contain wildcards")
        elif any(c in chunk for c in "*$?#"):
            raise BusError(f"key expression {key_expr!r}: chunk {chunk!r} has a reserved character")
    return chunks


def key_expr_matches(key_expr: str, key: str) -> bool:
    """True when concrete ``key`` is matched by ``key_expr`` (zenoh ``*``/``**`` rules)."""
    return _chunks_match(validate_key_expr(key_expr), validate_key_expr(key, concrete=True))


@lru_cache(maxsize=4096)
def _chunks_match(pattern: tuple[str, ...], key: tuple[str, ...]) -> bool:
    if not pattern:
        return not key
    head, rest = pattern[0], pattern[1:]
    if head == "**":
        # ``**`` swallows zero or more chunks.
        return any(_chunks_match(rest, key[i:]) for i in range(len(key) + 1))
    if not key:
        return False
    return (head == "*" or head == key[0]) and _chunks_match(rest, key[1:])


# --- in-memory bus -----------------------------------------------------------------------------


class _MemorySubscription:
    def __init__(self, bus: InMemoryBus, pattern: tuple[str, ...], callback: Callback) -> None:
        self._bus = bus
        self.pattern = pattern
        self.callback = callback
        self.active = True

    def close(self) -> None:
        if self.active:
            self.active = False
            self._bus._remove(self)


class InMemoryBus:
    """A synchronous, deterministic bus inside one process (thread-safe).

    Callback exceptions propagate to the publisher: in tests a broken subscriber must
    fail loudly rather than be logged away.
    """

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._subscriptions: list[_MemorySubscription] = []
        self._closed = False
        self._local = threading.local()

    def publish(self, key: str, payload: bytes) -> None:
        chunks = validate_key_expr(key, concrete=True)
        if self._closed:
            raise BusError(f"publish on {key!r}: bus is closed")
        pending: deque[tuple[str, tuple[str, ...], bytes]] | None = getattr(self._local, "pending", None)
        if pending is not None:
            # Inside a callback of this thread: deliver after the current message.
            pending.append((key, chunks, bytes(payload)))
            return
        pending = deque([(key, chunks, bytes(payload))])
        self._local.pending = pending
        try:
            while pending:
                self._deliver(*pending.popleft())
        finally:
            self._local.pending = None

    def _deliver(self, key: str, chunks: tuple[str, ...], payload: bytes) -> None:
        with self._lock:
            targets = [s for s in self._subscriptions if _chunks_match(s.pattern, chunks)]
        for sub in targets:
            if sub.active:
                sub.callback(key, payload)

    def subscribe(self, key_expr: str, callback: Callback) -> Subscription:
        pattern = validate_key_expr(key_expr)
        with self._lock:
            if self._closed:
                raise BusError(f"subscribe to {key_expr!r}: bus is closed")
            sub = _MemorySubscription(self, pattern, callback)
            self._subscriptions.append(sub)
        return sub

    def _remove(self, sub: _MemorySubscription) -> None:
        with self._lock:
            if sub in self._subscriptions:
                self._subscriptions.remove(sub)

    def close(self) -> None:
        with self._lock:
            self._closed = True
            subs, self._subscriptions = self._subscriptions, []
        for sub in subs:
            sub.active = False


# --- zenoh -------------------------------------------------------------------------------------


@dataclass(frozen=True, kw_only=True)
class ZenohTlsSettings:
    """TLS for ``tls/<host>:<port>`` endpoints (zenoh ``transport/link/tls/*``); paths to PEM files.

    ``root_ca_certificate`` verifies the other side; the ``listen_*`` pair is this side's
    identity when it listens, the ``connect_*`` pair when it connects with mutual TLS.
    Zenoh's ``enable_mtls`` works on both sides: a listener then demands a client certificate
    signed by ``root_ca_certificate``, and a connecting side presents its ``connect_*`` pair
    only then (without it the pair is silently ignored, so giving one without ``enable_mtls``
    is refused here).
    """

    root_ca_certificate: str | None = None
    listen_certificate: str | None = None
    listen_private_key: str | None = None
    connect_certificate: str | None = None
    connect_private_key: str | None = None
    enable_mtls: bool = False
    verify_name_on_connect: bool = True

    def __post_init__(self) -> None:
        presents = self.connect_certificate is not None or self.connect_private_key is not None
        if presents and not self.enable_mtls:
            raise BusError("zenoh TLS connect_certificate/connect_private_key are presented only with "
                           "enable_mtls=True (mutual TLS)")


@dataclass(frozen=True, kw_only=True)
class ZenohAuthSettings:
    """User/password authentication (zenoh ``transport/auth/usrpwd/*``).

    ``user``/``password`` are presented when connecting; ``dictionary_file`` (lines of
    ``user:password``) is what a listening session accepts.
    """

    user: str | None = None
    password: str | None = None
    dictionary_file: str | None = None


@dataclass(frozen=True, kw_only=True)
class ZenohSettings:
    """How to open a zenoh session.

    ``listen_endpoints``/``connect_endpoints`` are zenoh locators such as
    ``tcp/127.0.0.1:7447``. An empty ``listen_endpoints`` means *listen nowhere* (zenoh's
    own default would bind every interface). ``gossip_scouting`` lets peers learn of
    each other through the peers they connect to; multicast scouting stays off unless
    asked for. ``connect_timeout_s`` bounds how long a client retries its endpoints.
    """

    mode: Literal["peer", "client", "router"] = "peer"
    listen_endpoints: tuple[str, ...] = ()
    connect_endpoints: tuple[str, ...] = ()
    multicast_scouting: bool = False
    gossip_scouting: bool = True
    connect_timeout_s: float = 10.0
    tls: ZenohTlsSettings | None = None
    auth: ZenohAuthSettings | None = None

    def __post_init__(self) -> None:
        for locator in (*self.listen_endpoints, *self.connect_endpoints):
            if self.auth is None and not is_protected_endpoint(locator):
                raise BusError(
                    f"zenoh endpoint {locator!r} leaves this machine unprotected: "
                    "use a tls/ endpoint or user/password authentication"
                )


PLAIN_PROTOCOLS = frozenset({"tcp", "udp", "ws"})
"""Zenoh links that carry traffic in clear (``tls``, ``quic`` encrypt; ``unixsock-stream`` is local)."""
LOOPBACK_HOSTS = frozenset({"localhost", "ip6-localhost"})


def is_protected_endpoint(locator: str) -> bool:
    """False when zenoh locator ``proto/host:port[#...]`` is a clear-text link to another machine.

    Loopback hosts stay on this machine; a host name may resolve anywhere, so it counts as remote.
    Locators that are not ``proto/address`` are left for zenoh to refuse.
    """
    proto, _, address = locator.partition("/")
    if proto not in PLAIN_PROTOCOLS:
        return True
    host = address.split("#", 1)[0].rsplit(":", 1)[0].strip("[]")
    if host in LOOPBACK_HOSTS:
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False  # a host name: it may resolve anywhere


def zenoh_config(settings: ZenohSettings) -> zenoh.Config:
    """Translate :class:`ZenohSettings` into a ``zenoh.Config`` (no sockets opened)."""
    entries: list[tuple[str, object]] = [
        ("mode", settings.mode),
        ("listen/endpoints", list(settings.listen_endpoints)),
        ("connect/endpoints", list(settings.connect_endpoints)),
        ("connect/timeout_ms", int(settings.connect_timeout_s * 1000)),
        ("scouting/multicast/enabled", settings.multicast_scouting),
        ("scouting/gossip/enabled", settings.gossip_scouting),
    ]
    if settings.tls is not None:
        for name in ("root_ca_certificate", "listen_certificate", "listen_private_key",
                     "connect_certificate", "connect_private_key"):
            value = getattr(settings.tls, name)
            if value is not None:
                entries.append((f"transport/link/tls/{name}", value))
        entries.append(("transport/link/tls/enable_mtls", settings.tls.enable_mtls))
        entries.append(("transport/link/tls/verify_name_on_connect", settings.tls.verify_name_on_connect))
    if settings.auth is not None:
        for name in ("user", "password", "dictionary_file"):
            value = getattr(settings.auth, name)
            if value is not None:
                entries.append((f"transport/auth/usrpwd/{name}", value))
    config = zenoh.Config()
    for key, value in entries:
        try:
            config.insert_json5(key, json.dumps(value))
        except zenoh.ZError as exc:
            raise BusError(f"zenoh setting {key} = {value!r} rejected: {exc}") from None
    return config


def open_zenoh_session(settings: ZenohSettings) -> zenoh.Session:
    """Open a zenoh session; :class:`BusError` names the endpoints if it fails."""
    try:
        return zenoh.open(zenoh_config(settings))
    except zenoh.ZError as exc:
        raise BusError(
            f"cannot open zenoh {settings.mode} session (listen {list(settings.listen_endpoints)}, "
            f"connect {list(settings.connect_endpoints)}): {exc}"
        ) from None


class _ZenohSubscription:
    def __init__(self, bus: ZenohBus, subscriber: zenoh.Subscriber[None]) -> None:
        self._bus = bus
        self._subscriber: zenoh.Subscriber[None] | None = subscriber

    def close(self) -> None:
        subscriber, self._subscriber = self._subscriber, None
        if subscriber is not None:
            self._bus._forget(self)
            subscriber.undeclare()


class ZenohBus:
    """A :class:`Bus` over one zenoh session, which it owns and closes.

    Callbacks are called on zenoh's network thread, one message at a time in arrival
    order across every subscription of the session (so a message published before a
    clock release is handled before it); keep them short and never block in them.
    Publishers block rather than drop when a transmission queue is full (zenoh's default
    drops): a lost clock release or ack would stall the lock-step clock, and a lost
    message between lock-step participants would break determinism. An exception in a
    callback is logged with its key (zenoh would otherwise print and drop it).

    Zenoh hangs interpreter exit while a Python subscriber is still declared, so a small
    watcher thread closes a bus that is still open when the main thread finishes.
    """

    def __init__(self, session: zenoh.Session) -> None:
        self._session = session
        self._lock = threading.Lock()
        self._publishers: dict[str, zenoh.Publisher] = {}
        self._subscriptions: list[_ZenohSubscription] = []
        self._closed = threading.Event()
        self._watcher = threading.Thread(target=self._close_at_exit, name="zenoh-bus-exit", daemon=False)
        self._watcher.start()

    @classmethod
    def open(cls, settings: ZenohSettings) -> ZenohBus:
        """Open a session from ``settings`` and wrap it."""
        return cls(open_zenoh_session(settings))

    @property
    def session(self) -> zenoh.Session:
        """The underlying session (for zenoh features the Bus protocol does not cover)."""
        return self._session

    def _close_at_exit(self) -> None:
        main = threading.main_thread()
        while not self._closed.wait(0.1):
            if not main.is_alive():
                self.close()
                return

    def publish(self, key: str, payload: bytes) -> None:
        validate_key_expr(key, concrete=True)
        with self._lock:
            if self._closed.is_set():
                raise BusError(f"publish on {key!r}: bus is closed")
            publisher = self._publishers.get(key)
            if publisher is None:
                publisher = self._session.declare_publisher(
                    key, congestion_control=zenoh.CongestionControl.BLOCK)
                self._publishers[key] = publisher
        publisher.put(payload)

    def subscribe(self, key_expr: str, callback: Callback) -> Subscription:
        validate_key_expr(key_expr)

        def on_sample(sample: zenoh.Sample) -> None:
            key = str(sample.key_expr)
            try:
                callback(key, sample.payload.to_bytes())
            except Exception:
                _log.exception("subscriber callback for %s failed on %s", key_expr, key)

        with self._lock:
            if self._closed.is_set():
                raise BusError(f"subscribe to {key_expr!r}: bus is closed")
            # Direct (not "indirect") callbacks run on the receiving network thread, in arrival
            # order across all subscriptions; zenoh's default gives each subscription its own
            # Python thread, which reorders messages between subscriptions.
            handler = zenoh.handlers.Callback(on_sample, indirect=False)
            sub = _ZenohSubscription(self, self._session.declare_subscriber(key_expr, handler))
            self._subscriptions.append(sub)
        return sub

    def _forget(self, sub: _ZenohSubscription) -> None:
        with self._lock:
            if sub in self._subscriptions:
                self._subscriptions.remove(sub)

    def close(self) -> None:
        with self._lock:
            if self._closed.is_set():
                return
            self._closed.set()
            subs, self._subscriptions = self._subscriptions, []
            publishers, self._publishers = list(self._publishers.values()), {}
        for sub in subs:
            sub.close()
        for publisher in publishers:
            publisher.undeclare()
        self._session.close()
