"""The link emulator as a real process relaying real UDP on 127.0.0.1."""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from sim_bridge.link.process import LinkEmulatorProcess, spawn_link_emulator


def _udp() -> socket.socket:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(2.0)
    return sock


@pytest.fixture
def vehicle() -> Iterator[socket.socket]:
    sock = _udp()
    yield sock
    sock.close()


@pytest.fixture
def ground() -> Iterator[socket.socket]:
    sock = _udp()
    yield sock
    sock.close()


@pytest.fixture
def emulator(vehicle: socket.socket, tmp_path: Path) -> Iterator[LinkEmulatorProcess]:
    with spawn_link_emulator(
        vehicle=vehicle.getsockname(),
        profile="rfd900",
        stats_out=tmp_path / "stats.json",
        extra_args=["--loss-01", "0"],
    ) as emu:
        yield emu


def _wait_for(condition: Callable[[], bool], reason: str, timeout_s: float = 10.0) -> None:
    """Poll ``condition`` (each poll is a control-port round trip) until true or time out."""
    deadline_s = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline_s:
            raise AssertionError(f"timed out waiting for {reason}")


def _receive_all(sock: socket.socket, n: int) -> list[tuple[bytes, tuple[str, int]]]:
    return [sock.recvfrom(2048) for _ in range(n)]


def test_traffic_both_ways_and_stats(
    emulator: LinkEmulatorProcess, ground: socket.socket, vehicle: socket.socket
) -> None:
    for i in range(40):
        ground.sendto(f"up {i}".encode(), ("127.0.0.1", emulator.ground_port))
    got_up = _receive_all(vehicle, 40)
    assert [d for d, _ in got_up] == [f"up {i}".encode() for i in range(40)]
    relay_vehicle_side = got_up[0][1]
    for i in range(30):
        vehicle.sendto(f"down {i}".encode(), relay_vehicle_side)
    got_down = _receive_all(ground, 30)
    assert [d for d, _ in got_down] == [f"down {i}".encode() for i in range(30)]
    assert got_down[0][1][1] == emulator.ground_port  # replies come from the port we sent to

    stats = emulator.control.stats()
    assert stats["profile"] == "rfd900"
    assert stats["up"]["packets_in"] == 40 and stats["up"]["packets_out"] == 40
    assert stats["down"]["packets_in"] == 30 and stats["down"]["packets_out"] == 30
    assert stats["up"]["bytes_out"] == sum(len(d) for d, _ in got_up)
    # rfd900: tens of ms one way.
    assert 0.015 <= stats["up"]["latency_median_s"] <= 0.2


def test_blackout_drops_traffic_for_its_duration(
    emulator: LinkEmulatorProcess, ground: socket.socket, vehicle: socket.socket
) -> None:
    ground.sendto(b"before", ("127.0.0.1", emulator.ground_port))
    assert vehicle.recvfrom(2048)[0] == b"before"
    blackout_s = 1.5
    emulator.control.blackout(blackout_s, mode="drop")
    t_start = time.monotonic()
    vehicle.settimeout(0.05)
    first_through_s: float | None = None
    sent_during = 0
    # Probe every receive timeout until one gets through or far past the blackout.
    while first_through_s is None and time.monotonic() - t_start < blackout_s + 3.0:
        ground.sendto(b"probe", ("127.0.0.1", emulator.ground_port))
        if time.monotonic() - t_start < blackout_s - 0.1:
            sent_during += 1
        try:
            vehicle.recvfrom(2048)
            first_through_s = time.monotonic() - t_start
        except TimeoutError:
            continue
    assert first_through_s is not None, "traffic never resumed after the blackout"
    assert first_through_s >= blackout_s - 0.05
    stats = emulator.control.stats()
    assert stats["up"]["drops"]["blackout"] >= sent_during > 5


def test_degrade_and_bad_commands(
    emulator: LinkEmulatorProcess, ground: socket.socket, vehicle: socket.socket
) -> None:
    emulator.control.degrade(direction="up", loss_01=1.0)
    for _ in range(20):
        ground.sendto(b"lost", ("127.0.0.1", emulator.ground_port))
    # Loopback gives no order between two sockets under load: wait until the relay has
    # taken all 20 in before changing the loss back.
    _wait_for(lambda: emulator.control.stats()["up"]["packets_in"] >= 20, "the relay to take in 20 frames")
    emulator.control.degrade(direction="up", loss_01=0.0)
    ground.sendto(b"kept", ("127.0.0.1", emulator.ground_port))
    assert vehicle.recvfrom(2048)[0] == b"kept"  # FIFO: had any 'lost' passed, it would come first
    stats = emulator.control.stats()
    assert stats["up"]["drops"]["loss"] == 20
    with pytest.raises(Exception, match="unknown link parameter"):
        emulator.control.degrade(lossy=0.5)
    with pytest.raises(Exception, match="unknown command"):
        emulator.control.command("explode")


def test_sigterm_stops_cleanly_and_writes_stats(
    emulator: LinkEmulatorProcess, ground: socket.socket, vehicle: socket.socket, tmp_path: Path
) -> None:
    for i in range(5):
        ground.sendto(bytes([i]) * 10, ("127.0.0.1", emulator.ground_port))
    _receive_all(vehicle, 5)
    printed = emulator.stop()
    assert emulator.proc.returncode == 0
    stats = json.loads((tmp_path / "stats.json").read_text())
    assert printed == stats
    assert stats["up"]["packets_in"] == 5 and stats["up"]["bytes_out"] == 50
    assert stats["down"]["packets_in"] == 0


def test_bad_flag_is_a_clear_error(tmp_path: Path) -> None:
    result = subprocess.run(
        [sys.executable, "-m", "sim_bridge.link_cli", "--profile", "smoke_signals"],
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert result.returncode == 2
    assert "--profile" in result.stderr and "smoke_signals" in result.stderr
    assert "Traceback" not in result.stderr


def test_settings_from_file_env_and_flags(
    vehicle: socket.socket, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    config = tmp_path / "link.toml"
    config.write_text('profile = "wifi"\nseed = 4\n[up]\nmtu_bytes = 200\n[down]\nloss_01 = 0.25\n')
    monkeypatch.setenv("AMPE_LINK_PROFILE", "iridium_sbd")  # the variable beats the file
    with spawn_link_emulator(vehicle=vehicle.getsockname(), profile="rfd900",
                             extra_args=["--config", str(config), "--delay-s", "0.05"]) as emu:  # fmt: skip
        params = emu.control.stats()["params"]
    # The flag (--profile rfd900) beats the variable; the file's direction tables apply on top.
    assert params["up"]["mtu_bytes"] == 200 and params["down"]["mtu_bytes"] == 280
    assert params["down"]["mean_loss_01"] == pytest.approx(0.25)
    assert params["up"]["delay_s"] == pytest.approx(0.05) and params["up"]["rate_bps"] == pytest.approx(
        64_000.0
    )


def test_bad_settings_name_source_and_field(tmp_path: Path) -> None:
    config = tmp_path / "bad.toml"
    config.write_text("[up]\nlossy = 0.1\n")
    result = subprocess.run([sys.executable, "-m", "sim_bridge.link_cli", "--config", str(config)],
                            capture_output=True, text=True, timeout=30)  # fmt: skip
    assert result.returncode == 2
    assert f"{config}: up: unknown link parameter 'lossy'" in result.stderr
    assert "Traceback" not in result.stderr


@pytest.mark.timeout(60)
def test_on_the_lockstep_clock_delays_are_in_clock_seconds(
    vehicle: socket.socket, ground: socket.socket, free_tcp_port: int
) -> None:
    """``--lockstep``: the emulator joins a lock-step master (here paced at 4 clock seconds per
    wall second) after saying ready, delays a frame by exactly its 1 s in clock time (a relay on
    the wall clock would take 4 clock seconds), and ends, with its statistics, when the clock
    stops."""
    from protocol.bus import ZenohBus, ZenohSettings
    from protocol.clock import LockstepClockMaster, LockstepSettings

    endpoint = f"tcp/127.0.0.1:{free_tcp_port}"
    router = ZenohBus.open(ZenohSettings(mode="router", listen_endpoints=(endpoint,)))
    master = LockstepClockMaster(router, LockstepSettings(
        step_s=0.02, real_time_factor=4.0, until_s=6.0, expected_participants=("link.uav1",)))
    try:
        master.start()
        with spawn_link_emulator(
            vehicle=vehicle.getsockname(),
            extra_args=["--loss-01", "0", "--jitter-s", "0", "--delay-s", "1.0", "--rate-bps", "1e9",
                        "--lockstep", "link.uav1", "--zenoh-connect", endpoint],
        ) as emu:
            _wait_for(lambda: master.now_s() > 0.5, "the clock to run")
            sent_at_s = master.now_s()
            ground.sendto(b"frame", ("127.0.0.1", emu.ground_port))
            data, _ = vehicle.recvfrom(2048)
            arrived_at_s = master.now_s()
            summary = master.join(timeout_s=30.0)
            stats = emu.stop()
    finally:
        master.close()
        router.close()
    assert data == b"frame"
    assert stats is not None and stats["up"]["packets_out"] == 1
    assert stats["up"]["latency_median_s"] == pytest.approx(1.0, abs=1e-6)  # + 0.14 us on the air
    assert 0.9 < arrived_at_s - sent_at_s < 1.5  # a step to take it in, then its delay
    assert summary.dropped == () and stats["elapsed_s"] == pytest.approx(6.0, abs=0.03)
