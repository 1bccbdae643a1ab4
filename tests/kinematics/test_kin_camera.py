"""Pinhole camera of the endoscope and the point interaction matrix L_s of eq. (4)."""

from __future__ import annotations

import numpy as np
import pytest

from octscan.kinematics.camera import MIN_DEPTH_MM


def _points_in_front(n: int, seed: int = 5) -> np.ndarray:
    rng = np.random.default_rng(seed)
    z = rng.uniform(1.0, 200.0, n)
    xy = rng.uniform(-1.0, 1.0, (n, 2)) * z[:, None]
    return np.column_stack([xy, z])


def test_intrinsics_from_default_config(camera, scenario):
    c = scenario.config.camera
    K = [[c.fx_px, 0, c.cx_px], [0, c.fy_px, c.cy_px], [0, 0, 1]]
    np.testing.assert_array_equal(camera.K, K)
    assert (camera.width_px, camera.height_px) == (c.width_px, c.height_px)


def test_projection_is_K_times_point_over_depth(camera):
    for p in _points_in_front(200):
        h = camera.K @ p
        np.testing.assert_allclose(camera.project(p), h[:2] / h[2], rtol=1e-13, atol=1e-10)
    centre = [camera.cx_px, camera.cy_px]
    np.testing.assert_array_equal(camera.project(np.array([0.0, 0.0, 50.0])), centre)


def test_interaction_matrix_matches_finite_differences(camera, fd, rel_err):
    pts = _points_in_front(300)
    errs = [rel_err(camera.interaction_matrix(p), fd(camera.project, p)) for p in pts]
    assert max(errs) < 1e-6


def test_interaction_matrix_formula(camera):
    x, y, z = 12.0, -7.0, 40.0
    L = camera.interaction_matrix(np.array([x, y, z]))
    fx, fy = camera.fx_px, camera.fy_px
    expected = [[fx / z, 0, -fx * x / z**2], [0, fy / z, -fy * y / z**2]]
    np.testing.assert_allclose(L, expected, rtol=1e-15)
    # Moving the point along its own viewing ray does not move its pixel.
    np.testing.assert_allclose(L @ np.array([x, y, z]), 0.0, atol=1e-12)


@pytest.mark.parametrize("z", [0.0, MIN_DEPTH_MM / 2, -5.0])
def test_points_behind_or_on_the_image_plane_are_not_projected(camera, z):
    p = np.array([1.0, 2.0, z])
    assert np.all(np.isnan(camera.project(p)))
    assert np.all(np.isnan(camera.interaction_matrix(p)))


def test_ray_back_projects_to_the_same_pixel(camera):
    rng = np.random.default_rng(9)
    w, h = camera.width_px, camera.height_px
    for uv in rng.uniform([-50, -50], [w + 50, h + 50], size=(200, 2)):
        r = camera.ray(uv)
        assert abs(np.linalg.norm(r) - 1.0) < 1e-15 and r[2] > 0
        for depth in (0.5, 10.0, 300.0):
            np.testing.assert_allclose(camera.project(depth * r), uv, atol=1e-10)
    centre = np.array([camera.cx_px, camera.cy_px])
    np.testing.assert_allclose(camera.ray(centre), [0, 0, 1], atol=1e-15)


def test_contains_covers_exactly_the_image(camera):
    """Pixel centres run from 0 to width - 1 (u) and 0 to height - 1 (v)."""
    u1, v1 = camera.width_px - 1, camera.height_px - 1
    for uv in ([0, 0], [u1, v1], [u1 / 2, v1 / 2], [0, v1], [u1, 0]):
        assert camera.contains(np.array(uv, dtype=float)), uv
    for uv in ([-1e-9, 10], [u1 + 1e-9, 10], [10, -1e-9], [10, v1 + 1e-9], [np.nan, 5]):
        assert not camera.contains(np.array(uv, dtype=float)), uv
