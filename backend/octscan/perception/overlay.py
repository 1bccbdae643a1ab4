"""Pictures of what perception sees (the paper's Fig. 5): for the docs, the console and debugging.

- :func:`draw_endoscope_overlay`: the endoscope frame with the board's corners and axes (Fig. 5
  (a)), the drawn path carried into the frame and the desired point (b), the markers' detections
  and filtered positions, the registered instrument and the probe's direction (c).
- :func:`draw_bscan_panel`: the polar B-scan with the discarded band and h_i (Fig. 5 (d)) beside
  its processed image (e), labelled with the contact state.
"""

from __future__ import annotations

import cv2
import numpy as np

from octscan.kinematics.camera import PinholeCamera
from octscan.perception.board import BoardObservation
from octscan.perception.estimator import StepEstimate
from octscan.perception.markers import MarkerDetections
from octscan.perception.oct_contact import ContactDetection, ContactDetectorSettings
from octscan.types import FloatArray

GREEN, BLUE, RED = (60, 220, 60), (255, 140, 30), (40, 40, 230)
YELLOW, WHITE, CYAN = (0, 220, 255), (255, 255, 255), (230, 230, 0)


def _pt(uv: FloatArray) -> tuple[int, int]:
    return int(round(float(uv[0]))), int(round(float(uv[1])))


def _finite(uv: FloatArray) -> bool:
    return bool(np.all(np.isfinite(uv)))


def draw_endoscope_overlay(
    image_bgr: np.ndarray,
    estimate: StepEstimate,
    camera: PinholeCamera,
    k: int,
    detections: MarkerDetections | None = None,
    board: BoardObservation | None = None,
    true_markers_px: FloatArray | None = None,
) -> np.ndarray:
    """A copy of the frame (H, W, 3) with perception's results drawn on it."""
    out = image_bgr.copy()
    if board is not None and board.ok:
        for uv in board.corners_px:
            cv2.circle(out, _pt(uv), 2, CYAN, -1, cv2.LINE_AA)
        axes = np.array([[0, 0, 0], [30, 0, 0], [0, 30, 0], [0, 0, -30]], dtype=float)
        cam = axes @ board.R_cam_board.T + board.t_cam_board_mm
        uv = [camera.project(p) for p in cam]
        for end, colour in zip(uv[1:], (RED, GREEN, BLUE), strict=True):
            if _finite(uv[0]) and _finite(end):
                cv2.arrowedLine(out, _pt(uv[0]), _pt(end), colour, 2, cv2.LINE_AA, tipLength=0.15)
    path = estimate.path_px[np.all(np.isfinite(estimate.path_px), axis=1)]
    if len(path) > 1:
        cv2.polylines(out, [np.round(path).astype(np.int32)], False, YELLOW, 1, cv2.LINE_AA)
    if _finite(estimate.path_px[k]):
        cv2.circle(out, _pt(estimate.path_px[k]), 6, YELLOW, 2, cv2.LINE_AA)
    # The registered instrument: its markers and the lens, and the probe's direction n.
    probe = estimate.probe
    lens = probe.s_ck_px
    tip = camera.project(probe.t_ck_oct + 8.0 * probe.n)
    if _finite(lens) and _finite(tip):
        cv2.arrowedLine(out, _pt(lens), _pt(tip), WHITE, 2, cv2.LINE_AA, tipLength=0.25)
    if detections is not None:
        for uv in detections.uv_px:
            if _finite(uv):
                cv2.circle(out, _pt(uv), 3, RED, -1, cv2.LINE_AA)
    for uv, colour in zip(estimate.markers.uv_px, (GREEN, BLUE), strict=True):
        if _finite(uv):
            cv2.drawMarker(out, _pt(uv), colour, cv2.MARKER_CROSS, 14, 2, cv2.LINE_AA)
    if true_markers_px is not None:
        for uv in np.asarray(true_markers_px).reshape(2, 2):
            if _finite(uv):
                cv2.circle(out, _pt(uv), 8, WHITE, 1, cv2.LINE_AA)
    lines = [
        "+ filtered markers   o detections   (white rings: truth)",
        "yellow: drawn path in this frame, desired point   arrow: probe n",
        f"contact: {estimate.contact.name}",
    ]
    for i, text in enumerate(lines):
        cv2.putText(out, text, (8, 18 + 16 * i), cv2.FONT_HERSHEY_SIMPLEX, 0.42, WHITE, 1,
                    cv2.LINE_AA)  # fmt: skip
    return out


def draw_bscan_panel(
    polar: np.ndarray, detection: ContactDetection, settings: ContactDetectorSettings
) -> np.ndarray:
    """The polar B-scan (rows = depth) and its processed image side by side, BGR (H, 2W + 8, 3)."""
    left = cv2.cvtColor(polar, cv2.COLOR_GRAY2BGR)
    right = cv2.cvtColor(detection.mask, cv2.COLOR_GRAY2BGR)
    band = settings.first_kept_row
    for img in (left, right):
        cv2.line(img, (0, band), (img.shape[1] - 1, band), RED, 1)
        if np.isfinite(detection.h_i_px):
            row = int(round(detection.h_i_px))
            cv2.line(img, (0, row), (img.shape[1] - 1, row), YELLOW, 1)
    gap = np.full((polar.shape[0], 8, 3), 40, dtype=np.uint8)
    panel = np.hstack([left, gap, right])
    text = f"{detection.state.name}  h_i = {detection.h_i_px:.1f} rows  band = {band} rows"
    cv2.putText(panel, text, (8, polar.shape[0] - 10), cv2.FONT_HERSHEY_SIMPLEX, 0.45, YELLOW, 1,
                cv2.LINE_AA)  # fmt: skip
    return panel
