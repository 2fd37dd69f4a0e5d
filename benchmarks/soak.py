"""Soak: hours of lock-step mission time, every process's memory and handles sampled.

``ampe-sim`` (two UAVs, the world) and the soak ground station (common agent replanning every
10 s, uplinks, base radio, ledger) fly ``scenarios/thesis_static.toml`` on the lock-step clock as
fast as they can (the rig: ``tests/faults/_soak_rig.py``). Prints, per process, RSS, file
descriptors, sockets and threads at the end of the warm-up and their largest growth after it, then
one line per tenth of the run, and each process's RSS growth against the bound the soak test
holds it to (:func:`tests.faults._soak_rig.rss_bound_mb`); writes every sample to
``benchmarks/results/soak.json`` (``soak_leak.json`` with ``--inject-leak``: the station keeps
every telemetry message, the leak the soak test must catch).

Usage: ``python benchmarks/soak.py [--until-s 3600] [--warmup-s 600] [--planner fast] [--quick]
[--inject-leak]`` (``--quick``: 300 s of mission time, 100 s warm-up).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from dataclasses import asdict
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))  # the rig and its station program live with the tests

from tests.faults._soak_rig import SoakResult, growth, rss_bound_mb, run_soak  # noqa: E402

SCENARIO = REPO / "scenarios" / "thesis_static.toml"
RESULTS = REPO / "benchmarks" / "results"


def _print_table(result: SoakResult, warmup_s: float) -> dict[str, dict[str, object]]:
    station = result.station
    print(f"mission {result.mission_s:.0f} s in {result.wall_s:.0f} s wall "
          f"({result.mission_s / result.wall_s:.1f} mission s per wall s); clock: {result.clock_reason}; "
          f"replans {station['replans']} (adopted {station['replans_adopted']}), "
          f"uploads {station['uploads']}")
    grown = growth(result.samples, warmup_s=warmup_s)
    print(f"\nafter {warmup_s:.0f} s of warm-up:")
    print(f"{'process':<9} {'samples':>7} {'RSS MB':>8} {'max +MB':>8} {'end +MB':>8} "
          f"{'bound MB':>8} {'RSS':>4} {'fds':>4} {'+fds':>5} {'socks':>5} {'+socks':>6} "
          f"{'thr':>4} {'+thr':>5}")
    for g in grown.values():
        bound_mb = rss_bound_mb(result, g.process, warmup_s=warmup_s)
        verdict = "ok" if g.rss_max_growth_mb < bound_mb else "GREW"
        print(f"{g.process:<9} {g.samples:>7} {g.rss_at_warmup_mb:>8.1f} {g.rss_max_growth_mb:>8.2f} "
              f"{g.rss_final_growth_mb:>8.2f} {bound_mb:>8.2f} {verdict:>4} {g.fds_at_warmup:>4} "
              f"{g.fds_max_growth:>5} {g.sockets_at_warmup:>5} {g.sockets_max_growth:>6} "
              f"{g.threads_at_warmup:>4} {g.threads_max_growth:>5}")
    print(f"\n{'mission s':>9} {'wall s':>7} " + " ".join(f"{p + ' MB':>12} {'fds':>4}" for p in grown))
    times = sorted({s.mission_s for s in result.samples})
    for t_s in times[:: max(1, len(times) // 10)] + times[-1:]:
        row = {s.process: s for s in result.samples if s.mission_s == t_s}
        wall = next(iter(row.values())).wall_s
        print(f"{t_s:>9.0f} {wall:>7.1f} " + " ".join(
            f"{row[p].rss_bytes / 2**20:>12.1f} {row[p].fds:>4}" if p in row else f"{'':>12} {'':>4}"
            for p in grown))
    return {name: {**asdict(g), "rss_bound_mb": round(rss_bound_mb(result, name, warmup_s=warmup_s), 3)}
            for name, g in grown.items()}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--until-s", type=float, default=3600.0, help="mission seconds to fly")
    parser.add_argument("--warmup-s", type=float, default=600.0, help="mission seconds before the baseline")
    parser.add_argument("--planner", default="fast", help="planner method: fast | milp | combined")
    parser.add_argument("--sample-period-s", type=float, default=5.0, help="wall seconds between samples")
    parser.add_argument("--quick", action="store_true", help="300 s of mission time, 100 s warm-up")
    parser.add_argument("--inject-leak", action="store_true",
                        help="the station keeps every telemetry message (the leak the check must catch)")
    args = parser.parse_args()
    until_s, warmup_s = (300.0, 100.0) if args.quick else (args.until_s, args.warmup_s)
    with tempfile.TemporaryDirectory(prefix="ampe-soak-") as work:
        result = run_soak(SCENARIO, Path(work), until_s=until_s, planner_method=args.planner,
                          sample_period_s=1.0 if args.quick else args.sample_period_s,
                          timeout_s=max(600.0, until_s), inject_leak=args.inject_leak)
    grown = _print_table(result, warmup_s)
    path = RESULTS / ("soak_leak.json" if args.inject_leak else "soak.json")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"scenario": str(SCENARIO.relative_to(REPO)), "planner": args.planner,
                                "inject_leak": args.inject_leak, "warmup_s": warmup_s, "growth": grown,
                                **result.to_json()}, indent=1))
    print(f"\nwrote {path.relative_to(REPO)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
