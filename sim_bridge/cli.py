"""``ampe-sim``: host emulated X-8 autopilots (MAVLink on UDP 127.0.0.1) for a scenario.

``ampe-sim run SCENARIO --uav uav1 [--uav uav2 ...]`` steps every named UAV of the scenario on
one simulated clock. Vehicle *k* (0-based, in ``--uav`` order) has MAVLink system id
``--sysid-base + k`` and two UDP links bound on 127.0.0.1: the ground-station port
``--gcs-port + 10 k`` (default 14600 + 10 k, clear of a ground station listening on 14550) and
the companion port ``--companion-port + 10 k`` (default 14605 + 10 k); port 0 = any free port.

Ground stations connect with ``udpout:127.0.0.1:<port>`` (MAVProxy ``--master``, MAVSDK
``udpout://``); the vehicle answers whoever talks to it and routes between its two links as
ArduPilot does (:mod:`sim_bridge.vehicle.routing`): what the ground station sends the companion
(component 191) and what the companion sends the ground station pass through. ``--gcs-out-port`` and
``--companion-out-port`` also send each link to a peer that listens (``udpin``).
``--signing-key`` makes the ground-station port a signed MAVLink 2 link (every frame signed,
unsigned frames refused; it answers the last station whose signed frame it accepted).

``--speed`` is the real-time factor, ``--fast`` runs as fast as the machine can. With
``--zenoh-listen``/``--zenoh-connect`` the world runs too (sensor nodes on
``ampe/world/nodes/<id>``, each node's radio station handing its data over to a UAV that polls
it, the short-range radio on ``ampe/radio/<id>/tx`` -> ``rx``);
``--lockstep ID`` then steps on the bus's shared lock-step clock.

On start it prints one JSON line ``{"event": "ready", "vehicles": [{"uav": ..., "sysid": ...,
"gcs_port": ..., "companion_port": ...}]}`` to stdout; at the end (``--duration-s``, the
scenario's duration by default, SIGTERM/SIGINT, or the lock-step clock stopping)
``{"event": "stopped", "t_s": ..., "clock": ...}``. Bad input (scenario file, flags) is reported
on one line naming the file or flag; exit code 2.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from types import FrameType

from protocol.bus import BusError, ZenohBus, ZenohSettings
from protocol.clock import ClockError, LockstepClockParticipant
from protocol.errors import InputError
from protocol.mavlink import SigningConfig, open_udp_endpoint
from protocol.scenario import load_scenario
from sim_bridge.vehicle.factory import scenario_turbulence, vehicle_config, vehicle_model
from sim_bridge.vehicle.host import SimHost
from sim_bridge.vehicle.links import LinkGroup, SignedLink
from sim_bridge.vehicle.params import VEHICLE_PARAMS, ParamError
from sim_bridge.vehicle.udp import HOST, MavUdpEndpoint
from sim_bridge.vehicle.vehicle import Vehicle
from sim_bridge.vehicle.x8 import X8Design
from sim_bridge.world.world import World

PORT_STRIDE = 10  # per-vehicle port offset, as ArduPilot SITL instances


class _UsageError(Exception):
    """A flag has a bad value; the message names the flag and the reason."""


def _param(text: str) -> tuple[str, float]:
    name, sep, value = text.partition("=")
    known = {p.name for p in VEHICLE_PARAMS}
    if not sep or name not in known:
        raise _UsageError(f"--param: {text!r} is not NAME=VALUE with NAME one of {', '.join(sorted(known))}")
    try:
        return name, float(value)
    except ValueError:
        raise _UsageError(f"--param: {name}: {value!r} is not a number") from None


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="ampe-sim", description="Emulated MAVLink X-8 autopilots for a scenario."
    )
    sub = parser.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="host vehicles of a scenario")
    run.add_argument("scenario", type=Path, help="scenario TOML file")
    run.add_argument("--uav", action="append", required=True, help="scenario UAV id to host (repeatable)")
    run.add_argument(
        "--gcs-port", type=int, default=14600, help="ground-station UDP port of the first vehicle"
    )
    run.add_argument(
        "--companion-port", type=int, default=14605, help="companion UDP port of the first vehicle"
    )
    run.add_argument(
        "--gcs-out-port",
        type=int,
        default=0,
        help="also send the ground-station link to 127.0.0.1:PORT + 10 k (a GCS listening, udpin)",
    )
    run.add_argument(
        "--companion-out-port",
        type=int,
        default=0,
        help="also send the companion link to 127.0.0.1:PORT + 10 k (a companion listening, udpin)",
    )
    run.add_argument("--sysid-base", type=int, default=1, help="MAVLink system id of the first vehicle")
    run.add_argument("--speed", type=float, default=1.0, help="real-time factor (1 = real time)")
    run.add_argument("--fast", action="store_true", help="as fast as possible (overrides --speed)")
    run.add_argument("--dt-s", type=float, default=0.02, help="simulation step, s")
    run.add_argument("--duration-s", type=float, help="simulated seconds to run (default: the scenario's)")
    run.add_argument("--param-dir", type=Path, help="directory where each vehicle's parameters persist")
    run.add_argument("--param", action="append", default=[], help="NAME=VALUE start value (repeatable)")
    run.add_argument(
        "--signing-key",
        type=Path,
        help="MAVLink 2 signing key file: the ground-station port signs and requires signatures",
    )
    run.add_argument(
        "--signing-link-id", type=int, default=1, help="signing link id of the ground-station port"
    )
    run.add_argument(
        "--zenoh-listen",
        action="append",
        default=[],
        help="zenoh endpoint to listen on, e.g. tcp/127.0.0.1:7447 (repeatable); enables the world",
    )
    run.add_argument(
        "--zenoh-connect",
        action="append",
        default=[],
        help="zenoh endpoint to connect to (repeatable); enables the world",
    )
    run.add_argument(
        "--lockstep",
        metavar="PARTICIPANT_ID",
        help="step on the shared lock-step clock of the zenoh bus as this participant",
    )
    return parser


def _check(args: argparse.Namespace) -> None:
    if len(set(args.uav)) != len(args.uav):
        raise _UsageError("--uav: each UAV may be named once")
    if not 1 <= args.sysid_base <= 255 - len(args.uav) + 1:
        raise _UsageError("--sysid-base: system ids must stay within 1..255")
    if args.signing_key is not None and args.gcs_out_port:
        raise _UsageError(
            "--gcs-out-port: the signed ground-station link answers its peer; give one or the other"
        )
    ports = (
        ("--gcs-port", args.gcs_port),
        ("--companion-port", args.companion_port),
        ("--gcs-out-port", args.gcs_out_port),
        ("--companion-out-port", args.companion_out_port),
    )
    for flag, port in ports:
        if port != 0 and not 1024 <= port <= 65_535 - PORT_STRIDE * len(args.uav):
            raise _UsageError(
                f"{flag}: {port} must be 0 or a port in 1024..65535 leaving room for every vehicle"
            )
    n = len(args.uav)
    gcs_ports = {args.gcs_port + PORT_STRIDE * k for k in range(n)} if args.gcs_port else set()
    companion_ports = (
        {args.companion_port + PORT_STRIDE * k for k in range(n)} if args.companion_port else set()
    )
    if gcs_ports & companion_ports:
        raise _UsageError(
            "--companion-port: the vehicles' companion ports (every 10th port from it) meet their "
            f"ground-station ports at {sorted(gcs_ports & companion_ports)}"
        )
    if args.speed <= 0.0:
        raise _UsageError("--speed: must be positive")
    if args.dt_s <= 0.0 or args.dt_s > 0.1:
        raise _UsageError("--dt-s: must be in (0, 0.1]")
    if not 0 <= args.signing_link_id <= 255:
        raise _UsageError("--signing-link-id: must be in 0..255")
    if args.lockstep and not (args.zenoh_listen or args.zenoh_connect):
        raise _UsageError("--lockstep: needs a zenoh bus (--zenoh-listen or --zenoh-connect)")


def run(args: argparse.Namespace) -> int:
    """The ``run`` command: build, announce, step until done or signalled."""
    _check(args)
    scenario = load_scenario(args.scenario)
    overrides = dict(_param(p) for p in args.param)
    design = X8Design.build()
    vehicles = []
    announce = []
    for k, uav_id in enumerate(args.uav):
        try:
            config = vehicle_config(
                scenario,
                uav_id,
                sysid=args.sysid_base + k,
                param_dir=args.param_dir,
                param_overrides=overrides,
            )
        except KeyError:
            raise _UsageError(f"--uav: {args.scenario}: no UAV {uav_id!r} in the scenario") from None
        offset = PORT_STRIDE * k
        gcs_port = args.gcs_port + offset if args.gcs_port else 0
        gcs: MavUdpEndpoint | SignedLink
        if args.signing_key is None:
            gcs = MavUdpEndpoint(
                sysid=config.sysid,
                compid=config.compid,
                listen_port=gcs_port,
                remote_ports=(args.gcs_out_port + offset,) if args.gcs_out_port else (),
            )
        else:
            signing = SigningConfig(
                key_path=args.signing_key,
                link_id=args.signing_link_id,
                timestamp_path=args.signing_key.with_name(f"{uav_id}.signing-ts"),
            )
            gcs = SignedLink(
                open_udp_endpoint(
                    listen=(HOST, gcs_port),
                    system_id=config.sysid,
                    component_id=config.compid,
                    signing=signing,
                )
            )
        companion = MavUdpEndpoint(
            sysid=config.sysid,
            compid=config.compid,
            listen_port=args.companion_port + offset if args.companion_port else 0,
            remote_ports=(args.companion_out_port + offset,) if args.companion_out_port else (),
        )
        model = vehicle_model(
            config,
            design,
            turbulence=scenario_turbulence(scenario),
            seed=scenario.scenario.seed + config.sysid,
        )
        vehicles.append(
            Vehicle(
                config,
                ltp=scenario.ltp,
                link=LinkGroup([gcs, companion]),
                link_now_s=time.monotonic,
                model=model,
            )
        )
        announce.append(
            {"uav": uav_id, "sysid": config.sysid, "gcs_port": gcs.port, "companion_port": companion.port}
        )
    bus: ZenohBus | None = None
    hooks: list[World] = []
    clock: LockstepClockParticipant | None = None
    if args.zenoh_listen or args.zenoh_connect:
        bus = ZenohBus.open(
            ZenohSettings(
                listen_endpoints=tuple(args.zenoh_listen), connect_endpoints=tuple(args.zenoh_connect)
            )
        )
        hooks.append(World(scenario, bus, vehicles, dt_s=args.dt_s))
    stop = threading.Event()

    def on_signal(_signum: int, _frame: FrameType | None) -> None:
        stop.set()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    # Ready before joining the lock-step clock: its master releases no one before every
    # participant has joined, and whoever starts this program may start the others only once
    # it knows the vehicles' ports.
    print(json.dumps({"event": "ready", "vehicles": announce}), flush=True)
    if bus is not None and args.lockstep:
        clock = LockstepClockParticipant(bus, args.lockstep)
    host = SimHost(
        vehicles, dt_s=args.dt_s, real_time_factor=None if args.fast else args.speed, hooks=hooks, clock=clock
    )
    duration_s = args.duration_s if args.duration_s is not None else scenario.scenario.duration_s
    host.run_until(duration_s, stop)
    if clock is not None:
        clock.close()  # leave: the master stops waiting for this simulator
    # Each node's custody at the end, for the run's accounting of every data message.
    node_custody = {
        station.node_id: {"message_id": station.message_id, "holding": station.holding,
                          "handed_over_to": station.stats.handed_over_to}
        for world in hooks for station in world.stations.values()
    }
    print(
        json.dumps({"event": "stopped", "t_s": round(host.t_s, 6), "clock": host.stopped_by_clock,
                    "node_custody": node_custody}),
        flush=True,
    )
    for world in hooks:
        world.close()
    if bus is not None:
        bus.close()
    for v in vehicles:
        link = v.link
        if isinstance(link, LinkGroup):
            link.close()
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``ampe-sim``."""
    args = _parser().parse_args(argv)
    try:
        return run(args)
    except (InputError, _UsageError, ParamError, BusError, ClockError, OSError) as error:
        print(f"ampe-sim: {error}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
