"""The X-8 parameter set the companion's models use, read from ``protocol``'s airframe parameters.

The field names are the thesis' symbols (``m``, ``J_xz``, ``C_L_alpha``, ...): the equations of
motion read like the thesis. Where :class:`protocol.airframe.X8Params` carries the unit in the
name (``mass_kg``, ``Jxz_kg_m2``) the field is found through the one shared table
:data:`protocol.airframe.THESIS_SYMBOL_FIELDS`, and ``g`` is :data:`protocol.units.GRAVITY_M_S2`,
as in the simulator. The coefficients are the set both models share
(:class:`protocol.airframe_symbols.X8SymbolCoefficients`); a missing one is an error that names
it, never a silent default.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Any

from protocol.airframe import THESIS_SYMBOL_FIELDS, load_airframe
from protocol.airframe_symbols import X8_SYMBOLS, X8SymbolCoefficients
from protocol.units import GRAVITY_M_S2


@dataclass(frozen=True, kw_only=True)
class X8Limits:
    """The airframe's actuator and attitude limits (names as in :class:`protocol.airframe.X8Params`).

    Elevator and aileron deflections (rad), the throttle range (0..1), the roll and pitch
    bounds the thesis' MPC keeps (rad), and the actuator rates (rad/s, 1/s for the throttle).
    """

    delta_e_max_rad: float
    delta_a_max_rad: float
    delta_t_min_01: float
    delta_t_max_01: float
    roll_max_rad: float
    pitch_max_rad: float
    delta_e_rate_max_rad_s: float
    delta_a_rate_max_rad_s: float
    delta_t_rate_max_01_s: float


@dataclass(frozen=True, kw_only=True)
class X8Aero(X8SymbolCoefficients):
    """The X-8 constants of :class:`protocol.airframe_symbols.X8SymbolCoefficients` (SI, radians)
    with the limits the NMPC keeps and ``g``: the same aircraft the simulator flies."""

    limits: X8Limits
    gravity_m_s2: float = GRAVITY_M_S2


class AirframeParameterError(ValueError):
    """The airframe parameter set lacks a coefficient the models need, or holds a non-number."""


def _number(airframe: Any, source: str) -> float:
    if not hasattr(airframe, source):
        raise AirframeParameterError(f"airframe parameters: field {source!r} is missing")
    raw = getattr(airframe, source)
    if isinstance(raw, bool) or not isinstance(raw, int | float):
        raise AirframeParameterError(f"airframe parameters: field {source!r} is not a number: {raw!r}")
    return float(raw)


def x8_aero_from_airframe(airframe: Any) -> X8Aero:
    """Pick the model's coefficients and limits out of an airframe parameter object (``protocol.airframe``).

    ``airframe`` is a :class:`protocol.airframe.X8Params` (or any object with its attribute names).
    Raises :class:`AirframeParameterError` naming the first missing or non-numeric field.
    """
    values = {symbol: _number(airframe, THESIS_SYMBOL_FIELDS.get(symbol, symbol)) for symbol in X8_SYMBOLS}
    limits = X8Limits(**{field.name: _number(airframe, field.name) for field in fields(X8Limits)})
    return X8Aero(**values, limits=limits)


def load_x8_aero() -> X8Aero:
    """The X-8 parameter set from ``protocol.airframe.load_airframe("x8")``."""
    return x8_aero_from_airframe(load_airframe("x8"))
