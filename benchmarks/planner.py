"""Crude-planner benchmark: fast, combined and the plain monolithic MILP on the same cases.

Cases: the thesis mission (2-D, 3-D, and with data flow as in 8.2: UAV 1 buffers two
messages) and the generated 3 UAV / 6 node, 5 / 20 and 10 / 50 scenarios. For each planner:
time to the first plan, to its best plan, to within 1 % of the reference (the best objective
any planner reaches in this run), to within 1 % of the best proven lower bound (then within
1 % of the optimum, proven), makespan, objective, gap and the independent validator's
verdict. The lower bound is the best of the monolithic MILP's dual bound, the decomposition
bound (:mod:`ground_station.planning.optimality`, its own ``decomposition`` row where it
applies) and the combined planner's; ``reference_proven_optimal`` when the reference meets
it. The monolithic MILP runs cold (no warm start) as the thesis did, in the same run, as
the baseline. The fast planner's row also has the median and 99th percentile of its
planning time over repeated runs, each on a fresh copy of the problem (nothing cached, as
for a replan), and every row the machine's 1-minute load average when it was measured (the
machine is shared).

    python benchmarks/planner.py --quick          # < 3 min
    python benchmarks/planner.py                  # full: 10 min MILP baselines
    python benchmarks/planner.py --cases thesis_dataflow_2d --mono-s 600 --comb-s 120
    python benchmarks/planner.py --cases thesis_2d --keep-mono   # < 10 min: proves the optimum
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import statistics
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ground_station.planning import (
    CombinedPlanner,
    FastPlanner,
    InfeasibleMission,
    MilpPlanner,
    NoPlanFound,
    PlanningProblem,
    load_problem,
    validate_plan,
    with_params,
)
from ground_station.planning.optimality import BoundNotApplicable, decomposition_bound
from ground_station.planning.schedule import schedule_to_plan
from protocol.plan import Plan

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "benchmarks" / "results" / "planner.json"


@dataclass(frozen=True, kw_only=True)
class Case:
    name: str
    problem: PlanningProblem
    comb_s: float
    mono_s: float  # 0: no monolithic baseline (model too large to build and solve usefully)
    long_comb_s: float = 0.0  # >0: also a long combined run, the "best any planner finds"
    bound_s: float = 0.0  # >0: also the decomposition bound, enumerated and refined for this long


def cases(quick: bool, mono_s: float | None, comb_s: float | None) -> list[Case]:
    thesis = load_problem(ROOT / "scenarios" / "thesis_static.toml")
    dataflow = load_problem(ROOT / "scenarios" / "thesis_milp_dataflow.toml")
    bench = ROOT / "scenarios" / "bench"
    m_small = mono_s if mono_s is not None else (8.0 if quick else 600.0)
    c_small = comb_s if comb_s is not None else (4.0 if quick else 5.0)
    c_df = comb_s if comb_s is not None else (4.0 if quick else 120.0)
    out = [
        Case(
            name="thesis_2d", problem=thesis, comb_s=c_small, mono_s=m_small, bound_s=60.0 if quick else 600.0
        ),
        Case(name="thesis_3d", problem=with_params(thesis, three_d=True), comb_s=c_small, mono_s=m_small),
        Case(name="thesis_dataflow_2d", problem=dataflow, comb_s=c_df, mono_s=m_small),
        Case(
            name="bench_3uav_6nodes",
            problem=load_problem(bench / "bench_3uav_6nodes.toml"),
            comb_s=c_small,
            mono_s=m_small,
        ),
        Case(
            name="bench_5uav_20nodes",
            problem=load_problem(bench / "bench_5uav_20nodes.toml"),
            comb_s=comb_s if comb_s is not None else (6.0 if quick else 10.0),
            mono_s=m_small,
        ),
        Case(
            name="bench_10uav_50nodes",
            problem=load_problem(bench / "bench_10uav_50nodes.toml"),
            comb_s=comb_s if comb_s is not None else 10.0,
            mono_s=0.0 if quick else m_small,
            long_comb_s=0.0 if quick else 600.0,
        ),
    ]
    return out


@dataclass
class Trace:
    """Improvements of one run, timed from its start."""

    t0: float
    events: list[tuple[float, Plan]]

    def hook(self) -> Callable[[Plan], None]:
        def on(plan: Plan) -> None:
            self.events.append((time.perf_counter() - self.t0, plan))

        return on


@dataclass
class Run:
    """One planner run: its improvements, final plan (None: none), note, proven lower bound and,
    for the MILP, the objective HiGHS reports for its final plan (the plan's own objective is
    recomputed from its path by :func:`objective_terms`; the two must agree)."""

    trace: Trace
    plan: Plan | None
    note: str
    lower_bound: float | None
    solver_objective: float | None = None


def run(method: str, case: Case, time_limit_s: float) -> Run:
    """One planner run on one case."""
    trace = Trace(t0=time.perf_counter(), events=[])
    try:
        if method == "decomposition":
            until = time.perf_counter() + time_limit_s
            got = decomposition_bound(case.problem, deadline=until, refine_until=until)
            if got.schedule is None:
                return Run(trace, None, "no valid combination met", got.lower_bound)
            plan = schedule_to_plan(
                case.problem,
                got.schedule,
                method="decomposition",
                gap=got.gap,
                solve_time_s=got.solve_time_s,
            )
            trace.events.append((time.perf_counter() - trace.t0, plan))
            return Run(trace, plan, f"{got.leaves} leaf LPs", got.lower_bound)
        solver_objective = None
        if method == "fast":
            plan = FastPlanner().plan(case.problem, time_limit_s=0.1, on_improvement=trace.hook())
        elif method.startswith("combined"):
            plan = CombinedPlanner().plan(
                case.problem, time_limit_s=time_limit_s, on_improvement=trace.hook()
            )
        else:
            milp = MilpPlanner()
            plan = milp.plan(case.problem, time_limit_s=time_limit_s, on_improvement=trace.hook())
            assert milp.last_result is not None
            solver_objective = milp.last_result.objective
            trace.events.append((time.perf_counter() - trace.t0, plan))
            # HiGHS' own dual bound (the plan's gap is relative to HiGHS' objective)
            return Run(trace, plan, "", milp.last_result.bound, solver_objective)
        trace.events.append((time.perf_counter() - trace.t0, plan))
        bound = (
            plan.objective_total * (1.0 - plan.gap)
            if plan.gap is not None and math.isfinite(plan.gap)
            else None
        )
        return Run(trace, plan, "", bound)
    except (InfeasibleMission, NoPlanFound, BoundNotApplicable, TimeoutError) as exc:
        return Run(trace, None, str(exc) or type(exc).__name__, None)


def fast_times_ms(case: Case, reps: int) -> list[float]:
    """Wall time of ``reps`` fast plans, each on a fresh copy of the problem (cold caches)."""
    out = []
    for _ in range(reps):
        problem = dataclasses.replace(case.problem)
        t0 = time.perf_counter()
        FastPlanner().plan(problem, time_limit_s=0.1)
        out.append((time.perf_counter() - t0) * 1e3)
    return out


def row(
    case: Case, method: str, got: Run, reference: float | None, lower_bound: float | None
) -> dict[str, Any]:
    trace, plan, note = got.trace, got.plan, got.note
    best_t = None
    best_obj = None
    within = None
    proven_within = None
    for t, p in trace.events:
        if best_obj is None or p.objective_total < best_obj - 1e-6:
            best_obj, best_t = p.objective_total, t
        if reference is not None and within is None and p.objective_total <= reference * 1.01 + 1e-9:
            within = t
        if (
            lower_bound is not None
            and proven_within is None
            and p.objective_total <= lower_bound * 1.01 + 1e-9
        ):
            proven_within = t
    violations = len(validate_plan(plan, case.problem)) if plan is not None else None
    proven = (
        reference is not None and lower_bound is not None and reference <= lower_bound * (1 + 1e-4) + 1e-9
    )
    return {
        "case": case.name,
        "method": method,
        "uavs": len(case.problem.uavs),
        "nodes": len(case.problem.nodes),
        "data_flow": case.problem.params.data_flow,
        "three_d": case.problem.params.three_d,
        "time_to_first_s": round(trace.events[0][0], 4) if trace.events else None,
        "time_to_best_s": round(best_t, 4) if best_t is not None else None,
        "time_to_within_1pct_s": round(within, 4) if within is not None else None,
        "time_to_proven_1pct_s": round(proven_within, 4) if proven_within is not None else None,
        "makespan_s": plan.makespan_s if plan is not None else None,
        "objective": round(plan.objective_total, 3) if plan is not None else None,
        "best_objective_seen": round(best_obj, 3) if best_obj is not None else None,
        "solver_objective": round(got.solver_objective, 3) if got.solver_objective is not None else None,
        "gap": round(plan.gap, 4) if plan is not None and plan.gap is not None else None,
        "violations": violations,
        "reference_objective": round(reference, 3) if reference is not None else None,
        "lower_bound": round(lower_bound, 3) if lower_bound is not None else None,
        "reference_proven_optimal": proven,
        "note": note,
        "load_avg_1m": round(os.getloadavg()[0], 2),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="short time limits, < 3 min")
    ap.add_argument("--cases", nargs="*", help="only these case names, run in this order")
    ap.add_argument("--mono-s", type=float, help="monolithic MILP time limit")
    ap.add_argument("--comb-s", type=float, help="combined planner time limit")
    ap.add_argument("--bound-s", type=float, help="decomposition bound time limit (cases that have one)")
    ap.add_argument(
        "--keep-mono",
        action="store_true",
        help="reuse the stored monolithic MILP row of each case (same mode) instead of running it again; "
        "its objective and dual bound still count for the reference and the lower bound",
    )
    ap.add_argument("--out", type=Path, default=RESULTS)
    args = ap.parse_args()
    mode = "quick" if args.quick else "full"
    selected = {c.name: c for c in cases(args.quick, args.mono_s, args.comb_s)}
    if args.bound_s is not None:
        selected = {
            k: dataclasses.replace(c, bound_s=args.bound_s) if c.bound_s > 0 else c
            for k, c in selected.items()
        }
    for name in args.cases or []:
        if name not in selected:
            ap.error(f"--cases: unknown case {name!r} (known: {', '.join(selected)})")
    for name in args.cases or list(selected):  # in the order given: the most wanted first
        kept = stored_row(args.out, mode, name, "milp_monolithic") if args.keep_mono else None
        rows = bench_case(selected[name], args.quick, kept)
        save(args.out, mode, name, rows)


def stored_row(path: Path, mode: str, case_name: str, method: str) -> dict[str, Any] | None:
    """The stored row of one method of a case, if any."""
    if not path.exists():
        return None
    for r in json.loads(path.read_text()):
        if r.get("mode", "full") == mode and r["case"] == case_name and r["method"] == method:
            return dict(r)
    return None


def _stored_bound(r: dict[str, Any]) -> float | None:
    """A stored MILP row's own dual bound: HiGHS' objective (older rows: the plan's) x (1 - gap)."""
    obj = r.get("solver_objective") or r.get("objective")
    gap = r.get("gap")
    return None if obj is None or gap is None else float(obj) * (1.0 - float(gap))


KEPT_NOTE = "[stored row of an earlier run, not rerun]"


def _kept_note(note: str | None) -> str:
    """A kept row's note, said once that it was not rerun (however often it has been kept)."""
    parts = [p for p in (note or "").split(KEPT_NOTE) if p.strip()]
    return " ".join([*(p.strip() for p in parts), KEPT_NOTE])


def bench_case(case: Case, quick: bool, kept_mono: dict[str, Any] | None = None) -> list[dict[str, Any]]:
    """Every planner on one case, in one run: the rows (also printed). ``kept_mono``: the
    stored monolithic MILP row, reused instead of a new run."""
    rows: list[dict[str, Any]] = []
    runs: dict[str, Run] = {}
    if case.mono_s > 0 and kept_mono is None:
        runs["milp_monolithic"] = run("milp", case, case.mono_s)
    runs["fast"] = run("fast", case, 0.1)
    runs["combined"] = run("combined", case, case.comb_s)
    if case.long_comb_s > 0:
        runs[f"combined_{case.long_comb_s:.0f}s"] = run("combined", case, case.long_comb_s)
    if case.bound_s > 0:
        runs["decomposition"] = run("decomposition", case, case.bound_s)
    objectives = [r.plan.objective_total for r in runs.values() if r.plan is not None]
    bounds = [
        r.lower_bound for r in runs.values() if r.lower_bound is not None and math.isfinite(r.lower_bound)
    ]
    if kept_mono is not None:
        if kept_mono.get("objective") is not None:
            objectives.append(float(kept_mono["objective"]))
        kept_bound = _stored_bound(kept_mono)
        if kept_bound is not None:
            bounds.append(kept_bound)
    reference = min(objectives) if objectives else None
    lower_bound = max(bounds) if bounds else None
    if kept_mono is not None:
        kept_mono.update(
            reference_objective=round(reference, 3) if reference is not None else None,
            lower_bound=round(lower_bound, 3) if lower_bound is not None else None,
            reference_proven_optimal=reference is not None
            and lower_bound is not None
            and reference <= lower_bound * (1 + 1e-4) + 1e-9,
            note=_kept_note(kept_mono.get("note")),
        )
        rows.append(kept_mono)
    fast_ms = fast_times_ms(case, 11 if quick else 31) if runs["fast"].plan is not None else []
    for method, got in runs.items():
        plan = got.plan
        if method == "milp_monolithic" and plan is not None and plan.gap is not None and plan.gap <= 1e-4:
            got.note = got.note or "proven optimal"
        timed = method == "fast" and bool(fast_ms)
        rows.append(
            {
                "mode": "quick" if quick else "full",
                **row(case, method, got, reference, lower_bound),
                "median_ms": round(statistics.median(fast_ms), 2) if timed else None,
                "p99_ms": round(float(np.percentile(fast_ms, 99)), 2) if timed else None,
            }
        )
        r = rows[-1]
        print(
            f"{r['case']:<20} {r['method']:<16} first {r['time_to_first_s']!s:>8} "
            f"best {r['time_to_best_s']!s:>8} 1% {r['time_to_within_1pct_s']!s:>8} "
            f"proven1% {r['time_to_proven_1pct_s']!s:>8} makespan {r['makespan_s']!s:>6} "
            f"obj {r['objective']!s:>9} solver {r['solver_objective']!s:>9} gap {r['gap']!s:>7} "
            f"lb {r['lower_bound']!s:>9} "
            f"viol {r['violations']!s:>3} median_ms {r['median_ms']!s:>6} "
            f"p99_ms {r['p99_ms']!s:>6} load {r['load_avg_1m']} {r['note']}",
            flush=True,
        )
    return rows


def save(path: Path, mode: str, case_name: str, rows: list[dict[str, Any]]) -> None:
    """Replace this mode's rows of the case, keep the rest (quick and full side by side)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    existing: list[dict[str, Any]] = []
    if path.exists():
        existing = [
            r for r in json.loads(path.read_text()) if r.get("mode", "full") != mode or r["case"] != case_name
        ]
    path.write_text(json.dumps(existing + rows, indent=1))
    print(f"wrote {path} ({case_name})", flush=True)


if __name__ == "__main__":
    main()
