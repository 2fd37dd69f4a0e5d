"""Timed reference trajectories from the crude plan, and jolt-free switching between plans.

:class:`HermiteReference` interpolates ``UavPlan.path`` (samples at the planner's dt, typically
5 s) to any time with cubic Hermite segments that honour the sampled velocities, so position and
velocity are continuous. :class:`BlendedReference` answers thesis 10.3: when a new plan arrives
its time base is re-aligned to where the UAV is (a skewed plan would otherwise make the NMPC
race or brake to meet the new phase), and the reference moves from the old to the new plan
through a smoothstep blend while that time offset decays to zero at a bounded rate.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from protocol.plan import PathSample

FloatArray = NDArray[np.float64]


class Reference(Protocol):
    """A timed NED reference: ``sample(t_s[K]) -> (pos_ned_m[K,3], vel_ned_m_s[K,3])``."""

    def sample(self, t_s: FloatArray) -> tuple[FloatArray, FloatArray]: ...


def tracking_errors(reference: Reference, t_s: float,
                    pos_ned_m: tuple[float, float, float]) -> tuple[float, float]:
    """Horizontal distance (m) from the reference's position at ``t_s``, and how far ahead of it
    along its course the UAV is in seconds at its speed (< 0: behind; NaN when the reference
    stands still)."""
    ref_pos, ref_vel = reference.sample(np.array([t_s]))
    offset = np.asarray(pos_ned_m[:2], dtype=float) - ref_pos[0, :2]
    speed_sq = float(ref_vel[0, 0] ** 2 + ref_vel[0, 1] ** 2)
    along_s = float(offset @ ref_vel[0, :2]) / speed_sq if speed_sq > 1.0 else float("nan")
    return float(np.hypot(offset[0], offset[1])), along_s


class ReferenceError(ValueError):
    """A plan path that cannot serve as a reference (too short, times not increasing, non-finite)."""


@dataclass(frozen=True, kw_only=True, eq=False)
class HermiteReference:
    """Cubic Hermite interpolation of timed path samples; linear extrapolation outside them.

    Each segment is stored as its cubic in the time since the segment start (Horner form),
    with a linear segment before the first and after the last sample, so sampling is one
    search and one polynomial evaluation, without masks.
    """

    t_s: FloatArray
    pos_ned_m: FloatArray
    vel_ned_m_s: FloatArray
    _t_origin: FloatArray = field(init=False, repr=False)
    _coef: FloatArray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        t, p, v = self.t_s, self.pos_ned_m, self.vel_ned_m_s
        h = np.diff(t)[:, None]
        dp = p[1:] - p[:-1]
        # Segment k: p(tau) = p_k + v_k tau + c2 tau^2 + c3 tau^3 on [t_k, t_k+1], tau = t - t_k.
        c2 = (3 * dp - h * (2 * v[:-1] + v[1:])) / h**2
        c3 = (h * (v[:-1] + v[1:]) - 2 * dp) / h**3
        zero = np.zeros((1, 3))
        coef = np.stack(
            [
                np.concatenate([p[:1], p[:-1], p[-1:]]),
                np.concatenate([v[:1], v[:-1], v[-1:]]),
                np.concatenate([zero, c2, zero]),
                np.concatenate([zero, c3, zero]),
            ],
            axis=1,
        )
        object.__setattr__(self, "_t_origin", np.concatenate([t[:1], t]))
        object.__setattr__(self, "_coef", coef)

    @classmethod
    def from_path(
        cls, path: tuple[PathSample, ...] | list[PathSample], source: str = "plan"
    ) -> HermiteReference:
        """Build from ``UavPlan.path``; :class:`ReferenceError` names ``source`` and the reason."""
        if len(path) < 2:
            raise ReferenceError(f"{source}: field 'path' needs at least 2 samples, got {len(path)}")
        t = np.array([s.t_s for s in path], dtype=float)
        pos = np.array([s.pos_ned_m for s in path], dtype=float)
        vel = np.array([s.vel_ned_m_s for s in path], dtype=float)
        if not (np.all(np.isfinite(t)) and np.all(np.isfinite(pos)) and np.all(np.isfinite(vel))):
            raise ReferenceError(f"{source}: field 'path' holds non-finite values")
        if np.any(np.diff(t) <= 0):
            k = int(np.argmax(np.diff(t) <= 0))
            raise ReferenceError(f"{source}: field 'path[{k + 1}].t_s' is not after path[{k}].t_s")
        return cls(t_s=t, pos_ned_m=pos, vel_ned_m_s=vel)

    def sample(self, t_s: FloatArray) -> tuple[FloatArray, FloatArray]:
        t = np.asarray(t_s, dtype=float)
        # Segment 0 is the extrapolation before t_s[0]; segment i >= 1 starts at t_s[i - 1]; the
        # last (linear) one starts at t_s[-1] and agrees with the last cubic there.
        seg = np.searchsorted(self.t_s, t, side="right")
        tau = (t - self._t_origin[seg])[:, None]
        c = self._coef[seg]
        c1, c2, c3 = c[:, 1], c[:, 2], c[:, 3]
        pos = c[:, 0] + tau * (c1 + tau * (c2 + tau * c3))
        vel = c1 + tau * (2 * c2 + 3 * tau * c3)
        return pos, vel


def _smoothstep(x: FloatArray) -> tuple[FloatArray, FloatArray]:
    """``3x^2 - 2x^3`` on [0, 1] (clamped) and its derivative."""
    xc = np.clip(x, 0.0, 1.0)
    inside = (x > 0.0) & (x < 1.0)
    return 3 * xc**2 - 2 * xc**3, np.where(inside, 6 * xc - 6 * xc**2, 0.0)


@dataclass(frozen=True, kw_only=True)
class BlendSettings:
    """How plan switches are smoothed.

    ``min_blend_s`` is the shortest spatial blend (and the shortest re-timing); the blend is
    longer when the plans lie far apart, so the reference moves across at no more than about
    ``max_blend_speed_m_s``; ``max_retime_rate`` bounds how fast the re-timing
    offset may decay (0.1 = the UAV gains or loses at most ~10 % on the new plan's schedule);
    ``max_skew_s`` is how far the new plan's time base is searched for the UAV's position.
    """

    min_blend_s: float = 8.0
    max_blend_speed_m_s: float = 2.0
    max_retime_rate: float = 0.1
    max_skew_s: float = 30.0
    search_step_s: float = 0.05

    @classmethod
    def hard(cls) -> BlendSettings:
        """A switch as the thesis made it: the new plan at once, on its own time base (for comparison)."""
        return cls(min_blend_s=1e-3, max_blend_speed_m_s=1e9, max_retime_rate=1e9, max_skew_s=0.0)


@dataclass(frozen=True, kw_only=True, eq=False)
class BlendedReference:
    """``(1 - w) old(t) + w new(t + delta(t))`` with smoothstep weights from ``t_switch_s``.

    The spatial blend ``w`` runs over ``blend_s``; the re-timing ``delta(t) = offset_s (1 - r(t))``
    fades over ``retime_s`` (longer for a larger skew, so the schedule is caught up at a
    bounded rate). The new plan is thus first followed on a time base shifted to where the UAV
    is, and its own timing is restored gradually.
    """

    old: Reference
    new: Reference
    t_switch_s: float
    blend_s: float
    offset_s: float
    retime_s: float

    @property
    def t_end_s(self) -> float:
        """When blend and re-timing are over and the reference equals the new plan."""
        return self.t_switch_s + max(self.blend_s, self.retime_s)

    def sample(self, t_s: FloatArray) -> tuple[FloatArray, FloatArray]:
        t = np.asarray(t_s, dtype=float)
        w, dw_dx = _smoothstep((t - self.t_switch_s) / self.blend_s)
        r, dr_dx = _smoothstep((t - self.t_switch_s) / self.retime_s)
        delta = self.offset_s * (1 - r)
        ddelta = -self.offset_s * dr_dx / self.retime_s
        p_old, v_old = self.old.sample(t)
        p_new, v_new = self.new.sample(t + delta)
        wc, dwc = w[:, None], (dw_dx / self.blend_s)[:, None]
        pos = (1 - wc) * p_old + wc * p_new
        vel = (1 - wc) * v_old + wc * v_new * (1 + ddelta[:, None]) + dwc * (p_new - p_old)
        return pos, vel


def switch_reference(
    current: Reference | None,
    new: Reference,
    t_s: float,
    pos_ned_m: FloatArray,
    settings: BlendSettings,
) -> Reference:
    """The reference to follow from ``t_s`` on when plan ``new`` replaces ``current``.

    Without a current reference the new one is used as is. Otherwise the new plan's time
    offset is the one that puts its reference closest to the UAV's position ``pos_ned_m``
    (within ``max_skew_s``), and the switch is a :class:`BlendedReference`. Its spatial blend
    is sized by the distance from the UAV to the new reference there. A finished blend
    is collapsed first, so switches never nest deeper than one level of history.
    """
    if current is None:
        return new
    if isinstance(current, BlendedReference) and t_s >= current.t_end_s:
        current = current.new
    taus = np.arange(
        -settings.max_skew_s, settings.max_skew_s + settings.search_step_s, settings.search_step_s
    )
    pos_new, _ = new.sample(t_s + taus)
    dist = np.linalg.norm(pos_new - np.asarray(pos_ned_m)[None, :], axis=1)
    # Prefer the smallest skew among near-equal distances (a loop passing the same point twice).
    score = dist + 1e-3 * np.abs(taus)
    best = int(np.argmin(score))
    offset = float(taus[best])
    # The blend carries the UAV across from where it flies to the new plan: the gap is measured
    # from the UAV, not from the old reference, which lies hundreds of metres ahead of a UAV
    # that fell behind it (a blend sized by that would keep the stale plan for minutes).
    gap_m = float(np.linalg.norm(pos_new[best] - np.asarray(pos_ned_m)))
    blend_s = max(settings.min_blend_s, 1.5 * gap_m / settings.max_blend_speed_m_s)
    # The smoothstep's peak slope is 1.5: this keeps |d delta / dt| <= max_retime_rate.
    retime_s = max(settings.min_blend_s, 1.5 * abs(offset) / settings.max_retime_rate)
    return BlendedReference(
        old=current, new=new, t_switch_s=t_s, blend_s=blend_s, offset_s=offset, retime_s=retime_s
    )
