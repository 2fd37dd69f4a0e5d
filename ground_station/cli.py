"""``ampe``: the ground-station command line.

Every command turns bad input (scenario files, mission files, arguments) into one line
"FILE: FIELD: REASON" on stderr and exit code 2, never a traceback.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console

from protocol.errors import InputError
from protocol.scenario import load_scenario

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    help="AMPE ground station: validate scenarios, plan missions, fly them in SITL.",
)


@app.callback()
def _root() -> None:
    """AMPE ground station: validate scenarios, plan missions, fly them in SITL."""


@app.command()
def validate(scenarios: Annotated[list[Path], typer.Argument(help="scenario TOML files")]) -> None:
    """Check scenario files and print what each describes; exit 2 if any is invalid."""
    failed = False
    for path in scenarios:
        try:
            scenario = load_scenario(path)
        except InputError as err:
            typer.echo(f"error: {err}", err=True)
            failed = True
            continue
        typer.echo(
            f"{path}: ok: {scenario.scenario.name}: {len(scenario.uavs)} UAVs, "
            f"{len(scenario.nodes)} nodes, horizon {scenario.planner.horizon_steps} x "
            f"{scenario.planner.dt_s:g} s"
        )
    if failed:
        raise typer.Exit(code=2)


@app.command()
def fly(
    scenario: Annotated[Path, typer.Argument(help="scenario TOML file")],
    out: Annotated[
        Path | None, typer.Option("--out", help="run folder (default runs/<scenario>-<UTC time>)")
    ] = None,
    real_time_factor: Annotated[
        float | None,
        typer.Option(
            "--real-time-factor",
            help="mission seconds per wall second (default 20 on the lock-step clock, its ceiling: a "
            "machine too slow for it slows the clock; 10 on the wall clock, which every process must "
            "keep; there the links are rescaled to stay honest)",
        ),
    ] = None,
    clock: Annotated[
        str,
        typer.Option(
            "--clock",
            help="lockstep: simulator, link emulators, companions and station step on one lock-step "
            "clock paced at the real-time factor; wall: each paces itself on the wall clock",
        ),
    ] = "lockstep",
    until_s: Annotated[
        float | None,
        typer.Option("--until-s", help="stop at this mission time (default: the scenario's duration)"),
    ] = None,
    quiet: Annotated[bool, typer.Option("--quiet", help="no live progress table")] = False,
    kill_station_at: Annotated[
        float | None,
        typer.Option("--kill-station-at", help="fault: crash the ground station this many mission s in"),
    ] = None,
    restart_after: Annotated[
        float, typer.Option("--restart-after", help="fault: restart the crashed ground station after s")
    ] = 30.0,
    lose_uav: Annotated[
        list[str] | None,
        typer.Option("--lose-uav", help="fault: UAV@S loses the UAV for good S mission s in (repeatable)"),
    ] = None,
) -> None:
    """Fly a whole mission in SITL: simulator, link emulators and the ground-station agent."""
    from ground_station.run.fly import (
        FaultSettings,
        FlyError,
        FlySettings,
        default_real_time_factor,
        default_run_dir,
        parse_lose_uav,
    )
    from ground_station.run.fly import fly as fly_mission
    from ground_station.run.progress import LiveProgress, progress_table
    from ground_station.run.report import write_run_folder

    run_dir = out if out is not None else default_run_dir(scenario)
    console = Console()
    live = None if quiet else LiveProgress(console)
    try:
        rtf = default_real_time_factor(clock) if real_time_factor is None else real_time_factor
        run = fly_mission(
            scenario,
            FlySettings(
                out_dir=run_dir,
                real_time_factor=rtf,
                clock=clock,
                until_s=until_s,
                faults=FaultSettings(
                    kill_station_at_s=kill_station_at,
                    restart_after_s=restart_after,
                    lose_uavs=dict(parse_lose_uav(text) for text in lose_uav or ()),
                ),
            ),
            on_tick=live,
        )
    except FlyError as err:
        typer.echo(f"error: {err}", err=True)
        raise typer.Exit(code=1) from None
    finally:
        if live is not None:
            live.stop()
    summary = write_run_folder(run)
    if quiet:
        console.print(progress_table(run))
    console.print(
        f"{run.end_reason}: mission time {summary.get('mission_time_s') or 0:.0f} s in "
        f"{run.wall_s:.1f} s wall; {summary.get('replans_adopted', 0)} plan(s) adopted; "
        f"run folder {run_dir}"
    )
    if run.end_reason == "interrupted":
        raise typer.Exit(code=130)


@app.command()
def plan(
    scenario: Annotated[Path, typer.Argument(help="scenario TOML file")],
    method: Annotated[
        str | None, typer.Option("--method", help="fast | milp | combined (default: the scenario's)")
    ] = None,
    out: Annotated[Path, typer.Option("--out", help="plan JSON; the per-UAV missions go beside it")] = Path(
        "plan.json"
    ),
    time_limit_s: Annotated[
        float | None,
        typer.Option(
            "--time-limit-s", help="planner wall-time limit (default: the scenario's milp_time_limit_s)"
        ),
    ] = None,
) -> None:
    """Plan a scenario once: print the plan, write it as JSON, each UAV's mission as .plan and .waypoints."""
    from ground_station.run.plan_once import plan_once

    plan_once(scenario, method=method, out=out, time_limit_s=time_limit_s, console=Console())


experiment_app = typer.Typer(no_args_is_help=True, help="Experiments over whole missions.")
app.add_typer(experiment_app, name="experiment")


@experiment_app.command("link-sweep")
def link_sweep(
    scenario: Annotated[Path, typer.Argument(help="scenario TOML file")],
    out: Annotated[Path, typer.Option("--out", help="folder for the table, the plots and every run")],
    profiles: Annotated[
        list[str] | None,
        typer.Option(
            "--profiles",
            help="sweep points, PROFILE[:key=value,...] with delay_s, jitter_s, rate_bps, loss_01 "
            "(repeat the option; default: the full sweep, or rfd900 and iridium_sbd with --quick)",
        ),
    ] = None,
    quick: Annotated[
        bool, typer.Option("--quick", help="two points, each mission cut at 100 s of mission time")
    ] = False,
    until_s: Annotated[
        float | None, typer.Option("--until-s", help="cut every mission at this mission time")
    ] = None,
    real_time_factor: Annotated[
        float, typer.Option("--real-time-factor", help="mission seconds per wall second")
    ] = 10.0,
) -> None:
    """Fly the scenario once per link condition; write link_sweep.csv/.json/.png (success,
    completion time, plan age at the vehicle, uplink time against the protocol's lower bound)."""
    from ground_station.run.experiments import (
        FULL_POINTS,
        QUICK_POINTS,
        QUICK_UNTIL_S,
        SweepSettings,
        parse_point,
        run_sweep,
    )
    from protocol.scenario import LINK_PROFILES

    load_scenario(scenario)
    texts = profiles or list(QUICK_POINTS if quick else FULL_POINTS)
    points = tuple(parse_point(t, known_profiles=LINK_PROFILES) for t in texts)
    settings = SweepSettings(
        out_dir=out,
        points=points,
        real_time_factor=real_time_factor,
        until_s=until_s if until_s is not None else (QUICK_UNTIL_S if quick else None),
    )

    def show(row: dict[str, object]) -> None:
        typer.echo(
            f"{row['point']}: complete={row.get('mission_complete')} "
            f"delivered={row.get('data_delivered_fraction')} uploads={row.get('uploads')} "
            f"transfer/bound={row.get('transfer_over_bound_median')} "
            f"plan age={row.get('plan_age_median_s')} s {row.get('error', '')}"
        )

    run_sweep(scenario, settings, on_point=show)
    typer.echo(f"wrote {out / 'link_sweep.csv'}, {out / 'link_sweep.json'}, {out / 'link_sweep.png'}")


def main() -> None:
    """Entry point: run the app, reporting input errors as one line with exit code 2."""
    try:
        app()
    except InputError as err:
        typer.echo(f"error: {err}", err=True)
        sys.exit(2)
