"""Detection of the probe's two coloured markers in an endoscope frame (Section VI-A).

Each marker is a saturated sleeve (green at the lens, blue 25 mm behind it) segmented by its HSV
range; its image position is the centroid of the segmented pixels. Near a prediction only a
window around it is searched (cheaper, and a second blob elsewhere cannot capture the marker);
without one the whole frame is. A marker with too few pixels in its window is *lost* for that
frame: the Kalman filter then carries it on the model alone
(:mod:`octscan.perception.marker_tracking`).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from octscan.types import FloatArray

N_MARKERS = 2


@dataclass(frozen=True)
class MarkerDetectorSettings:
    """How markers are segmented; see ``perception.markers`` in configs/default.yaml."""

    hsv_ranges: tuple[tuple[tuple[int, int, int], tuple[int, int, int]], ...]
    min_pixels: int = 6
    search_radius_px: float = 40.0

    def __post_init__(self) -> None:
        if len(self.hsv_ranges) != N_MARKERS:
            raise ValueError(f"hsv_ranges: one range per marker ({N_MARKERS}) needed")
        if self.min_pixels < 1:
            raise ValueError(f"min_pixels must be >= 1, got {self.min_pixels}")
        if not self.search_radius_px > 0:
            raise ValueError(f"search_radius_px must be > 0, got {self.search_radius_px}")


@dataclass(frozen=True)
class MarkerDetections:
    """The markers found in one frame."""

    uv_px: FloatArray
    """(2, 2): row i = centroid of marker i [px], NaN when lost."""
    pixels: np.ndarray
    """(2,) int: segmented pixels of each marker (0 when lost)."""

    @property
    def found(self) -> np.ndarray:
        """(2,) bool: which markers were seen."""
        return np.isfinite(self.uv_px[:, 0])


def _window(
    center_px: FloatArray | None, radius_px: float, width: int, height: int
) -> tuple[int, int, int, int]:
    """Pixel bounds (u0, v0, u1, v1), exclusive upper, of the search window (all if None)."""
    if center_px is None or not np.all(np.isfinite(center_px)):
        return 0, 0, width, height
    u, v = float(center_px[0]), float(center_px[1])
    u0 = int(np.clip(np.floor(u - radius_px), 0, width))
    v0 = int(np.clip(np.floor(v - radius_px), 0, height))
    u1 = int(np.clip(np.ceil(u + radius_px) + 1, 0, width))
    v1 = int(np.clip(np.ceil(v + radius_px) + 1, 0, height))
    return u0, v0, u1, v1


def detect_markers(
    image_bgr: np.ndarray,
    settings: MarkerDetectorSettings,
    predicted_uv_px: FloatArray | None = None,
) -> MarkerDetections:
    """Find both markers in a BGR frame (H, W, 3) uint8.

    ``predicted_uv_px`` (2, 2), rows NaN where unknown, restricts each marker's search to a square
    window of half-size ``search_radius_px`` around its prediction.
    """
    if not (isinstance(image_bgr, np.ndarray) and image_bgr.dtype == np.uint8):
        raise ValueError("the endoscope frame must be a uint8 numpy array")
    if image_bgr.ndim != 3 or image_bgr.shape[2] != 3 or min(image_bgr.shape[:2]) < 1:
        raise ValueError(f"the endoscope frame must be (H, W, 3) BGR, got {image_bgr.shape}")
    height, width = image_bgr.shape[:2]
    uv = np.full((N_MARKERS, 2), np.nan)
    pixels = np.zeros(N_MARKERS, dtype=np.int64)
    windows = [
        _window(
            None if predicted_uv_px is None else np.asarray(predicted_uv_px)[i],
            settings.search_radius_px,
            width,
            height,
        )
        for i in range(N_MARKERS)
    ]
    # One HSV conversion over the union of the windows (the whole frame when either is lost).
    u0 = min(w[0] for w in windows)
    v0 = min(w[1] for w in windows)
    u1 = max(w[2] for w in windows)
    v1 = max(w[3] for w in windows)
    if u1 <= u0 or v1 <= v0:
        return MarkerDetections(uv, pixels)
    hsv = cv2.cvtColor(image_bgr[v0:v1, u0:u1], cv2.COLOR_BGR2HSV)
    for i, (lo, hi) in enumerate(settings.hsv_ranges):
        a0, b0, a1, b1 = windows[i]
        if a1 <= a0 or b1 <= b0:
            continue
        mask = cv2.inRange(hsv[b0 - v0 : b1 - v0, a0 - u0 : a1 - u0], lo, hi)
        mom = cv2.moments(mask, binaryImage=True)
        count = int(round(mom["m00"]))
        if count < settings.min_pixels:
            continue
        pixels[i] = count
        uv[i] = (a0 + mom["m10"] / mom["m00"], b0 + mom["m01"] / mom["m00"])
    return MarkerDetections(uv, pixels)
