"""The mapping module of Fig. 3 (configuration q <-> joint space x) and J_c of eq. (1)."""

from __future__ import annotations

import numpy as np
import pytest

from octscan.errors import ConfigError
from octscan.kinematics.endoscope import camera_translation, straight_jc
from octscan.kinematics.mapping import JointMapping


def test_default_mapping_parameters(mapping, scenario):
    r = scenario.config.robot
    assert mapping.bending_tendon_offset_mm == r.bending_tendon_offset_mm
    g = r.endoscope_bending_length_mm / (2 * r.endoscope_tendon_offset_mm)
    np.testing.assert_allclose(mapping.J_c, [[g, 0], [0, g], [0, 0]], rtol=1e-15)


def test_round_trip_q_to_x_to_q(mapping, random_q):
    for q in random_q:
        x = mapping.to_joints(q)
        np.testing.assert_allclose(mapping.to_configuration(x), q, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(
            mapping.to_joints(mapping.to_configuration(x)), x, rtol=1e-12, atol=1e-12
        )


def test_round_trip_with_a_general_invertible_jc(random_q):
    jc = np.array([[14.0, 2.5], [-1.5, 16.0], [0.0, 0.0]])
    m = JointMapping(bending_tendon_offset_mm=0.9, J_c=jc)
    for q in random_q:
        np.testing.assert_allclose(m.to_configuration(m.to_joints(q)), q, rtol=1e-12, atol=1e-12)


def test_joint_space_components(mapping, random_q):
    """Rotation and insertion pass through; the tendon pull is r * beta; J_c q_m = [q_x, q_y, 0]."""
    for q in random_q:
        x = mapping.to_joints(q)
        assert x[0] == q[0] and x[2] == q[2]
        assert x[1] == pytest.approx(mapping.bending_tendon_offset_mm * q[1], rel=1e-15)
        np.testing.assert_allclose(mapping.J_c @ x[3:5], [q[3], q[4], 0.0], atol=1e-12)
        np.testing.assert_allclose(mapping.J_c @ x[3:5], camera_translation(q[3:5]), atol=1e-12)


def test_straight_jc_is_slope_of_constant_curvature_deflection(fd):
    """Tip deflection L (1 - cos th)/th with th = dl / r has slope L / (2 r) at dl = 0."""
    L, r = 185.0, 6.0

    def lateral(dl):
        th = dl[0] / r
        return np.array([L * (1 - np.cos(th)) / th])

    slope = fd(lateral, np.array([1e-3]), 1e-4)[0, 0]
    assert straight_jc(L, r)[0, 0] == pytest.approx(slope, rel=1e-6)
    np.testing.assert_array_equal(straight_jc(L, r)[2], [0.0, 0.0])


@pytest.mark.parametrize(
    "jc",
    [
        np.array([[1.0, 2.0], [2.0, 4.0], [0.0, 0.0]]),  # singular x-y block
        np.zeros((3, 2)),
        np.array([[1.0, 0.0], [0.0, 1e-12], [0.0, 0.0]]),  # numerically singular
        np.eye(2),  # wrong shape
        np.eye(3),
        np.ones((3, 2, 1)),
        np.array([[1.0, 0.0], [0.0, np.nan], [0.0, 0.0]]),
        np.array([[np.inf, 0.0], [0.0, 1.0], [0.0, 0.0]]),
    ],
)
def test_invalid_jc_raises_config_error(jc):
    with pytest.raises(ConfigError) as info:
        JointMapping(bending_tendon_offset_mm=1.2, J_c=jc)
    assert info.value.key == "robot.J_c"


@pytest.mark.parametrize("offset", [0.0, -1.0, float("nan")])
def test_invalid_tendon_offset_raises_config_error(offset):
    with pytest.raises(ConfigError) as info:
        JointMapping(bending_tendon_offset_mm=offset, J_c=straight_jc(185.0, 6.0))
    assert info.value.key == "robot.bending_tendon_offset_mm"
