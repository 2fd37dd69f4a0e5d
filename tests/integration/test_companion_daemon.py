"""The companion daemon as a process against the emulated autopilot over real UDP.

Scenario ``thesis_static`` (uav1), guidance NMPC at the scenario's dt; the vehicle (the X-8
6-DOF airframe behind the emulated autopilot, two UDP links as ``ampe-sim`` gives it) is
stepped in real time by a host thread of the test process. The test plays the
ground station: it uploads a timed mission to the vehicle's ground-station port, puts it in
AUTO, and sends AMPE_WAYPOINT_TIME / AMPE_PLAN_SUMMARY to the companion's ground link (the
vehicle does not route between its links). Between the companion and the vehicle's
companion port sits a counting UDP relay, so setpoints are counted on the wire.

It asserts that the companion verifies the plan (its AMPE_PLAN_SUMMARY carries the mission
CRC), takes GUIDED and streams SET_ATTITUDE_TARGET at >= 20 Hz; that after SIGKILL the vehicle
returns to AUTO on its own (offboard failsafe) and keeps flying the mission from the item the
plan was heading for; and that the restarted companion resumes the same plan from its state
directory, without a new upload, and takes GUIDED again.
"""

from __future__ import annotations

import json
import math
import os
import signal
import socket
import subprocess
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from ground_station.run.ports import free_udp_port
from protocol.mavlink import MavEndpoint, SigningConfig, generate_key_file, open_udp_endpoint
from protocol.mavlink.messages import plan_summary_message, waypoint_time_messages
from protocol.mission import TimedWaypoint, mission_crc32, waypoints_to_mission_items
from protocol.scenario import load_scenario
from sim_bridge.vehicle.factory import vehicle_config, vehicle_model
from sim_bridge.vehicle.host import SimHost
from sim_bridge.vehicle.links import LinkGroup
from sim_bridge.vehicle.udp import MavUdpEndpoint
from sim_bridge.vehicle.vehicle import Vehicle
from sim_bridge.vehicle.x8 import X8Design
from tests.conftest import REPO_ROOT, ProcessGroup

SCENARIO = REPO_ROOT / "scenarios" / "thesis_static.toml"
AUTO, GUIDED = 10, 15
SETPOINT_ID = 82  # SET_ATTITUDE_TARGET
COMPANION = 191
PLAN_ID = 7


def wait_for(cond: Callable[[], Any], timeout_s: float, reason: str, step_s: float = 0.02) -> Any:
    """Poll ``cond`` until it returns a truthy value; fail naming ``reason`` after ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    pause = threading.Event()
    while True:
        value = cond()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {reason}")
        pause.wait(step_s)


class CountingRelay:
    """UDP relay companion <-> vehicle that timestamps every SET_ATTITUDE_TARGET passing through."""

    def __init__(self, vehicle_port: int) -> None:
        self.front = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.front.bind(("127.0.0.1", 0))
        self.back = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.back.bind(("127.0.0.1", 0))
        self.back.connect(("127.0.0.1", vehicle_port))
        self._companion: tuple[str, int] | None = None
        self.setpoint_times: list[float] = []
        self._stop = threading.Event()
        self._threads = [
            threading.Thread(target=self._up, daemon=True),
            threading.Thread(target=self._down, daemon=True),
        ]
        for sock in (self.front, self.back):
            sock.settimeout(0.1)
        for t in self._threads:
            t.start()

    @property
    def port(self) -> int:
        return int(self.front.getsockname()[1])

    def _up(self) -> None:
        while not self._stop.is_set():
            try:
                data, addr = self.front.recvfrom(65535)
            except (TimeoutError, OSError):
                continue
            self._companion = addr
            # MAVLink 2: magic 0xFD, message id in bytes 7..9 (little endian).
            if len(data) > 10 and data[0] == 0xFD and int.from_bytes(data[7:10], "little") == SETPOINT_ID:
                self.setpoint_times.append(time.monotonic())
            try:
                self.back.send(data)
            except OSError:
                continue

    def _down(self) -> None:
        while not self._stop.is_set():
            try:
                data = self.back.recv(65535)
            except (TimeoutError, OSError):
                continue
            if self._companion is not None:
                try:
                    self.front.sendto(data, self._companion)
                except OSError:
                    continue

    def rate_hz(self, window_s: float) -> float:
        now = time.monotonic()
        return sum(1 for t in self.setpoint_times if now - window_s <= t <= now) / window_s

    def close(self) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(timeout=2.0)
        self.front.close()
        self.back.close()


class GroundStation:
    """The test's ground station: the vehicle's GCS port and the companion's ground link.

    Without ``companion_ground_port`` the companion is reached through the vehicle's routing
    (the ``ampe-sim`` set-up): what is sent to ``companion`` goes to the vehicle's GCS port,
    and frames from component 191 arriving there are the companion's. Every position report
    is kept in ``track`` as (mission time s, NED m), every mode change in ``mode_changes``.
    """

    def __init__(self, vehicle_port: int, companion_ground_port: int | None, signing: Any = None) -> None:
        self.vehicle: MavEndpoint = open_udp_endpoint(
            connect=("127.0.0.1", vehicle_port), system_id=255, component_id=190
        )
        self.companion: MavEndpoint = self.vehicle if companion_ground_port is None else open_udp_endpoint(
            connect=("127.0.0.1", companion_ground_port), system_id=255, component_id=190, signing=signing
        )
        self.mode: int | None = None
        self.mission_seq = -1
        self.pos_ned_m: tuple[float, float, float] | None = None
        self.boot_s = 0.0
        self.companion_msgs: list[Any] = []
        self.track: list[tuple[float, tuple[float, float, float]]] = []
        self.mode_changes: list[tuple[float, int]] = []  # (mission time of the last position, new mode)

    def pump(self, ltp: Any) -> int:
        """Read what the vehicle and the companion sent; returns how many messages."""
        count = 0
        while (msg := self.vehicle.recv(0.0)) is not None:
            count += 1
            kind = msg.get_type()
            if msg.get_srcComponent() == COMPANION:
                self.companion_msgs.append(msg)
            elif kind == "HEARTBEAT" and msg.get_srcComponent() == 1:
                if int(msg.custom_mode) != self.mode:
                    self.mode_changes.append((self.boot_s, int(msg.custom_mode)))
                self.mode = int(msg.custom_mode)
            elif kind == "MISSION_CURRENT":
                self.mission_seq = int(msg.seq)
            elif kind == "GLOBAL_POSITION_INT":
                self.pos_ned_m = ltp.geodetic_to_ned(msg.lat / 1e7, msg.lon / 1e7, msg.alt / 1000.0)
                self.boot_s = msg.time_boot_ms / 1000.0
                self.track.append((self.boot_s, self.pos_ned_m))
        while self.companion is not self.vehicle and (msg := self.companion.recv(0.0)) is not None:
            count += 1
            self.companion_msgs.append(msg)
        return count

    def send_plan_timing(self, plan_id: int, conv: Any, makespan_s: float) -> None:
        """AMPE_WAYPOINT_TIME per timed item of mission ``conv``, then its AMPE_PLAN_SUMMARY."""
        d = self.companion.dialect
        for msg in waypoint_time_messages(
            d, plan_id=plan_id, times=conv.waypoint_times, target_system=1, target_component=COMPANION
        ):
            self.companion.send(msg)
        self.companion.send(
            plan_summary_message(
                d,
                plan_id=plan_id,
                items=conv.items,
                makespan_s=makespan_s,
                method="manual",
                target_system=1,
                target_component=COMPANION,
            )
        )

    def plan_confirmed(self, plan_id: int, conv: Any, makespan_s: float, ltp: Any) -> bool:
        """Send the plan's timing and read: has the companion answered with its AMPE_PLAN_SUMMARY?"""
        self.send_plan_timing(plan_id, conv, makespan_s)
        self.pump(ltp)
        return any(m.get_type() == "AMPE_PLAN_SUMMARY" and m.plan_id == plan_id for m in self.companion_msgs)

    def upload(self, items: tuple[Any, ...], ltp: Any) -> None:
        """Standard mission upload to the vehicle (the vehicle pulls each item)."""
        mav = self.vehicle.mav
        self.vehicle.send(mav.mission_count_encode(1, 1, len(items), 0))
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline:
            msg = self.vehicle.recv(0.2)
            if msg is None:
                continue
            kind = msg.get_type()
            if kind == "MISSION_REQUEST_INT" and msg.target_component == 190:
                it = items[msg.seq]
                self.vehicle.send(
                    mav.mission_item_int_encode(
                        1,
                        1,
                        it.seq,
                        it.frame,
                        it.command,
                        0,
                        it.autocontinue,
                        it.param1,
                        it.param2,
                        it.param3,
                        it.param4,
                        it.x_lat_e7,
                        it.y_lon_e7,
                        it.z_m,
                        it.mission_type,
                    )
                )
            elif kind == "MISSION_ACK" and msg.target_component == 190:
                assert msg.type == 0, f"mission upload refused: {msg.type}"
                return
        raise AssertionError("mission upload did not finish")

    def set_mode(self, mode: int) -> None:
        self.vehicle.send(self.vehicle.mav.command_long_encode(1, 1, 176, 0, 1, mode, 0, 0, 0, 0, 0))

    def close(self) -> None:
        self.vehicle.close()
        self.companion.close()


def _json_lines(path: Path) -> list[dict[str, Any]]:
    return [json.loads(line) for line in path.read_text().splitlines() if line.startswith("{")]


def _status(path: Path) -> dict[str, Any] | None:
    try:
        result: dict[str, Any] = json.loads(path.read_text())
        return result
    except (OSError, ValueError):
        return None


def _start_companion(
    processes: ProcessGroup, tmp_path: Path, relay_port: int, ground_port: int, log_name: str
) -> subprocess.Popen[bytes]:
    return processes.start(
        [
            "python",
            "-m",
            "companion.cli",
            "run",
            "--scenario",
            str(SCENARIO),
            "--uav",
            "uav1",
            "--autopilot",
            f"udp:127.0.0.1:{relay_port}",
            "--ground",
            f"udpin:127.0.0.1:{ground_port}",
            "--state-dir",
            str(tmp_path / "state"),
            "--status-file",
            str(tmp_path / "status.json"),
            "--codegen-cache-dir",
            str(tmp_path / "casadi"),
        ],
        log_path=tmp_path / log_name,
    )


def _plan(start_ned_m: tuple[float, float, float], t0_s: float) -> list[TimedWaypoint]:
    """Three legs of a box to the north-east of the start, flown at 18 m/s from ``t0_s``."""
    n, e, d = start_ned_m
    corners = [(n + 350.0, e, d), (n + 350.0, e + 350.0, d), (n, e + 350.0, d), (n, e, d)]
    out, here, t = [], start_ned_m, t0_s
    for c in corners:
        t += math.dist(here, c) / 18.0
        out.append(TimedWaypoint(pos_ned_m=c, arrival_s=t, speed_m_s=18.0))
        here = c
    return out


@pytest.mark.timeout(120)
def test_companion_flies_the_plan_survives_sigkill_and_resumes(
    processes: ProcessGroup, tmp_path: Path
) -> None:
    scenario = load_scenario(SCENARIO)
    ltp = scenario.ltp
    config = vehicle_config(scenario, "uav1", sysid=1)
    gcs_ep, companion_ep = MavUdpEndpoint(sysid=1, compid=1), MavUdpEndpoint(sysid=1, compid=1)
    vehicle = Vehicle(
        config,
        ltp=ltp,
        link=LinkGroup([gcs_ep, companion_ep]),
        link_now_s=time.monotonic,
        model=vehicle_model(config, X8Design.build()),
    )
    host = SimHost([vehicle], dt_s=0.02, real_time_factor=1.0)
    host.start()
    ready = {"gcs_port": gcs_ep.port, "companion_port": companion_ep.port}
    relay = CountingRelay(int(ready["companion_port"]))
    ground_port = free_udp_port()
    gcs = GroundStation(int(ready["gcs_port"]), ground_port)
    status_path = tmp_path / "status.json"
    try:
        # Any frame opens the vehicle's return path (an onboard-type heartbeat arms no GCS failsafe).
        gcs.vehicle.send(gcs.vehicle.mav.heartbeat_encode(18, 8, 0, 0, 4))
        wait_for(lambda: (gcs.pump(ltp), gcs.pos_ned_m)[1], 10.0, "vehicle telemetry")
        assert gcs.pos_ned_m is not None
        waypoints = _plan(gcs.pos_ned_m, gcs.boot_s + 2.0)
        conv = waypoints_to_mission_items(
            waypoints, ltp, home_ned_m=(-60.0, -60.0, 0.0), acceptance_radius_m=30.0
        )
        gcs.upload(conv.items, ltp)
        gcs.set_mode(AUTO)
        wait_for(lambda: (gcs.pump(ltp), gcs.mode == AUTO)[1], 10.0, "AUTO")

        companion = _start_companion(processes, tmp_path, relay.port, ground_port, "companion1.log")
        wait_for(
            lambda: _status(status_path) or companion.poll() is not None, 60.0, "the companion's first status"
        )
        assert companion.poll() is None, (tmp_path / "companion1.log").read_text()[-2000:]
        wait_for(
            lambda: gcs.plan_confirmed(PLAN_ID, conv, waypoints[-1].arrival_s, ltp),
            20.0,
            "the companion's AMPE_PLAN_SUMMARY",
            step_s=0.5,
        )
        answer = next(m for m in gcs.companion_msgs if m.get_type() == "AMPE_PLAN_SUMMARY")
        assert answer.plan_id == PLAN_ID and answer.mission_crc32 == mission_crc32(conv.items)

        wait_for(lambda: (gcs.pump(ltp), gcs.mode == GUIDED)[1], 10.0, "GUIDED taken by the companion")
        wait_for(lambda: relay.rate_hz(2.0) > 0 and len(relay.setpoint_times) > 80, 10.0, "a setpoint stream")
        rate_hz = relay.rate_hz(2.0)
        assert rate_hz >= 20.0, f"SET_ATTITUDE_TARGET at {rate_hz:.1f} Hz"
        # Flown by the NMPC: in GUIDED the vehicle closes on the plan's first waypoint at about
        # the planned speed (18 m/s: > 20 m in 2 s).
        first = waypoints[0].pos_ned_m
        assert gcs.pos_ned_m is not None
        before_m, t_before = math.dist(gcs.pos_ned_m, first), time.monotonic()
        wait_for(lambda: (gcs.pump(ltp), time.monotonic() - t_before > 2.0)[1], 5.0, "2 s of GUIDED flight")
        assert gcs.mode == GUIDED and before_m - math.dist(gcs.pos_ned_m, first) > 20.0

        first_status = wait_for(
            lambda: (st := _status(status_path)) and st["nmpc"]["steps"] > 0 and st,
            5.0,
            "NMPC steps in the status",
        )
        track = [gcs.pos_ned_m]
        seq_before = gcs.mission_seq
        companion.send_signal(signal.SIGKILL)
        companion.wait(timeout=5.0)
        killed_at = time.monotonic()
        wait_for(lambda: (gcs.pump(ltp), gcs.mode == AUTO)[1], 5.0, "AUTO after the companion died")
        auto_after_s = time.monotonic() - killed_at
        assert auto_after_s < 4.0
        assert gcs.mission_seq >= max(seq_before, 1), "the mission resumes where the plan was"
        # The autopilot keeps flying the mission: the vehicle moves on along it.
        pos_at_auto = gcs.pos_ned_m
        wait_for(
            lambda: (
                gcs.pump(ltp),
                gcs.pos_ned_m is not None
                and pos_at_auto is not None
                and math.dist(gcs.pos_ned_m, pos_at_auto) > 40.0,
            )[1],
            10.0,
            "flight on in AUTO",
        )
        assert gcs.mode == AUTO

        count_before = len(relay.setpoint_times)
        status_path.unlink()
        restarted_at = time.monotonic()
        again = _start_companion(processes, tmp_path, relay.port, ground_port, "companion2.log")
        wait_for(
            lambda: (gcs.pump(ltp), gcs.mode == GUIDED or again.poll() is not None)[1],
            60.0,
            "GUIDED taken again after the restart",
        )
        assert again.poll() is None, (tmp_path / "companion2.log").read_text()[-2000:]
        guided_after_s = time.monotonic() - restarted_at
        track.append(gcs.pos_ned_m)
        status = wait_for(
            lambda: (s := _status(status_path)) and s.get("plan_id") == PLAN_ID and s,
            10.0,
            "the restarted companion's status",
        )
        assert status["plan_resumed_from_state"] is True
        # 2.5 s of the new stream, so that the 2 s window lies inside it.
        wait_for(lambda: len(relay.setpoint_times) > count_before + 100, 10.0, "setpoints again")
        rate_again_hz = relay.rate_hz(2.0)
        assert rate_again_hz >= 20.0
        print(
            f"setpoints {rate_hz:.1f} Hz, after restart {rate_again_hz:.1f} Hz; AUTO {auto_after_s:.2f} s "
            f"after SIGKILL; GUIDED {guided_after_s:.2f} s after restart; NMPC {first_status['nmpc']}; "
            f"track {track}"
        )
    finally:
        gcs.close()
        relay.close()
        host.stop()
        gcs_ep.close()
        companion_ep.close()
        if os.environ.get("AMPE_KEEP_LOGS"):
            print((tmp_path / "companion1.log").read_text())


class NodeStation:
    """A sensor node on the radio: answers a poll addressed to it by handing its message over.

    The world's radio carries no UAV -> node frames (only node -> UAV, UAV -> UAV, UAV -> base),
    so the station hears polls on the UAV's transmit key; its answer goes through the world.
    """

    def __init__(
        self, bus: Any, node_id: str, node_index: int, pos_ned_m: tuple[float, float, float], bits: float
    ) -> None:
        from protocol.codec import Codec, RadioFrame
        from protocol.keys import RADIO_TX_EXPR
        from protocol.mavlink import ampe_dialect

        self._codec = Codec(RadioFrame)
        self._frame_type = RadioFrame
        self.bus, self.node_id, self.node_index, self.pos_ned_m, self.bits = (
            bus,
            node_id,
            node_index,
            pos_ned_m,
            bits,
        )
        self.dialect = ampe_dialect()
        self.mav = self.dialect.MAVLink(None, srcSystem=201, srcComponent=1)
        self.polls = 0
        self.acks = 0
        self._seq = 0
        self._sub = bus.subscribe(RADIO_TX_EXPR, self._on_frame)

    def _on_frame(self, key: str, payload: bytes) -> None:
        from protocol.keys import radio_tx_key
        from protocol.mavlink.messages import CustodyEvent, custody_report_message

        frame = self._codec.decode(payload, key=key)
        if frame.dest_id != self.node_id:
            return
        if not frame.payload:
            self.polls += 1
            report = custody_report_message(
                self.dialect,
                message_id=f"msg-{self.node_id}",
                node_index=self.node_index,
                holder_system_id=201,
                event=CustodyEvent.HANDED_OVER,
                bits=self.bits,
                time_s=frame.t_s,
            )
            self._seq += 1
            self.bus.publish(
                radio_tx_key(self.node_id),
                self._codec.encode(
                    self._frame_type(
                        sender_id=self.node_id,
                        seq=self._seq,
                        t_s=frame.t_s,
                        pos_ned_m=self.pos_ned_m,
                        payload=bytes(report.pack(self.mav)),
                        dest_id=frame.sender_id,
                    )
                ),
            )
            return
        for msg in self.dialect.MAVLink(None).parse_buffer(frame.payload) or []:
            if msg.get_type() == "AMPE_CUSTODY_REPORT" and msg.event == CustodyEvent.ACKNOWLEDGED:
                self.acks += 1

    def close(self) -> None:
        self._sub.close()


@pytest.mark.timeout(90)
def test_companion_collects_over_zenoh_radio_and_hands_custody_to_the_base(
    processes: ProcessGroup, tmp_path: Path, free_tcp_port: int
) -> None:
    """Scenario ``thesis_static`` with node n1 moved under uav1's start loiter, the world's radio
    (sim_bridge.world) on a zenoh router: the daemon (no plan needed) polls n1, stores and
    acknowledges its message, hands it to the base station's radio endpoint (ground_station's
    BaseRadio with its ledger) and deletes it only after the base's acknowledgement (heard on
    the base's transmit key: the world carries no base -> UAV frames); every custody event
    reaches the ground station over the companion's signed ground link."""
    from ground_station.agent.base_radio import BaseRadio
    from ground_station.ledger import DataLedger
    from protocol.bus import ZenohBus, ZenohSettings
    from protocol.mavlink.messages import CustodyEvent
    from sim_bridge.world.world import World

    text = SCENARIO.read_text().replace(
        "pos_ned_m = [900.0, -700.0, -100.0]", "pos_ned_m = [-60.0, -60.0, -100.0]"
    )
    scenario_path = tmp_path / "scenario.toml"
    scenario_path.write_text(text)
    scenario = load_scenario(scenario_path)
    ltp = scenario.ltp
    endpoint = f"tcp/127.0.0.1:{free_tcp_port}"
    router = ZenohBus.open(ZenohSettings(mode="router", listen_endpoints=(endpoint,)))
    ledger = DataLedger(tmp_path / "ledger.jsonl")
    base = BaseRadio(
        router,
        ledger,
        node_ids=[n.id for n in scenario.nodes],
        pos_ned_m=scenario.base.pos_ned_m,
        now_s=time.monotonic,
    )
    node = NodeStation(router, "n1", 0, (-60.0, -60.0, -100.0), 10.0e6)
    config = vehicle_config(scenario, "uav1", sysid=1)
    gcs_ep, companion_ep = MavUdpEndpoint(sysid=1, compid=1), MavUdpEndpoint(sysid=1, compid=1)
    vehicle = Vehicle(
        config,
        ltp=ltp,
        link=LinkGroup([gcs_ep, companion_ep]),
        link_now_s=time.monotonic,
        model=vehicle_model(config, X8Design.build()),
    )
    world = World(scenario, router, [vehicle], dt_s=0.02)  # the radio: R_con, link rates
    host = SimHost([vehicle], dt_s=0.02, real_time_factor=1.0, hooks=[world])
    host.start()
    ground_port = free_udp_port()
    key = tmp_path / "ground.key"
    generate_key_file(key)
    signing = SigningConfig(key_path=key, link_id=1, timestamp_path=tmp_path / "gcs.sigts")
    gcs = GroundStation(gcs_ep.port, ground_port, signing=signing)
    try:
        proc = processes.start(
            [
                "python",
                "-m",
                "companion.cli",
                "run",
                "--scenario",
                str(scenario_path),
                "--uav",
                "uav1",
                "--autopilot",
                f"udp:127.0.0.1:{companion_ep.port}",
                "--ground",
                f"udpin:127.0.0.1:{ground_port}",
                "--ground-signing-key",
                str(key),
                "--zenoh",
                endpoint,
                "--state-dir",
                str(tmp_path / "state"),
                "--codegen-cache-dir",
                str(tmp_path / "casadi"),
            ],
            log_path=tmp_path / "companion.log",
        )
        last_heartbeat = [0.0]

        def reports() -> list[int]:
            # The ground link is a listener: it answers once the ground station has talked to it.
            if time.monotonic() - last_heartbeat[0] > 0.5:
                last_heartbeat[0] = time.monotonic()
                gcs.companion.send(gcs.companion.mav.heartbeat_encode(6, 8, 0, 0, 4))
            gcs.pump(ltp)
            return [int(m.event) for m in gcs.companion_msgs if m.get_type() == "AMPE_CUSTODY_REPORT"]

        wait_for(
            lambda: CustodyEvent.ACKNOWLEDGED in reports() or proc.poll() is not None,
            60.0,
            "the base's acknowledgement reported to the ground",
        )
        assert proc.poll() is None, (tmp_path / "companion.log").read_text()[-2000:]
        assert node.polls >= 1 and node.acks >= 1  # stored, then acknowledged to the node
        events = reports()
        assert (
            events.index(CustodyEvent.COLLECTED)
            < events.index(CustodyEvent.HANDED_OVER)
            < events.index(CustodyEvent.ACKNOWLEDGED)
        )
        assert [r.message_id for r in ledger.receptions] == ["msg-n1"]
        # The ground link is signed: every report arrived signed with the shared key.
        assert gcs.companion_msgs and all(m.get_signed() for m in gcs.companion_msgs)
        assert gcs.companion.stats().rejected_total == 0
        custody = json.loads((tmp_path / "state" / "custody.json").read_text())
        assert custody["held"] == [] and custody["settled_ids"] == ["msg-n1"]
    finally:
        gcs.close()
        host.stop()
        gcs_ep.close()
        companion_ep.close()
        node.close()
        base.close()
        world.close()
        router.close()


@pytest.mark.timeout(60)
def test_companion_ticks_on_the_lockstep_clock_and_stops_with_it(
    processes: ProcessGroup, tmp_path: Path, free_tcp_port: int
) -> None:
    """``--clock lockstep``: the daemon joins the lock-step master over zenoh and ticks on its
    simulated time (as fast as it acks: the master is not paced), so 3 s of sim time are exactly
    the agent's 121 ticks at 0, 25 ms, ..., 3 s whatever the wall time; it exits cleanly (code 0)
    when the clock stops.
    No autopilot listens: the daemon keeps running through the refused datagrams."""
    from protocol.bus import ZenohBus, ZenohSettings
    from protocol.clock import LockstepClockMaster, LockstepSettings

    endpoint = f"tcp/127.0.0.1:{free_tcp_port}"
    router = ZenohBus.open(ZenohSettings(mode="router", listen_endpoints=(endpoint,)))
    master = LockstepClockMaster(router, LockstepSettings(step_s=0.005, until_s=3.0,
                                                          expected_participants=("companion.uav1",)))
    status_path = tmp_path / "status.json"
    try:
        master.start()
        proc = processes.start(
            ["python", "-m", "companion.cli", "run", "--scenario", str(SCENARIO), "--uav", "uav1",
             "--autopilot", f"udp:127.0.0.1:{free_udp_port()}", "--zenoh", endpoint, "--clock", "lockstep",
             "--status-file", str(status_path), "--codegen-cache-dir", str(tmp_path / "casadi")],
            log_path=tmp_path / "companion.log")
        summary = master.join(timeout_s=50.0)
        assert proc.wait(timeout=10.0) == 0, (tmp_path / "companion.log").read_text()[-2000:]
    finally:
        master.close()
        router.close()
    status = _status(status_path)
    assert status is not None and summary.t_s == pytest.approx(3.0, abs=0.03)
    assert status["period_s"] == pytest.approx(0.025)
    assert status["t_s"] == pytest.approx(3.0) and status["tick"] == 121  # ticks at 0, 0.025, ..., 3.0
    assert summary.dropped == ()
