"""The lens' motion along the tissue per step, ||(I - m m^T) J_r Delta q||, limited to b.

Through the images the registered probe jumps from step to step and the image task chases the
jumps; the limit scales a step whose motion along the tissue exceeds b back to b (keeping its
direction, and every constraint that Delta q = 0 meets), and leaves smaller steps alone. The
controller applies it only near the desired point (image error within Algorithm 1's e_i,t), so
an approach from far away is not slowed.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from octscan.config import load_config
from octscan.control.contact_state import ContactState
from octscan.control.controller import Controller, Observation
from octscan.control.limits.lens_step import limit_lens_step, tangent_motion_mm
from octscan.scan.scenario import build_scenario, lens_step_bound_mm

RNG = np.random.default_rng(3)
J_R = RNG.normal(size=(3, 5))
M = np.array([0.0, 0.0, -1.0])


def test_motion_along_m_is_not_motion_along_the_tissue():
    J = np.zeros((3, 5))
    J[:, 2] = M  # insertion moves the lens along m only
    assert tangent_motion_mm(J, M, np.array([0, 0, 0.3, 0, 0])) == pytest.approx(0.0)


@settings(max_examples=200, deadline=None)
@given(
    st.lists(st.floats(-2.0, 2.0), min_size=5, max_size=5),
    st.floats(0.01, 1.0),
)
def test_the_limited_step_moves_at_most_b_along_the_tissue_in_the_same_direction(dq, b):
    dq = np.array(dq)
    out = limit_lens_step(J_R, M, dq, b)
    assert tangent_motion_mm(J_R, M, out) <= b * (1 + 1e-9)
    if tangent_motion_mm(J_R, M, dq) <= b:
        assert np.array_equal(out, dq)
    else:
        scale = out @ dq / (dq @ dq)
        assert 0 < scale < 1
        np.testing.assert_allclose(out, scale * dq, atol=1e-12)


def test_a_bound_must_be_positive():
    with pytest.raises(ValueError, match="bound_mm"):
        limit_lens_step(J_R, M, np.zeros(5), 0.0)


def test_the_default_is_the_bscan_spacing_in_images_mode_with_sub_points_else_off():
    def bound(*overrides: str) -> float | None:
        return lens_step_bound_mm(load_config(None, list(overrides)))

    assert bound("perception.mode=model") is None
    assert bound("perception.mode=images") == 0.1
    assert bound("perception.mode=images", "path.bscan_spacing_mm=0.25") == 0.25
    # One step per point (the paper's setup): a limit of the points' spacing would leave the
    # lens behind its desired point.
    assert bound("perception.mode=images", "path.bscan_spacing_mm=1.0") is None
    assert bound("perception.mode=images", "control.lens_step_bound=false") is None
    assert bound("control.lens_step_bound_mm=0.2") == 0.2


def _observation(scenario, error_px: float, bound_mm: float | None) -> Observation:
    model = scenario.model.probe(scenario.q_initial)
    return Observation(
        model=model,
        n=model.n,
        s_m_px=model.s_ck_px,
        p_d_px=model.s_ck_px + np.array([error_px, 0.0]),
        m=scenario.plane.m,
        contact=ContactState.CONTACT,
        lens_step_bound_mm=bound_mm,
    )


@pytest.mark.parametrize(("error_px", "limited"), [(5.0, True), (40.0, False)])
def test_the_controller_limits_tracking_steps_not_approaches(error_px, limited):
    scenario = build_scenario(load_config(None, []))
    obs = _observation(scenario, error_px, 0.05)
    step = Controller(scenario.controller).step(obs)
    unlimited = Controller(scenario.controller).step(_observation(scenario, error_px, None))
    moved = tangent_motion_mm(obs.model.J_r, step.m, step.dq)
    moved_free = tangent_motion_mm(obs.model.J_r, unlimited.m, unlimited.dq)
    assert moved_free > 0.05  # the QP alone asks for more than the limit
    if limited:
        assert moved == pytest.approx(0.05, rel=1e-9)
    else:
        assert moved == pytest.approx(moved_free, rel=1e-9)
