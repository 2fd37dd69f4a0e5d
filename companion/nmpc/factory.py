"""Ready-made controllers: the guidance NMPC and the thesis NMPC with their models derived."""

from __future__ import annotations

from companion.model.aero import X8Aero
from companion.model.thesis_model import derive_thesis_model
from companion.nmpc.controller import NmpcController
from companion.nmpc.flyable import RefineSettings
from companion.nmpc.formulations import (
    GuidanceFormulation,
    GuidanceSettings,
    ThesisFormulation,
    ThesisSettings,
)
from companion.nmpc.reference import BlendSettings
from companion.nmpc.rti import RtiSettings


def guidance_controller(
    settings: GuidanceSettings,
    rti: RtiSettings,
    blend: BlendSettings | None = None,
    refine: RefineSettings | None = None,
) -> NmpcController:
    """A guidance NMPC (roll / flight-path / airspeed commands); ``refine`` see :class:`NmpcController`."""
    return NmpcController(GuidanceFormulation(settings), rti, blend, refine=refine)


def thesis_controller(
    aero: X8Aero,
    settings: ThesisSettings,
    rti: RtiSettings,
    trim_airspeed_m_s: float = 18.0,
    blend: BlendSettings | None = None,
    refine: RefineSettings | None = None,
) -> NmpcController:
    """The thesis NMPC, its linear model derived from ``aero`` at trim airspeed ``trim_airspeed_m_s``."""
    return NmpcController(
        ThesisFormulation(derive_thesis_model(aero, trim_airspeed_m_s), settings), rti, blend, refine=refine
    )
