"""Near the straight configuration (beta -> 0) the kinematics stay finite, exact and smooth.

The instrument formulas contain sin(b)/b and (1 - cos b)/b; below |b| = 1e-2 they are replaced by
Taylor series. Positions and Jacobians must be finite, agree with finite differences, match a
cancellation-free reference, and not jump at the switch.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from octscan.kinematics.instrument import InstrumentGeometry, direction_in_channel, point_in_channel

SWITCH = 1e-2
_MAG = [0.0, 1e-12, 1e-8, 1e-4, 9.99e-3, 1e-2, 1.001e-2, 0.1]
BETAS = sorted({sgn * b for b in _MAG for sgn in (1.0, -1.0)})
ALPHAS = [-4.0, -1.0, 0.0, 0.7, 2.5, 6.0]
D_MM = [0.0, 37.0, 100.0]


def _reference_lens_in_channel(alpha: float, beta: float, d: float, s: float, ell: float):
    """Lens in F_ch from cancellation-free forms: (1 - cos b)/b = 2 sin^2(b/2)/b, sin(b)/b."""
    if beta == 0.0:
        f1, f2 = 1.0, 0.0
    else:
        f1, f2 = math.sin(beta) / beta, 2.0 * math.sin(beta / 2) ** 2 / beta
    x = s * f2 + ell * math.sin(beta)
    z = s * f1 + ell * math.cos(beta) + d
    return np.array([math.cos(alpha) * x, math.sin(alpha) * x, z])


@pytest.mark.parametrize("beta", BETAS)
def test_lens_kinematics_finite_and_match_finite_differences(model, fd, rel_err, beta):
    for alpha in ALPHAS:
        for d in D_MM:
            q = np.array([alpha, beta, d, 3.0, -4.0])
            p = model.probe(q)
            for name in ("t_ck_oct", "t_c0_oct", "n", "J_ins", "J_r", "J_d", "p_c0_px", "J"):
                assert np.all(np.isfinite(getattr(p, name))), f"{name} not finite at q={q}"
            J_r_fd = fd(lambda x: model.probe(x).t_c0_oct, q)
            J_d_fd = fd(lambda x: model.probe(x).n, q)[:, :2]
            J_fd = fd(lambda x: model.probe(x).p_c0_px, q)
            assert rel_err(p.J_r, J_r_fd) < 1e-6, q
            # At beta = 0 the alpha column of J_d vanishes; the beta column carries the norm.
            assert rel_err(p.J_d, J_d_fd) < 1e-6, q
            assert rel_err(p.J, J_fd) < 1e-6, q


@pytest.mark.parametrize("beta", BETAS)
def test_lens_position_matches_cancellation_free_reference(beta):
    geo = InstrumentGeometry()
    for alpha in ALPHAS:
        t, _ = point_in_channel(np.array([alpha, beta, 10.0]), geo.lens_sigma_mm, geo)
        ref = _reference_lens_in_channel(alpha, beta, 10.0, geo.bending_length_mm, 25.0)
        np.testing.assert_allclose(t, ref, rtol=0, atol=1e-13 * np.linalg.norm(ref))


@pytest.mark.parametrize("sign", [1.0, -1.0])
@pytest.mark.parametrize("sigma_frac", [0.5, 1.0, 43.5 / 18.5])
def test_no_jump_at_series_switch(sign, sigma_frac):
    """Values on both sides of the switch (series just below, closed form at it) agree to 1e-9.

    On the arc the switch is at theta = beta * sigma / s = 1e-2, i.e. beta = 1e-2 s / sigma.
    """
    geo = InstrumentGeometry()
    s = geo.bending_length_mm
    sigma = sigma_frac * s
    b_sw = SWITCH / min(sigma_frac, 1.0)
    lo, hi = sign * np.nextafter(b_sw, 0.0), sign * b_sw * (1 + 1e-15)
    for alpha in ALPHAS:
        t_lo, J_lo = point_in_channel(np.array([alpha, lo, 20.0]), sigma, geo)
        t_hi, J_hi = point_in_channel(np.array([alpha, hi, 20.0]), sigma, geo)
        n_lo, Jd_lo = direction_in_channel(np.array([alpha, lo]), sigma, s)
        n_hi, Jd_hi = direction_in_channel(np.array([alpha, hi]), sigma, s)
        for a, b in ((t_lo, t_hi), (J_lo, J_hi), (n_lo, n_hi), (Jd_lo, Jd_hi)):
            assert np.linalg.norm(a - b) <= 1e-9 * np.linalg.norm(b), (alpha, sigma, a - b)


@pytest.mark.parametrize("alpha", ALPHAS)
@pytest.mark.parametrize("d", D_MM)
def test_straight_probe_lies_on_channel_axis(scenario, model, alpha, d):
    """beta = 0: the lens is on the channel axis at d + s + 25 mm from the exit, n = the axis."""
    p = model.probe(np.array([alpha, 0.0, d, 0.0, 0.0]))
    axis = model.R_ck_ch[:, 2]
    cfg_axis = np.array(scenario.config.robot.channel_axis)
    np.testing.assert_allclose(axis, cfg_axis / np.linalg.norm(cfg_axis), atol=1e-15)
    offset = p.t_ck_oct - model.t_ck_ch
    np.testing.assert_allclose(offset, (d + 18.5 + 25.0) * axis, atol=1e-12)
    assert np.linalg.norm(offset) == pytest.approx(d + 43.5, abs=1e-12)
    np.testing.assert_allclose(p.n, axis, atol=1e-15)


def test_straight_configuration_jacobian_structure(model):
    """beta = 0: rotating alpha does not move the lens (rank loss); a bend d-beta moves it
    sideways by (s/2 + 25) d-beta in the bending plane; inserting moves it along the axis."""
    for alpha in ALPHAS:
        J = model.probe(np.array([alpha, 0.0, 30.0, 0.0, 0.0])).J_ins
        bend_plane_x = model.R_ck_ch @ np.array([math.cos(alpha), math.sin(alpha), 0.0])
        np.testing.assert_allclose(J[:, 0], 0.0, atol=1e-15)
        np.testing.assert_allclose(J[:, 1], (18.5 / 2 + 25.0) * bend_plane_x, atol=1e-12)
        np.testing.assert_allclose(J[:, 2], model.R_ck_ch[:, 2], atol=1e-15)
