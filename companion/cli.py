"""``ampe-companion``: the onboard companion daemon of one UAV.

``ampe-companion run --scenario FILE --uav ID [--autopilot udp:127.0.0.1:PORT]
[--ground udpin:127.0.0.1:PORT] [--zenoh tcp/127.0.0.1:7447] [--state-dir DIR]
[--clock wall|lockstep] [--config FILE.toml] ...`` runs the UAV agent until SIGTERM / SIGINT
(or ``--duration-s``): it takes the timed plan from the ground station, flies it with the
NMPC through the autopilot in GUIDED, and hands the vehicle back to its mission in AUTO
when the NMPC fails, the plan ends or the daemon stops. Every flag can also come from an
``AMPE_<FIELD>`` environment variable or the ``--config`` TOML file (flags win, then the
environment, then the file). Bad input is reported on one line naming the file, field or
flag and the reason; the exit code is then 2.

Once built (links open, clock aligned with the autopilot, NMPC ready) it prints one JSON line
``{"event": "ready", "uav": ..., "system_id": ..., "t_s": ...}`` on stdout (on the lock-step
clock: before it joins the clock, without ``t_s``), and
``{"event": "stopped", ...}`` when it ends, as the other AMPE programs do, so a supervisor
(``ampe fly``) can wait for it; logs go to stderr.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
from collections.abc import Sequence
from pathlib import Path
from types import FrameType
from typing import Any

from companion.daemon.settings import CompanionSettings, load_settings
from protocol.errors import InputError


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="ampe-companion", description="AMPE onboard companion daemon.")
    sub = parser.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="run the UAV agent", description=__doc__,
                         formatter_class=argparse.RawDescriptionHelpFormatter)
    run.add_argument("--config", type=Path, help="settings TOML file (keys are the flag names with _)")
    # One flag per settings field, help from the field's description; values stay text here
    # and are validated (and converted) by the settings model, which names the flag on error.
    for name, field in CompanionSettings.model_fields.items():
        default = "" if field.is_required() or field.default is None else f" (default: {field.default})"
        run.add_argument("--" + name.replace("_", "-"), dest=name, default=None, metavar=name.upper(),
                         help=f"{field.description or name}{default}")
    return parser


def run(args: argparse.Namespace) -> int:
    """The ``run`` command."""
    from companion.daemon.app import StartupError, build_daemon  # the NMPC's imports: after --help

    flags: dict[str, Any] = {name: getattr(args, name) for name in CompanionSettings.model_fields}
    settings = load_settings(flags, args.config)

    def ready(**fields: Any) -> None:
        _event("ready", uav=settings.uav, system_id=settings.system_id, **fields)

    lockstep = settings.clock == "lockstep"
    try:
        # On the lock-step clock, ready comes before the join (see build_daemon).
        daemon = build_daemon(settings, before_join=ready if lockstep else None)
    except StartupError as exc:
        print(f"ampe-companion: {exc}", file=sys.stderr)
        return 1

    def on_signal(_signum: int, _frame: FrameType | None) -> None:
        daemon.stop_event.set()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    if not lockstep:
        ready(t_s=daemon.clock.now_s())
    try:
        daemon.run()
    finally:
        daemon.close()
        plan = daemon.planner.plan
        _event("stopped", uav=settings.uav, plan_id=None if plan is None else plan.plan_id)
    return 0


def _event(name: str, **fields: Any) -> None:
    """One JSON event line on stdout (flushed: the reader waits on it)."""
    print(json.dumps({"event": name, **fields}), flush=True)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``ampe-companion``."""
    args = _parser().parse_args(argv)
    try:
        return run(args)
    except (InputError, OSError) as error:
        print(f"ampe-companion: {error}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
