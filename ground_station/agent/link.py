"""One UAV's long-range MAVLink link as the ground station uses it: one socket, three readers.

The endpoint's socket is read by one thread, which

* appends every accepted frame to the UAV's telemetry log (pymavlink's ``.tlog``: an 8-byte
  big-endian microsecond UTC timestamp, then the raw MAVLink bytes), and sent frames too,
  as MAVProxy logs both directions;
* queues every message for the telemetry reactor (:meth:`UavLink.drain_telemetry`);
* queues mission-protocol messages (and COMMAND_ACK, and the compact plan uplink's
  AMPE_PLAN_CHUNK_ACK and AMPE_PLAN_SUMMARY) for the uplink client (:attr:`UavLink.mission_port`),
  which blocks on them during a transfer without stealing telemetry from anyone.

Sends come from the agent thread (heartbeats) and the uplink worker; a lock serialises
them because pymavlink's packer keeps a sequence number and the signing state.
"""

from __future__ import annotations

import queue
import struct
import threading
import time
from collections import deque
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, BinaryIO

from protocol.mavlink import MavEndpoint, MavlinkEndpointError

MISSION_PROTOCOL_TYPES = frozenset(
    {
        "MISSION_REQUEST_INT",
        "MISSION_REQUEST",
        "MISSION_ACK",
        "MISSION_COUNT",
        "MISSION_ITEM_INT",
        "MISSION_CURRENT",
        "COMMAND_ACK",
        "AMPE_PLAN_CHUNK_ACK",
        "AMPE_PLAN_SUMMARY",
    }
)
_MAV_CMD_SET_MESSAGE_INTERVAL = 511
_TLOG_STAMP = struct.Struct(">Q")


class TlogWriter:
    """Appends MAVLink frames to a ``.tlog`` file (thread-safe)."""

    def __init__(self, path: Path, *, wall_time_s: Callable[[], float] = time.time) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        self.path = path
        self._file: BinaryIO = open(path, "ab")  # noqa: SIM115 - open for the link's lifetime
        self._wall_time_s = wall_time_s
        self._lock = threading.Lock()
        self.frames = 0

    def write(self, frame: bytes) -> None:
        stamp_us = int(self._wall_time_s() * 1e6)
        with self._lock:
            if self._file.closed:
                return
            self._file.write(_TLOG_STAMP.pack(stamp_us) + frame)
            self.frames += 1

    def close(self) -> None:
        with self._lock:
            if not self._file.closed:
                self._file.flush()
                self._file.close()


class _MissionPort:
    """The :class:`ground_station.uplink.MavPort` view of a link: mission messages only."""

    def __init__(self, link: UavLink) -> None:
        self._link = link
        self.mav = link.endpoint.mav
        self.inbox: queue.SimpleQueue[Any] = queue.SimpleQueue()

    def send(self, msg: Any) -> bytes:
        return self._link.send(msg)

    def recv(self, timeout_s: float) -> Any | None:
        """The next mission message within ``timeout_s`` wall seconds."""
        try:
            return self.inbox.get(timeout=timeout_s) if timeout_s > 0 else self.inbox.get_nowait()
        except queue.Empty:
            return None

    def clear(self) -> None:
        """Forget mission messages left from an earlier transfer."""
        while True:
            try:
                self.inbox.get_nowait()
            except queue.Empty:
                return


class UavLink:
    """The ground station's side of one UAV link (see the module docstring).

    ``endpoint`` should be in ``connect`` mode towards the link emulator's ground port (or
    the vehicle); ``tlog`` may be ``None`` to log nothing. ``stream_intervals_s`` (message id
    -> mission seconds, see :meth:`request_stream_intervals`) go to the vehicle ahead of the
    link's first frame: the vehicle starts talking on a link when it first hears the ground
    station, and on a slow link its default streams would otherwise fill the link's queue
    before the request arrives.
    """

    def __init__(
        self,
        uav_id: str,
        endpoint: MavEndpoint,
        *,
        target_system: int,
        target_component: int = 1,
        tlog: TlogWriter | None = None,
        stream_intervals_s: Mapping[int, float] | None = None,
    ) -> None:
        self.uav_id = uav_id
        self.endpoint = endpoint
        self.target_system = target_system
        self.target_component = target_component
        self._tlog = tlog
        self._send_lock = threading.Lock()
        self.stream_intervals_s: dict[int, float] = dict(stream_intervals_s or {})
        self._streams_requested = not self.stream_intervals_s
        self._preamble_lock = threading.Lock()
        self._telemetry: deque[Any] = deque()
        self._telemetry_lock = threading.Condition()
        self.mission_port = _MissionPort(self)
        self._stop = threading.Event()
        self.received = 0
        self._thread = threading.Thread(target=self._read_loop, name=f"link-{uav_id}", daemon=True)
        self._thread.start()

    def send(self, msg: Any) -> bytes:
        with self._preamble_lock:
            preamble, self._streams_requested = not self._streams_requested, True
        if preamble:
            self.request_stream_intervals(self.stream_intervals_s)
        with self._send_lock:
            frame = self.endpoint.send(msg)
        if self._tlog is not None:
            self._tlog.write(frame)
        return frame

    def request_stream_intervals(self, intervals_s: Mapping[int, float]) -> None:
        """Ask the vehicle to stream each message id at its interval on this link (mission
        seconds; < 0 turns the stream off): one SET_MESSAGE_INTERVAL each, not waited for (the
        caller repeats the request now and then, which also covers a lost one or a vehicle
        restart; the COMMAND_ACKs go to :attr:`mission_port`, where transfers skip them)."""
        mav = self.endpoint.mav
        for msg_id, interval_s in intervals_s.items():
            interval_us = -1.0 if interval_s < 0.0 else interval_s * 1e6
            self.send(
                mav.command_long_encode(
                    self.target_system,
                    self.target_component,
                    _MAV_CMD_SET_MESSAGE_INTERVAL,
                    0,
                    float(msg_id),
                    interval_us,
                    0.0,
                    0.0,
                    0.0,
                    0.0,
                    0.0,
                )
            )

    def drain_telemetry(self) -> list[Any]:
        """Every message received since the last call, in arrival order."""
        with self._telemetry_lock:
            out = list(self._telemetry)
            self._telemetry.clear()
        return out

    def wait_received(self, count: int, timeout_s: float) -> bool:
        """Wait (wall time) until ``count`` messages have been received in all; False on timeout."""
        with self._telemetry_lock:
            return self._telemetry_lock.wait_for(lambda: self.received >= count, timeout=timeout_s)

    def _read_loop(self) -> None:
        while not self._stop.is_set():
            try:
                msg = self.endpoint.recv(0.1)
            except (MavlinkEndpointError, OSError):
                return  # closed under us
            if msg is None:
                continue
            if msg.get_srcSystem() != self.target_system:
                continue
            if self._tlog is not None:
                self._tlog.write(bytes(msg.get_msgbuf()))
            with self._telemetry_lock:
                self.received += 1
                self._telemetry.append(msg)
                self._telemetry_lock.notify_all()
            if msg.get_type() in MISSION_PROTOCOL_TYPES:
                self.mission_port.inbox.put(msg)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self.endpoint.close()
        if self._tlog is not None:
            self._tlog.close()
