"""The tissue and the desired paths: the paper's circle and what the surgeon draws."""

from __future__ import annotations

import math

import numpy as np
import pytest

from octscan.errors import PathError
from octscan.kinematics.camera import PinholeCamera
from octscan.world.scene import (
    circle_path,
    image_polyline_path,
    resample_polyline,
    tissue_plane,
)

CAMERA = PinholeCamera(320.0, 320.0, 319.5, 239.5, 640, 480)
M = np.array([-0.5, 0.0, -0.866025])
M /= np.linalg.norm(M)


def test_the_circle_is_the_papers_30_mm_circle_on_the_tissue():
    plane = tissue_plane(list(M), 90.0)
    path = circle_path(plane, 30.0, 1.0)
    assert len(path) == math.ceil(2 * math.pi * 30) + 1
    np.testing.assert_allclose([plane.signed_height_mm(p) for p in path], 0.0, atol=1e-9)
    centre = plane.point_mm
    np.testing.assert_allclose(np.linalg.norm(path - centre, axis=1), 30.0, atol=1e-9)
    steps = np.linalg.norm(np.diff(path, axis=0), axis=1)
    assert steps.max() <= 1.0 + 1e-9 and steps.min() > 0.99
    np.testing.assert_allclose(path[0], path[-1], atol=1e-9)
    u, v = plane.in_plane_axes()
    # [30 - 30 cos(k/30), -30 sin(k/30), 0]: starts left of centre, first heads to -v (up).
    np.testing.assert_allclose(path[0], centre - 30.0 * u, atol=1e-9)
    assert (path[1] - path[0]) @ v < 0


def test_in_plane_axes_are_orthonormal_and_follow_the_image():
    u, v = tissue_plane(list(M), 90.0).in_plane_axes()
    np.testing.assert_allclose([u @ u, v @ v, u @ v, u @ M, v @ M], [1, 1, 0, 0, 0], atol=1e-12)
    assert u[0] > 0 and v[1] > 0


def test_a_drawn_point_back_projects_onto_its_pixel():
    plane = tissue_plane(list(M), 90.0)
    path = image_polyline_path(CAMERA, plane, [[100.0, 60.0], [500.0, 400.0]], 1.0)
    np.testing.assert_allclose(CAMERA.project(path[0]), [100.0, 60.0], atol=1e-9)
    np.testing.assert_allclose(CAMERA.project(path[-1]), [500.0, 400.0], atol=1e-9)
    np.testing.assert_allclose([plane.signed_height_mm(p) for p in path], 0.0, atol=1e-9)


def test_resampling_keeps_both_ends_and_a_spacing_below_the_limit():
    pts = np.array([[0.0, 0, 0], [10.0, 0, 0], [10.0, 0, 0], [10.0, 7.3, 0]])
    out = resample_polyline(pts, 1.0)
    np.testing.assert_allclose(out[0], pts[0])
    np.testing.assert_allclose(out[-1], pts[-1])
    assert np.linalg.norm(np.diff(out, axis=0), axis=1).max() <= 1.0 + 1e-12
    assert len(resample_polyline(pts[:1], 1.0)) == 1


def test_a_ray_that_misses_the_tissue_is_refused():
    plane = tissue_plane([0.0, -0.999, -0.0447], 90.0)  # nearly edge-on, seen from its side
    with pytest.raises(PathError, match=r"path.image_points\[0\]"):
        image_polyline_path(CAMERA, plane, [[319.5, 0.0]], 1.0)
    with pytest.raises(PathError, match="empty"):
        image_polyline_path(CAMERA, plane, [], 1.0)
