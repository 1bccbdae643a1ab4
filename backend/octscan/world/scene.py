"""The tissue plane and the desired paths on it (Section V; docs/interpretations.md).

All positions are in F_c0 [mm]. The tissue is the plane through P0 = (0, 0, tissue_depth_mm)
with unit normal m pointing out of the tissue, towards the camera. Desired points are points of
the probe's axis at its lens when the sheath touches the tissue: the surface point raised by the
sheath radius along m. The probe then appears on the drawn pixel and its sheath touches the drawn
surface point beneath it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from octscan.errors import PathError
from octscan.kinematics.camera import PinholeCamera
from octscan.types import FloatArray


@dataclass(frozen=True)
class TissuePlane:
    """The plane m . (x - P0) = 0 of F_c0; m unit, pointing towards the camera side."""

    m: FloatArray
    point_mm: FloatArray

    def signed_height_mm(self, t_c0: FloatArray) -> float:
        """Height of a point above the surface along m [mm] (negative below it)."""
        return float(self.m @ (t_c0 - self.point_mm))

    def in_plane_axes(self) -> tuple[FloatArray, FloatArray]:
        """(u, v): F_c0's x and y axes projected onto the plane and made orthonormal."""
        x = np.array([1.0, 0.0, 0.0])
        u = x - (x @ self.m) * self.m
        u /= np.linalg.norm(u)
        v = np.cross(self.m, u)
        # Keep v along +y of the camera (image down) so that the path's -y is up in the image.
        if v[1] < 0:
            v = -v
        return u, v

    def offset(self, distance_mm: float) -> TissuePlane:
        """The parallel plane raised by ``distance_mm`` along m."""
        return TissuePlane(m=self.m, point_mm=self.point_mm + distance_mm * self.m)


def tissue_plane(normal: list[float], depth_mm: float) -> TissuePlane:
    """The plane through (0, 0, depth) with normal ``normal`` (already unit)."""
    return TissuePlane(m=np.asarray(normal, dtype=float), point_mm=np.array([0.0, 0.0, depth_mm]))


def plane_anchor_c0_mm(plane: TissuePlane) -> FloatArray:
    """Where the optical axis of F_c0 (the line x = y = 0) meets the tissue plane, (3,) [mm]."""
    m_z = float(plane.m[2])
    if abs(m_z) < 1e-6:
        raise ValueError("the tissue plane is parallel to the optical axis of F_c0")
    depth = float(plane.m @ plane.point_mm) / m_z
    return np.array([0.0, 0.0, depth])


def circle_path(plane: TissuePlane, radius_mm: float, spacing_mm: float) -> FloatArray:
    """The paper's circle [r - r cos(k/r'), -r sin(k/r'), 0] laid on the tissue plane.

    Section V gives the circle as [30 - 30 cos(k/30), -30 sin(k/30), 0]; we read its
    coordinates as in-plane coordinates along F_c0's x and y axes projected onto the tissue
    (``in_plane_axes``), with the circle's centre where the optical axis of F_c0 meets the tissue,
    and its first point at (centre - r u). Consecutive points are ``spacing_mm`` apart along the
    arc (1 mm, i.e. k/30 with r = 30 mm, as in the paper); the last point closes the circle.

    Returns:
        Surface points (K, 3) [mm] in F_c0.
    """
    u, v = plane.in_plane_axes()
    n_steps = max(1, math.ceil(2.0 * math.pi * radius_mm / spacing_mm))
    angles = np.linspace(0.0, 2.0 * math.pi, n_steps + 1)
    origin = plane.point_mm - radius_mm * u
    a = radius_mm - radius_mm * np.cos(angles)
    b = -radius_mm * np.sin(angles)
    return origin[None, :] + a[:, None] * u[None, :] + b[:, None] * v[None, :]


def back_project(
    camera: PinholeCamera, plane: TissuePlane, uv_px: FloatArray, index: int
) -> FloatArray:
    """The point of ``plane`` seen at pixel uv by the camera at the origin of F_c0."""
    ray = camera.ray(uv_px)
    denom = float(plane.m @ ray)
    if abs(denom) < 1e-9:
        raise PathError(f"path.image_points[{index}]", "its ray runs parallel to the tissue")
    dist = float(plane.m @ plane.point_mm) / denom
    if dist <= 0:
        raise PathError(f"path.image_points[{index}]", "its ray does not meet the tissue")
    return dist * ray


def resample_polyline(points_mm: FloatArray, spacing_mm: float) -> FloatArray:
    """Points every ``spacing_mm`` of arc length along a polyline, both ends kept, (K, 3)."""
    if len(points_mm) == 1:
        return points_mm.copy()
    seg = np.linalg.norm(np.diff(points_mm, axis=0), axis=1)
    keep = np.concatenate([[True], seg > 1e-9])
    points_mm = points_mm[keep]
    if len(points_mm) == 1:
        return points_mm.copy()
    seg = np.linalg.norm(np.diff(points_mm, axis=0), axis=1)
    arc = np.concatenate([[0.0], np.cumsum(seg)])
    n = max(1, math.ceil(arc[-1] / spacing_mm))
    targets = np.linspace(0.0, arc[-1], n + 1)
    return np.column_stack([np.interp(targets, arc, points_mm[:, i]) for i in range(3)])


def image_polyline_path(
    camera: PinholeCamera, plane: TissuePlane, image_points_px: list[list[float]], spacing_mm: float
) -> FloatArray:
    """What the surgeon draws: pixels of the initial image back-projected onto ``plane``.

    Returns:
        Points of ``plane`` (K, 3) [mm], resampled every ``spacing_mm``.
    """
    if not image_points_px:
        raise PathError("path.image_points", "is empty")
    # All pixels at once (back_project's checks, vectorised): 20,000 drawn points took 0.4 s
    # one by one, on the web process's request thread.
    rays = camera.rays(np.asarray(image_points_px, dtype=float))
    denom = rays @ plane.m
    parallel = np.abs(denom) < 1e-9
    dist = float(plane.m @ plane.point_mm) / np.where(parallel, 1.0, denom)
    bad = np.flatnonzero(parallel | (dist <= 0))
    if len(bad):
        i = int(bad[0])
        why = (
            "its ray runs parallel to the tissue"
            if parallel[i]
            else "its ray does not meet the tissue"
        )
        raise PathError(f"path.image_points[{i}]", why)
    return resample_polyline(dist[:, None] * rays, spacing_mm)
