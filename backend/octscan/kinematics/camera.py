"""Pinhole model of the endoscope camera and the interaction matrix of a point (eq. 4).

Camera frames follow the computer-vision convention: x to the right of the image, y down, z along
the optical axis, away from the camera. Pixels: u along x, v along y, origin at the top-left
corner of the top-left pixel's centre.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from octscan.types import FloatArray

MIN_DEPTH_MM = 1e-3
"""Points closer to the image plane than this are treated as not projectable."""


@dataclass(frozen=True)
class PinholeCamera:
    """Intrinsics K = [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] and the image size."""

    fx_px: float
    fy_px: float
    cx_px: float
    cy_px: float
    width_px: int
    height_px: int

    @property
    def K(self) -> FloatArray:  # noqa: N802 - the paper's symbol
        """Intrinsic matrix, shape (3, 3)."""
        return np.array([[self.fx_px, 0.0, self.cx_px], [0.0, self.fy_px, self.cy_px], [0, 0, 1.0]])

    def project(self, t_c_point: FloatArray) -> FloatArray:
        """Pixel position [u, v] of a 3D point given in the camera frame [mm], shape (3,)->(2,)."""
        x, y, z = float(t_c_point[0]), float(t_c_point[1]), float(t_c_point[2])
        if z < MIN_DEPTH_MM:
            return np.array([np.nan, np.nan])
        return np.array([self.fx_px * x / z + self.cx_px, self.fy_px * y / z + self.cy_px])

    def interaction_matrix(self, t_c_point: FloatArray) -> FloatArray:
        """L_s: d[u, v] / d[X, Y, Z] for a point moving in a fixed camera, shape (2, 3) [px/mm].

        This is the translational part of the interaction matrix of a point feature (Chaumette
        and Hutchinson, ref. [14]), with the sign of a moving point seen by a still camera and
        scaled from normalized coordinates to pixels by fx, fy:
        L_s = [[fx/Z, 0, -fx X/Z^2], [0, fy/Z, -fy Y/Z^2]].
        """
        x, y, z = float(t_c_point[0]), float(t_c_point[1]), float(t_c_point[2])
        if z < MIN_DEPTH_MM:
            return np.full((2, 3), np.nan)
        iz = 1.0 / z
        return np.array(
            [
                [self.fx_px * iz, 0.0, -self.fx_px * x * iz * iz],
                [0.0, self.fy_px * iz, -self.fy_px * y * iz * iz],
            ]
        )

    def ray(self, uv_px: FloatArray) -> FloatArray:
        """Unit direction, in the camera frame, of the ray through a pixel, shape (2,)->(3,)."""
        d = np.array(
            [
                (float(uv_px[0]) - self.cx_px) / self.fx_px,
                (float(uv_px[1]) - self.cy_px) / self.fy_px,
                1.0,
            ]
        )
        return d / np.linalg.norm(d)

    def rays(self, uv_px: FloatArray) -> FloatArray:
        """:meth:`ray` of many pixels at once, shape (K, 2)->(K, 3)."""
        uv = np.asarray(uv_px, dtype=float).reshape(-1, 2)
        d = np.column_stack([(uv[:, 0] - self.cx_px) / self.fx_px,
                             (uv[:, 1] - self.cy_px) / self.fy_px, np.ones(len(uv))])  # fmt: skip
        return d / np.linalg.norm(d, axis=1)[:, None]

    def contains(self, uv_px: FloatArray) -> bool:
        """Whether a pixel position lies inside the image."""
        u, v = float(uv_px[0]), float(uv_px[1])
        return bool(0.0 <= u <= self.width_px - 1 and 0.0 <= v <= self.height_px - 1)
