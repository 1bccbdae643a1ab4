"""The contact model (Section VI-B states) and the injected errors (Table I, backlash)."""

from __future__ import annotations

import math

import numpy as np

from octscan.control.contact_state import ContactState, EtaLevels
from octscan.world.contact_model import contact_state, oct_gap_mm
from octscan.world.disturbance import Backlash, perturb_in_cone
from octscan.world.scene import tissue_plane

PLANE = tissue_plane([0.0, 0.0, -1.0], 50.0)  # z = 50, facing the camera


def test_gap_is_measured_in_the_imaging_plane_minus_the_sheath():
    n_parallel = np.array([1.0, 0.0, 0.0])
    assert math.isclose(oct_gap_mm(np.array([0, 0, 48.0]), n_parallel, PLANE, 0.5), 1.5)
    tilted = np.array([math.cos(0.3), 0.0, math.sin(0.3)])  # 0.3 rad towards the tissue
    h = 2.0
    expected = h / math.cos(0.3) - 0.5
    assert math.isclose(oct_gap_mm(np.array([0, 0, 50 - h]), tilted, PLANE, 0.5), expected)
    assert oct_gap_mm(np.array([0, 0, 40.0]), np.array([0, 0, 1.0]), PLANE, 0.5) == math.inf


def test_three_states_within_the_perception_depth():
    assert contact_state(-0.2, 3.0) is ContactState.CONTACT
    assert contact_state(0.0, 3.0) is ContactState.CONTACT
    assert contact_state(0.01, 3.0) is ContactState.NEAR
    assert contact_state(3.0, 3.0) is ContactState.NEAR
    assert contact_state(3.01, 3.0) is ContactState.NO_OBJECT
    assert contact_state(math.inf, 3.0) is ContactState.NO_OBJECT


def test_eta_approaches_fast_then_slow_and_retracts_in_contact():
    eta = EtaLevels()
    e1, e2, e3 = (eta.for_state(s) for s in ContactState)
    assert e1 > e2 > 0 > e3 and -e3 < e2  # Section IV-D


def test_the_disturbed_normal_stays_inside_the_cone():
    rng = np.random.default_rng(0)
    m = np.array([-0.5, 0.0, -0.866025])
    m /= np.linalg.norm(m)
    for solid in (False, True):
        angles = [
            math.acos(min(1.0, float(perturb_in_cone(m, math.radians(62), rng, solid) @ m)))
            for _ in range(4000)
        ]
        assert max(angles) <= math.radians(31) + 1e-9
        assert max(angles) > math.radians(30)
    np.testing.assert_allclose(perturb_in_cone(m, 0.0, rng), m)


def test_backlash_holds_the_output_until_the_slack_is_taken_up():
    b = Backlash(width=0.2, initial=0.0)
    assert b(0.05) == 0.0
    assert math.isclose(b(0.5), 0.4)
    assert math.isclose(b(0.45), 0.4)  # reversal inside the dead band
    assert math.isclose(b(0.1), 0.2)
