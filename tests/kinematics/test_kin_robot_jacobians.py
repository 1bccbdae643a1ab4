"""Eqs. (2)-(5) and (18): analytic Jacobians of RobotModel.probe equal central finite differences.

Every check runs at N_RANDOM seeded configurations within the joint limits and reports the worst
relative Frobenius error ||J - J_fd||_F / ||J||_F, which must be < 1e-6.
"""

from __future__ import annotations

import numpy as np
import pytest

from octscan.kinematics.camera import MIN_DEPTH_MM
from octscan.kinematics.robot import E_3x2

TOL = 1e-6
H = 1e-6


def _worst(errors: list[tuple[float, np.ndarray]]) -> tuple[float, np.ndarray]:
    return max(errors, key=lambda e: e[0])


def test_joint_limits_are_those_of_the_setup(q_limits):
    lo, hi = q_limits
    np.testing.assert_array_equal(lo, [-4.71, -2.1, 0.0, -30.0, -30.0])
    np.testing.assert_array_equal(hi, [6.28, 2.1, 100.0, 30.0, 30.0])


def test_J_ins_is_derivative_of_lens_position_in_current_camera(model, random_q, fd, rel_err):
    errors = []
    for q in random_q:
        J_fd = fd(lambda qi, q=q: model.probe(np.r_[qi, q[3:]]).t_ck_oct, q[:3], H)
        errors.append((rel_err(model.probe(q).J_ins, J_fd), q))
    err, q = _worst(errors)
    assert err < TOL, f"J_ins rel. error {err:.2e} at q={q}"


def test_J_r_is_derivative_of_lens_position_in_initial_camera(model, random_q, fd, rel_err):
    errors = []
    for q in random_q:
        J_r = model.probe(q).J_r
        assert J_r.shape == (3, 5)
        errors.append((rel_err(J_r, fd(lambda x: model.probe(x).t_c0_oct, q, H)), q))
    err, q = _worst(errors)
    assert err < TOL, f"J_r rel. error {err:.2e} at q={q}"


def test_J_r_is_J_ins_next_to_E(model, random_q):
    """Eq. (3): J_r = [J_ins E]; the camera translation moves the lens 1:1 in x-y of F_c0."""
    for q in random_q[:32]:
        p = model.probe(q)
        np.testing.assert_array_equal(p.J_r[:, :3], p.J_ins)
        np.testing.assert_array_equal(p.J_r[:, 3:], E_3x2)
        np.testing.assert_allclose(p.t_c0_oct - p.t_ck_oct, [q[3], q[4], 0.0], atol=1e-12)


def _in_front(model, q) -> bool:
    return model.probe(q).t_c0_oct[2] > MIN_DEPTH_MM


def test_image_jacobian_J_is_derivative_of_lens_pixel(model, random_q, fd, rel_err):
    """Eq. (4): J = L_s J_r = d p_c0 / dq; configurations projecting behind the camera skipped."""
    errors = []
    for q in random_q:
        if not _in_front(model, q):
            continue
        J_fd = fd(lambda x: model.probe(x).p_c0_px, q, H)
        if not np.all(np.isfinite(J_fd)):
            continue
        p = model.probe(q)
        assert p.J.shape == (2, 5)
        np.testing.assert_allclose(p.J, model.camera.interaction_matrix(p.t_c0_oct) @ p.J_r)
        errors.append((rel_err(p.J, J_fd), q))
    assert len(errors) >= 200, f"only {len(errors)} configurations in front of the camera"
    err, q = _worst(errors)
    assert err < TOL, f"J rel. error {err:.2e} at q={q}"


def test_J_d_is_derivative_of_probe_direction(model, random_q, fd, rel_err):
    """Eq. (5): J_d = dn / d[alpha, beta]; n does not depend on d, q_x, q_y."""
    errors = []
    for q in random_q:
        p = model.probe(q)
        assert p.J_d.shape == (3, 2)
        J_fd = fd(lambda x: model.probe(x).n, q, H)
        np.testing.assert_allclose(J_fd[:, 2:], 0.0, atol=1e-9)
        errors.append((rel_err(p.J_d, J_fd[:, :2]), q))
    err, q = _worst(errors)
    assert err < TOL, f"J_d rel. error {err:.2e} at q={q}"


def test_J_m_ins_is_derivative_of_lens_pixel_in_current_image(model, random_q, fd, rel_err):
    """Eq. (18): J_m_ins = L_s(t_ck) J_ins = d s_ck / d q_ins."""
    errors = []
    for q in random_q:
        if not _in_front(model, q):
            continue
        J_fd = fd(lambda qi, q=q: model.probe(np.r_[qi, q[3:]]).s_ck_px, q[:3], H)
        if not np.all(np.isfinite(J_fd)):
            continue
        p = model.probe(q)
        assert p.J_m_ins.shape == (2, 3)
        errors.append((rel_err(p.J_m_ins, J_fd), q))
    assert len(errors) >= 200
    err, q = _worst(errors)
    assert err < TOL, f"J_m_ins rel. error {err:.2e} at q={q}"


@pytest.mark.parametrize("where", ["arc", "probe"])
def test_point_ck_jacobian_along_the_instrument(model, random_q, fd, rel_err, where):
    s = model.instrument.bending_length_mm
    rng = np.random.default_rng(7)
    errors = []
    for q in random_q:
        sigma = rng.uniform(0.5, s - 1e-3) if where == "arc" else rng.uniform(s, s + 40.0)
        t, J = model.point_ck(q[:3], sigma)
        assert t.shape == (3,) and J.shape == (3, 3)
        J_fd = fd(lambda qi, sg=sigma: model.point_ck(qi, sg)[0], q[:3], H)
        errors.append((rel_err(J, J_fd), np.r_[q[:3], sigma]))
    err, at = _worst(errors)
    assert err < TOL, f"point_ck rel. error {err:.2e} at [alpha, beta, d, sigma]={at}"


@pytest.mark.parametrize("where", ["arc", "probe"])
def test_direction_ck_jacobian_along_the_instrument(model, random_q, fd, rel_err, where):
    s = model.instrument.bending_length_mm
    rng = np.random.default_rng(8)
    errors = []
    for q in random_q:
        sigma = rng.uniform(0.5, s - 1e-3) if where == "arc" else rng.uniform(s, s + 40.0)
        n, J = model.direction_ck(q[:3], sigma)
        assert abs(np.linalg.norm(n) - 1.0) < 1e-12
        J_fd = fd(lambda qd, q=q, sg=sigma: model.direction_ck(np.r_[qd, q[2]], sg)[0], q[:2], H)
        errors.append((rel_err(J, J_fd), np.r_[q[:3], sigma]))
    err, at = _worst(errors)
    assert err < TOL, f"direction_ck rel. error {err:.2e} at [alpha, beta, d, sigma]={at}"


def test_probe_lens_and_direction_agree_with_point_and_direction_ck(model, random_q):
    lens = model.instrument.lens_sigma_mm
    assert lens == pytest.approx(18.5 + 25.0)
    for q in random_q[:32]:
        p = model.probe(q)
        np.testing.assert_array_equal(p.t_ck_oct, model.point_ck(q[:3], lens)[0])
        np.testing.assert_array_equal(p.n, model.direction_ck(q[:3], lens)[0])
