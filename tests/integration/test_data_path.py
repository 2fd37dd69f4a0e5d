"""The data path of a mission closed end to end: node -> UAV -> base, in custody, reported to the ground.

Scenario: ``thesis_static`` cut to one UAV (uav1, starting at N -60, E -60 heading north) and one
sensor node n1 (10 Mbit) at N 550, E 30, 90 m beside the UAV's northbound track; base at the
origin; R_con 200 m, c_sensor 2 Mbit/s, C_max 4 Mbit/s. Real pieces throughout: the SITL
vehicle (X-8 6-DOF behind the emulated autopilot, its two UDP links routed as ``ampe-sim``
routes them) with the world (node station, radio) stepped at 8x real time by a host thread;
the companion daemon as a process (``ampe-companion run``, ``--time-scale 8``, no ground link
of its own: its reports go through the autopilot's routing); the base station's radio endpoint
and its on-disk ledger; one zenoh router on loopback that all of them use; the test's ground
station endpoint on the vehicle's ground link, which uploads the mission (north past the node
to N 800, then loiter over the base; the node's and the base's radio ranges do not meet on the
way) and switches to AUTO.

Asserted: the UAV was out of the base's range while it took the message and within it when
the base received it; the node handed its message over once, to uav1, and let go of it only on uav1's
acknowledgement; the hand-over took at least data_bits / c_sensor after the first poll; the
ledger holds msg-n1 exactly once, from n1, 10 Mbit, via uav1; the companion's custody state
ends empty with msg-n1 settled, and it reported COLLECTED, HANDED_OVER, ACKNOWLEDGED in that
order, the acknowledgement no earlier than the base's reception (deleted only after the base's
ack), all arriving at the ground endpoint from component 191 through the vehicle's routing.
"""

from __future__ import annotations

import json
import math
import re
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from ground_station.agent.base_radio import BaseRadio
from ground_station.ledger import DataLedger
from protocol.bus import ZenohBus, ZenohSettings
from protocol.frames import LocalTangentPlane, to_lat_e7, to_lon_e7
from protocol.mavlink import MavEndpoint, open_udp_endpoint
from protocol.mavlink.messages import CustodyEvent, data_message_id
from protocol.scenario import load_scenario
from sim_bridge.vehicle.factory import vehicle_config, vehicle_model
from sim_bridge.vehicle.host import SimHost
from sim_bridge.vehicle.links import LinkGroup
from sim_bridge.vehicle.udp import HOST, MavUdpEndpoint
from sim_bridge.vehicle.vehicle import Vehicle
from sim_bridge.vehicle.x8 import X8Design
from sim_bridge.world.world import World
from tests.conftest import REPO_ROOT, ProcessGroup

TIME_SCALE = 8.0
NODE_POS = (550.0, 30.0, -100.0)
NORTH_TURN = (800.0, -60.0, -100.0)
DATA_BITS = 10.0e6
AUTO = 10
NAV_WAYPOINT, NAV_LOITER_UNLIM = 16, 17
FRAME_GLOBAL_RELATIVE_ALT_INT = 6


def one_node_scenario(tmp_path: Path) -> Path:
    """thesis_static with uav1 and one node n1 beside its track."""
    text = (REPO_ROOT / "scenarios" / "thesis_static.toml").read_text()
    head, _, rest = text.partition("[[nodes]]")
    _, _, uavs = rest.partition("[[uavs]]")
    uav1, _, after = uavs.partition("[[uavs]]")
    _, _, tail = after.partition("[planner]")
    node = (f'[[nodes]]\nid = "n1"\npos_ned_m = [{NODE_POS[0]}, {NODE_POS[1]}, {NODE_POS[2]}]\n'
            f'data_bits = {DATA_BITS}\nmotion = {{ kind = "static" }}\n\n')
    path = tmp_path / "one_node.toml"
    path.write_text(re.sub(r'name = "thesis_static"', 'name = "data_path"', head) + node + "[[uavs]]"
                    + uav1 + "[planner]" + tail)
    return path


def wait_for(cond: Callable[[], Any], timeout_s: float, reason: str, tick: Callable[[], None]) -> Any:
    """Call ``tick`` and check ``cond`` until it holds; fail naming ``reason`` after ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while True:
        tick()
        value = cond()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {reason}")


class Ground:
    """The ground station on the vehicle's ground link (AMPE dialect): upload, AUTO, listen."""

    def __init__(self, port: int) -> None:
        self.ep: MavEndpoint = open_udp_endpoint(connect=(HOST, port), system_id=255, component_id=190)
        self.got: list[Any] = []
        self._next_beat_s = 0.0

    def pump(self) -> None:
        """Heartbeat each wall second (the vehicle's ground-station failsafe), read for 50 ms."""
        if time.monotonic() >= self._next_beat_s:
            self._next_beat_s = time.monotonic() + 1.0
            self.ep.send(self.ep.mav.heartbeat_encode(6, 8, 0, 0, 4))
        deadline = time.monotonic() + 0.05
        while (msg := self.ep.recv(max(0.0, deadline - time.monotonic()))) is not None:
            self.got.append(msg)

    def of(self, kind: str, src: tuple[int, int] | None = None) -> list[Any]:
        return [m for m in self.got if m.get_type() == kind
                and (src is None or (m.get_srcSystem(), m.get_srcComponent()) == src)]

    def upload(self, points: list[tuple[int, tuple[float, float, float]]], ltp: LocalTangentPlane) -> None:
        """Mission upload (the vehicle pulls each item); ``points`` are (command, NED) pairs."""
        mav = self.ep.mav

        def item(seq: int) -> Any:
            command, ned = points[seq]
            lat, lon, _ = ltp.ned_to_geodetic(ned)
            return mav.mission_item_int_encode(1, 1, seq, FRAME_GLOBAL_RELATIVE_ALT_INT, command, 0, 1,
                                               0, 0, 0, 0, to_lat_e7(lat), to_lon_e7(lon), -ned[2], 0)

        self.ep.send(mav.mission_count_encode(1, 1, len(points), 0))
        answered = 0

        def done() -> bool:
            nonlocal answered
            for msg in self.got[answered:]:
                if msg.get_type() == "MISSION_REQUEST_INT" and msg.target_component == 190:
                    self.ep.send(item(msg.seq))
                elif msg.get_type() == "MISSION_ACK" and msg.target_component == 190:
                    assert msg.type == 0, f"mission refused: {msg.type}"
                    return True
            answered = len(self.got)
            return False

        wait_for(done, 10.0, "the mission upload", self.pump)

    def close(self) -> None:
        self.ep.close()


def custody_events(ground: Ground) -> list[tuple[int, float]]:
    """(event, time_s) of the companion's AMPE_CUSTODY_REPORTs for msg-n1, in arrival order."""
    wire_id = data_message_id("msg-n1")
    return [(int(m.event), m.time_ms / 1000.0) for m in ground.of("AMPE_CUSTODY_REPORT", (1, 191))
            if m.message_id == wire_id]


@pytest.mark.timeout(120)
def test_node_to_uav_to_base_in_custody_reported_through_the_autopilot(
    processes: ProcessGroup, tmp_path: Path, free_tcp_port: int
) -> None:
    scenario_path = one_node_scenario(tmp_path)
    scenario = load_scenario(scenario_path)
    ltp = scenario.ltp
    zenoh = f"tcp/127.0.0.1:{free_tcp_port}"
    bus = ZenohBus.open(ZenohSettings(mode="router", listen_endpoints=(zenoh,)))
    config = vehicle_config(scenario, "uav1", sysid=1)
    gcs_link, companion_link = MavUdpEndpoint(sysid=1, compid=1), MavUdpEndpoint(sysid=1, compid=1)
    vehicle = Vehicle(config, ltp=ltp, link=LinkGroup([gcs_link, companion_link]), link_now_s=time.monotonic,
                      model=vehicle_model(config, X8Design.build()))
    world = World(scenario, bus, [vehicle], dt_s=0.02)
    track: list[tuple[float, tuple[float, float, float]]] = []  # (sim time, UAV position)
    host = SimHost([vehicle], dt_s=0.02, real_time_factor=TIME_SCALE,
                   hooks=[world, lambda t_s: track.append((t_s, vehicle.state.pos_ned_m))])
    ledger = DataLedger(tmp_path / "ledger.jsonl")
    base = BaseRadio(bus, ledger, node_ids=["n1"], pos_ned_m=scenario.base.pos_ned_m, now_s=lambda: host.t_s)
    ground = Ground(gcs_link.port)
    state_dir = tmp_path / "state"
    host.start()
    try:
        proc = processes.start(
            ["python", "-m", "companion.cli", "run", "--scenario", str(scenario_path), "--uav", "uav1",
             "--autopilot", f"udp:127.0.0.1:{companion_link.port}", "--zenoh", zenoh,
             "--time-scale", str(TIME_SCALE), "--state-dir", str(state_dir),
             "--codegen-cache-dir", str(tmp_path / "casadi")],
            log_path=tmp_path / "companion.log")

        def companion_log() -> str:
            return (tmp_path / "companion.log").read_text()[-3000:]

        wait_for(lambda: ground.of("HEARTBEAT", (1, 191)) or proc.poll() is not None, 60.0,
                 "the companion's heartbeat routed to the ground", ground.pump)
        assert proc.poll() is None, companion_log()
        ground.upload([(NAV_WAYPOINT, config.start_pos_ned_m), (NAV_WAYPOINT, NORTH_TURN),
                       (NAV_LOITER_UNLIM, scenario.base.pos_ned_m)], ltp)
        ground.ep.send(ground.ep.mav.command_long_encode(1, 1, 176, 0, 1, AUTO, 0, 0, 0, 0, 0))
        t_auto_s = host.t_s
        station = world.stations["n1"]
        wait_for(lambda: int(CustodyEvent.ACKNOWLEDGED) in [e for e, _t in custody_events(ground)]
                 or proc.poll() is not None,
                 60.0, "the base's acknowledgement reported to the ground", ground.pump)
        assert proc.poll() is None, companion_log()

        # The node: handed over to uav1, let go of on uav1's one acknowledgement. A poll answered
        # while the acknowledgement is still on its way (a loaded machine) offers the data again:
        # the UAV acknowledges the copy it holds, and the ledger below still has it once.
        assert not station.holding and station.stats.handed_over_to == "uav1"
        assert station.stats.handovers >= 1 and station.stats.acks == 1
        t_transfer_s = station.stats.transfer_started_s[0]
        # The base's ledger: exactly once, the right node, size and carrier.
        (reception,) = ledger.receptions
        assert (reception.message_id, reception.node_id, reception.bits, reception.via) == (
            "msg-n1", "n1", DATA_BITS, "uav1")
        assert not reception.duplicate
        # The companion: collected, offered, and deleted only once the base had it and said so.
        events = custody_events(ground)
        kinds = [e for e, _t in events]
        first = {e: kinds.index(int(e)) for e in (CustodyEvent.COLLECTED, CustodyEvent.HANDED_OVER,
                                                   CustodyEvent.ACKNOWLEDGED)}
        assert (first[CustodyEvent.COLLECTED] < first[CustodyEvent.HANDED_OVER]
                < first[CustodyEvent.ACKNOWLEDGED])
        t_collected_s = events[first[CustodyEvent.COLLECTED]][1]
        t_acked_s = events[first[CustodyEvent.ACKNOWLEDGED]][1]
        assert t_collected_s - t_transfer_s >= DATA_BITS / scenario.planner.c_sensor_bps - 0.1
        assert t_acked_s >= reception.received_s - 0.5  # two clocks of one sim, read 0.1 s apart
        def base_distance_m(t_s: float) -> float:
            return math.dist(min(track, key=lambda s: abs(s[0] - t_s))[1], scenario.base.pos_ned_m)

        r_con_m = scenario.planner.r_con_m
        assert base_distance_m(t_transfer_s) > r_con_m and base_distance_m(t_collected_s) > r_con_m
        assert base_distance_m(reception.received_s) <= r_con_m
        custody = json.loads((state_dir / "custody.json").read_text())
        assert custody["held"] == [] and custody["settled_ids"] == ["msg-n1"]
        assert world.radio.medium.stats("n1", "uav1").delivered_bits >= DATA_BITS
        print(f"\ndata path: AUTO at {t_auto_s:.1f} s; first poll answered at {t_transfer_s:.1f} s; "
              f"collected at {t_collected_s:.1f} s ({t_collected_s - t_transfer_s:.1f} s transfer); "
              f"at the base at {reception.received_s:.1f} s; acknowledged at {t_acked_s:.1f} s (sim time)")
    finally:
        host.stop()
        ground.close()
        base.close()
        world.close()
        gcs_link.close()
        companion_link.close()
        bus.close()
