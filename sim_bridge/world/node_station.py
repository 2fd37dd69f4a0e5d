"""A sensor node's radio station: it holds one data message and hands it over, in custody, to a UAV.

The protocol is the companion data reactor's (``companion.daemon.data``), on
:class:`~protocol.codec.RadioFrame` s whose payloads are MAVLink 2 bytes of the AMPE dialect:

* a UAV in range sends an empty frame addressed to the node: a **poll**;
* the node answers with ``AMPE_CUSTODY_REPORT`` event ``HANDED_OVER`` (message id
  ``msg-<node_id>`` as a CRC-32, the node's scenario index, ``data_bits``). The frame occupies
  the sensor link for ``data_bits`` plus its own bits: the radio moves it at ``c_sensor`` only
  while the two are within ``R_con``, so the hand-over takes ``data_bits / c_sensor`` seconds of
  contact. An interrupted transfer **resumes** where it stopped when the UAV is back in range,
  unless it waited longer than the radio's ``max_age_s`` since it began: then it is dropped and
  the next poll **restarts** it from the first bit;
* the UAV answers ``ACKNOWLEDGED`` once it has stored the message: custody has passed and the
  node deletes its copy (it hands over once). ``REFUSED_FULL`` leaves the message with the node;
* a poll after custody passed gets ``TAKEN_EARLIER``: which UAV (its MAVLink system id, from
  its acknowledgement) took the message and when. A UAV sent to a node another UAV emptied
  learns where the data went, and through it the ground station, which may never have heard
  of the hand-over (the holder's report lost, or the holder lost with it).

One hand-over is on the air at a time: polls that arrive while one is under way (from the same
UAV or another) are not answered. A hand-over that was delivered but never acknowledged (the UAV
left before its ack got through) is offered again to the next UAV that polls.

The station runs on the simulation thread inside the :class:`~sim_bridge.world.world.World`:
the world hands it the frames the radio delivered to it (:meth:`NodeStation.receive`) and calls
:meth:`NodeStation.step` every step; it submits its frames straight to the
:class:`~sim_bridge.world.radio.RadioMedium` (never on the bus, where a listener would hear the
hand-over without the link's rate).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from protocol.codec import RadioFrame
from protocol.mavlink import ampe_dialect
from protocol.mavlink.messages import CustodyEvent, custody_report_message, data_message_id
from sim_bridge.world.radio import RadioMedium, Vec3, frame_bits

NODE_SYSTEM_ID_BASE = 100  # MAVLink system id of node k: 100 + k (nodes are not vehicles)


def message_name(node_id: str) -> str:
    """The name of the data message a node holds (the planners', companions' and base's rule)."""
    return f"msg-{node_id}"


@dataclass(kw_only=True)
class NodeStationStats:
    """What one station did."""

    polls: int = 0
    handovers: int = 0  # hand-over frames put on the air
    acks: int = 0
    refusals: int = 0
    taken_earlier_told: int = 0  # polls answered with TAKEN_EARLIER
    handed_over_to: str | None = None  # the UAV that acknowledged custody
    handed_over_to_system_id: int | None = None  # its MAVLink system id
    handed_over_s: float | None = None
    transfer_started_s: list[float] = field(default_factory=list)


class NodeStation:
    """The radio station of sensor node ``node_id`` (index ``node_index`` in the scenario).

    ``position(t_s)`` is where the node is (NED metres, the scenario's motion). ``first_seq``
    starts the frame sequence (the receivers keep the highest ``seq`` per sender: give a number
    that grows across restarts, such as wall-clock milliseconds).
    """

    def __init__(
        self,
        *,
        node_id: str,
        node_index: int,
        data_bits: float,
        medium: RadioMedium,
        position: Callable[[float], Vec3],
        first_seq: int,
    ) -> None:
        if data_bits <= 0.0:
            raise ValueError(f"node {node_id}: data_bits must be positive, got {data_bits}")
        self.node_id = node_id
        self.node_index = node_index
        self.data_bits = data_bits
        self.message_id = message_name(node_id)
        self._wire_id = data_message_id(self.message_id)
        self._medium = medium
        self._position = position
        self._dialect = ampe_dialect()
        self.system_id = NODE_SYSTEM_ID_BASE + node_index
        if not 1 <= self.system_id <= 254:
            raise ValueError(f"node {node_id}: index {node_index} has no MAVLink system id")
        self._mav = self._dialect.MAVLink(None, srcSystem=self.system_id, srcComponent=1)
        self._seq = first_seq
        self._inbox: list[RadioFrame] = []
        self._offered: set[str] = set()  # UAVs a hand-over went (or is going) to
        self.holding = True
        self.stats = NodeStationStats()

    def receive(self, frame: RadioFrame) -> None:
        """A frame the radio delivered to this node (handled at the next :meth:`step`)."""
        self._inbox.append(frame)

    def step(self, t_s: float) -> None:
        """Answer the polls and acknowledgements received since the last step."""
        if not self._inbox:
            return
        frames, self._inbox = self._inbox, []
        for frame in frames:
            if frame.dest_id != self.node_id:
                continue  # a broadcast beacon: nothing for a node
            if not frame.payload:
                self._on_poll(frame.sender_id, t_s)
            else:
                for msg in self._reports(frame):
                    self._on_report(frame.sender_id, msg, t_s)

    def _reports(self, frame: RadioFrame) -> list[Any]:
        parser = self._dialect.MAVLink(None)
        parser.robust_parsing = True
        try:
            messages = parser.parse_buffer(frame.payload) or []
        except self._dialect.MAVError:
            return []
        return [
            m for m in messages if m.get_type() == "AMPE_CUSTODY_REPORT" and m.message_id == self._wire_id
        ]

    def _on_poll(self, uav_id: str, t_s: float) -> None:
        self.stats.polls += 1
        if self._medium.queued_frames(self.node_id) > 0:
            return  # a frame of this node's is on the air
        if not self.holding:
            self._tell_taken_earlier(uav_id, t_s)
            return
        report = custody_report_message(
            self._dialect,
            message_id=self.message_id,
            node_index=self.node_index,
            holder_system_id=self.system_id,
            event=CustodyEvent.HANDED_OVER,
            bits=self.data_bits,
            time_s=max(0.0, t_s),
        )
        self._offered.add(uav_id)
        self.stats.handovers += 1
        self.stats.transfer_started_s.append(t_s)
        self._send(report, uav_id, t_s, data_bits=self.data_bits)

    def _tell_taken_earlier(self, uav_id: str, t_s: float) -> None:
        holder, taken_s = self.stats.handed_over_to_system_id, self.stats.handed_over_s
        if holder is None or taken_s is None or uav_id == self.stats.handed_over_to:
            return
        report = custody_report_message(
            self._dialect,
            message_id=self.message_id,
            node_index=self.node_index,
            holder_system_id=holder,
            event=CustodyEvent.TAKEN_EARLIER,
            bits=self.data_bits,
            time_s=max(0.0, taken_s),
        )
        self.stats.taken_earlier_told += 1
        self._send(report, uav_id, t_s, data_bits=0.0)

    def _send(self, report: Any, uav_id: str, t_s: float, *, data_bits: float) -> None:
        """Put ``report`` on the air to ``uav_id``; it occupies the link for its frame plus
        ``data_bits`` (the data message a hand-over carries)."""
        self._seq += 1
        frame = RadioFrame(
            sender_id=self.node_id,
            seq=self._seq,
            t_s=t_s,
            pos_ned_m=self._position(t_s),
            payload=bytes(report.pack(self._mav)),
            dest_id=uav_id,
        )
        self._mav.seq = (self._mav.seq + 1) % 256
        self._medium.submit(frame, air_bits=frame_bits(frame) + data_bits)

    def _on_report(self, uav_id: str, msg: Any, t_s: float) -> None:
        if msg.event == int(CustodyEvent.ACKNOWLEDGED) and self.holding and uav_id in self._offered:
            self.holding = False  # custody passed: the node's copy is gone
            self.stats.acks += 1
            self.stats.handed_over_to = uav_id
            self.stats.handed_over_to_system_id = int(msg.get_srcSystem())
            self.stats.handed_over_s = t_s
        elif msg.event == int(CustodyEvent.REFUSED_FULL):
            self.stats.refusals += 1
