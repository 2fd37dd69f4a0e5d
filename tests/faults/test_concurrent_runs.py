"""Two runs on one machine at the same time stay apart: their zenoh traffic and their run folders.

Once, two ``ampe fly`` runs started together ended with one run's data ledger holding the
other run's deliveries: both had taken the same default run folder (``runs/<scenario>-<UTC
second>``) and appended to one ``ledger.jsonl``. Each run now claims a folder of its own
(:func:`ground_station.run.fly.claim_run_dir`). The zenoh side was already apart and is
checked here too: every session listens and connects on explicit loopback endpoints only and
never scouts by multicast (with multicast scouting on, the two routers below find each other
and each hears the other's messages).
"""

from __future__ import annotations

import subprocess
import sys
import threading
from pathlib import Path

import pytest

from ground_station.run.ports import free_tcp_port
from protocol import keys
from protocol.bus import ZenohBus, ZenohSettings

FAULT_SCENARIO = Path(__file__).with_name("fault_mission.toml")
AMPE = str(Path(sys.executable).parent / "ampe")
RUNS = ("A", "B")
MESSAGES_PER_RUN = 20
WAIT_S = 10.0
READY_PERIOD_S = 0.1


class _Rig:
    """The zenoh sessions of one run, opened as ``ampe fly`` opens them: a router on a loopback
    endpoint, the simulator's world as a peer connected to it, the ground station as a client."""

    def __init__(self, name: str) -> None:
        self.name = name
        endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
        self.router = ZenohBus.open(ZenohSettings(mode="router", listen_endpoints=(endpoint,)))
        self.world = ZenohBus.open(ZenohSettings(connect_endpoints=(endpoint,)))
        self.station = ZenohBus.open(ZenohSettings(mode="client", connect_endpoints=(endpoint,)))
        self.heard: list[str] = []
        self.end_heard = threading.Event()
        self.ready = threading.Event()
        self.station.subscribe(keys.radio_rx_key("base"), self._on_rx)

    def wait_ready(self) -> None:
        """Until the station hears the world (zenoh declares a subscription to the router
        asynchronously), the world says ``ready``; those messages are not counted."""
        for _ in range(int(WAIT_S / READY_PERIOD_S)):
            self.world.publish(keys.radio_rx_key("base"), f"{self.name}-ready".encode())
            if self.ready.wait(READY_PERIOD_S):
                return
        raise AssertionError(f"run {self.name}: the station never heard its own world")

    def _on_rx(self, _key: str, payload: bytes) -> None:
        if payload.decode() == f"{self.name}-ready":
            self.ready.set()
            return
        self.heard.append(payload.decode())
        if payload.decode() == f"{self.name}-end":
            self.end_heard.set()

    def close(self) -> None:
        for bus in (self.station, self.world, self.router):
            bus.close()


@pytest.mark.timeout(60)
def test_two_rigs_on_loopback_hear_only_their_own_messages() -> None:
    """Pass: two rigs up at the same time publish on the very same AMPE keys; each station
    hears all of its own run's messages and none of the other's."""
    rigs = [_Rig(name) for name in RUNS]
    try:
        for rig in rigs:
            rig.wait_ready()
        for k in range(MESSAGES_PER_RUN):
            for rig in rigs:
                rig.world.publish(keys.radio_rx_key("base"), f"{rig.name}-{k}".encode())
        for rig in rigs:
            rig.world.publish(keys.radio_rx_key("base"), f"{rig.name}-end".encode())
        # Each run's end marker comes after all of that run's messages (one publisher, one key):
        # once both stations have their own, everything either run sent has been routed.
        for rig in rigs:
            assert rig.end_heard.wait(WAIT_S), f"run {rig.name} heard only {rig.heard}"
        for rig in rigs:
            own = [f"{rig.name}-{k}" for k in range(MESSAGES_PER_RUN)] + [f"{rig.name}-end"]
            others = [p for p in rig.heard if not p.startswith(f"{rig.name}-")]
            assert others == [], f"run {rig.name} heard the other run's messages: {others[:5]}"
            assert rig.heard == own, rig.heard
    finally:
        for rig in rigs:
            rig.close()


@pytest.mark.sitl
@pytest.mark.timeout(150)
def test_two_fly_runs_started_together_get_a_run_folder_each(tmp_path: Path) -> None:
    """Two ``ampe fly`` of the same scenario started at the same instant in the same directory,
    with the default run folder (``runs/<scenario>-<UTC second>``). Pass: both end with exit
    code 0 in two different folders, each folder claimed by its own process (``run.pid``) and
    holding one run's summary; and a third run told to write into the first one's folder is
    refused with exit code 2 and a one-line error naming the folder. About 20 s wall."""
    argv = [AMPE, "fly", str(FAULT_SCENARIO), "--until-s", "2", "--quiet", "--real-time-factor", "5"]
    procs = [subprocess.Popen(argv, cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for _ in RUNS]
    outputs = [proc.communicate(timeout=120) for proc in procs]
    for proc, (_, stderr) in zip(procs, outputs, strict=True):
        assert proc.returncode == 0, stderr[-3000:]
    folders = sorted((tmp_path / "runs").iterdir())
    assert len(folders) == len(RUNS), f"{len(RUNS)} runs wrote into {[f.name for f in folders]}"
    owners = sorted(int((folder / "run.pid").read_text()) for folder in folders)
    assert owners == sorted(proc.pid for proc in procs), owners
    assert all((folder / "summary.json").is_file() for folder in folders), folders

    again = subprocess.run([*argv, "--out", str(folders[0])], cwd=tmp_path, capture_output=True, text=True,
                           timeout=60)
    assert again.returncode == 2, again.stderr[-3000:]
    lines = again.stderr.strip().splitlines()
    assert len(lines) == 1 and str(folders[0]) in lines[0] and "already holds a run" in lines[0], again.stderr
