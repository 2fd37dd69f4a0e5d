"""The scenario's NMPC choice turned into a controller factory for the MPC reactor, and the
trim thrust the navigator feeds forward for the guidance NMPC's airspeed commands.

``[companion]`` names the formulation (``guidance`` or ``thesis``), its horizon and step;
the crude plan is refined into a flyable reference (:mod:`companion.nmpc.flyable`).

The UAV's ``companion_tuning = "poor"`` (thesis 8.3) gives the thesis NMPC a tuning a control
engineer would reject (:func:`poor_thesis_settings`): a 4 s horizon instead of the scenario's
(the turn at a node is seen late), horizontal tracking weights cut 50-100 times and heavy
penalties on roll and yaw rate (it turns slowly and wide, and corrects the cross-track error
it is left with slowly), and a heavy throttle penalty (it barely speeds up to win back the
time lost in a turn). Height and vertical speed keep their weights, so altitude is held.
Measured in the SITL X-8, in the static thesis mission's layout: the UAV overshoots its
turns by up to 350 m (median tracking error 22-25 m in four runs, against 0.3-0.5 m for the
nominal UAV), is 12-21 s behind its plan after its first node and again before its last
(eight runs), and, keeping its nodes, is home 45-50 s after its first plan's time; airspeed
sags to 12 m/s in the overshoots (``thesis_poor_mpc``, laid out so that its node is handed
over, 16-17 s behind after its first node in three runs). The
horizon is the knob: with these weights and a horizon of 5 s or more the UAV keeps within
the 12 s BEHIND threshold; with 2-3 s it overshoots the base by about 200 m on its way to
its holding point, where it can meet the other UAV. Penalising turning more (a yaw rate
weight of 700-1000) is past a cliff: the UAV circles or runs out to the edge of the box. The
guidance NMPC's poor tuning only scales its weights by :data:`POOR_FACTOR` (thesis 8.3 is
about the thesis NMPC).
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

POOR_HORIZON_S = 4.0
POOR_FACTOR = 10.0
"""The guidance NMPC's poor tuning: tracking weights / this, input-rate weights x this."""
TRIM_AIRSPEEDS_M_S = (13.0, 15.0, 17.0, 19.0, 21.0, 23.0, 25.0)


def thrust_trim_table(
    airspeeds_m_s: tuple[float, ...] = TRIM_AIRSPEEDS_M_S,
) -> tuple[tuple[float, float], ...]:
    """(airspeed, trim thrust) of the X-8 in level flight, from the companion's own model."""
    aero = load_x8_aero()
    return tuple((v, float(solve_trim(aero, v).u_trim[2])) for v in airspeeds_m_s)


def poor_thesis_settings(nominal: ThesisSettings) -> ThesisSettings:
    """The thesis NMPC tuned to perform poorly (thesis 8.3; see the module docstring): short
    horizon, horizontal position and velocity barely weighted, roll rate (x100), yaw rate
    (x1000) and throttle (x100, its rate x10) heavily penalised; vertical weights unchanged."""
    w_pos, w_vel, w_body, w_input, du_weight = (nominal.w_pos, nominal.w_vel, nominal.w_body,
                                                nominal.w_input, nominal.du_weight)
    return replace(
        nominal,
        horizon=max(2, round(POOR_HORIZON_S / nominal.dt_s)),
        w_pos=(w_pos[0] / 100.0, w_pos[1] / 100.0, w_pos[2]),
        w_vel=(w_vel[0] / 50.0, w_vel[1] / 50.0, w_vel[2]),
        w_body=(w_body[0], w_body[1] * 100.0, w_body[2], w_body[3] * 1000.0),
        w_input=(w_input[0], w_input[1], w_input[2] * 100.0),
        du_weight=(du_weight[0], du_weight[1], du_weight[2] * 10.0),
    )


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
            ts = poor_thesis_settings(ts)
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
