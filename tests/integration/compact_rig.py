"""The compact-uplink rig: ground endpoint -> ``ampe-link`` (iridium_sbd) -> companion daemon -> SITL vehicle.

Used by ``test_compact_uplink.py`` and by ``benchmarks/uplink.py``. Real pieces throughout:
the vehicle (X-8 6-DOF behind the emulated autopilot, stepped in real time by a host thread of
the calling process), the companion daemon as a process on the vehicle's companion link with
its own signed ground link, the link emulator as a process between that ground link and the
ground station's signed endpoint. Every wait has a timeout and a reason.
"""

from __future__ import annotations

import contextlib
import json
import math
import subprocess
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ground_station.run.ports import free_udp_port
from ground_station.uplink.compact import CompactPlanUplink, CompactUplinkSettings
from ground_station.uplink.rtt import RtoSettings
from protocol.frames import LocalTangentPlane
from protocol.mavlink import MavEndpoint, SigningConfig, generate_key_file, open_udp_endpoint
from protocol.mission import TimedWaypoint
from protocol.scenario import load_scenario
from sim_bridge.link.process import LinkEmulatorProcess, spawn_link_emulator
from sim_bridge.vehicle.factory import vehicle_config, vehicle_model
from sim_bridge.vehicle.host import SimHost
from sim_bridge.vehicle.links import LinkGroup
from sim_bridge.vehicle.udp import MavUdpEndpoint
from sim_bridge.vehicle.vehicle import Vehicle
from sim_bridge.vehicle.x8 import X8Design
from tests.conftest import REPO_ROOT, ProcessGroup

SCENARIO = REPO_ROOT / "scenarios" / "thesis_static.toml"
HOME_NED_M = (-60.0, -60.0, 0.0)
COMPANION_READY_S = 90.0


def loop_waypoints(count: int = 20, laps: int = 1) -> list[TimedWaypoint]:
    """``count`` waypoints on ``laps`` loops of 900 m radius round the start, timed at 18..20 m/s,
    a 15 s hold at every seventh waypoint."""
    out, t_s, here = [], 5.0, HOME_NED_M
    for k in range(count):
        angle = 2.0 * math.pi * laps * k / count
        pos = (900.0 * math.cos(angle) - 60.0, 900.0 * math.sin(angle) - 60.0, -100.0 - 5.0 * (k % 4))
        speed = 18.0 + (k * 3 // count)
        t_s += math.dist(here, pos) / speed
        hold = 15.0 if k % 7 == 6 else 0.0
        out.append(TimedWaypoint(pos_ned_m=pos, arrival_s=round(t_s, 1), hold_s=hold, speed_m_s=speed))
        t_s += hold
        here = pos
    return out


class RecordingPort:
    """The ground endpoint, with a log of what went out and came in.

    ``log`` entries: ``("out", wall_s, (message, wire_bytes))`` or ``("in", wall_s, message)``.
    """

    def __init__(self, endpoint: MavEndpoint) -> None:
        self.endpoint = endpoint
        self.dialect = endpoint.dialect
        self.mav = endpoint.mav
        self.log: list[tuple[str, float, Any]] = []

    def send(self, msg: Any) -> bytes:
        wire = self.endpoint.send(msg)
        self.log.append(("out", time.monotonic(), (msg, len(wire))))
        return wire

    def recv(self, timeout_s: float) -> Any | None:
        msg = self.endpoint.recv(timeout_s)
        if msg is not None:
            self.log.append(("in", time.monotonic(), msg))
        return msg


@dataclass
class Rig:
    """What a running rig offers: the vehicle (to read its mission), the link, the ground port."""

    vehicle: Vehicle
    ltp: LocalTangentPlane
    link: LinkEmulatorProcess
    port: RecordingPort

    def link_params(self) -> dict[str, Any]:
        """The uplink direction's parameters in force (rate, overhead, delay, jitter, MTU)."""
        params: dict[str, Any] = self.link.control.stats()["params"]["up"]
        return params

    def uplink(self, **settings: Any) -> CompactPlanUplink:
        """A sender paced to the link's rate, its timers seeded with the link's nominal round trip."""
        up = self.link_params()
        one_way_s = float(up["delay_s"]) + float(up["jitter_s"])
        rto = RtoSettings(initial_rtt_s=2.0 * one_way_s + 2.0, floor_s=1.0, max_s=60.0)
        options: dict[str, Any] = {"rto": rto, "install_timeout_s": 5.0, "link_rate_bps": up["rate_bps"],
                                   "frame_overhead_bytes": up["overhead_bytes"], **settings}
        return CompactPlanUplink(self.port, target_system=1, settings=CompactUplinkSettings(**options))

    def link_counts(self) -> tuple[int, int]:
        """(frames into the uplink, frames the link dropped in either direction) so far."""
        stats = self.link.control.stats()
        return stats["up"]["packets_in"], stats["up"]["dropped_total"] + stats["down"]["dropped_total"]


def _wait_ready(log_path: Path, proc: subprocess.Popen[bytes], timeout_s: float) -> None:
    """Wait for the daemon's ``ready`` JSON line; fail with its log if it exits or takes too long."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        text = log_path.read_text(errors="replace") if log_path.exists() else ""
        events = [json.loads(line) for line in text.splitlines() if line.startswith("{")]
        if any(event.get("event") == "ready" for event in events):
            return
        if proc.poll() is not None:
            raise AssertionError(f"ampe-companion exited with {proc.returncode}: {text[-2000:]}")
        with contextlib.suppress(subprocess.TimeoutExpired):  # still starting
            proc.wait(timeout=min(0.2, max(0.0, deadline - time.monotonic())))  # early only if it dies
    raise AssertionError(f"ampe-companion not ready after {timeout_s} s: {log_path.read_text()[-2000:]}")


@contextmanager
def compact_rig(tmp: Path, *, propagation_s: tuple[float, float] | None, loss_01: float,
                seed: int = 11) -> Iterator[Rig]:
    """Start the rig in ``tmp``; ``propagation_s`` = (delay, jitter) replaces the profile's
    (``None`` keeps it), ``loss_01`` its loss (independent, both directions). Rate, overhead,
    frame limits and queue stay the profile's. Everything is stopped on exit."""
    scenario = load_scenario(SCENARIO)
    config = vehicle_config(scenario, "uav1", sysid=1)
    gcs_ep, companion_ep = MavUdpEndpoint(sysid=1, compid=1), MavUdpEndpoint(sysid=1, compid=1)
    vehicle = Vehicle(config, ltp=scenario.ltp, link=LinkGroup([gcs_ep, companion_ep]),
                      link_now_s=time.monotonic, model=vehicle_model(config, X8Design.build()))
    host = SimHost([vehicle], dt_s=0.02, real_time_factor=1.0)
    key = tmp / "ground.key"
    generate_key_file(key)
    ground_port = free_udp_port()
    processes = ProcessGroup()
    host.start()
    link: LinkEmulatorProcess | None = None
    endpoint: MavEndpoint | None = None
    try:
        log_path = tmp / "companion.log"
        proc = processes.start(
            ["python", "-m", "companion.cli", "run", "--scenario", str(SCENARIO), "--uav", "uav1",
             "--autopilot", f"udp:127.0.0.1:{companion_ep.port}",
             "--ground", f"udpin:127.0.0.1:{ground_port}",
             "--ground-signing-key", str(key), "--state-dir", str(tmp / "state"),
             "--codegen-cache-dir", str(tmp / "casadi")],
            log_path=log_path)
        link = spawn_link_emulator(vehicle=("127.0.0.1", ground_port), profile="iridium_sbd", seed=seed)
        if propagation_s is not None:
            link.control.degrade(delay_s=propagation_s[0], jitter_s=propagation_s[1])
        link.control.degrade(loss_01=loss_01)
        endpoint = open_udp_endpoint(
            connect=("127.0.0.1", link.ground_port), system_id=255, component_id=190,
            signing=SigningConfig(key_path=key, link_id=1, timestamp_path=tmp / "ground.sigts"))
        _wait_ready(log_path, proc, COMPANION_READY_S)
        yield Rig(vehicle=vehicle, ltp=scenario.ltp, link=link, port=RecordingPort(endpoint))
    finally:
        if endpoint is not None:
            endpoint.close()
        if link is not None:
            link.stop()
        processes.stop_all()
        host.stop()
        gcs_ep.close()
        companion_ep.close()
