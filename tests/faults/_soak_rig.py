"""The soak: ``ampe-sim`` and a ground station flying a scenario for hours of lock-step mission time,
with every process's memory and handles sampled.

Processes: this one hosts the zenoh router and the :class:`~protocol.clock.LockstepClockMaster`
(``step_s`` = the simulator's 20 ms step, as fast as the participants allow); ``ampe-sim run
--lockstep sim --fast`` hosts the UAVs and the world (nodes, radio); the soak station
(:mod:`tests.faults._soak_station`) runs the common agent (telemetry, planner replanning every
``replan_period_s``, uplinks, base radio and ledger) on the same clock over MAVLink UDP.

The scenario is a copy of the given one that runs for ``until_s`` with batteries that do not run
out (an empty battery ends a flight, not a leak hunt) and the chosen planner method.

Every ``sample_period_s`` wall seconds each process's resident memory (RSS), open file
descriptors, sockets and threads are read with psutil. :func:`growth` compares the samples
after ``warmup_s`` of mission time with the first sample at or after it: a leak grows with the
number of replans, uploads and radio frames, so it shows as growth over the run.

:func:`rss_bound_mb` is the growth a process may show: :data:`RSS_SLACK_MB` for allocator pools
and arenas filling (the 5-minute runs here grow by less than 0.2 MB), plus, for the station, what
it keeps by design for the run's summary and plots: its flown-track history (one point per
position report, :data:`TRACK_POINT_BYTES` each) and the records of every replan and upload
(:data:`REPLAN_RECORDS_BYTES` per replan). A leak hides at first in the memory the allocator
already holds (3-4 MB in the station here), then shows one for one.
"""

from __future__ import annotations

import json
import re
import selectors
import subprocess
import sys
import threading
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import psutil

from ground_station.run.ports import HeldUdpBlocks, free_tcp_port
from protocol.bus import ZenohBus, ZenohSettings
from protocol.clock import LockstepClockMaster, LockstepSettings
from protocol.scenario import load_scenario

REPO = Path(__file__).resolve().parents[2]
SIM_PROGRAM = str(Path(sys.executable).parent / "ampe-sim")
SIM_STEP_S = 0.02
READY_TIMEOUT_S = 60.0
BATTERY_J = 1.0e12  # no flight ends for want of energy
PORT_STRIDE = 10  # ampe-sim: vehicle k listens on --gcs-port + 10 k and --companion-port + 10 k


RSS_SLACK_MB = 2.0
TRACK_POINT_BYTES = 320  # one TrackPoint: 296 B measured with tracemalloc, and its list slot
REPLAN_RECORDS_BYTES = 16 * 1024
"""Per replan: in a two-hour soak the station's RSS grew by 12 KB per replan beyond its track
history (the replan record, its upload records, adopted plans); a third more for margin."""


@dataclass(frozen=True, kw_only=True)
class Sample:
    """One reading of one process."""

    process: str
    wall_s: float  # since the clock started
    mission_s: float  # the lock-step clock's time when read
    rss_bytes: int
    fds: int
    sockets: int
    threads: int


@dataclass(frozen=True, kw_only=True)
class Growth:
    """Change of one process's readings from the first sample after warm-up to the end."""

    process: str
    samples: int
    rss_at_warmup_mb: float
    rss_max_growth_mb: float  # largest RSS after warm-up minus RSS at warm-up
    rss_final_growth_mb: float
    fds_at_warmup: int
    fds_max_growth: int
    sockets_at_warmup: int
    sockets_max_growth: int
    threads_at_warmup: int
    threads_max_growth: int


@dataclass(frozen=True, kw_only=True)
class SoakResult:
    until_s: float
    mission_s: float
    wall_s: float
    clock_reason: str
    dropped: tuple[str, ...]
    station: dict[str, Any]
    samples: tuple[Sample, ...]

    def to_json(self) -> dict[str, Any]:
        return {**{k: v for k, v in asdict(self).items() if k != "samples"},
                "samples": [asdict(s) for s in self.samples]}


def soak_scenario(source: Path, dest: Path, *, until_s: float, planner_method: str) -> Path:
    """Write the soak's copy of ``source`` (see the module docstring) to ``dest``."""
    text = source.read_text()
    replacements = (
        (r"(?m)^duration_s\s*=\s*[0-9.eE+]+", f"duration_s = {until_s + 60.0}"),
        (r"(?m)^battery_propulsion_j\s*=\s*[0-9.eE+]+", f"battery_propulsion_j = {BATTERY_J}"),
        (r"(?m)^battery_transceiver_j\s*=\s*[0-9.eE+]+", f"battery_transceiver_j = {BATTERY_J}"),
        (r'(?m)^method\s*=\s*"\w+"', f'method = "{planner_method}"'),
    )
    for pattern, value in replacements:
        text, count = re.subn(pattern, value, text)
        if count == 0:
            raise ValueError(f"{source}: no line matches {pattern!r}")
    dest.write_text(text)
    load_scenario(dest)  # refuse a copy that no longer loads
    return dest


def _ready_event(proc: subprocess.Popen[str], log: Path) -> dict[str, Any]:
    """The ``{"event": "ready"}`` line a program prints on stdout when it is up."""
    assert proc.stdout is not None
    deadline = time.monotonic() + READY_TIMEOUT_S
    with selectors.DefaultSelector() as sel:
        sel.register(proc.stdout, selectors.EVENT_READ)
        while (remaining := deadline - time.monotonic()) > 0 and sel.select(remaining):
            line = proc.stdout.readline()
            if not line:
                break
            if line.startswith("{") and json.loads(line).get("event") == "ready":
                return dict(json.loads(line))
    raise RuntimeError(f"{log.stem} not ready: {log.read_text(errors='replace')[-2000:]}")


def _sample(name: str, proc: psutil.Process, wall0: float, mission_s: float) -> Sample:
    with proc.oneshot():
        return Sample(process=name, wall_s=round(time.monotonic() - wall0, 3), mission_s=mission_s,
                      rss_bytes=proc.memory_info().rss, fds=proc.num_fds(),
                      sockets=len(proc.net_connections(kind="all")), threads=proc.num_threads())


def run_soak(scenario: Path, work: Path, *, until_s: float, planner_method: str = "fast",
             sample_period_s: float = 1.0, timeout_s: float = 3600.0,
             inject_leak: bool = False) -> SoakResult:
    """Run the soak (module docstring) in directory ``work``; every process is stopped on return.
    ``inject_leak``: the station keeps every telemetry message (see :mod:`tests.faults._soak_station`)."""
    work.mkdir(parents=True, exist_ok=True)
    soak_path = soak_scenario(scenario, work / "soak.toml", until_s=until_s, planner_method=planner_method)
    uav_ids = [u.id for u in load_scenario(soak_path).uavs]
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    bus = ZenohBus.open(ZenohSettings(mode="router", listen_endpoints=(endpoint,)))
    master = LockstepClockMaster(bus, LockstepSettings(
        step_s=SIM_STEP_S, until_s=until_s, expected_participants=("sim", "station"),
        participant_timeout_s=30.0, start_timeout_s=READY_TIMEOUT_S))
    procs: dict[str, subprocess.Popen[str]] = {}
    logs = {name: (work / f"{name}.log").open("w") for name in ("sim", "station")}
    vehicle_ports = HeldUdpBlocks(2, len(uav_ids), PORT_STRIDE)
    gcs_port, companion_port = vehicle_ports.bases
    try:
        # The clock first: the simulator and the station wait in their join until it releases both.
        master.start()
        vehicle_ports.release()
        procs["sim"] = subprocess.Popen(
            [SIM_PROGRAM, "run", str(soak_path), *[a for u in uav_ids for a in ("--uav", u)],
             "--sysid-base", "1", "--gcs-port", str(gcs_port), "--companion-port", str(companion_port),
             "--fast", "--lockstep", "sim", "--zenoh-connect", endpoint],
            cwd=REPO, stdout=subprocess.PIPE, stderr=logs["sim"], text=True, start_new_session=True)
        # The station only once the simulator has bound its ports (it says ready before it joins
        # the clock): the station's own sockets, bound to port 0, could otherwise be given one of
        # the ports just released for the simulator.
        _ready_event(procs["sim"], work / "sim.log")
        station_out = work / "station.json"
        vehicles = [f"{u}:{1 + k}:{gcs_port + PORT_STRIDE * k}" for k, u in enumerate(uav_ids)]
        procs["station"] = subprocess.Popen(
            [sys.executable, "-m", "tests.faults._soak_station", str(soak_path), "--zenoh", endpoint,
             "--ledger", str(work / "ledger.jsonl"), "--out", str(station_out),
             *[a for v in vehicles for a in ("--vehicle", v)], *(["--inject-leak"] if inject_leak else [])],
            cwd=REPO, stdout=subprocess.DEVNULL, stderr=logs["station"], text=True,
            start_new_session=True)
        watched = {name: psutil.Process(p.pid) for name, p in procs.items()}
        samples: list[Sample] = []
        wall0 = time.monotonic()
        done = threading.Event()

        def wait_for_the_clock() -> None:
            try:
                master.join(timeout_s)
            finally:
                done.set()

        threading.Thread(target=wait_for_the_clock, daemon=True).start()
        while not done.wait(sample_period_s):
            if time.monotonic() - wall0 > timeout_s:
                raise RuntimeError(f"soak still running after {timeout_s} s wall at t={master.now_s():.0f} s")
            mission_s = master.now_s()
            samples.extend(_sample(name, p, wall0, mission_s) for name, p in watched.items())
        summary = master.join(0.0)
        for name, proc in procs.items():
            if proc.wait(timeout=60.0) != 0:
                log = (work / f"{name}.log").read_text(errors="replace")[-2000:]
                raise RuntimeError(f"{name} exited with {proc.returncode}: {log}")
        dropped = tuple(d.participant_id for d in summary.dropped)
        return SoakResult(until_s=until_s, mission_s=summary.t_s, wall_s=round(summary.wall_s, 3),
                          clock_reason=summary.reason, dropped=dropped,
                          station=json.loads(station_out.read_text()), samples=tuple(samples))
    finally:
        vehicle_ports.release()
        for proc in procs.values():
            if proc.poll() is None:
                proc.kill()
                proc.wait(timeout=10.0)
        master.close()
        bus.close()
        for file in logs.values():
            file.close()


def growth(samples: tuple[Sample, ...], *, warmup_s: float) -> dict[str, Growth]:
    """Per process, how its readings moved after ``warmup_s`` of mission time (see the module docstring)."""
    out: dict[str, Growth] = {}
    for name in dict.fromkeys(s.process for s in samples):
        after = [s for s in samples if s.process == name and s.mission_s >= warmup_s]
        if len(after) < 2:
            raise ValueError(f"{name}: {len(after)} samples after the {warmup_s} s warm-up; run longer")
        first = after[0]
        out[name] = Growth(
            process=name, samples=len(after),
            rss_at_warmup_mb=round(first.rss_bytes / 2**20, 2),
            rss_max_growth_mb=round(max(s.rss_bytes - first.rss_bytes for s in after) / 2**20, 2),
            rss_final_growth_mb=round((after[-1].rss_bytes - first.rss_bytes) / 2**20, 2),
            fds_at_warmup=first.fds, fds_max_growth=max(s.fds - first.fds for s in after),
            sockets_at_warmup=first.sockets, sockets_max_growth=max(s.sockets - first.sockets for s in after),
            threads_at_warmup=first.threads, threads_max_growth=max(s.threads - first.threads for s in after),
        )
    return out


def rss_bound_mb(result: SoakResult, process: str, *, warmup_s: float) -> float:
    """How much ``process``'s RSS may grow after ``warmup_s`` (see the module docstring). The track
    points and replans after the warm-up are counted pro rata of mission time: position reports
    and replans come at a steady rate."""
    if process != "station":
        return RSS_SLACK_MB
    after = max(0.0, result.mission_s - warmup_s) / result.mission_s
    points = sum(result.station["track_points"].values())
    kept_bytes = TRACK_POINT_BYTES * points + REPLAN_RECORDS_BYTES * result.station["replans"]
    return RSS_SLACK_MB + kept_bytes * after / 2**20
