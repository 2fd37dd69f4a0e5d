"""The data reactor: collect sensor data over the simulated radio and hand it on in custody.

It owns ``data`` (``HasData`` observations: what the buffer holds) and uses ``state`` (where
the UAV is). The radio is the bus: every station transmits :class:`~protocol.codec.RadioFrame`
s on ``ampe/radio/<sender>/tx``; the simulated world delivers each, in range and within the
link's rate, on ``ampe/radio/<receiver>/rx``. The reactor listens on both its ``rx`` key and
the senders' ``tx`` keys (a run without a world, as the base station's endpoint does), keeps
what is addressed to it or broadcast and drops repeats by ``(sender, seq)``. A frame heard on
a ``tx`` key is taken only if the sender's stamped position is within ``r_con_m`` (the world
has already judged what arrives on ``rx``), so the range rule holds either way. A sender's
``seq`` starts from its wall-clock milliseconds, so it keeps increasing across restarts.
Payloads are MAVLink 2 bytes of the AMPE dialect, the format the base station's radio
endpoint speaks:

* **poll**: an empty frame addressed to a sensor node asks it for its data;
* **hand-over**: ``AMPE_CUSTODY_REPORT`` event ``HANDED_OVER`` (message id, node index,
  bits) from the holder to the next holder: a node to a UAV, a UAV to a UAV or the base;
* **acknowledgement**: the receiver answers ``ACKNOWLEDGED`` once the message is stored
  (here: written to the state directory), or ``REFUSED_FULL`` when its buffer cannot take
  it; a full buffer refuses new data and never drops what it holds;
* **beacon**: an empty broadcast frame every ``beacon_period_s`` tells other UAVs where
  this one is;
* **taken earlier**: a node whose message another UAV already took answers a poll with
  ``TAKEN_EARLIER`` (the holder's system id, the hand-over time); the reactor stops polling it
  and passes the report on to the ground station, which learns where that data went.

Custody: a message is deleted from the buffer only when the next holder has acknowledged
it; until then it is offered again every ``offer_retry_s`` while the receiver is in range.
Hand-overs go to the base when in range, else to another UAV in range that is closer to
the base by more than ``relay_gain_m``. Every custody event is reported to the ground
station as an ``AMPE_CUSTODY_REPORT``, and the ``COLLECTED`` report of each message held is
repeated every ``report_repeat_s``.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

from pydantic import TypeAdapter

from companion.daemon.state_store import JsonRecord
from companion.daemon.timelines import DATA, P_HAS_DATA, P_STATE, STATE, Vec3, VehicleState, observation
from protocol.bus import Bus, Subscription
from protocol.codec import Codec, PayloadError, RadioFrame
from protocol.fleet import NodeState
from protocol.keys import NODES_EXPR, RADIO_TX_EXPR, radio_rx_key, radio_tx_key
from protocol.mavlink import ampe_dialect
from protocol.mavlink.messages import CustodyEvent, custody_report_message, data_message_id
from protocol.trex import Reactor, Token

_log = logging.getLogger(__name__)
FRAME_CODEC = Codec(RadioFrame)
NODE_CODEC = Codec(NodeState)


def message_name(node_id: str) -> str:
    """The name of the data message a node holds (the planners' and the base's rule)."""
    return f"msg-{node_id}"


@dataclass(frozen=True, kw_only=True)
class RadioNode:
    """A sensor node as the data reactor knows it: index on the wire, where it is over time."""

    node_id: str
    index: int
    position_at: Callable[[float], Vec3]


@dataclass(frozen=True, kw_only=True)
class DataMessage:
    """One data message in custody."""

    message_id: str
    node_id: str
    node_index: int
    bits: float
    received_s: float
    from_id: str


@dataclass(frozen=True, kw_only=True)
class CustodyState:
    """What the buffer holds, and the messages already handed on (persisted)."""

    held: tuple[DataMessage, ...] = ()
    settled_ids: tuple[str, ...] = ()


CUSTODY_ADAPTER: TypeAdapter[CustodyState] = TypeAdapter(CustodyState)


@dataclass(frozen=True, kw_only=True)
class DataSettings:
    """The radio identity, geometry and timers of the data reactor."""

    address: str
    system_id: int
    capacity_bits: float
    r_con_m: float
    base_address: str
    base_pos_ned_m: Vec3
    peers: tuple[str, ...] = ()
    poll_period_s: float = 1.0
    offer_retry_s: float = 1.0
    beacon_period_s: float = 2.0
    relay_gain_m: float = 100.0
    report_repeat_s: float = 10.0
    """How often the ``COLLECTED`` report of each message held is sent again: reports to the
    ground station are not acknowledged and the long-range link loses frames, and a ground
    station that missed one plans the node again (a UAV that passed 58 m from its node, outside
    the ground station's 50 m capture guess, was sent back to it for 190 s)."""
    served_radius_m: float = 50.0
    """A plan's waypoint this close (horizontally) to a node with no data left for this UAV is
    taken to be that node's (the planners put it at the node's predicted position, within
    ``d_wp_m``, but a moving node's prediction can be tens of metres off)."""


@dataclass(kw_only=True)
class _Peer:
    pos_ned_m: Vec3
    t_s: float


@dataclass(kw_only=True)
class DataStats:
    polls: int = 0
    offers: int = 0
    acks_sent: int = 0
    refusals_sent: int = 0
    acks_received: int = 0
    reports: list[tuple[str, CustodyEvent]] = field(default_factory=list)


class DataReactor(Reactor):
    """See the module docstring. ``report(msg)`` sends a MAVLink message to the ground station."""

    def __init__(self, bus: Bus, settings: DataSettings, nodes: Sequence[RadioNode],
                 record: JsonRecord[CustodyState] | None, report: Callable[[Any], None], *,
                 name: str = "data") -> None:
        super().__init__(name, internal_timelines=(DATA,), external_timelines=(STATE,))
        self.settings = settings
        self._bus = bus
        self._nodes = {n.node_id: n for n in nodes}
        self._by_wire_id = {data_message_id(message_name(n.node_id)): n for n in nodes}
        self._record = record
        self._report = report
        self._dialect = ampe_dialect()
        self._mav = self._dialect.MAVLink(None, srcSystem=settings.system_id, srcComponent=191)
        stored = record.load() if record is not None else None
        self.custody = stored or CustodyState()
        self._node_fix: dict[str, tuple[float, Vec3, Vec3]] = {}  # node -> (t_s, pos, vel) from the world
        self._peers: dict[str, _Peer] = {}
        self._pos: Vec3 | None = None
        self._seq = int(time.time() * 1000.0)  # see the module docstring
        self._next_poll_s: dict[str, float] = {}
        self._next_offer_s: dict[str, float] = {}
        self._offered_to: dict[str, str] = {}  # message -> the station it was last offered to
        self._next_beacon_s = -math.inf
        self._next_repeat_s = -math.inf
        self._refused_reported: set[str] = set()
        self._taken_earlier: set[str] = set()  # nodes whose message another UAV took
        self._changed = True
        self._lock = threading.Lock()
        self._inbox: deque[RadioFrame] = deque()
        self.stats = DataStats()
        self._seen: dict[str, int] = {}  # sender -> highest seq taken (senders count up)
        self._subs: list[Subscription] = [bus.subscribe(RADIO_TX_EXPR, self._on_heard),
                                          bus.subscribe(radio_rx_key(settings.address), self._on_delivered),
                                          bus.subscribe(NODES_EXPR, self._on_node)]

    # --- transport threads: queue only ----------------------------------------------------------

    def _on_heard(self, key: str, payload: bytes) -> None:
        self._on_frame(key, payload, check_range=True)

    def _on_delivered(self, key: str, payload: bytes) -> None:
        self._on_frame(key, payload, check_range=False)

    def _on_frame(self, key: str, payload: bytes, *, check_range: bool) -> None:
        try:
            frame = FRAME_CODEC.decode(payload, key=key)
        except PayloadError as exc:
            _log.debug("radio frame ignored: %s", exc)
            return
        if frame.sender_id == self.settings.address or frame.dest_id not in (None, self.settings.address):
            return
        if check_range and not self._in_range(frame.pos_ned_m):
            return  # out of radio range: the frame never reached us
        with self._lock:
            if frame.seq <= self._seen.get(frame.sender_id, 0):
                return  # the same frame by the other path, or a replay
            self._seen[frame.sender_id] = frame.seq
            self._inbox.append(frame)

    def _on_node(self, key: str, payload: bytes) -> None:
        try:
            node = NODE_CODEC.decode(payload, key=key)
        except PayloadError:
            return
        with self._lock:
            self._node_fix[node.node_id] = (node.t_s, node.pos_ned_m, node.vel_ned_m_s)

    # --- inputs ---------------------------------------------------------------------------------

    def handle_observation(self, token: Token) -> None:
        if token.timeline == STATE and token.predicate == P_STATE:
            state = VehicleState.from_token(token)
            self._pos = state.pos_ned_m

    @property
    def used_bits(self) -> float:
        return sum(m.bits for m in self.custody.held)

    def node_pos(self, node_id: str, t_s: float) -> Vec3:
        """The node's position: the world's latest fix moved on at its velocity, else the scenario's."""
        with self._lock:
            fix = self._node_fix.get(node_id)
        if fix is None:
            return self._nodes[node_id].position_at(t_s)
        t0, p, v = fix
        dt = t_s - t0
        return (p[0] + v[0] * dt, p[1] + v[1] * dt, p[2] + v[2] * dt)

    def has_taken_data_near(self, pos_ned_m: Vec3, t_s: float) -> bool:
        """Whether a node within :attr:`DataSettings.served_radius_m` of ``pos_ned_m`` at ``t_s``
        has no data left to collect: its message is in the buffer, was handed on, or another
        UAV took it. A plan made before that happened still visits the node; see
        :class:`~companion.daemon.mpc.MpcReactor`."""
        for node_id in self._nodes_without_data():
            at = self.node_pos(node_id, t_s)
            if math.hypot(at[0] - pos_ned_m[0], at[1] - pos_ned_m[1]) <= self.settings.served_radius_m:
                return True
        return False

    def _nodes_without_data(self) -> set[str]:
        """The nodes with nothing left to collect: their message is held or was handed on here,
        or another UAV took it."""
        known = {m.message_id for m in self.custody.held} | set(self.custody.settled_ids)
        return {node_id for node_id in self._nodes
                if message_name(node_id) in known or node_id in self._taken_earlier}

    def _in_range(self, where: Vec3) -> bool:
        return self._pos is not None and math.dist(self._pos, where) <= self.settings.r_con_m

    # --- the tick -------------------------------------------------------------------------------

    def synchronize(self, tick: int) -> None:
        t_s = self.time_of(tick)
        with self._lock:
            frames, self._inbox = list(self._inbox), deque()
        for frame in frames:
            self._receive(frame, t_s)
        if self._pos is not None:
            self._poll_nodes(t_s)
            self._offer(t_s)
            if t_s >= self._next_beacon_s:
                self._next_beacon_s = t_s + self.settings.beacon_period_s
                self._transmit(None, b"", t_s)
        if t_s >= self._next_repeat_s:
            self._next_repeat_s = t_s + self.settings.report_repeat_s
            for m in self.custody.held:
                self._report(self._ground_report(m.message_id, m.node_index, self.settings.system_id,
                                                 CustodyEvent.COLLECTED, m.bits, m.received_s))
        if self._changed:
            self._changed = False
            self.post_observation(observation(
                DATA, P_HAS_DATA, t_s, used_bits=self.used_bits, capacity_bits=self.settings.capacity_bits,
                held_ids=tuple(m.message_id for m in self.custody.held),
                settled_ids=(*self.custody.settled_ids, *(m.message_id for m in self.custody.held))))

    def _receive(self, frame: RadioFrame, t_s: float) -> None:
        if frame.sender_id in self.settings.peers:
            self._peers[frame.sender_id] = _Peer(pos_ned_m=frame.pos_ned_m, t_s=t_s)
        if not frame.payload:
            return  # a beacon, or a poll (UAVs hand data over on their own schedule)
        parser = self._dialect.MAVLink(None)
        parser.robust_parsing = True
        try:
            messages = parser.parse_buffer(frame.payload) or []
        except self._dialect.MAVError as exc:
            _log.warning("radio frame from %s refused: %s", frame.sender_id, exc)
            return
        for msg in messages:
            if msg.get_type() != "AMPE_CUSTODY_REPORT":
                continue
            event = CustodyEvent(msg.event) if msg.event in iter(CustodyEvent) else None
            if event is CustodyEvent.HANDED_OVER:
                self._take(frame.sender_id, msg, t_s)
            elif event is CustodyEvent.ACKNOWLEDGED:
                self._acknowledged(frame.sender_id, msg, t_s)
            elif event is CustodyEvent.REFUSED_FULL:
                self._next_offer_s[self._name_of(msg)] = t_s + 10 * self.settings.offer_retry_s
            elif event is CustodyEvent.TAKEN_EARLIER:
                self._told_taken_earlier(frame.sender_id, msg)

    def _name_of(self, msg: Any) -> str:
        node = self._by_wire_id.get(msg.message_id)
        return message_name(node.node_id) if node is not None else f"msg-{msg.message_id:08x}"

    def _take(self, sender: str, msg: Any, t_s: float) -> None:
        name = self._name_of(msg)
        node = self._by_wire_id.get(msg.message_id)
        held_ids = {m.message_id for m in self.custody.held}
        if name not in held_ids and name not in self.custody.settled_ids:
            if self.used_bits + msg.bits > self.settings.capacity_bits:
                self._answer(sender, msg, CustodyEvent.REFUSED_FULL, t_s)
                self.stats.refusals_sent += 1
                if name not in self._refused_reported:
                    self._refused_reported.add(name)
                    self._ground(name, msg.node_index, CustodyEvent.REFUSED_FULL, msg.bits, t_s)
                return
            message = DataMessage(message_id=name, node_id=node.node_id if node else f"node#{msg.node_index}",
                                  node_index=int(msg.node_index), bits=float(msg.bits), received_s=t_s,
                                  from_id=sender)
            self._store(replace(self.custody, held=(*self.custody.held, message)))
            self._ground(name, msg.node_index, CustodyEvent.COLLECTED, msg.bits, t_s)
        self._answer(sender, msg, CustodyEvent.ACKNOWLEDGED, t_s)  # stored first: custody is ours
        self.stats.acks_sent += 1

    def _acknowledged(self, sender: str, msg: Any, t_s: float) -> None:
        name = self._name_of(msg)
        if self._offered_to.get(name) != sender:
            return  # custody passes only to the station it was offered to
        keep = tuple(m for m in self.custody.held if m.message_id != name)
        if len(keep) == len(self.custody.held):
            return  # not ours (any more): a repeated acknowledgement
        self.stats.acks_received += 1
        settled = self.custody.settled_ids
        if name not in settled:
            settled = (*settled, name)
        self._store(CustodyState(held=keep, settled_ids=settled))
        self._ground(name, msg.node_index, CustodyEvent.ACKNOWLEDGED, msg.bits, t_s)

    def _store(self, custody: CustodyState) -> None:
        if self._record is not None:
            self._record.store(custody)  # on disk before anyone is told
        self.custody = custody
        self._changed = True

    # --- transmitting ---------------------------------------------------------------------------

    def _told_taken_earlier(self, sender: str, msg: Any) -> None:
        node = self._by_wire_id.get(msg.message_id)
        if node is None or node.node_id != sender or sender in self._taken_earlier:
            return  # only the node itself says where its message went; reported once
        self._taken_earlier.add(sender)
        self._ground(message_name(sender), node.index, CustodyEvent.TAKEN_EARLIER, msg.bits,
                     msg.time_ms / 1000.0, holder_system_id=int(msg.holder_system_id))

    def _poll_nodes(self, t_s: float) -> None:
        emptied = self._nodes_without_data()
        for node_id in self._nodes:
            if node_id in emptied or t_s < self._next_poll_s.get(node_id, -math.inf):
                continue
            if self._in_range(self.node_pos(node_id, t_s)):
                self._next_poll_s[node_id] = t_s + self.settings.poll_period_s
                self.stats.polls += 1
                self._transmit(node_id, b"", t_s)

    def _receiver(self, t_s: float) -> str | None:
        s = self.settings
        if self._in_range(s.base_pos_ned_m):
            return s.base_address
        assert self._pos is not None  # invariant: checked by the caller
        own = math.dist(self._pos, s.base_pos_ned_m)
        best: tuple[float, str] | None = None
        for peer_id, peer in self._peers.items():
            if t_s - peer.t_s > 2 * s.beacon_period_s or not self._in_range(peer.pos_ned_m):
                continue
            theirs = math.dist(peer.pos_ned_m, s.base_pos_ned_m)
            if theirs + s.relay_gain_m < own and (best is None or theirs < best[0]):
                best = (theirs, peer_id)
        return None if best is None else best[1]

    def _offer(self, t_s: float) -> None:
        if not self.custody.held:
            return
        receiver = self._receiver(t_s)
        if receiver is None:
            return
        for m in self.custody.held:
            if t_s < self._next_offer_s.get(m.message_id, -math.inf):
                continue
            self._next_offer_s[m.message_id] = t_s + self.settings.offer_retry_s
            self._offered_to[m.message_id] = receiver
            self.stats.offers += 1
            report = custody_report_message(self._dialect, message_id=m.message_id, node_index=m.node_index,
                                            holder_system_id=self.settings.system_id,
                                            event=CustodyEvent.HANDED_OVER, bits=m.bits, time_s=max(0.0, t_s))
            self._transmit(receiver, bytes(report.pack(self._mav)), t_s)
            self._ground(m.message_id, m.node_index, CustodyEvent.HANDED_OVER, m.bits, t_s)

    def _answer(self, dest: str, msg: Any, event: CustodyEvent, t_s: float) -> None:
        report = custody_report_message(self._dialect, message_id=self._name_of(msg),
                                        node_index=int(msg.node_index),
                                        holder_system_id=self.settings.system_id, event=event,
                                        bits=float(msg.bits), time_s=max(0.0, t_s))
        self._transmit(dest, bytes(report.pack(self._mav)), t_s)

    def _transmit(self, dest: str | None, payload: bytes, t_s: float) -> None:
        assert self._pos is not None  # invariant: only called with a known position
        self._seq += 1
        frame = RadioFrame(sender_id=self.settings.address, seq=self._seq, t_s=t_s, pos_ned_m=self._pos,
                           payload=payload, dest_id=dest)
        self._bus.publish(radio_tx_key(self.settings.address), FRAME_CODEC.encode(frame))

    def _ground(self, name: str, node_index: int, event: CustodyEvent, bits: float, t_s: float, *,
                holder_system_id: int | None = None) -> None:
        """Report a custody event to the ground station; the holder is this UAV unless
        ``holder_system_id`` names another (a node's TAKEN_EARLIER answer)."""
        self.stats.reports.append((name, event))
        holder = self.settings.system_id if holder_system_id is None else holder_system_id
        self._report(self._ground_report(name, node_index, holder, event, bits, t_s))

    def _ground_report(self, name: str, node_index: int, holder_system_id: int, event: CustodyEvent,
                       bits: float, t_s: float) -> Any:
        return custody_report_message(self._dialect, message_id=name, node_index=int(node_index),
                                      holder_system_id=holder_system_id, event=event, bits=float(bits),
                                      time_s=max(0.0, t_s))

    def close(self) -> None:
        for sub in self._subs:
            sub.close()
        self._subs = []
