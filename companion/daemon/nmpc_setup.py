"""The scenario's NMPC choice turned into a controller factory for the MPC reactor, and the
trim thrust the navigator feeds forward for the guidance NMPC's airspeed commands.

``[companion]`` names the formulation (``guidance`` or ``thesis``), its horizon and step;
the crude plan is refined into a flyable reference (:mod:`companion.nmpc.flyable`); the UAV's
``companion_tuning = "poor"`` (thesis 8.3) scales the tracking weights down and the
input-rate weights up by :data:`POOR_FACTOR`, so the UAV turns late and falls behind.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

from companion.model.aero import load_x8_aero
from companion.model.x8 import solve_trim
from companion.nmpc.codegen import CodegenSettings
from companion.nmpc.controller import NmpcController
from companion.nmpc.factory import guidance_controller, thesis_controller
from companion.nmpc.flyable import RefineSettings
from companion.nmpc.formulations import GuidanceSettings, ThesisSettings
from companion.nmpc.rti import RtiSettings
from protocol.scenario import Scenario

POOR_FACTOR = 10.0
TRIM_AIRSPEEDS_M_S = (13.0, 15.0, 17.0, 19.0, 21.0, 23.0, 25.0)


def thrust_trim_table(
    airspeeds_m_s: tuple[float, ...] = TRIM_AIRSPEEDS_M_S,
) -> tuple[tuple[float, float], ...]:
    """(airspeed, trim thrust) of the X-8 in level flight, from the companion's own model."""
    aero = load_x8_aero()
    return tuple((v, float(solve_trim(aero, v).u_trim[2])) for v in airspeeds_m_s)


def _scaled(values: tuple[float, ...], factor: float) -> tuple[float, float, float]:
    a, b, c = (v * factor for v in values)
    return (a, b, c)


def controller_factory(scenario: Scenario, uav_id: str, *,
                       cache_dir: Path | None = None) -> Callable[[], NmpcController]:
    """A function building the UAV's NMPC (called again to rebuild it after a solver error)."""
    comp = scenario.companion
    poor = scenario.uav(uav_id).companion_tuning == "poor"
    codegen = CodegenSettings() if cache_dir is None else CodegenSettings(cache_dir=cache_dir)
    rti = RtiSettings(codegen=codegen)
    wind = scenario.wind.steady_ned_m_s
    if comp.controller == "thesis":
        ts = ThesisSettings(horizon=comp.horizon_steps, dt_s=comp.dt_s)
        if poor:
            ts = replace(ts, w_pos=_scaled(ts.w_pos, 1 / POOR_FACTOR),
                         w_vel=_scaled(ts.w_vel, 1 / POOR_FACTOR),
                         du_weight=_scaled(ts.du_weight, POOR_FACTOR))
        aero = load_x8_aero()

        def build_thesis() -> NmpcController:
            ctl = thesis_controller(aero, ts, rti, refine=RefineSettings())
            ctl.set_wind(wind)
            return ctl

        return build_thesis
    gs = GuidanceSettings(horizon=comp.horizon_steps, dt_s=comp.dt_s)
    if poor:
        gs = replace(gs, w_pos=_scaled(gs.w_pos, 1 / POOR_FACTOR), w_vel=_scaled(gs.w_vel, 1 / POOR_FACTOR),
                     du_weight=_scaled(gs.du_weight, POOR_FACTOR))

    def build_guidance() -> NmpcController:
        ctl = guidance_controller(gs, rti, refine=RefineSettings())
        ctl.set_wind(wind)
        return ctl

    return build_guidance
