"""The X-8 model constants the equations of motion use, flattened to plain floats.

The airframe parameter set (``protocol.airframe.load_airframe("x8")``, thesis app. A.2) names
the physical and aerodynamic constants; this module copies the ones both X-8 models read
(:class:`protocol.airframe_symbols.X8SymbolCoefficients`) into one frozen dataclass of floats
and adds the quantities derived from them once (inertia products Gamma_1..8 of Beard & McLain
eq. 3.13, the roll/yaw coefficient blends C_p_* / C_r_*, aspect ratio), so the hot derivative
function does attribute look-ups only.

Thesis names are kept verbatim (``C_L_0`` lift, ``C_l_0`` rolling moment: case matters).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from protocol.airframe import THESIS_SYMBOL_FIELDS, inertia_gammas
from protocol.airframe_symbols import X8_SYMBOLS, X8SymbolCoefficients
from protocol.units import GRAVITY_M_S2


@dataclass(frozen=True, kw_only=True, slots=True)
class X8Coefficients(X8SymbolCoefficients):
    """Constants of the X-8 equations of motion (SI units, radians): the airframe's
    :class:`~protocol.airframe_symbols.X8SymbolCoefficients` plus ``g`` and derived ones."""

    g: float = GRAVITY_M_S2
    # Derived (computed in __post_init__; not constructor arguments).
    gamma_0: float = field(default=0.0, init=False)
    gamma_1: float = field(default=0.0, init=False)
    gamma_2: float = field(default=0.0, init=False)
    gamma_3: float = field(default=0.0, init=False)
    gamma_4: float = field(default=0.0, init=False)
    gamma_5: float = field(default=0.0, init=False)
    gamma_6: float = field(default=0.0, init=False)
    gamma_7: float = field(default=0.0, init=False)
    gamma_8: float = field(default=0.0, init=False)
    aspect_ratio: float = field(default=0.0, init=False)
    C_p_0: float = field(default=0.0, init=False)
    C_p_beta: float = field(default=0.0, init=False)
    C_p_p: float = field(default=0.0, init=False)
    C_p_r: float = field(default=0.0, init=False)
    C_p_delta_a: float = field(default=0.0, init=False)
    C_r_0: float = field(default=0.0, init=False)
    C_r_beta: float = field(default=0.0, init=False)
    C_r_p: float = field(default=0.0, init=False)
    C_r_r: float = field(default=0.0, init=False)
    C_r_delta_a: float = field(default=0.0, init=False)
    packed: tuple[float, ...] = field(default=(), init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        gammas = inertia_gammas(jx_kg_m2=self.J_x, jy_kg_m2=self.J_y, jz_kg_m2=self.J_z, jxz_kg_m2=self.J_xz)
        g3, g4, g8 = gammas[2], gammas[3], gammas[7]
        derived = {
            "gamma_0": self.J_x * self.J_z - self.J_xz**2,
            **{f"gamma_{i}": value for i, value in enumerate(gammas, start=1)},
            "aspect_ratio": self.b**2 / self.S,
        }
        # Body-axis roll/yaw accelerations per unit dynamic-pressure moment (Beard & McLain eq. 5.x).
        for tail in ("0", "beta", "p", "r", "delta_a"):
            c_l = getattr(self, f"C_l_{tail}")
            c_n = getattr(self, f"C_n_{tail}")
            derived[f"C_p_{tail}"] = g3 * c_l + g4 * c_n
            derived[f"C_r_{tail}"] = g4 * c_l + g8 * c_n
        for name, value in derived.items():
            object.__setattr__(self, name, value)
        object.__setattr__(self, "packed", tuple(_pack(self)))

    @property
    def induced_drag_factor(self) -> float:
        """1 / (pi e AR) of the drag polar, eq. 2.8."""
        return 1.0 / (math.pi * self.e * self.aspect_ratio)


# Order of X8Coefficients.packed: the constants of the hot derivative function, pre-multiplied
# where that saves work. eom.derivatives_list unpacks them in exactly this order.
PACKED_NAMES = (
    "half_rho_S",
    "quarter_rho_S",
    "c",
    "b",
    "m_g",
    "inv_m",
    "thrust_k",
    "k_motor",
    "M",
    "alpha_0",
    "C_L_0",
    "C_L_alpha",
    "C_D_p",
    "induced",
    "C_D_q",
    "C_L_q",
    "C_D_delta_e",
    "C_L_delta_e",
    "C_Y_0",
    "C_Y_beta",
    "C_Y_delta_a",
    "C_Y_p",
    "C_Y_r",
    "C_p_0",
    "C_p_beta",
    "C_p_delta_a",
    "C_p_p",
    "C_p_r",
    "C_r_0",
    "C_r_beta",
    "C_r_delta_a",
    "C_r_p",
    "C_r_r",
    "C_m_0",
    "C_m_alpha",
    "C_m_delta_e",
    "C_m_q",
    "inv_J_y",
    "gamma_1",
    "gamma_2",
    "gamma_3",
    "gamma_4",
    "gamma_5",
    "gamma_6",
    "gamma_7",
    "prop_torque_k",
)


def _pack(k: X8Coefficients) -> list[float]:
    special = {
        "half_rho_S": 0.5 * k.rho * k.S,
        "quarter_rho_S": 0.25 * k.rho * k.S,
        "m_g": k.m * k.g,
        "inv_m": 1.0 / k.m,
        "thrust_k": 0.5 * k.rho * k.S_prop * k.C_prop,
        "induced": k.induced_drag_factor,
        "inv_J_y": 1.0 / k.J_y,
        "prop_torque_k": k.k_T_p * k.k_Omega**2,
    }
    return [float(special[n]) if n in special else float(getattr(k, n)) for n in PACKED_NAMES]


def _lookup(params: Any, name: str) -> Any:
    for key in (name, THESIS_SYMBOL_FIELDS.get(name)):
        if key is None:
            continue
        raw = params.get(key) if isinstance(params, dict) else getattr(params, key, None)
        if raw is not None:
            return raw
    return None


def coefficients_from_airframe(params: Any) -> X8Coefficients:
    """Build :class:`X8Coefficients` from an airframe parameter set (object with attributes, or a flat dict).

    Accepts the thesis names (``m``, ``J_x``, ``alpha_0``) or the unit-suffixed names of the airframe
    data file (``mass_kg``, ``Jx_kg_m2``, ``alpha_0_rad``). Raises ``ValueError`` naming a missing or
    unset parameter: a blank thesis entry must be filled in the airframe data, not guessed here.
    """
    values: dict[str, float] = {}
    for name in X8_SYMBOLS:
        raw = _lookup(params, name)
        if raw is None:
            raise ValueError(f"airframe parameter {name!r} is missing or unset; the X-8 model needs it")
        values[name] = float(raw)
    return X8Coefficients(**values)


def load_x8_coefficients() -> X8Coefficients:
    """The X-8 constants from the project's airframe data (``protocol.airframe.load_airframe("x8")``)."""
    from protocol.airframe import load_airframe

    return coefficients_from_airframe(load_airframe("x8"))
