"""``ampe-link``: run the link emulator for one UAV link as its own process.

On start it prints one JSON line ``{"event": "ready", "ground_port": ..., "vehicle_side_port":
..., "control_port": ..., ...}`` to stdout, so a caller that asked for port 0 learns the
ports. SIGTERM or SIGINT stops it; the final statistics are written to ``--stats-out``
(if given) and printed as a last JSON line ``{"event": "stopped", "stats": ...}``.

``--lockstep ID --zenoh-connect ENDPOINT``: after saying ready, the relay joins the lock-step
clock of that zenoh bus as participant ``ID`` and relays on it (delays and rates in the clock's
seconds, :meth:`~sim_bridge.link.relay.LinkRelay.serve_stepped`), until the clock stops.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
from pathlib import Path
from types import FrameType
from typing import Any

from protocol.bus import BusError, ZenohBus, ZenohSettings
from protocol.clock import ClockError, LockstepClockParticipant
from protocol.errors import InputError
from sim_bridge.link.params import PROFILE_NAMES
from sim_bridge.link.relay import LinkRelay
from sim_bridge.link.settings import load_link_settings, source_of


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="ampe-link",
        description="Emulated radio link (UDP relay) between a ground station and one vehicle. "
        "Settings: flags > AMPE_LINK_* variables > --config TOML > defaults.",
    )
    parser.add_argument(
        "--config", type=Path, help="TOML settings file (keys as the flags, plus [up]/[down])"
    )
    parser.add_argument("--profile", help=f"link profile: {', '.join(PROFILE_NAMES)} (default rfd900)")
    parser.add_argument("--seed", type=int, help="random seed (same seed + input = same drops; default 0)")
    parser.add_argument("--host", help="address the relay's sockets bind to (default 127.0.0.1)")
    parser.add_argument(
        "--ground-port", type=int, help="port the ground station sends to (default: any free)"
    )
    parser.add_argument(
        "--ground-peer", help="HOST:PORT of the ground station (default: reply to the last sender)"
    )
    parser.add_argument("--vehicle", help="HOST:PORT the vehicle listens on (default: last sender)")
    parser.add_argument("--vehicle-port", type=int, help="port of the relay's vehicle-side socket")
    parser.add_argument("--control-port", type=int, help="port of the JSON control socket")
    parser.add_argument("--stats-out", type=Path, help="write the final statistics here as JSON")
    parser.add_argument("--lockstep", metavar="ID", help="relay on the lock-step clock as this participant")
    parser.add_argument("--zenoh-connect", metavar="ENDPOINT", help="the zenoh router of --lockstep's clock")
    parser.add_argument("--step-s", type=float, default=0.02,
                        help="--lockstep: the longest the relay sleeps, clock seconds (default 0.02)")
    for flag, meaning in (
        ("--loss-01", "independent loss probability, both directions"),
        ("--delay-s", "propagation delay, both directions"),
        ("--jitter-s", "delay jitter (uniform, added), both directions"),
        ("--rate-bps", "bandwidth, both directions"),
        ("--duplicate-01", "duplication probability, both directions"),
    ):
        parser.add_argument(flag, type=float, help=f"override the profile: {meaning}")
    return parser


def _emit(event: dict[str, Any]) -> None:
    sys.stdout.write(json.dumps(event) + "\n")
    sys.stdout.flush()


def main(argv: list[str] | None = None) -> int:
    """Run the relay until SIGTERM/SIGINT; exit code 0, or 2 on bad settings."""
    args = vars(_parser().parse_args(argv))
    config = args.pop("config")
    lockstep, endpoint, step_s = args.pop("lockstep"), args.pop("zenoh_connect"), args.pop("step_s")
    if (lockstep is None) != (endpoint is None) or not step_s > 0:
        print("ampe-link: --lockstep and --zenoh-connect go together, and --step-s must be > 0",
              file=sys.stderr)
        return 2
    try:
        settings = load_link_settings(args, config)

        def source(name: str) -> str:
            return source_of(name, args, config)

        link_profile = settings.link_profile(source)
        relay = LinkRelay(link_profile=link_profile, addresses=settings.addresses(source), seed=settings.seed)
    except InputError as error:
        print(f"ampe-link: {error}", file=sys.stderr)
        return 2
    except OSError as error:
        print(f"ampe-link: cannot bind the relay sockets on {settings.host}: {error}", file=sys.stderr)
        return 2

    def on_signal(_signum: int, _frame: FrameType | None) -> None:
        relay.request_stop()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    _emit(
        {
            "event": "ready",
            "profile": link_profile.name,
            "ground_port": relay.ground_port,
            "vehicle_side_port": relay.vehicle_side_port,
            "control_port": relay.control_port,
        }
    )
    try:
        if lockstep is None:
            relay.serve()
        else:
            _serve_on_the_clock(relay, lockstep, endpoint, step_s)
    except (BusError, ClockError) as error:  # no bus, or no master to join
        print(f"ampe-link: {error}", file=sys.stderr)
        return 1
    finally:
        stats = relay.stats()
        relay.stop()
        if settings.stats_out is not None:
            settings.stats_out.write_text(json.dumps(stats, indent=2) + "\n")
        _emit({"event": "stopped", "stats": stats})
    return 0


def _serve_on_the_clock(relay: LinkRelay, participant_id: str, endpoint: str, step_s: float) -> None:
    bus = ZenohBus.open(ZenohSettings(mode="client", connect_endpoints=(endpoint,)))
    try:
        clock = LockstepClockParticipant(bus, participant_id)
        try:
            relay.serve_stepped(clock, step_s)
        finally:
            clock.close()
    finally:
        bus.close()


if __name__ == "__main__":
    raise SystemExit(main())
