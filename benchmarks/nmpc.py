"""NMPC per-step time (preparation / feedback, CPU and wall) and tracking, RTI against converged IPOPT.

Closed-loop runs in 5 m/s wind over a planner-like plan (straight legs at 18 m/s ground speed,
samples every 5 s): the guidance NMPC against a point-mass plant with autopilot lags that differ
from the model's, the thesis NMPC against the full nonlinear X-8 model. Tracking rows
(``guidance-tracking``): the thesis mission's crude plan flown by the daemon's NMPC against the
SITL bridge's X-8 (calm and 5 m/s wind), on the refined flyable reference and, as the baseline,
on the crude path as it is (:func:`mission_tracking_case`). Per horizon (N = 20,
40) the RTI controller flies the whole plan; at every ``ipopt_every``-th step the same problem
(same state, references, previous input and slew target) is also solved to convergence by
IPOPT, timed in the same run. ``median_ms``/``p99_ms`` are the feedback phase's CPU time (the
latency: what runs between state in and setpoint out); ``step_*`` add the preparation phase.

    python benchmarks/nmpc.py [--quick]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np

from companion.model.aero import load_x8_aero
from companion.model.pointmass import PointMassParams
from companion.nmpc.codegen import CodegenSettings
from companion.nmpc.controller import NmpcController
from companion.nmpc.evaluation import PointMassPlant, X8Plant, legs_plan, tracking_metrics
from companion.nmpc.factory import guidance_controller, thesis_controller
from companion.nmpc.formulations import GuidanceSettings, ThesisSettings
from companion.nmpc.ipopt_baseline import IpoptOcp
from companion.nmpc.reference import BlendSettings, HermiteReference
from companion.nmpc.rti import RtiSettings

WIND = np.array([0.0, 5.0, 0.0])
ROUTE = [(0, 0, -100), (600, 0, -100), (900, 450, -100), (700, 900, -110), (200, 1000, -100)]
T_SWITCH_S = 12.0
RESULTS = Path(__file__).parent / "results" / "nmpc.json"


def _pct(values: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(values) * 1e3, q))


def run_case(
    method: str, horizon: int, cache: Path, t_end_s: float | None, ipopt_every: int, traces: dict
) -> list[dict]:
    rti = RtiSettings(codegen=CodegenSettings(cache_dir=cache))
    plan = legs_plan("uav1", ROUTE, 18.0, node_ids=[None, "n1", "n2", "n3", "base"])
    ref = HermiteReference.from_path(plan.path)
    ctl: NmpcController
    if method == "guidance":
        ctl = guidance_controller(GuidanceSettings(horizon=horizon), rti)
        p0, v0 = ref.sample(np.array([0.0]))
        psi = float(np.arctan2(v0[0, 1] - WIND[1], v0[0, 0] - WIND[0]))
        plant: PointMassPlant | X8Plant = PointMassPlant(
            PointMassParams(tau_roll_s=0.35, tau_gamma_s=1.0, tau_airspeed_s=3.0),
            np.array([*p0[0], psi, 0.0, 18.0, 0.0]),
            WIND,
        )
    else:
        aero = load_x8_aero()
        ctl = thesis_controller(aero, ThesisSettings(horizon=horizon), rti)
        x0 = ctl.formulation.model.trim.x_trim.copy()  # type: ignore[attr-defined]
        x0[9:12] = ROUTE[0]
        plant = X8Plant(aero, x0, WIND)
    ctl.set_wind((float(WIND[0]), float(WIND[1]), float(WIND[2])))
    ipopt = IpoptOcp(ctl.spec)
    ctl.set_reference(plan, 0.0, plant.state())
    t_stop = plan.finish_s if t_end_s is None else min(t_end_s, plan.finish_s)
    fb_cpu, fb_wall, pr_cpu, pr_wall, ip_cpu, ip_wall = [], [], [], [], [], []
    ts, ps, fallbacks, ip_ok, ip_du = [], [], 0, 0, []
    t, k = 0.0, 0
    while t < t_stop - 1e-9:
        state = plant.state()
        if k > 0 and k % ipopt_every == 0:
            x0v = ctl.formulation.state_vector(state)
            params = ctl.stage_params_at(t)
            assert ctl.last_result is not None
            u_prev = ctl.last_result.u_applied
            u_guess = ctl.solver.u_bar.copy()
            c0, w0 = time.process_time(), time.perf_counter()
            u_opt, ok = ipopt.solve(x0v, params, u_prev, u_guess, ctl.solver.x_bar.copy(), u_guess)
            ip_cpu.append(time.process_time() - c0)
            ip_wall.append(time.perf_counter() - w0)
            ip_ok += int(ok)
        ctl.feedback(t, state)
        res = ctl.last_result
        assert res is not None
        if k > 0 and k % ipopt_every == 0:
            ip_du.append(float(np.max(np.abs(res.u_applied - u_opt))))
        fallbacks += res.fallback is not None
        fb_cpu.append(res.feedback_cpu_s)
        fb_wall.append(res.feedback_wall_s)
        plant.advance(res.u_applied, ctl.spec.dt_s)
        ctl.prepare(t + ctl.spec.dt_s)
        pr_cpu.append(ctl.timing.prepare_cpu_s)
        pr_wall.append(ctl.timing.prepare_wall_s)
        t += ctl.spec.dt_s
        k += 1
        ts.append(t)
        ps.append(plant.pos_ned_m.copy())
    t_arr, p_arr = np.array(ts), np.array(ps)
    traces[(method, horizon)] = (t_arr, p_arr, ref)
    settled = t_arr > 10.0
    m = tracking_metrics(
        t_arr[settled], p_arr[settled], ref, [tk for tk in plan.tokens if tk.predicate == "At"]
    )
    step_cpu = [a + b for a, b in zip(fb_cpu, pr_cpu, strict=True)]
    step_wall = [a + b for a, b in zip(fb_wall, pr_wall, strict=True)]
    n_var, n_con, _, _ = ctl.solver.qp_size
    rti_row = {
        "case": f"{method}-N{horizon}",
        "method": f"{method}-rti",
        "horizon": horizon,
        "dt_s": ctl.spec.dt_s,
        "backend": ctl.backend,
        "qp_vars": n_var,
        "qp_cons": n_con,
        "steps": k,
        "median_ms": _pct(fb_cpu, 50),
        "p99_ms": _pct(fb_cpu, 99),
        "wall_median_ms": _pct(fb_wall, 50),
        "wall_p99_ms": _pct(fb_wall, 99),
        "prepare_median_ms": _pct(pr_cpu, 50),
        "prepare_p99_ms": _pct(pr_cpu, 99),
        "step_median_ms": _pct(step_cpu, 50),
        "step_p99_ms": _pct(step_cpu, 99),
        "step_wall_median_ms": _pct(step_wall, 50),
        "step_wall_p99_ms": _pct(step_wall, 99),
        "fallbacks": fallbacks,
        "cross_track_rms_m": m.cross_track_rms_m,
        "cross_track_max_m": m.cross_track_max_m,
        "timing_rms_s": m.timing_rms_s,
        "timing_max_s": m.timing_max_s,
        "arrival_error_max_s": max((abs(e) for e in m.arrival_error_s), default=float("nan")),
        "arrival_miss_max_m": max(m.arrival_miss_m, default=float("nan")),
    }
    ip_row = {
        "case": f"{method}-N{horizon}",
        "method": f"{method}-ipopt",
        "horizon": horizon,
        "steps": len(ip_cpu),
        "median_ms": _pct(ip_cpu, 50),
        "p99_ms": _pct(ip_cpu, 99),
        "wall_median_ms": _pct(ip_wall, 50),
        "wall_p99_ms": _pct(ip_wall, 99),
        "converged": ip_ok,
        "rti_vs_ipopt_first_input_max_abs": float(np.max(ip_du)) if ip_du else float("nan"),
        "speedup_vs_rti_step": _pct(ip_cpu, 50) / max(_pct(step_cpu, 50), 1e-9),
    }
    return [rti_row, ip_row]


def plan_switch_case(cache: Path, blended: bool) -> tuple[dict, np.ndarray, np.ndarray]:
    """Guidance NMPC switching on a straight leg to a plan 25 m aside and 4 s late (thesis fig. 9.9).

    ``blended`` uses the slew term and the re-timed blend; otherwise the switch is hard (no
    slew, no blend, no re-timing), as in the thesis.
    """
    route = ROUTE[:4]
    plan = legs_plan("uav1", route, 18.0)
    new_plan = legs_plan("uav1", [(n, e + 25.0, d) for n, e, d in route], 18.0, t0_s=4.0)
    gs = (
        GuidanceSettings(horizon=40) if blended else GuidanceSettings(horizon=40, slew_weight=(0.0, 0.0, 0.0))
    )
    blend = BlendSettings() if blended else BlendSettings.hard()
    ctl = guidance_controller(gs, RtiSettings(codegen=CodegenSettings(cache_dir=cache)), blend)
    ctl.set_wind((float(WIND[0]), float(WIND[1]), float(WIND[2])))
    ref = HermiteReference.from_path(plan.path)
    p0, v0 = ref.sample(np.array([0.0]))
    psi = float(np.arctan2(v0[0, 1] - WIND[1], v0[0, 0] - WIND[0]))
    plant = PointMassPlant(
        PointMassParams(tau_roll_s=0.35, tau_gamma_s=1.0, tau_airspeed_s=3.0),
        np.array([*p0[0], psi, 0.0, 18.0, 0.0]),
        WIND,
    )
    ctl.set_reference(plan, 0.0, plant.state())
    ts, us = [], []
    t = 0.0
    while t < T_SWITCH_S + 25.0 - 1e-9:
        if abs(t - T_SWITCH_S) < 1e-6:
            ctl.set_reference(new_plan, t, plant.state())
        ctl.step(t, plant.state())
        assert ctl.last_result is not None
        plant.advance(ctl.last_result.u_applied, ctl.spec.dt_s)
        ts.append(t)
        us.append(ctl.last_result.u_applied.copy())
        t += ctl.spec.dt_s
    t_arr, u_arr = np.array(ts), np.array(us)
    after = (t_arr >= T_SWITCH_S) & (t_arr < T_SWITCH_S + 15.0)
    rates = np.abs(np.diff(u_arr[after], axis=0)) / ctl.spec.dt_s
    row = {
        "case": "plan-switch",
        "method": "guidance-blended-switch" if blended else "guidance-hard-switch",
        "horizon": 40,
        "roll_rate_max_rad_s": float(rates[:, 0].max()),
        "roll_rate_bound_rad_s": float(ctl.spec.du_max_per_s[0]),
        "roll_total_variation_rad": float(np.sum(np.abs(np.diff(u_arr[after, 0])))),
        "roll_abs_max_rad": float(np.max(np.abs(u_arr[after, 0]))),
        "airspeed_cmd_range_m_s": float(np.ptp(u_arr[after, 2])),
    }
    return row, t_arr, u_arr


def mission_tracking_case(scenario_file: str, refine: bool, cache: Path) -> dict:
    """The thesis mission's crude plan for uav1 (the fast planner's) flown by the daemon's NMPC
    (the scenario's: guidance, N = 40 at 0.25 s) against the SITL bridge's X-8 (6-DOF model and
    emulated autopilot holding the commanded attitude, GUIDED as over MAVLink), thrust from the
    airspeed command as the navigator does it; steady wind, no turbulence.

    ``refine``: the reference is the refined, flyable path (the daemon's); otherwise the crude
    path interpolated as it is (the baseline). Cross-track is measured to the reference flown
    and, for both, to the raw crude polyline; along-track timing against the reference; node
    arrivals as the closest approach to each planned node against its planned time.
    """
    from companion.daemon.navigator import AirspeedThrust, NavigatorSettings
    from companion.daemon.nmpc_setup import controller_factory, thrust_trim_table
    from companion.nmpc.evaluation import cross_track_to_polyline_m, node_arrivals
    from companion.nmpc.types import AircraftState
    from ground_station.planning.fast import FastPlanner
    from ground_station.planning.problem import problem_from_scenario
    from protocol.scenario import load_scenario
    from sim_bridge.vehicle.factory import vehicle_config, vehicle_model
    from sim_bridge.vehicle.flight import AttitudeHold
    from sim_bridge.vehicle.x8 import X8Design

    scenario = load_scenario(Path(__file__).parents[1] / "scenarios" / scenario_file)
    scenario = scenario.model_copy(update={"wind": scenario.wind.model_copy(update={"turbulence": "none"})})
    wind = np.asarray(scenario.wind.steady_ned_m_s, dtype=float)
    plan = next(up for up in FastPlanner().plan(problem_from_scenario(scenario)).uavs if up.uav_id == "uav1")
    airframe = vehicle_model(vehicle_config(scenario, "uav1", sysid=1), X8Design.build())
    ctl = controller_factory(scenario, "uav1", cache_dir=cache)()
    if not refine:
        ctl.refine = None
    thrust = AirspeedThrust(NavigatorSettings(thrust_trim_table=thrust_trim_table()))
    goings = [tk for tk in plan.tokens if tk.predicate == "Going"]
    t_end = goings[-1].end_s
    sim_dt, every = 0.02, round(ctl.spec.dt_s / 0.02)
    ts, ps, fb_cpu = [], [], []
    t, k, setpoint = 0.0, 0, None
    while t < t_end - 1e-9:
        st = airframe.state
        if k % every == 0:
            v = np.asarray(st.vel_ned_m_s) - wind
            state = AircraftState(pos_ned_m=st.pos_ned_m, vel_air_ned_m_s=(v[0], v[1], v[2]),
                                  roll_rad=st.roll_rad, pitch_rad=st.pitch_rad, yaw_rad=st.yaw_rad,
                                  rates_frd_rad_s=st.rates_frd_rad_s)
            if ctl.reference is None:
                ctl.set_reference(plan, t, state)
            setpoint = ctl.step(t, state)
            assert ctl.last_result is not None
            fb_cpu.append(ctl.last_result.feedback_cpu_s)
        assert setpoint is not None
        thrust_01 = setpoint.thrust_01
        if thrust_01 is None:
            assert setpoint.airspeed_m_s is not None
            thrust_01 = thrust.thrust_01(setpoint.airspeed_m_s, st.airspeed_m_s, t)
        airframe.step(sim_dt, AttitudeHold(roll_rad=setpoint.roll_rad, pitch_rad=setpoint.pitch_rad,
                                           thrust_01=thrust_01))
        t += sim_dt
        k += 1
        ts.append(t)
        ps.append(airframe.state.pos_ned_m)
    t_arr, p_arr = np.array(ts), np.array(ps)
    assert ctl.reference is not None
    flown_ref = ctl.reference
    ref_points = flown_ref.sample(np.arange(0.0, t_end, 0.05))[0]
    crude = np.array([goings[0].from_ned_m] + [tk.to_ned_m for tk in goings])
    xt = cross_track_to_polyline_m(p_arr, ref_points)
    xt_raw = cross_track_to_polyline_m(p_arr, crude)
    timing = tracking_metrics(t_arr, p_arr, flown_ref)
    arrivals = node_arrivals(t_arr, p_arr, [(tk.to_ned_m, tk.end_s) for tk in goings])
    return {
        "case": f"{Path(scenario_file).stem}-uav1",
        "method": "guidance-tracking" if refine else "guidance-tracking-unrefined",
        "horizon": ctl.spec.horizon,
        "dt_s": ctl.spec.dt_s,
        "wind_m_s": float(np.linalg.norm(wind)),
        "reference": "refined flyable path" if refine else "crude path (Hermite through the samples)",
        "steps": len(fb_cpu),
        "median_ms": _pct(fb_cpu, 50),
        "p99_ms": _pct(fb_cpu, 99),
        "cross_track_rms_m": float(np.sqrt(np.mean(xt**2))),
        "cross_track_max_m": float(np.max(xt)),
        "cross_track_raw_rms_m": float(np.sqrt(np.mean(xt_raw**2))),
        "cross_track_raw_max_m": float(np.max(xt_raw)),
        "timing_rms_s": timing.timing_rms_s,
        "timing_max_s": timing.timing_max_s,
        "arrival_error_s": [a.error_s for a in arrivals],
        "arrival_miss_m": [a.miss_m for a in arrivals],
        "arrival_error_max_s": max(abs(a.error_s) for a in arrivals),
    }


def plot(traces: dict, switch: dict, out_dir: Path) -> list[Path]:
    """Tracking (N = 40) and plan-switch figures as PNG files."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    fig, axes = plt.subplots(1, 2, figsize=(12, 5))
    for ax, method in zip(axes, ("guidance", "thesis"), strict=True):
        if (method, 40) not in traces:
            continue
        t_arr, p_arr, ref = traces[(method, 40)]
        r_pos, _ = ref.sample(t_arr)
        ax.plot(r_pos[:, 1], r_pos[:, 0], "k--", label="timed reference")
        ax.plot(p_arr[:, 1], p_arr[:, 0], "C0", label="flown")
        ax.plot([e for _, e, _ in ROUTE], [n for n, _, _ in ROUTE], "rs", label="plan nodes")
        ax.set_title(f"{method} NMPC, N = 40, wind 5 m/s from west")
        ax.set_xlabel("East (m)")
        ax.set_ylabel("North (m)")
        ax.axis("equal")
        ax.legend()
    path = out_dir / "nmpc_tracking.png"
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    paths.append(path)
    fig, axes = plt.subplots(2, 1, figsize=(10, 6), sharex=True)
    for label, (t_arr, u_arr) in switch.items():
        axes[0].plot(t_arr, np.degrees(u_arr[:, 0]), label=label)
        axes[1].plot(t_arr, u_arr[:, 2], label=label)
    axes[0].axvline(T_SWITCH_S, color="k", lw=0.8)
    axes[1].axvline(T_SWITCH_S, color="k", lw=0.8)
    axes[0].set_ylabel("roll command (deg)")
    axes[1].set_ylabel("airspeed command (m/s)")
    axes[1].set_xlabel(f"t (s); new plan (25 m aside, 4 s late) at {T_SWITCH_S:.0f} s")
    axes[0].legend()
    path = out_dir / "nmpc_plan_switch.png"
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    paths.append(path)
    return paths


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="shorter flights, fewer IPOPT solves (< 2 min)")
    args = parser.parse_args()
    rows: list[dict] = []
    traces: dict = {}
    switch: dict = {}
    with tempfile.TemporaryDirectory() as tmp:
        cache = Path(tmp)
        for method in ("guidance", "thesis"):
            for horizon in (20, 40):
                t_end = 60.0 if args.quick else None
                rows += run_case(method, horizon, cache, t_end, 50 if args.quick else 20, traces)
        for blended in (True, False):
            row, t_arr, u_arr = plan_switch_case(cache, blended)
            rows.append(row)
            switch[row["method"]] = (t_arr, u_arr)
        for scenario_file in ("thesis_static.toml", "thesis_wind.toml"):
            for refine in (True, False):
                rows.append(mission_tracking_case(scenario_file, refine, cache))
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(json.dumps(rows, indent=1))
    head = f"{'method':16} {'N':>3} {'fb med':>7} {'fb p99':>7} {'wall med':>8} {'wall p99':>8} "
    head += f"{'prep med':>8} {'step med':>8} {'step p99':>8} {'xtrk rms':>8} {'xtrk max':>8} {'arr err':>7}"
    print(head)
    for r in rows:
        if r["case"] == "plan-switch" or "tracking" in r["method"]:
            continue
        line = f"{r['method']:16} {r['horizon']:>3} {r['median_ms']:7.3f} {r['p99_ms']:7.3f} "
        line += f"{r['wall_median_ms']:8.3f} {r['wall_p99_ms']:8.3f} "
        if "prepare_median_ms" in r:
            line += f"{r['prepare_median_ms']:8.3f} {r['step_median_ms']:8.3f} {r['step_p99_ms']:8.3f} "
            line += (
                f"{r['cross_track_rms_m']:8.2f} {r['cross_track_max_m']:8.2f} {r['arrival_error_max_s']:7.2f}"
            )
        else:
            line += f"  (IPOPT converged {r['converged']}/{r['steps']}, "
            line += f"{r['speedup_vs_rti_step']:.0f}x the RTI step)"
        print(line)
    print()
    print(f"{'plan switch':26} {'roll rate max':>13} {'bound':>6} {'roll TV':>8} {'|roll| max':>10}")
    for r in rows:
        if r["case"] == "plan-switch":
            print(
                f"{r['method']:26} {r['roll_rate_max_rad_s']:13.3f} {r['roll_rate_bound_rad_s']:6.3f} "
                f"{r['roll_total_variation_rad']:8.3f} {r['roll_abs_max_rad']:10.3f}"
            )
    print()
    print("thesis mission (uav1, fast planner's plan) in the SITL bridge's X-8, cross-track horizontal:")
    print(f"{'case':20} {'reference':28} {'wind':>4} {'xt rms':>6} {'xt max':>6} {'raw rms':>7} "
          f"{'raw max':>7} {'t rms':>5} {'t max':>5}  arrival error per node (s)")
    for r in rows:
        if "tracking" in r["method"]:
            arr = " ".join(f"{e:+.2f}" for e in r["arrival_error_s"])
            print(f"{r['case']:20} {r['reference'][:28]:28} {r['wind_m_s']:4.0f} "
                  f"{r['cross_track_rms_m']:6.2f} {r['cross_track_max_m']:6.2f} "
                  f"{r['cross_track_raw_rms_m']:7.2f} {r['cross_track_raw_max_m']:7.2f} "
                  f"{r['timing_rms_s']:5.2f} {r['timing_max_s']:5.2f}  {arr}")
    for path in plot(traces, switch, RESULTS.parent):
        print(f"wrote {path}")
    print(f"wrote {RESULTS}")


if __name__ == "__main__":
    main()
