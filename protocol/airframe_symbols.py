"""The X-8 constants in the thesis' symbols: the one list both X-8 models read.

The simulator's equations of motion (``sim_bridge.dynamics``) and the companion's NMPC model
(``companion.model``) are written in the symbols of thesis app. A.2 (``m``, ``J_xz``,
``C_L_alpha``, ...) and must fly the same aircraft. :class:`X8SymbolCoefficients` declares that
set once, typed (a misspelt symbol is a type error); each model extends it with what only it
needs (the simulator its derived products, the companion its limits) and fills it from
:class:`protocol.airframe.X8Params` with its own reader. A symbol whose ``X8Params`` field adds
a unit (``m`` is ``mass_kg``) is found through :data:`protocol.airframe.THESIS_SYMBOL_FIELDS`.

Model form: Beard & McLain ch. 4 (thesis eq. 2.7-2.15): linear lift with the sigmoid stall
blend (``M``, ``alpha_0``), drag ``C_D_p`` plus induced drag ``(C_L_0 + C_L_alpha alpha)^2 /
(pi e AR)``, and the propeller force ``rho S_prop C_prop ((k_motor delta_t)^2 - V_a^2) / 2``.
"""

from __future__ import annotations

from dataclasses import dataclass, fields


@dataclass(frozen=True, kw_only=True, slots=True)
class X8SymbolCoefficients:
    """Mass, inertia, geometry, aerodynamic and propulsion constants of the X-8 (SI, radians)."""

    m: float
    J_x: float
    J_y: float
    J_z: float
    J_xz: float
    S: float
    b: float
    c: float
    S_prop: float
    rho: float
    k_motor: float
    k_T_p: float
    k_Omega: float
    e: float
    C_L_0: float
    C_L_alpha: float
    C_L_q: float
    C_L_delta_e: float
    C_D_p: float
    C_D_q: float
    C_D_delta_e: float
    C_m_0: float
    C_m_alpha: float
    C_m_q: float
    C_m_delta_e: float
    C_prop: float
    M: float
    alpha_0: float
    C_Y_0: float
    C_Y_beta: float
    C_Y_p: float
    C_Y_r: float
    C_Y_delta_a: float
    C_l_0: float
    C_l_beta: float
    C_l_p: float
    C_l_r: float
    C_l_delta_a: float
    C_n_0: float
    C_n_beta: float
    C_n_p: float
    C_n_r: float
    C_n_delta_a: float


X8_SYMBOLS: tuple[str, ...] = tuple(f.name for f in fields(X8SymbolCoefficients))
"""The thesis symbols of :class:`X8SymbolCoefficients`, in declaration order."""
