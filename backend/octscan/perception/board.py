"""The tissue's normal m and the board's pose from a ChArUco board (Sections VI, VI-C).

In the paper's experiment the tissue is replaced by a planar board of ArUco markers, and "the
normal direction m of the QR board can be obtained using the CharucoBoard class in OpenCV"
(Section VI-C); m is estimated at every sampling time (Algorithm 1, step 4). The board's pose
also serves to update the desired path under camera motion (Section VI-D,
:mod:`octscan.perception.path_update`).

Frames. The board frame follows OpenCV: origin at the outer corner of the first square, x along
the ``squares_x`` columns, y along the ``squares_y`` rows, z = x cross y *into* the tissue. A
pose (R_cam_board, t_cam_board_mm) maps board points to the camera frame F_ck:
X_cam = R_cam_board X_board + t_cam_board_mm. The tissue's normal points out of the tissue,
towards the camera (docs/glossary.md), so m = -R_cam_board[:, 2], and m . (0 - t) > 0.

Pipeline of :meth:`BoardDetector.detect`:

1. ArUco markers on the grey image (``ArucoDetector.detectMarkers``, corners refined to
   sub-pixel), missed ones recovered from the board layout (``refineDetectedMarkers``, what
   ``CharucoParameters.tryRefineMarkers`` does inside ``detectBoard``);
2. markers that disagree with the board are dropped (:func:`consistent_marker_indices`): a
   glint can make a marker decode as the id of another one, and ``detectBoard``'s own check
   (``checkMarkers``) then discards *every* corner of the frame (2 of 300 random twin views
   with glints and 2-4 DN of noise);
3. ``CharucoDetector.detectBoard`` on the kept markers: the chessboard corners between two
   markers interpolated by local homographies and refined by ``cornerSubPix``;
4. ``cv2.solvePnP`` with ``SOLVEPNP_IPPE`` (the planar-target solver; of its two mirror-related
   solutions it keeps the one that reprojects better), polished by ``cv2.solvePnPRefineLM``;
5. corners far from the pose (a corner half hidden by the instrument, pulled by cornerSubPix to
   its edge) are dropped and the pose refitted;
6. checks: enough corners, not on one line, board in front of and facing the camera, RMS
   reprojection error small. A frame that fails gives ``ok=False`` and a reason, not an error.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, TypeVar

import cv2
import numpy as np
import numpy.typing as npt

from octscan.kinematics.camera import MIN_DEPTH_MM, PinholeCamera
from octscan.types import FloatArray

IntArray = npt.NDArray[np.int64]
U8Array = npt.NDArray[np.uint8]
MIN_INLIER_FRACTION = 0.75
"""Outlier rejection stops rather than keep fewer than this fraction of the corners found."""
_Markers = tuple[tuple[npt.NDArray[np.float32], ...], npt.NDArray[np.int32]]
"""ArUco markers as OpenCV takes them: corners ((1, 4, 2) float32 each) and ids (M, 1)."""


@dataclass(frozen=True)
class BoardDetectorSettings:
    """Acceptance thresholds and OpenCV options of :class:`BoardDetector`."""

    min_corners: int = 6
    """Fewest chessboard corners for a pose (IPPE needs 4; 6 leaves a check of the fit)."""
    max_reprojection_rms_px: float = 2.0
    """Poses whose RMS reprojection error exceeds this are rejected (the twin gives ~0.2 px)."""
    corner_outlier_px: float = 1.5
    """Corners farther than this from the fitted pose are dropped and the pose refitted (at
    most a quarter of them); the twin's good corners lie within ~0.5 px."""
    min_spread_squares: float = 0.25
    """The corners' RMS distance from their best-fit line must be at least this many squares:
    corners on one line leave the board's tilt about that line undetermined."""
    refine_markers: bool = True
    """Recover markers missed by the detector (partly hidden by the instrument, dim) from the
    board layout (``refineDetectedMarkers``); about 0.3 ms."""
    marker_outlier_px: float = 4.0
    """A marker whose corners lie farther than this from the board-to-image homography fitted
    to the markers (least squares, RANSAC if one does not fit) is dropped as misread. Assumes
    an undistorted image, as the twin's (undistort a real endoscope's frames first)."""
    refine_pose: bool = True
    """Polish the IPPE pose by Levenberg-Marquardt on all corners (``solvePnPRefineLM``)."""

    def __post_init__(self) -> None:
        if self.min_corners < 4:
            raise ValueError(f"min_corners must be >= 4 (a planar pose), got {self.min_corners}")
        if not (math.isfinite(self.max_reprojection_rms_px) and self.max_reprojection_rms_px > 0):
            raise ValueError(
                f"max_reprojection_rms_px must be positive, got {self.max_reprojection_rms_px}"
            )
        if not (math.isfinite(self.corner_outlier_px) and self.corner_outlier_px > 0):
            raise ValueError(f"corner_outlier_px must be positive, got {self.corner_outlier_px}")
        if not (math.isfinite(self.marker_outlier_px) and self.marker_outlier_px > 0):
            raise ValueError(f"marker_outlier_px must be positive, got {self.marker_outlier_px}")
        if not (math.isfinite(self.min_spread_squares) and self.min_spread_squares >= 0):
            raise ValueError(f"min_spread_squares must be >= 0, got {self.min_spread_squares}")


_Array = TypeVar("_Array", bound=npt.NDArray[Any])


def _frozen(a: _Array) -> _Array:
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class BoardObservation:
    """The board seen in one endoscope frame, in that frame's camera F_ck.

    When ``ok`` is False, ``reason`` says why; the pose, m and the RMS are NaN, and ``ids`` /
    ``corners_px`` hold whatever corners were found (possibly none). When ok, they hold the
    corners the pose was fitted to.
    """

    ok: bool
    reason: str
    """Empty when ok; otherwise one line, e.g. "5 corners < 6"."""
    m: FloatArray
    """(3,) unit normal of the tissue in F_ck, out of the tissue, towards the camera."""
    R_cam_board: FloatArray
    """(3, 3) rotation from the board frame to F_ck; its z column points into the tissue."""
    t_cam_board_mm: FloatArray
    """(3,) board origin (outer corner of the first square) in F_ck [mm]."""
    ids: IntArray
    """(N,) ChArUco corner ids, ascending (rows of ``getChessboardCorners()``)."""
    corners_px: FloatArray
    """(N, 2) detected corner pixels [u, v], row k for ids[k]."""
    reprojection_rms_px: float
    """RMS distance between the corners and the pose's projection of them [px]."""
    n_outliers: int = 0
    """Corners found but left out of the pose (farther than ``corner_outlier_px`` from it)."""

    @property
    def n_corners(self) -> int:
        """Number of corners in ``ids`` (N): those the pose was fitted to when ok."""
        return int(len(self.ids))

    @classmethod
    def not_found(
        cls, reason: str, ids: IntArray | None = None, corners_px: FloatArray | None = None
    ) -> BoardObservation:
        """An observation with ``ok=False``."""
        nan3 = np.full(3, np.nan)
        return cls(
            ok=False,
            reason=reason,
            m=_frozen(nan3.copy()),
            R_cam_board=_frozen(np.full((3, 3), np.nan)),
            t_cam_board_mm=_frozen(nan3),
            ids=_frozen(np.zeros(0, np.int64) if ids is None else ids),
            corners_px=_frozen(np.zeros((0, 2)) if corners_px is None else corners_px),
            reprojection_rms_px=math.nan,
        )


def normal_from_rotation(R_cam_board: FloatArray) -> FloatArray:
    """The tissue normal m = -R[:, 2] (board z into the tissue, m out of it), (3, 3) -> (3,)."""
    return np.asarray(-R_cam_board[:, 2], dtype=float)


def reprojection_errors_px(
    K: FloatArray,
    R_cam_board: FloatArray,
    t_cam_board_mm: FloatArray,
    object_mm: FloatArray,
    image_px: FloatArray,
) -> FloatArray:
    """|K (R X + t) / z - uv| per corner (N,) [px]: X (N, 3) [mm], uv (N, 2) [px]."""
    cam = object_mm @ R_cam_board.T + t_cam_board_mm[None, :]
    proj = cam @ K.T
    uv = proj[:, :2] / proj[:, 2:3]
    return np.asarray(np.linalg.norm(uv - image_px, axis=1))


def line_spread_mm(object_mm: FloatArray) -> float:
    """RMS distance of board points (N, 3) from their best-fit line in the board plane [mm]."""
    xy = object_mm[:, :2] - object_mm[:, :2].mean(axis=0)
    s = np.linalg.svd(xy, compute_uv=False)
    return float(s[-1] / math.sqrt(len(xy))) if len(s) == 2 else 0.0


def consistent_marker_indices(
    ids: IntArray, corners_px: FloatArray, board_xy_mm: FloatArray, tol_px: float
) -> IntArray:
    """Indices of the detected markers that agree with one board-to-image homography.

    Args:
        ids: (N,) detected marker ids, possibly repeated (a misread marker).
        corners_px: (N, 4, 2) their corners in the image [px].
        board_xy_mm: (N, 4, 2) the corners of the markers with those ids on the board [mm].
        tol_px: largest distance of a corner from the homography's prediction [px].

    The homography is fitted to the markers whose id is unique (least squares; RANSAC if some
    marker does not fit that); every marker, the repeated ones included, is then kept if its
    four corners fit it, and an id that still has two fitting copies is dropped. With fewer
    than two unique markers there is nothing to check against: the unique ones are kept.
    """
    _, first, counts = np.unique(ids, return_inverse=True, return_counts=True)
    unique = counts[first] == 1
    if np.count_nonzero(unique) < 2:
        return np.asarray(np.nonzero(unique)[0], dtype=np.int64)
    src = board_xy_mm[unique].reshape(-1, 2)
    dst = corners_px[unique].reshape(-1, 2)
    fits = np.zeros(len(ids), dtype=bool)
    for method in (0, cv2.RANSAC):  # least squares is 10x cheaper and enough without outliers
        H, _ = cv2.findHomography(src, dst, method, tol_px)
        if H is None:
            continue
        pred = cv2.perspectiveTransform(board_xy_mm.reshape(1, -1, 2), H).reshape(-1, 4, 2)
        fits = np.linalg.norm(pred - corners_px, axis=2).max(axis=1) <= tol_px
        if fits.all():
            break
    if not fits.any():
        return np.asarray(np.nonzero(unique)[0], dtype=np.int64)
    fitting_copies = np.bincount(first, weights=fits, minlength=len(counts))
    keep = fits & (fitting_copies[first] == 1)
    return np.asarray(np.nonzero(keep)[0], dtype=np.int64)


def _check_image(image: object, camera: PinholeCamera) -> U8Array:
    if not isinstance(image, np.ndarray):
        raise ValueError(f"image must be a numpy array, got {type(image).__name__}")
    if image.dtype != np.uint8:
        raise ValueError(f"image must have dtype uint8, got {image.dtype}")
    size = (camera.height_px, camera.width_px)
    if image.shape not in (size, (*size, 3)):
        raise ValueError(
            f"image must have shape ({size[0]}, {size[1]}, 3) (BGR) or {size} (grey) as the "
            f"camera, got {image.shape}"
        )
    return image


class BoardDetector:
    """Finds the ChArUco board in endoscope frames and its pose in the camera (Section VI-C).

    The OpenCV detector is built once. ``camera`` holds the *calibrated* intrinsics (zero
    distortion, as in the twin). Not thread-safe: use one detector per thread.

    Args:
        board: the board as OpenCV describes it, lengths in mm (e.g.
            ``octscan.world.tissue_board.BoardSpec().charuco_board()``).
        camera: calibrated pinhole intrinsics; frames must be ``width_px`` x ``height_px``.
        settings: acceptance thresholds and options.
    """

    def __init__(
        self,
        board: cv2.aruco.CharucoBoard,
        camera: PinholeCamera,
        settings: BoardDetectorSettings | None = None,
    ) -> None:
        if not isinstance(board, cv2.aruco.CharucoBoard):
            raise ValueError(f"board must be a cv2.aruco.CharucoBoard, got {type(board).__name__}")
        if not isinstance(camera, PinholeCamera):
            raise ValueError(f"camera must be a PinholeCamera, got {type(camera).__name__}")
        self.camera = camera
        self.settings = settings or BoardDetectorSettings()
        self._K = camera.K
        self._dist = np.zeros(5)
        self._board = board
        self._square_mm = float(board.getSquareLength())
        self._object_mm = np.asarray(board.getChessboardCorners(), dtype=float).reshape(-1, 3)
        # Board corners (x, y) [mm] of each marker id; ids outside the board map to -1.
        board_ids = np.asarray(board.getIds(), dtype=np.int64).ravel()
        self._marker_xy_mm = np.array([np.asarray(c, float)[:, :2] for c in board.getObjPoints()])
        self._marker_row = np.full(int(board_ids.max()) + 1, -1, np.int64)
        self._marker_row[board_ids] = np.arange(len(board_ids))
        marker_params = cv2.aruco.DetectorParameters()
        # Sub-pixel marker corners: a better homography to place the chessboard corners from
        # before their own cornerSubPix (RMS 0.196 -> 0.185 px on the twin, ~0.05 ms).
        marker_params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
        self._aruco = cv2.aruco.ArucoDetector(board.getDictionary(), marker_params)
        # detectBoard is given the markers, so it neither detects nor refines them itself. No
        # cameraMatrix: with it the corners are interpolated from an approximate pose instead
        # of local homographies, 1.3 ms slower and no more accurate on the twin.
        self._charuco = cv2.aruco.CharucoDetector(
            board, cv2.aruco.CharucoParameters(), marker_params
        )

    @property
    def object_points_mm(self) -> FloatArray:
        """(M, 3) chessboard corners in the board frame [mm], row k = corner id k (z = 0)."""
        return self._object_mm.copy()

    def detect(self, image: npt.NDArray[Any]) -> BoardObservation:
        """Board pose and tissue normal in one frame, ``(H, W, 3)`` BGR or ``(H, W)`` grey uint8.

        Raises ValueError only for a malformed image (type, dtype, shape); a frame without a
        usable board gives ``ok=False``.
        """
        img = _check_image(image, self.camera)
        grey = img if img.ndim == 2 else cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
        try:
            markers, marker_ids = self._markers(grey)
            if len(markers) == 0:
                return BoardObservation.not_found("no board markers found")
            corners, ids, _, _ = self._charuco.detectBoard(
                grey, markerCorners=markers, markerIds=marker_ids
            )
        except cv2.error as exc:  # not expected on a well-formed image; never fatal
            return BoardObservation.not_found(f"OpenCV marker detection failed: {exc.msg}")
        if ids is None or len(ids) == 0:
            return BoardObservation.not_found("no board corners found")
        ids_flat = np.asarray(ids, dtype=np.int64).ravel()
        order = np.argsort(ids_flat)
        ids_sorted = ids_flat[order]
        uv = np.asarray(corners, dtype=float).reshape(-1, 2)[order]
        return self._pose(ids_sorted, uv)

    def _markers(self, grey: npt.NDArray[Any]) -> _Markers:
        """Detected, checked and recovered markers: corners ((1, 4, 2) each), ids (M, 1)."""
        corners, ids, rejected = self._aruco.detectMarkers(grey)
        corners, ids = self._consistent(corners, ids)
        if self.settings.refine_markers and len(corners) > 0:
            corners, ids, _, _ = self._aruco.refineDetectedMarkers(
                grey, self._board, corners, ids, rejected
            )
            corners, ids = self._consistent(corners, ids)
        return corners, ids

    def _consistent(self, corners: Sequence[Any], ids: npt.NDArray[Any] | None) -> _Markers:
        """The markers of the board that agree with it (:func:`consistent_marker_indices`)."""
        empty = ((), np.zeros((0, 1), np.int32))
        if ids is None or len(ids) == 0:
            return empty
        flat = np.asarray(ids, dtype=np.int64).ravel()
        on_board = (flat >= 0) & (flat < len(self._marker_row))
        on_board[on_board] = self._marker_row[flat[on_board]] >= 0
        idx = np.nonzero(on_board)[0]
        if len(idx) == 0:
            return empty
        uv = np.array([np.asarray(corners[int(i)], dtype=float).reshape(4, 2) for i in idx])
        xy = self._marker_xy_mm[self._marker_row[flat[idx]]]
        keep = idx[consistent_marker_indices(flat[idx], uv, xy, self.settings.marker_outlier_px)]
        kept_ids = np.asarray(flat[keep], dtype=np.int32).reshape(-1, 1)
        return tuple(np.asarray(corners[int(i)], np.float32) for i in keep), kept_ids

    def _solve(self, obj: FloatArray, uv: FloatArray) -> tuple[FloatArray, FloatArray] | None:
        """IPPE pose (R (3, 3), t (3,) [mm]) of corners obj (N, 3) seen at uv (N, 2), or None."""
        found, rvec, tvec = cv2.solvePnP(obj, uv, self._K, self._dist, flags=cv2.SOLVEPNP_IPPE)
        if not found:
            return None
        if self.settings.refine_pose:
            rvec, tvec = cv2.solvePnPRefineLM(obj, uv, self._K, self._dist, rvec, tvec)
        R = np.asarray(cv2.Rodrigues(rvec)[0], dtype=float)
        t = np.asarray(tvec, dtype=float).ravel()
        if not (np.all(np.isfinite(R)) and np.all(np.isfinite(t))):
            return None
        return R, t

    def _pose(self, ids: IntArray, uv: FloatArray) -> BoardObservation:
        """Pose from the corners (ids (N,), uv (N, 2)), outliers dropped, and its checks."""
        s = self.settings
        n = len(ids)
        if n < s.min_corners:
            return BoardObservation.not_found(f"{n} corners < {s.min_corners}", ids, uv)
        obj_all = self._object_mm[ids]
        spread = line_spread_mm(obj_all)
        if spread < s.min_spread_squares * self._square_mm:
            return BoardObservation.not_found(
                f"corners nearly on one line (spread {spread:.2f} mm)", ids, uv
            )
        # Fit, drop the corners the fit leaves far off (cornerSubPix drawn to the instrument's
        # edge beside a corner it half covers: 3-6 px), refit; a few rounds at most.
        keep = np.ones(n, dtype=bool)
        enough = max(s.min_corners, math.ceil(MIN_INLIER_FRACTION * n))
        try:
            pose = self._solve(obj_all, uv)
            for _ in range(2):
                if pose is None:
                    break
                inliers = reprojection_errors_px(self._K, *pose, obj_all, uv) <= s.corner_outlier_px
                if np.array_equal(inliers, keep) or np.count_nonzero(inliers) < enough:
                    break  # converged, or too few inliers: the RMS check below judges the fit
                keep = inliers
                pose = self._solve(obj_all[keep], uv[keep])
        except cv2.error as exc:
            return BoardObservation.not_found(f"OpenCV solvePnP failed: {exc.msg}", ids, uv)
        if pose is None:
            return BoardObservation.not_found("solvePnP found no pose", ids, uv)
        R, t = pose
        ids, uv, obj = ids[keep], uv[keep], obj_all[keep]
        m = normal_from_rotation(R)
        centre_cam = obj.mean(axis=0) @ R.T + t
        if centre_cam[2] < MIN_DEPTH_MM or float(m @ -centre_cam) <= 0.0:
            return BoardObservation.not_found("pose behind the camera or facing away", ids, uv)
        rms = float(np.sqrt(np.mean(reprojection_errors_px(self._K, R, t, obj, uv) ** 2)))
        if not rms <= s.max_reprojection_rms_px:
            return BoardObservation.not_found(
                f"reprojection RMS {rms:.2f} px > {s.max_reprojection_rms_px} px", ids, uv
            )
        return BoardObservation(
            ok=True,
            reason="",
            m=_frozen(m),
            R_cam_board=_frozen(R),
            t_cam_board_mm=_frozen(t),
            ids=_frozen(ids),
            corners_px=_frozen(uv),
            reprojection_rms_px=rms,
            n_outliers=n - len(ids),
        )
