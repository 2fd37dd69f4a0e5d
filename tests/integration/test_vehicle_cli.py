"""``ampe-sim run`` as a process: two vehicles, each on a ground-station and a companion port."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
from pathlib import Path

from ground_station.run.ports import free_udp_port
from protocol.bus import ZenohBus, ZenohSettings
from protocol.codec import decode
from protocol.fleet import NodeState
from protocol.keys import NODES_EXPR
from protocol.mavlink import SigningConfig, generate_key_file, open_udp_endpoint
from tests.conftest import ProcessGroup
from tests.integration.vehicle_harness import SCENARIO, Gcs, mavutil, wait_until


def _json_lines(path: Path) -> list[dict[str, object]]:
    return [json.loads(line) for line in path.read_text().splitlines() if line.startswith("{")]


def test_run_hosts_two_vehicles_on_their_ports_and_stops_on_sigterm(
    processes: ProcessGroup, tmp_path: Path
) -> None:
    log = tmp_path / "sim.log"
    proc = processes.start(
        [
            "python",
            "-m",
            "sim_bridge.cli",
            "run",
            str(SCENARIO),
            "--uav",
            "uav1",
            "--uav",
            "uav2",
            "--gcs-port",
            "0",
            "--companion-port",
            "0",
            "--speed",
            "5",
            "--duration-s",
            "100000",
            "--param",
            "AMPE_WP_RADIUS=44",
        ],
        log_path=log,
    )
    wait_until(lambda: any(d.get("event") == "ready" for d in _json_lines(log)), 20.0, "the ready line")
    ready = next(d for d in _json_lines(log) if d["event"] == "ready")
    vehicles = ready["vehicles"]
    assert isinstance(vehicles, list) and [v["uav"] for v in vehicles] == ["uav1", "uav2"]
    second = vehicles[1]
    for port in (second["gcs_port"], second["companion_port"]):
        gcs = Gcs(int(port), target=2)
        hb = gcs.recv("HEARTBEAT", cond=lambda m: m.get_srcSystem() == 2)
        assert hb.type == 1  # MAV_TYPE_FIXED_WING
        gcs.conn.mav.param_request_read_send(2, 1, b"AMPE_WP_RADIUS", -1)
        assert gcs.recv("PARAM_VALUE", cond=lambda m: m.param_id == "AMPE_WP_RADIUS").param_value == 44.0
        gcs.close()
    proc.send_signal(signal.SIGTERM)
    proc.wait(timeout=10.0)
    assert proc.returncode == 0
    assert _json_lines(log)[-1]["event"] == "stopped"


def test_help_and_bad_input_exit_cleanly() -> None:
    out = subprocess.run(
        [sys.executable, "-m", "sim_bridge.cli", "--help"], capture_output=True, text=True, timeout=30
    )
    assert out.returncode == 0 and "run" in out.stdout
    bad = subprocess.run(
        [sys.executable, "-m", "sim_bridge.cli", "run", str(SCENARIO), "--uav", "uav9"],
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert bad.returncode == 2 and "no UAV 'uav9'" in bad.stderr and "Traceback" not in bad.stderr
    bad = subprocess.run(
        [
            sys.executable,
            "-m",
            "sim_bridge.cli",
            "run",
            str(SCENARIO),
            "--uav",
            "uav1",
            "--param",
            "AMPE_NOPE=1",
        ],
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert bad.returncode == 2 and "--param" in bad.stderr
    clash = ["--uav", "uav1", "--uav", "uav2", "--gcs-port", "15000", "--companion-port", "15010"]
    bad = subprocess.run(
        [sys.executable, "-m", "sim_bridge.cli", "run", str(SCENARIO), *clash],
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert bad.returncode == 2 and "[15010]" in bad.stderr


def test_run_with_zenoh_publishes_the_world(
    processes: ProcessGroup, tmp_path: Path, free_tcp_port: int
) -> None:
    endpoint = f"tcp/127.0.0.1:{free_tcp_port}"
    log = tmp_path / "sim.log"
    processes.start(
        [
            "python",
            "-m",
            "sim_bridge.cli",
            "run",
            str(SCENARIO),
            "--uav",
            "uav1",
            "--gcs-port",
            "0",
            "--companion-port",
            "0",
            "--speed",
            "10",
            "--duration-s",
            "100000",
            "--zenoh-listen",
            endpoint,
        ],
        log_path=log,
    )
    wait_until(lambda: any(d.get("event") == "ready" for d in _json_lines(log)), 20.0, "the ready line")
    peer = ZenohBus.open(ZenohSettings(connect_endpoints=(endpoint,)))
    seen: set[str] = set()
    try:
        sub = peer.subscribe(
            NODES_EXPR, lambda key, payload: seen.add(decode(payload, NodeState, key=key).node_id)
        )
        wait_until(lambda: seen == {"n1", "n2", "n3", "n4"}, 20.0, "the four nodes from the simulator")
        sub.close()
        assert seen == {"n1", "n2", "n3", "n4"}
    finally:
        peer.close()


def test_signed_ground_station_port(processes: ProcessGroup, tmp_path: Path) -> None:
    """With --signing-key the ground-station port answers signed frames, signed, and ignores unsigned ones."""
    key = tmp_path / "link.key"
    generate_key_file(key)
    log = tmp_path / "sim.log"
    processes.start(
        [
            "python",
            "-m",
            "sim_bridge.cli",
            "run",
            str(SCENARIO),
            "--uav",
            "uav1",
            "--gcs-port",
            "0",
            "--companion-port",
            "0",
            "--speed",
            "5",
            "--duration-s",
            "100000",
            "--signing-key",
            str(key),
        ],
        log_path=log,
    )
    wait_until(lambda: any(d.get("event") == "ready" for d in _json_lines(log)), 20.0, "the ready line")
    port = int(next(d for d in _json_lines(log) if d["event"] == "ready")["vehicles"][0]["gcs_port"])  # type: ignore[index]
    unsigned = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=250, source_component=1)
    unsigned.mav.heartbeat_send(6, 8, 0, 0, 0)
    assert unsigned.recv_match(blocking=True, timeout=1.5) is None  # refused: no peer, nothing sent back
    unsigned.close()
    signing = SigningConfig(key_path=key, link_id=2, timestamp_path=tmp_path / "gcs.ts")
    gcs = open_udp_endpoint(connect=("127.0.0.1", port), system_id=255, component_id=190, signing=signing)
    try:
        gcs.mav.heartbeat_send(6, 8, 0, 0, 0)
        gcs.mav.param_request_read_send(1, 1, b"AMPE_MIS_MAX", -1)
        reply = None
        for _ in range(200):
            msg = gcs.recv(5.0)
            assert msg is not None, "no reply on the signed link"
            if msg.get_type() == "PARAM_VALUE":
                reply = msg
                break
        assert reply is not None and reply.param_value == 700.0
        assert reply.get_signed()
    finally:
        gcs.close()


def test_companion_out_port_reaches_a_listening_mavsdk(processes: ProcessGroup, tmp_path: Path) -> None:
    """A companion that listens (MAVSDK udpin, as on a flight computer) hears the vehicle first."""
    from mavsdk import ComponentType, Configuration, Mavsdk

    listen_port = free_udp_port()
    log = tmp_path / "sim.log"
    processes.start(
        [
            "python",
            "-m",
            "sim_bridge.cli",
            "run",
            str(SCENARIO),
            "--uav",
            "uav1",
            "--gcs-port",
            "0",
            "--companion-port",
            "0",
            "--companion-out-port",
            str(listen_port),
            "--speed",
            "5",
            "--duration-s",
            "100000",
        ],
        log_path=log,
    )
    sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER))
    try:
        assert int(sdk.add_any_connection(f"udpin://127.0.0.1:{listen_port}")) == 0
        system = sdk.first_autopilot(20.0)
        assert system is not None and system.get_system_id() == 1
    finally:
        sdk.destroy()
