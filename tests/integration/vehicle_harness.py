"""Shared pieces of the vehicle integration tests: hosting vehicles, a pymavlink ground
station, mission generators and a lossy, delaying UDP relay. Every wait has a timeout and a
reason; nothing here sleeps blindly."""

from __future__ import annotations

import dataclasses
import heapq
import math
import os
import random
import socket
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

os.environ["MAVLINK20"] = "1"  # the vehicle speaks MAVLink 2 only; set before mavutil picks a dialect

from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from protocol.scenario import Scenario, load_scenario
from sim_bridge.vehicle.factory import vehicle_config, vehicle_model
from sim_bridge.vehicle.host import SimHost
from sim_bridge.vehicle.udp import MavUdpEndpoint
from sim_bridge.vehicle.vehicle import Vehicle
from sim_bridge.vehicle.x8 import X8Design

mavutil.set_dialect("common")
REPO = Path(__file__).resolve().parents[2]
SCENARIO = REPO / "scenarios" / "thesis_static.toml"


def scenario() -> Scenario:
    return load_scenario(SCENARIO)


_DESIGN: list[X8Design] = []


def x8_design() -> X8Design:
    """The X-8 trim and gains, built once per test session (a fraction of a second each time)."""
    if not _DESIGN:
        _DESIGN.append(X8Design.build())
    return _DESIGN[0]


def seq_is(seq: int, target_system: int | None = None) -> Callable[[Any], bool]:
    """A message filter: ``seq`` equal (and addressed to ``target_system`` when given)."""
    return lambda m: bool(m.seq == seq and (target_system is None or m.target_system == target_system))


def wait_until(cond: Callable[[], bool], timeout_s: float, reason: str) -> None:
    """Poll ``cond`` until true; fail naming ``reason`` after ``timeout_s`` of wall time."""
    deadline = time.monotonic() + timeout_s
    tick = threading.Event()
    while not cond():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {reason}")
        tick.wait(0.005)


@contextmanager
def running_vehicles(
    uav_ids: tuple[str, ...] = ("uav1",),
    *,
    rtf: float | None = None,
    param_overrides: dict[str, float] | None = None,
    param_dir: Path | None = None,
    hooks: tuple[Callable[[float], None], ...] = (),
    **config_changes: Any,
) -> Iterator[tuple[SimHost, list[Vehicle]]]:
    """Scenario vehicles on UDP endpoints, stepped by a host thread; all stopped afterwards."""
    sc = scenario()
    vehicles = []
    for k, uav_id in enumerate(uav_ids):
        config = vehicle_config(sc, uav_id, sysid=k + 1, param_dir=param_dir, param_overrides=param_overrides)
        config = dataclasses.replace(config, **config_changes)
        link = MavUdpEndpoint(sysid=config.sysid, compid=config.compid)
        model = vehicle_model(config, x8_design())
        vehicles.append(Vehicle(config, ltp=sc.ltp, link=link, link_now_s=time.monotonic, model=model))
    host = SimHost(vehicles, dt_s=0.02, real_time_factor=rtf, hooks=hooks)
    host.start()
    try:
        yield host, vehicles
    finally:
        host.stop()
        for v in vehicles:
            v.link.close()  # type: ignore[attr-defined]


def port_of(vehicle: Vehicle) -> int:
    port: int = vehicle.link.port  # type: ignore[attr-defined]
    return port


class Gcs:
    """A pymavlink ground station talking to one vehicle over UDP (udpout, as MAVProxy does).

    Like a real ground station it sends a heartbeat every second (wall time) until closed,
    unless ``heartbeats=False`` (the ground-station-lost failsafe tests).
    """

    def __init__(
        self, port: int, *, sysid: int = 255, compid: int = 190, target: int = 1, heartbeats: bool = True
    ) -> None:
        self.conn = mavutil.mavlink_connection(
            f"udpout:127.0.0.1:{port}", source_system=sysid, source_component=compid
        )
        self.target = target
        self._closed = threading.Event()
        self.heartbeat()
        msg = self.conn.recv_match(type="HEARTBEAT", blocking=True, timeout=5.0)
        assert msg is not None, "no heartbeat from the vehicle"
        self._beat: threading.Thread | None = None
        if heartbeats:
            self._beat = threading.Thread(target=self._beat_loop, daemon=True)
            self._beat.start()

    def _beat_loop(self) -> None:
        while not self._closed.wait(1.0):
            self.heartbeat()

    def heartbeat(self) -> None:
        self.conn.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)

    def recv(
        self, types: str | list[str], timeout_s: float = 5.0, cond: Callable[[Any], bool] | None = None
    ) -> Any:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            msg = self.conn.recv_match(
                type=types, blocking=True, timeout=max(0.0, deadline - time.monotonic())
            )
            if msg is not None and (cond is None or cond(msg)):
                return msg
        raise AssertionError(f"no {types} within {timeout_s} s")

    def mission_ack(self, timeout_s: float = 5.0) -> int:
        return int(self.recv("MISSION_ACK", timeout_s).type)

    def upload(self, items: list[Any], timeout_s: float = 10.0, mission_type: int = 0) -> int:
        """Upload MISSION_ITEM_INT messages answering the vehicle's requests; the final ACK result."""
        self.drain()
        self.conn.mav.mission_count_send(self.target, 1, len(items), mission_type)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            msg = self.recv(
                ["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"], deadline - time.monotonic()
            )
            if msg.get_type() == "MISSION_ACK":
                return int(msg.type)
            item = items[msg.seq]
            self.conn.mav.send(item)
        raise AssertionError("upload did not finish")

    def download(self, timeout_s: float = 10.0) -> list[Any]:
        self.drain()
        self.conn.mav.mission_request_list_send(self.target, 1, 0)
        n = self.recv("MISSION_COUNT", timeout_s).count
        out = []
        for seq in range(n):
            self.conn.mav.mission_request_int_send(self.target, 1, seq, 0)
            out.append(self.recv("MISSION_ITEM_INT", timeout_s, cond=seq_is(seq)))
        self.conn.mav.mission_ack_send(self.target, 1, mavlink.MAV_MISSION_ACCEPTED, 0)
        return out

    def drain(self) -> None:
        """Discard the telemetry backlog. A test that waited without reading has let the socket
        buffer fill, and a full buffer drops the answers it is about to wait for."""
        while self.conn.recv_match(blocking=False) is not None:
            pass

    def command(self, command: int, *params: float, timeout_s: float = 5.0) -> int:
        """COMMAND_LONG, re-sent each second (confirmation counting up) until its COMMAND_ACK."""
        p = [*params, *[0.0] * (7 - len(params))]
        self.drain()
        deadline = time.monotonic() + timeout_s
        for confirmation in range(256):
            self.conn.mav.command_long_send(self.target, 1, command, confirmation, *p)
            try:
                ack = self.recv(
                    "COMMAND_ACK", min(1.0, deadline - time.monotonic()), cond=lambda m: m.command == command
                )
                return int(ack.result)
            except AssertionError:
                if time.monotonic() >= deadline:
                    raise
        raise AssertionError("unreachable: 256 attempts")

    def set_mode(self, custom_mode: int) -> int:
        return self.command(
            mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, custom_mode
        )

    def close(self) -> None:
        self._closed.set()
        if self._beat is not None:
            self._beat.join(timeout=5.0)
        self.conn.close()


LAT0_DEG, LON0_DEG = 63.4305, 10.3951


def waypoint_grid(
    n: int, *, spacing_m: float = 300.0, radius_m: float = 30.0, alt_rel_m: float = 100.0, start_seq: int = 0
) -> list[Any]:
    """``n`` NAV_WAYPOINT MISSION_ITEM_INT in a serpentine over the flight area (relative altitude)."""
    from protocol.frames import LocalTangentPlane, to_lat_e7, to_lon_e7

    ltp = LocalTangentPlane(LAT0_DEG, LON0_DEG, 0.0)
    items = []
    cols = 4
    for k in range(n):
        row, col = divmod(k, cols)
        col = col if row % 2 == 0 else cols - 1 - col
        north, east = -450.0 + spacing_m * col, -900.0 + spacing_m * row
        lat, lon, _ = ltp.ned_to_geodetic((north, east, -alt_rel_m))
        items.append(
            mavlink.MAVLink_mission_item_int_message(
                1,
                1,
                start_seq + k,
                mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                mavlink.MAV_CMD_NAV_WAYPOINT,
                1 if k == 0 else 0,
                1,
                0.0,
                radius_m,
                0.0,
                math.nan,
                to_lat_e7(lat),
                to_lon_e7(lon),
                alt_rel_m,
                0,
            )
        )
    return items


def item_fields(item: Any) -> tuple[Any, ...]:
    """What a download must give back of an upload (``current`` is the vehicle's to set)."""
    p4 = item.param4
    return (
        item.seq,
        item.frame,
        item.command,
        item.autocontinue,
        item.param1,
        item.param2,
        item.param3,
        "nan" if isinstance(p4, float) and math.isnan(p4) else p4,
        item.x,
        item.y,
        item.z,
    )


def mission_raw_fields(item: Any) -> tuple[Any, ...]:
    """:func:`item_fields` and the mission type, for the MissionRaw ``MissionItem`` of either
    MAVSDK binding."""
    return (*item_fields(item), item.mission_type)


class LossyRelay:
    """UDP relay: the client side talks to ``port``, the relay talks to the vehicle.

    Each datagram is dropped with probability ``loss_01`` (each direction, seeded) and otherwise
    delivered ``delay_s`` later, in order.
    """

    def __init__(self, vehicle_port: int, *, loss_01: float, delay_s: float, seed: int) -> None:
        self._rng = random.Random(seed)
        self._loss, self._delay = loss_01, delay_s
        self._client_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._client_sock.bind(("127.0.0.1", 0))
        self._vehicle_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._vehicle_sock.bind(("127.0.0.1", 0))
        self._vehicle_addr = ("127.0.0.1", vehicle_port)
        self._client_addr: tuple[str, int] | None = None
        self._queue: list[tuple[float, int, socket.socket, bytes, bool]] = []
        self._n = 0
        self.dropped = [0, 0]
        self.passed = [0, 0]
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    @property
    def port(self) -> int:
        return int(self._client_sock.getsockname()[1])

    def _run(self) -> None:
        import select

        while not self._stop.is_set():
            now = time.monotonic()
            while self._queue and self._queue[0][0] <= now:
                _, _, sock, data, to_vehicle = heapq.heappop(self._queue)
                dest = self._vehicle_addr if to_vehicle else self._client_addr
                if dest is not None:
                    sock.sendto(data, dest)
            wait = min(0.01, self._queue[0][0] - now) if self._queue else 0.01
            ready, _, _ = select.select([self._client_sock, self._vehicle_sock], [], [], max(wait, 0.0))
            for sock in ready:
                data, addr = sock.recvfrom(65535)
                to_vehicle = sock is self._client_sock
                if to_vehicle:
                    self._client_addr = addr
                direction = 0 if to_vehicle else 1
                if self._rng.random() < self._loss:
                    self.dropped[direction] += 1
                    continue
                self.passed[direction] += 1
                out = self._vehicle_sock if to_vehicle else self._client_sock
                self._n += 1
                heapq.heappush(self._queue, (time.monotonic() + self._delay, self._n, out, data, to_vehicle))

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)
        self._client_sock.close()
        self._vehicle_sock.close()


def mission_item(
    seq: int,
    command: int,
    *,
    north_m: float = 0.0,
    east_m: float = 0.0,
    alt_rel_m: float = 100.0,
    params: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0),
) -> Any:
    """A MISSION_ITEM_INT at a NED point of the scenario plane (relative altitude), or a
    MAV_FRAME_MISSION item for do commands (``command`` >= 95)."""
    from protocol.frames import LocalTangentPlane, to_lat_e7, to_lon_e7

    if command >= 95:
        return mavlink.MAVLink_mission_item_int_message(
            1, 1, seq, mavlink.MAV_FRAME_MISSION, command, 0, 1, *params, 0, 0, 0.0, 0
        )
    lat, lon, _ = LocalTangentPlane(LAT0_DEG, LON0_DEG, 0.0).ned_to_geodetic((north_m, east_m, -alt_rel_m))
    return mavlink.MAVLink_mission_item_int_message(
        1,
        1,
        seq,
        mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
        command,
        0,
        1,
        *params,
        to_lat_e7(lat),
        to_lon_e7(lon),
        alt_rel_m,
        0,
    )


def item_ned_m(item: Any) -> tuple[float, float, float]:
    """Where a MISSION_ITEM_INT (relative altitude) lies in the scenario plane."""
    from protocol.frames import LocalTangentPlane, from_lat_e7, from_lon_e7

    return LocalTangentPlane(LAT0_DEG, LON0_DEG, 0.0).geodetic_to_ned(
        from_lat_e7(item.x), from_lon_e7(item.y), item.z
    )
