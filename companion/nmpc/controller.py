"""The NMPC controller the companion daemon calls: reference handling around one RTI solver.

Usage per control period ``dt_s``::

    ctl = NmpcController(formulation, rti_settings)
    ctl.set_reference(uav_plan, t_s, state)        # on every new plan (blended, re-timed)
    setpoint = ctl.step(t_s, state)                # feedback now, then prepare for t_s + dt_s

or split explicitly, to keep the latency to the feedback phase only::

    ctl.prepare(t_next_s)                          # while waiting for the next state
    setpoint = ctl.feedback(t_next_s, state)       # as soon as the state arrives

The first :meth:`NmpcController.set_reference` initialises the trajectory guess from the state
it is given, so even the first feedback can be prepared ahead.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from companion.nmpc.flyable import EntryState, RefineSettings, refine_plan
from companion.nmpc.formulations import Formulation, stage_params
from companion.nmpc.reference import BlendSettings, HermiteReference, Reference, switch_reference
from companion.nmpc.rti import RtiResult, RtiSettings, RtiSolver
from companion.nmpc.types import AircraftState, AttitudeSetpoint
from protocol.flight_log import Channel
from protocol.plan import UavPlan

FloatArray = NDArray[np.float64]


@dataclass(frozen=True, kw_only=True)
class StepTiming:
    """CPU and wall seconds of the last preparation and feedback phases."""

    prepare_cpu_s: float
    prepare_wall_s: float
    feedback_cpu_s: float
    feedback_wall_s: float


class NmpcController:
    """Receding-horizon tracking of a UAV plan's timed path with real-time iterations."""

    def __init__(
        self,
        formulation: Formulation,
        rti_settings: RtiSettings,
        blend_settings: BlendSettings | None = None,
        wind_ned_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0),
        refine: RefineSettings | None = None,
    ) -> None:
        self.formulation = formulation
        self.refine = refine
        self.last_entry: EntryState | None = None
        self.spec = formulation.spec
        self.solver = RtiSolver(formulation.spec, rti_settings)
        self.blend_settings = blend_settings or BlendSettings()
        self.wind_ned_m_s = np.asarray(wind_ned_m_s, dtype=float)
        self.reference: Reference | None = None
        self.last_result: RtiResult | None = None
        self._prepared_for_s: float | None = None
        self._solution_t_s: float | None = None
        self._prepare_cpu_s = 0.0
        self._prepare_wall_s = 0.0
        self._grid: FloatArray = np.arange(self.spec.horizon + 1, dtype=float) * self.spec.dt_s

    @property
    def backend(self) -> str:
        """``"compiled"`` or ``"interpreted"``: how the casadi derivatives are evaluated."""
        return self.solver.backend

    def set_wind(self, wind_ned_m_s: tuple[float, float, float]) -> None:
        """The wind estimate used in the prediction from now on (a prepared QP is re-prepared)."""
        self.wind_ned_m_s = np.asarray(wind_ned_m_s, dtype=float)
        self._prepared_for_s = None

    def set_reference(self, plan: UavPlan, t_s: float, state: AircraftState) -> None:
        """Follow ``plan`` from ``t_s`` on, blending from the current reference (thesis 10.3).

        With ``refine`` settings the reference is the plan's tokens refined into a flyable
        path (:func:`~companion.nmpc.flyable.refine_plan`: turns within the turn radius, the
        nodes' arrival times kept) from where the UAV is at ``t_s`` (:attr:`last_entry`);
        without, the interpolated ``plan.path`` as it is.
        """
        new: Reference
        if self.refine is not None:
            self.last_entry = self.entry_state(t_s, state)
            new = refine_plan(plan.tokens, self.refine, self.last_entry)
        else:
            new = HermiteReference.from_path(plan.path, source=f"plan for {plan.uav_id}")
        self.set_reference_trajectory(new, t_s, state)

    def entry_state(self, t_s: float, state: AircraftState) -> EntryState:
        """The UAV's position and ground velocity at ``t_s``: where a refined plan starts."""
        vel = np.asarray(state.vel_air_ned_m_s, dtype=float) + self.wind_ned_m_s
        return EntryState(t_s=t_s, pos_ned_m=state.pos_ned_m,
                          vel_ned_m_s=(float(vel[0]), float(vel[1]), float(vel[2])))

    def set_reference_trajectory(self, new: Reference, t_s: float, state: AircraftState) -> None:
        """As :meth:`set_reference` for an already interpolated reference."""
        self.reference = switch_reference(
            self.reference, new, t_s, np.asarray(state.pos_ned_m, dtype=float), self.blend_settings
        )
        self._prepared_for_s = None  # the prepared QP holds the old reference
        if self._solution_t_s is None:
            self._initialise(t_s, self.formulation.state_vector(state))

    def _initialise(self, t_s: float, x0: FloatArray) -> None:
        """First trajectory guess: hold the formulation's initial input from ``x0``."""
        if not np.all(np.isfinite(x0)):
            raise ValueError("NmpcController: the first state holds non-finite values")
        self.solver.reset(x0, self.formulation.initial_input(x0), self.stage_params_at(t_s))
        self._solution_t_s = t_s

    def stage_params_at(self, t_s: float) -> FloatArray:
        """Stage parameters (wind, reference position and velocity) on the grid from ``t_s``."""
        if self.reference is None:
            raise RuntimeError("NmpcController: no reference set (call set_reference first)")
        pos, vel = self.reference.sample(np.asarray(t_s + self._grid, dtype=np.float64))
        return stage_params(self.wind_ned_m_s, pos, vel)

    def prepare(self, t_s: float) -> None:
        """Preparation phase for a feedback at ``t_s``: shift, linearise, load the QP."""
        cpu0, wall0 = time.process_time(), time.perf_counter()
        if self._solution_t_s is not None:
            steps = round((t_s - self._solution_t_s) / self.spec.dt_s)
            for _ in range(max(0, min(steps, self.spec.horizon))):
                self.solver.shift()
            self._solution_t_s += steps * self.spec.dt_s
        self.solver.prepare(self.stage_params_at(t_s))
        self._prepared_for_s = t_s
        self._prepare_cpu_s = time.process_time() - cpu0
        self._prepare_wall_s = time.perf_counter() - wall0

    def feedback(self, t_s: float, state: AircraftState) -> AttitudeSetpoint:
        """Feedback phase: the setpoint for ``state`` measured at ``t_s``."""
        x0 = self.formulation.state_vector(state)
        if self._solution_t_s is None:
            self._initialise(t_s, x0)
        if self._prepared_for_s is None or abs(self._prepared_for_s - t_s) > 0.5 * self.spec.dt_s:
            self.prepare(t_s)
        result = self.solver.feedback(x0)
        self._solution_t_s = t_s
        self._prepared_for_s = None
        self.last_result = result
        return self.formulation.setpoint(t_s, result)

    def step(self, t_s: float, state: AircraftState) -> AttitudeSetpoint:
        """Feedback at ``t_s``, then prepare the next step at ``t_s + dt_s``."""
        setpoint = self.feedback(t_s, state)
        self.prepare(t_s + self.spec.dt_s)
        return setpoint

    @property
    def name(self) -> str:
        """The formulation's name (``thesis`` or ``guidance``)."""
        return self.spec.name

    @property
    def log_channels(self) -> tuple[tuple[Channel, ...], tuple[Channel, ...]]:
        """(inputs, states) the flight log records of this NMPC, with their bounds and trim."""
        return self.formulation.input_channels, self.formulation.state_channels

    @property
    def timing(self) -> StepTiming:
        """Time of the last preparation and the last feedback."""
        fb = self.last_result
        return StepTiming(
            prepare_cpu_s=self._prepare_cpu_s,
            prepare_wall_s=self._prepare_wall_s,
            feedback_cpu_s=fb.feedback_cpu_s if fb else 0.0,
            feedback_wall_s=fb.feedback_wall_s if fb else 0.0,
        )
