"""Timed references from plan paths, and the blended, re-timed switch between plans."""

from __future__ import annotations

import numpy as np
import pytest

from companion.nmpc.evaluation import legs_plan
from companion.nmpc.reference import (
    BlendedReference,
    BlendSettings,
    HermiteReference,
    ReferenceError,
    switch_reference,
)
from protocol.plan import PathSample


def _ref(shift_s: float = 0.0, offset_e_m: float = 0.0) -> HermiteReference:
    plan = legs_plan(
        "u", [(0, offset_e_m, -100), (900, offset_e_m, -100), (900, 600 + offset_e_m, -100)], 18.0
    )
    return HermiteReference(
        t_s=np.array([s.t_s for s in plan.path]) + shift_s,
        pos_ned_m=np.array([s.pos_ned_m for s in plan.path]),
        vel_ned_m_s=np.array([s.vel_ned_m_s for s in plan.path]),
    )


def test_hermite_passes_through_samples_with_their_velocities() -> None:
    ref = _ref()
    pos, vel = ref.sample(ref.t_s)
    np.testing.assert_allclose(pos, ref.pos_ned_m, atol=1e-9)
    np.testing.assert_allclose(vel, ref.vel_ned_m_s, atol=1e-9)
    # Velocity is the time derivative of position between samples.
    t = np.array([12.3, 47.1])
    p1, v1 = ref.sample(t)
    p2, _ = ref.sample(t + 1e-5)
    np.testing.assert_allclose((p2 - p1) / 1e-5, v1, atol=1e-3)


def test_bad_paths_are_rejected_naming_the_field() -> None:
    s = PathSample(t_s=0.0, pos_ned_m=(0, 0, 0), vel_ned_m_s=(1, 0, 0))
    with pytest.raises(ReferenceError, match="at least 2"):
        HermiteReference.from_path([s], source="plan for u1")
    with pytest.raises(ReferenceError, match=r"path\[1\].t_s"):
        HermiteReference.from_path([s, s], source="plan for u1")


def test_switch_is_continuous_retimed_and_ends_on_the_new_plan() -> None:
    old = _ref()
    new = _ref(shift_s=4.0, offset_e_m=20.0)  # the new plan is 4 s late and 20 m to the east
    t_switch = 20.0
    uav_pos = old.sample(np.array([t_switch]))[0][0]
    ref = switch_reference(old, new, t_switch, uav_pos, BlendSettings())
    assert isinstance(ref, BlendedReference)
    assert ref.offset_s == pytest.approx(4.0, abs=0.1)  # re-timed onto where the UAV is
    p_sw, v_sw = ref.sample(np.array([t_switch]))
    p_old, v_old = old.sample(np.array([t_switch]))
    np.testing.assert_allclose(p_sw, p_old, atol=1e-9)
    np.testing.assert_allclose(v_sw, v_old, atol=1e-9)
    t_after = np.array([ref.t_end_s + 1.0, ref.t_end_s + 10.0])
    np.testing.assert_allclose(ref.sample(t_after)[0], new.sample(t_after)[0], atol=1e-9)
    # The blended reference moves smoothly: no speed jump larger than the plans' own (corners).
    t = np.arange(t_switch, ref.t_end_s, 0.1)

    def max_speed_step(r: HermiteReference | BlendedReference) -> float:
        return float(np.max(np.abs(np.diff(np.linalg.norm(r.sample(t)[1], axis=1)))))

    assert max_speed_step(ref) <= max(max_speed_step(old), max_speed_step(new)) + 0.05
    assert (
        np.max(np.linalg.norm(ref.sample(t)[1], axis=1)) < 18.0 * (1 + BlendSettings().max_retime_rate) + 1.0
    )


def test_a_uav_far_behind_the_old_reference_is_blended_onto_a_new_plan_starting_at_it_quickly() -> None:
    """The old reference ran 300 m ahead of the UAV; the new plan's reference starts at the UAV. The
    blend is sized by how far the UAV is from the new reference, not from the old one (sized by
    that it would last minutes and keep the UAV on the stale plan)."""
    old = _ref()
    t_switch = 30.0
    uav_pos = old.sample(np.array([t_switch - 300.0 / 18.0]))[0][0]  # 300 m behind on the old plan
    east_m_s = np.array([0.0, 18.0, 0.0])
    new = HermiteReference(t_s=np.array([t_switch, t_switch + 20.0]),
                           pos_ned_m=np.array([uav_pos, uav_pos + 20.0 * east_m_s]),
                           vel_ned_m_s=np.array([east_m_s, east_m_s]))
    ref = switch_reference(old, new, t_switch, uav_pos, BlendSettings())
    assert isinstance(ref, BlendedReference)
    assert ref.blend_s == pytest.approx(BlendSettings().min_blend_s)
    t_after = np.array([t_switch + BlendSettings().min_blend_s])
    np.testing.assert_allclose(ref.sample(t_after)[0], new.sample(t_after)[0], atol=1e-9)
