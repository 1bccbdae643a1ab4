"""Sub-points: the desired point between Algorithm 1's points, so that B-scans are close.

Algorithm 1 aims each tracking step at the next desired point; with the paper's points 1 mm
apart (Section V) the B-scans, one per step, are 1 mm apart on the tissue. With
``path.bscan_spacing_mm`` = b below the points' spacing, the segment from point k-1 to point k
is cut into n_k = ceil(|P_k - P_k-1| / (0.95 b)) equal parts (:data:`SUB_STEP_SHARE`; one part
when the segment is no longer than b: the paper's step), and the desired point walks along it one
part per advance:

    t_d = P_k-1 + (j / n_k) (P_k - P_k-1),   j = 1 .. n_k   (j = n_k: the point P_k itself).

Algorithm 1's lines 14-15 apply to every sub-point unchanged: the desired point advances (to
j + 1, or to the next point's first part after j = n_k) only after a step that ended within the
thresholds, in contact; without thresholds it advances every step. ``k`` stays the index of the
path point being approached (what coverage, progress and the path check count); a point is
reached only when a step aimed at the point itself (j = n_k) held the thresholds. Each tracking
step then moves the desired point by at most b, so that consecutive tracking B-scans are about
b apart; what they really are is measured (:mod:`octscan.scan.bscan_spacing`).
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from octscan.control.algorithm1 import ScanProgress, Thresholds
from octscan.types import FloatArray

IntArray = npt.NDArray[np.int64]

SUB_STEP_SHARE = 0.95
"""A sub-step is at most this share of b: the lens does not land exactly on its desired point,
and its step-to-step jitter about it adds to the sub-step (+/- 3.6 % measured on the circle in
model mode, where the contact's push and retraction alternate: docs/interpretations.md)."""


def sub_steps(points_mm: FloatArray, bscan_spacing_mm: float) -> IntArray:
    """(K,) n_k: the parts of the segment that ends at point k (n_0 = 1) [mm]."""
    if not bscan_spacing_mm > 0:
        raise ValueError(f"bscan_spacing_mm must be > 0, got {bscan_spacing_mm}")
    pts = np.asarray(points_mm, dtype=np.float64)
    lengths = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    step = SUB_STEP_SHARE * bscan_spacing_mm
    parts = [1 if length <= bscan_spacing_mm else math.ceil(length / step) for length in lengths]
    return np.array([1, *parts], dtype=np.int64)


class SubPointProgress(ScanProgress):
    """Algorithm 1's progress over the path points, with the sub-points between them."""

    def __init__(
        self,
        points_mm: FloatArray,
        thresholds: Thresholds,
        initial_steps: int,
        bscan_spacing_mm: float,
    ) -> None:
        super().__init__(len(points_mm), thresholds, initial_steps)
        self.parts = sub_steps(points_mm, bscan_spacing_mm)
        self.j = 1
        """The part of the segment ending at point k the desired point is at (1 .. n_k)."""

    @property
    def fraction(self) -> float:
        """The desired point's place on its segment, j / n_k (1: the point k itself)."""
        return self.j / int(self.parts[self.k])

    @property
    def at_point(self) -> bool:
        """Whether the desired point is the path point k itself."""
        return self.j >= int(self.parts[self.k])

    def finish_step(self, orientation_err: float, image_err_px: float, contact: bool) -> bool:
        k, at_point, reached = self.k, self.at_point, self.reached[self.k]
        held = super().finish_step(orientation_err, image_err_px, contact)
        if not at_point:
            self.reached[k] = reached  # a sub-point short of point k does not reach it
        return held

    def skip(self, reason: str) -> None:
        """Skip point k (:meth:`ScanProgress.skip`): the next point starts at its first part."""
        k = self.k
        super().skip(reason)
        if self.k != k:
            self.j = 1

    def _advance(self) -> None:
        if not self.at_point:
            self.j += 1
            return
        k = self.k
        super()._advance()
        if self.k != k:
            self.j = 1


def desired_point(points: FloatArray, k: int, fraction: float) -> FloatArray:
    """The desired sub-point: P_k-1 + fraction (P_k - P_k-1) (the point P_k at fraction 1).

    Also for image positions (points (K, 2) [px]): a pinhole camera images the straight
    segment straight; only the parametrization along it differs, by far under a pixel at 1 mm.
    """
    p = np.asarray(points[k], dtype=np.float64)
    if k == 0 or fraction >= 1.0:
        return p
    before = np.asarray(points[k - 1], dtype=np.float64)
    return np.asarray(before + fraction * (p - before), dtype=np.float64)
