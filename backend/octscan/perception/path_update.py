"""The desired image path, updated for the camera's motion from the board's pose (VI-D).

"The initial desired path is defined on the image plane" and, at each step, "the desired 2D
image position [is] updated to take into account the camera movement" (Section VI-D;
Algorithm 1, step 3). The surgeon draws pixels on one endoscope frame, the *drawing frame*.
Every drawn pixel is a ray of the calibrated camera; we intersect it with the plane parallel to
the board, raised ``offset_mm`` towards the camera (the probe's axis runs a sheath radius above
the surface, as the desired points of :mod:`octscan.world.scene`), and keep the points in *board*
coordinates, which do not move with the camera. In a later frame the board's pose maps them to
that camera and K projects them:

    drawing:  X_d = s K^-1 [u, v, 1],  s such that m_d . X_d = m_d . t_d + offset
    board:    X_b = R_d^T (X_d - t_d)               (so X_b[2] = -offset: z is into the tissue)
    now:      uv  = pi(K (R_k X_b + t_k))

with (R, t) = (R_cam_board, t_cam_board_mm) and m = -R[:, 2] (:mod:`octscan.perception.board`).
The camera may translate and rotate. Points of one plane, the map drawing -> now is the
homography H = H_k H_d^-1 with H = K [r1, r2, t - offset r3] (:meth:`PlanePath.homography`, for
an overlay); :meth:`PlanePath.in_image` gives the same pixels without the division by H_d.

Both poses come from the same calibrated camera, so an error of its focal length biases them
alike and largely cancels in the path's pixels (measured in ``tests/perception``).
"""

from __future__ import annotations

import math

import numpy as np

from octscan.kinematics.camera import MIN_DEPTH_MM, PinholeCamera
from octscan.perception.board import BoardObservation
from octscan.types import FloatArray

RAY_PARALLEL_TOL = 1e-9
"""|m . ray| below this (ray nearly parallel to the plane): the pixel has no point on it."""


def pixel_rays(camera: PinholeCamera, uv_px: FloatArray) -> FloatArray:
    """Unnormalised rays K^-1 [u, v, 1] of the pixels, (K, 2) [px] -> (K, 3) (z = 1)."""
    x = (uv_px[:, 0] - camera.cx_px) / camera.fx_px
    y = (uv_px[:, 1] - camera.cy_px) / camera.fy_px
    return np.column_stack([x, y, np.ones(len(uv_px))])


def intersect_plane(
    rays: FloatArray, normal: FloatArray, point_mm: FloatArray, name: str = "drawn_px"
) -> FloatArray:
    """Where rays from the camera centre meet the plane normal . (X - point) = 0, (K, 3) [mm].

    Args:
        rays: (K, 3) ray directions in the camera frame (any length).
        normal: (3,) unit normal of the plane, pointing towards the camera.
        point_mm: (3,) a point of the plane in the camera frame [mm].
        name: what the rows are called in the error message.

    Raises:
        ValueError: naming the first row whose ray is parallel to the plane or meets it behind
            the camera (then the camera is not above the plane, or the pixel looks away).
    """
    denom = rays @ normal
    level = float(normal @ point_mm)  # < 0: the camera is on the normal's side
    for i, d in enumerate(denom):
        if abs(d) < RAY_PARALLEL_TOL:
            raise ValueError(f"{name}[{i}]: its ray runs parallel to the board plane")
        if level / d <= 0.0:
            raise ValueError(f"{name}[{i}]: its ray does not meet the board plane in front")
    return np.asarray(rays * (level / denom)[:, None])


def plane_homography(
    K: FloatArray, R_cam_board: FloatArray, t_cam_board_mm: FloatArray, offset_mm: float
) -> FloatArray:
    """H (3, 3): board coordinates [x, y, 1] [mm] of the plane z = -offset -> pixels (up to scale).

    H = K [r1, r2, t - offset r3]: X_cam = R [x, y, -offset] + t.
    """
    r = R_cam_board
    return np.asarray(K @ np.column_stack([r[:, 0], r[:, 1], t_cam_board_mm - offset_mm * r[:, 2]]))


def _require_pose(obs: BoardObservation, name: str) -> None:
    if not isinstance(obs, BoardObservation):
        raise ValueError(f"{name} must be a BoardObservation, got {type(obs).__name__}")
    if not obs.ok:
        raise ValueError(f"{name}: the board was not found ({obs.reason})")


def _check_pixels(drawn_px: object) -> FloatArray:
    try:
        uv = np.array(drawn_px, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError("drawn_px must be a (K, 2) array of pixel positions") from exc
    if uv.ndim != 2 or uv.shape[1] != 2 or len(uv) == 0:
        raise ValueError(f"drawn_px must have shape (K, 2) with K >= 1, got {uv.shape}")
    bad = np.nonzero(~np.all(np.isfinite(uv), axis=1))[0]
    if len(bad):
        raise ValueError(f"drawn_px[{int(bad[0])}] is not finite: {uv[bad[0]]}")
    return uv


class PlanePath:
    """A path drawn in pixels on one frame, carried to later frames by the board (VI-D).

    Args:
        drawn_px: (K, 2) pixels [u, v] drawn on the drawing frame.
        drawing: the board seen in the drawing frame (``ok`` must be True).
        camera: the calibrated camera, the same the :class:`~octscan.perception.board.
            BoardDetector` uses.
        offset_mm: height of the path's plane above the board, along m, towards the camera
            [mm]; the probe's axis in contact runs a sheath radius (0.5 mm) above the surface.

    Raises:
        ValueError: for a malformed path, a drawing frame without a pose, a non-finite offset,
            or a pixel whose ray misses the plane (naming its index).
    """

    def __init__(
        self,
        drawn_px: FloatArray,
        drawing: BoardObservation,
        camera: PinholeCamera,
        offset_mm: float = 0.0,
    ) -> None:
        if not isinstance(camera, PinholeCamera):
            raise ValueError(f"camera must be a PinholeCamera, got {type(camera).__name__}")
        _require_pose(drawing, "drawing")
        if not math.isfinite(offset_mm):
            raise ValueError(f"offset_mm must be finite, got {offset_mm}")
        uv = _check_pixels(drawn_px)
        R, t = drawing.R_cam_board, drawing.t_cam_board_mm
        height_mm = float(drawing.m @ -t)  # of the drawing camera above the board
        if height_mm - offset_mm < MIN_DEPTH_MM:
            raise ValueError(
                f"offset_mm = {offset_mm} puts the path's plane at or above the camera, "
                f"{height_mm:.1f} mm above the board"
            )
        # The plane m . X = m . t + offset, i.e. through t + offset m (m = -r3).
        on_plane = intersect_plane(pixel_rays(camera, uv), drawing.m, t + offset_mm * drawing.m)
        points_board = (on_plane - t[None, :]) @ R  # X_b = R^T (X_d - t), row-wise
        points_board[:, 2] = -offset_mm  # exactly on the plane (removes round-off)
        uv.setflags(write=False)
        points_board.setflags(write=False)
        self.camera = camera
        self.offset_mm = float(offset_mm)
        self._drawn_px = uv
        self._points_board_mm = points_board
        # Invertible: det = det(K) (height - offset) > 0.
        self._H_drawing = plane_homography(camera.K, R, t, self.offset_mm)

    @property
    def drawn_px(self) -> FloatArray:
        """(K, 2) the pixels as drawn [px] (read-only)."""
        return self._drawn_px

    @property
    def points_board_mm(self) -> FloatArray:
        """(K, 3) the path's points in the board frame [mm], z = -offset_mm (read-only)."""
        return self._points_board_mm

    def points_cam_mm(self, now: BoardObservation) -> FloatArray:
        """(K, 3) the path's points in the current camera frame [mm]: R_k X_b + t_k."""
        _require_pose(now, "now")
        return np.asarray(self._points_board_mm @ now.R_cam_board.T + now.t_cam_board_mm[None, :])

    def in_image(self, now: BoardObservation) -> FloatArray:
        """(K, 2) the path's pixels [u, v] in the current frame; NaN rows behind the camera."""
        cam = self.points_cam_mm(now)
        proj = cam @ self.camera.K.T  # rows z [u, v, 1]
        front = cam[:, 2] >= MIN_DEPTH_MM
        uv = np.full((len(cam), 2), np.nan)
        uv[front] = proj[front, :2] / proj[front, 2:3]
        return uv

    def homography(self, now: BoardObservation) -> FloatArray:
        """(3, 3) H mapping drawing-frame pixels of the path's plane to current ones, H[2, 2] = 1.

        H = H_k H_d^-1 with H = K [r1, r2, t - offset r3] (:func:`plane_homography`).
        """
        _require_pose(now, "now")
        H_now = plane_homography(self.camera.K, now.R_cam_board, now.t_cam_board_mm, self.offset_mm)
        H = H_now @ np.linalg.inv(self._H_drawing)
        return np.asarray(H / H[2, 2]) if abs(H[2, 2]) > 1e-12 else np.asarray(H)
