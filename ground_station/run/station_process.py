"""The ground station in its own OS process: ``python -m ground_station.run.station_process --config FILE``.

``ampe fly --kill-station-at S`` runs the station this way until the fault, so that the crash
is a real one: ``SIGKILL`` to the process, nothing flushed or closed on the way down (the
ledger, the plans and ``station/state.json`` are on disk only because they are forced there
as they change, see :mod:`ground_station.ledger` and :mod:`ground_station.run.station_state`).
The station started again afterwards (``Station.open(recover=True)``) finds only the run
folder and the vehicles.

The config file (JSON, :class:`StationProcessConfig`) says where the station connects and how
its agent runs. The process opens a fresh :class:`~ground_station.run.station.Station` (mission
time aligned to the vehicles' latest fix, or, with ``lockstep``, the run's lock-step clock
joined as :data:`STATION_PARTICIPANT`), prints one JSON line ``{"event": "ready", "clock":
{"real_time_factor", "t0_s", "epoch_s"}, "next_tick_s"}`` on stdout (the parent rebuilds the
same mission clock from it: the monotonic clock is the machine's; no ``clock`` on the lock-step
clock), then ticks the agent until ``until_s`` of mission time, SIGTERM or the lock-step clock's
stop, closes the station and prints ``{"event": "stopped"}``.
A bad config file is one line on stderr naming the file, field and reason, exit code 2.
"""

from __future__ import annotations

import argparse
import json
import logging
import signal
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from types import FrameType

from pydantic import TypeAdapter, ValidationError

from ground_station.agent.common import CommonAgentSettings
from ground_station.run.clock import LockstepMissionClock, ScaledWallClock
from ground_station.run.station import Station, StationError, StationWiring
from protocol.bus import ZenohBus, ZenohSettings
from protocol.clock import ClockStopped, LockstepClockParticipant
from protocol.errors import InputError
from protocol.scenario import load_scenario

MODULE = "ground_station.run.station_process"
STATION_PARTICIPANT = "station"  # its id on the run's lock-step clock (ampe fly's)
JOIN_TIMEOUT_S = 60.0


@dataclass(frozen=True, kw_only=True)
class StationProcessConfig:
    """Everything the station process needs (see the module docstring)."""

    scenario_path: Path
    run_dir: Path
    wiring: StationWiring
    settings: CommonAgentSettings
    real_time_factor: float
    first_fix_timeout_s: float
    until_s: float
    lockstep: bool = False  # join the run's lock-step clock as its station participant


_CONFIG_ADAPTER: TypeAdapter[StationProcessConfig] = TypeAdapter(StationProcessConfig)


def write_config(path: Path, config: StationProcessConfig) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(_CONFIG_ADAPTER.dump_json(config, indent=1))


def read_config(path: Path) -> StationProcessConfig:
    """The config in ``path``; :class:`InputError` naming the file, field and reason if it does not read."""
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise InputError(str(path), "", f"cannot read: {exc.strerror}") from None
    try:
        return _CONFIG_ADAPTER.validate_json(data)
    except ValidationError as exc:
        first = exc.errors()[0]
        where = ".".join(str(p) for p in first["loc"]) or "(file)"
        raise InputError(str(path), where, first["msg"]) from None


def run(config: StationProcessConfig) -> None:
    """Open the station, announce its clock, tick until ``until_s`` or SIGTERM, close it."""
    scenario = load_scenario(config.scenario_path)
    clock_bus: ZenohBus | None = None
    given: LockstepMissionClock | None = None
    if config.lockstep:
        clock_bus = ZenohBus.open(
            ZenohSettings(mode="client", connect_endpoints=(config.wiring.zenoh_endpoint,))
        )
        given = LockstepMissionClock(
            LockstepClockParticipant(clock_bus, STATION_PARTICIPANT, join_timeout_s=JOIN_TIMEOUT_S),
            config.real_time_factor,
        )
    station, clock = Station.open(
        scenario,
        config.wiring,
        config.run_dir,
        settings=config.settings,
        first_fix_timeout_s=config.first_fix_timeout_s,
        clock=given,
        real_time_factor=config.real_time_factor,
    )
    stopping = False

    def on_sigterm(_signum: int, _frame: FrameType | None) -> None:
        nonlocal stopping
        stopping = True
        clock.interrupt()

    signal.signal(signal.SIGTERM, on_sigterm)
    ready: dict[str, object] = {"event": "ready", "next_tick_s": station.agent.next_tick_s}
    if isinstance(clock, ScaledWallClock):
        ready["clock"] = {
            "real_time_factor": clock.real_time_factor, "t0_s": clock.t0_s, "epoch_s": clock.epoch_s
        }
    print(json.dumps(ready), flush=True)
    try:
        while not stopping and (t_s := station.agent.next_tick_s) <= config.until_s:
            try:
                clock.sleep_until(t_s)
            except ClockStopped:
                break
            if not stopping:
                station.step()
    finally:
        station.close()
        if given is not None:
            given.close()
        if clock_bus is not None:
            clock_bus.close()
    print(json.dumps({"event": "stopped", "t_s": clock.now_s()}), flush=True)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog=f"python -m {MODULE}", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--config", type=Path, required=True, help="the station's JSON config file")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, stream=sys.stderr,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    try:
        run(read_config(args.config))
    except InputError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    except StationError as err:
        print(f"error: {err}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
