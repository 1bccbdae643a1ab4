"""The printed ChArUco board lying on the tissue plane: its layout and its pose in F_c0.

Geometry only (no pixels): the twin prints the board into its tissue texture
(:mod:`octscan.twin.tissue_texture`), the 3D view draws it (:mod:`octscan.viz.scene3d`), and the
tests compare the board detector (:mod:`octscan.perception.board`) with its true pose. Plane
coordinates (a, b) [mm] are measured from the plane's anchor
(:func:`~octscan.world.scene.plane_anchor_c0_mm`) along its ``in_plane_axes()`` (u, v).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np

from octscan.types import FloatArray
from octscan.world.scene import TissuePlane, plane_anchor_c0_mm


@dataclass(frozen=True)
class BoardSpec:
    """A ChArUco board (OpenCV ``cv2.aruco.CharucoBoard``) lying on the tissue plane.

    The board frame follows OpenCV: origin at the outer corner of the first square, x along the
    ``squares_x`` columns, y along the ``squares_y`` rows, z = x cross y into the tissue. It is
    laid with x along u and y along v of the plane (so z = -m), its centre at
    ``centre_offset_mm`` = (a, b) plane coordinates from the anchor.
    """

    squares_x: int = 9
    squares_y: int = 7
    square_mm: float = 10.0
    marker_mm: float = 7.5
    dictionary: int = cv2.aruco.DICT_4X4_50
    centre_offset_mm: tuple[float, float] = (0.0, 0.0)

    def __post_init__(self) -> None:
        if self.squares_x < 3 or self.squares_y < 3:
            raise ValueError(f"board needs >= 3 x 3 squares, got {self.squares_x}x{self.squares_y}")
        if not (math.isfinite(self.square_mm) and self.square_mm > 0):
            raise ValueError(f"board square_mm must be positive and finite, got {self.square_mm}")
        if not (math.isfinite(self.marker_mm) and 0 < self.marker_mm < self.square_mm):
            raise ValueError(
                f"board marker_mm must lie in (0, square_mm={self.square_mm}), got {self.marker_mm}"
            )
        if not all(math.isfinite(c) for c in self.centre_offset_mm):
            raise ValueError(f"board centre_offset_mm must be finite, got {self.centre_offset_mm}")

    @property
    def size_mm(self) -> tuple[float, float]:
        """Width (along x) and height (along y) of the board [mm]."""
        return self.squares_x * self.square_mm, self.squares_y * self.square_mm

    def charuco_board(self) -> cv2.aruco.CharucoBoard:
        """The OpenCV board, in mm (for ``CharucoDetector`` and ``getChessboardCorners``)."""
        return _charuco_board(self)


@lru_cache(maxsize=8)
def _charuco_board(spec: BoardSpec) -> cv2.aruco.CharucoBoard:
    dictionary = cv2.aruco.getPredefinedDictionary(spec.dictionary)
    return cv2.aruco.CharucoBoard(
        (spec.squares_x, spec.squares_y), spec.square_mm, spec.marker_mm, dictionary
    )


def board_pose_c0(board: BoardSpec, plane: TissuePlane) -> tuple[FloatArray, FloatArray]:
    """Pose of the board frame in F_c0: (R_c0_board (3, 3), t_c0_board_mm (3,)).

    Columns of R are the board's x = u, y = v, z = -m (into the tissue): the pose that
    ``cv2.solvePnP`` returns for the board's object points in a camera at F_c0. A camera at
    ``t_c0_ck`` sees the same rotation and t_c0_board_mm - t_c0_ck.
    """
    u, v = plane.in_plane_axes()
    width, height = board.size_mm
    a0 = board.centre_offset_mm[0] - width / 2.0
    b0 = board.centre_offset_mm[1] - height / 2.0
    origin = plane_anchor_c0_mm(plane) + a0 * u + b0 * v
    return np.column_stack([u, v, np.cross(u, v)]), origin


def board_corners_c0_mm(board: BoardSpec, plane: TissuePlane) -> FloatArray:
    """Inner chessboard corners in F_c0 (N, 3) [mm], row k = ChArUco corner id k.

    The order is that of ``board.charuco_board().getChessboardCorners()``, i.e. of the ids
    returned by ``cv2.aruco.CharucoDetector.detectBoard``.
    """
    R, t = board_pose_c0(board, plane)
    obj = np.asarray(board.charuco_board().getChessboardCorners(), dtype=float).reshape(-1, 3)
    return np.asarray(obj @ R.T + t[None, :])
