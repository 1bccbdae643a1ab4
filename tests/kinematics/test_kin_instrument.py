"""Section III-B: constant-curvature bending section followed by a straight OCT probe."""

from __future__ import annotations

import math

import numpy as np
import pytest

from octscan.kinematics.instrument import InstrumentGeometry, direction_in_channel, point_in_channel

GEO = InstrumentGeometry()
S = GEO.bending_length_mm
LENS = GEO.lens_sigma_mm


def _lens(alpha: float, beta: float, d: float) -> np.ndarray:
    return point_in_channel(np.array([alpha, beta, d]), LENS, GEO)[0]


def test_paper_lengths():
    assert (S, GEO.probe_length_mm, LENS) == (18.5, 25.0, 43.5)


def test_probe_direction_is_unit_and_J_d_is_tangent_to_the_sphere(random_q):
    for q in random_q:
        n, J_d = direction_in_channel(q[:3], LENS, S)
        assert abs(np.linalg.norm(n) - 1.0) < 1e-14
        np.testing.assert_allclose(n @ J_d, 0.0, atol=1e-14)


def test_quarter_bend_in_x_z_plane():
    """beta = pi/2, alpha = 0: the arc ends at (2s/pi, 0, d + 2s/pi) and the probe points along x,
    so the lens is at (2s/pi + 25, 0, d + 2s/pi)."""
    d = 12.0
    r = 2.0 * S / math.pi
    np.testing.assert_allclose(
        point_in_channel(np.array([0.0, math.pi / 2, d]), S, GEO)[0], [r, 0.0, d + r], atol=1e-12
    )
    np.testing.assert_allclose(_lens(0.0, math.pi / 2, d), [r + 25.0, 0.0, d + r], atol=1e-12)
    n, _ = direction_in_channel(np.array([0.0, math.pi / 2]), LENS, S)
    np.testing.assert_allclose(n, [1.0, 0.0, 0.0], atol=1e-15)


@pytest.mark.parametrize("beta", [-2.1, -0.9, 0.3, 1.0, 2.1])
def test_general_bend_matches_closed_form(beta):
    """Arc end s((1 - cos b)/b, 0, sin b / b), plus 25 mm along (sin b, 0, cos b), rotated by
    alpha about the channel axis."""
    d, alpha = 5.0, 0.8
    x = S * (1 - math.cos(beta)) / beta + 25.0 * math.sin(beta)
    z = d + S * math.sin(beta) / beta + 25.0 * math.cos(beta)
    expected = [math.cos(alpha) * x, math.sin(alpha) * x, z]
    np.testing.assert_allclose(_lens(alpha, beta, d), expected, atol=1e-12)


def test_alpha_rotates_the_bending_plane_about_the_channel_axis():
    """alpha = pi/2 bends towards +y; alpha + 2 pi is the same pose; (alpha + pi, -beta) too."""
    d, b = 7.0, 1.3
    x0, _, z0 = _lens(0.0, b, d)
    np.testing.assert_allclose(_lens(math.pi / 2, b, d), [0.0, x0, z0], atol=1e-12)
    rng = np.random.default_rng(3)
    for alpha, beta in rng.uniform([-4.71, -2.1], [4.0, 2.1], size=(50, 2)):
        t = _lens(alpha, beta, d)
        np.testing.assert_allclose(_lens(alpha + 2 * math.pi, beta, d), t, atol=1e-12)
        np.testing.assert_allclose(_lens(alpha + math.pi, -beta, d), t, atol=1e-12)


def test_insertion_translates_along_the_channel_axis(random_q):
    for q in random_q[:50]:
        t0 = _lens(q[0], q[1], q[2])
        np.testing.assert_allclose(_lens(q[0], q[1], q[2] + 9.0) - t0, [0, 0, 9.0], atol=1e-12)


@pytest.mark.parametrize("beta", [-2.1, -0.5, 1e-3, 0.4, 1.7, 2.1])
def test_arc_length_is_preserved(beta):
    """The polyline through 20001 arc points has length s; the probe segment is 25 mm long."""
    q = np.array([0.6, beta, 3.0])
    sig = np.linspace(0.0, S, 20001)
    pts = np.array([point_in_channel(q, sg, GEO)[0] for sg in sig])
    length = np.linalg.norm(np.diff(pts, axis=0), axis=1).sum()
    assert length == pytest.approx(S, rel=1e-8)
    np.testing.assert_allclose(pts[0], [0.0, 0.0, 3.0], atol=1e-15)
    tip = point_in_channel(q, S, GEO)[0]
    assert np.linalg.norm(point_in_channel(q, LENS, GEO)[0] - tip) == pytest.approx(25.0, rel=1e-14)


@pytest.mark.parametrize("beta", [-2.1, -0.5, 0.4, 2.1])
def test_arc_has_constant_curvature(beta):
    """All arc points lie at distance s/|beta| from the centre (s/beta, 0, d) of the bending plane
    (alpha = 0)."""
    d = 4.0
    q = np.array([0.0, beta, d])
    centre = np.array([S / beta, 0.0, d])
    for sg in np.linspace(0.0, S, 101):
        p = point_in_channel(q, sg, GEO)[0]
        assert np.linalg.norm(p - centre) == pytest.approx(S / abs(beta), rel=1e-13)


def test_direction_is_the_unit_tangent_of_the_centreline(random_q, fd):
    """n(sigma) = d p / d sigma, on the arc and on the probe."""
    rng = np.random.default_rng(11)
    for q in random_q[:100]:
        for sg in (rng.uniform(0.1, S - 0.1), rng.uniform(S + 0.1, LENS)):
            dp = fd(lambda x, q=q: point_in_channel(q[:3], float(x[0]), GEO)[0], np.array([sg]))
            n, _ = direction_in_channel(q[:3], sg, S)
            np.testing.assert_allclose(dp[:, 0], n, atol=1e-8)


def test_tip_direction_is_bend_angle_in_the_rotated_plane(random_q):
    for a, b, _ in random_q[:50, :3]:
        n, _ = direction_in_channel(np.array([a, b]), S, S)
        expected = [math.cos(a) * math.sin(b), math.sin(a) * math.sin(b), math.cos(b)]
        np.testing.assert_allclose(n, expected, atol=1e-15)


def test_arc_and_probe_branches_meet_at_the_tip(random_q):
    above = np.nextafter(S, np.inf)
    for q in random_q[:50]:
        t_arc, J_arc = point_in_channel(q[:3], S, GEO)
        t_probe, J_probe = point_in_channel(q[:3], above, GEO)
        np.testing.assert_allclose(t_arc, t_probe, atol=1e-12)
        np.testing.assert_allclose(J_arc, J_probe, atol=1e-12)
