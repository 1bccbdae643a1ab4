"""Display of the synthetic OCT B-scan: the polar image as the probe sees it (Fig. 5 (d)).

:func:`polar_to_cartesian` resamples the polar B-scan into a square image seen along the probe
direction n from the proximal side. Input layout (Section VI-B,
:class:`~octscan.world.oct_settings.BScanSettings`): row r at the display radius
r_in + r * depth_pixel_mm from the probe axis [mm], column k at the nominal A-line angle
phi = 2 pi k / a_lines [rad] (NURD is not undone). Output: the probe axis at the centre, x of
R_c0_oct to the right, y down, phi increasing clockwise on screen; the disc inside the sheath is
black and the last row touches the image border. The resampling maps depend only on the
settings and the size and are cached (one cv2.remap per frame).
"""

from __future__ import annotations

import functools

import cv2
import numpy as np

from octscan.world.oct_settings import TWO_PI, BScanSettings, Float32Array, UInt8Array, check


@functools.lru_cache(maxsize=8)
def _cartesian_maps(settings: BScanSettings, size_px: int) -> tuple[Float32Array, Float32Array]:
    """cv2.remap maps: for each display pixel, its (column, row) in the padded polar image."""
    s = settings
    outer = s.sheath_inner_radius_mm + s.display_depth_mm
    mm_per_px = 2.0 * outer / size_px
    c = (size_px - 1) / 2.0
    v, u = np.mgrid[0:size_px, 0:size_px].astype(float)
    X, Y = (u - c) * mm_per_px, (v - c) * mm_per_px
    phi = np.mod(np.arctan2(Y, X), TWO_PI)
    rho = np.hypot(X, Y)
    map_x = (phi / TWO_PI * s.a_lines).astype(np.float32)
    map_y = ((rho - s.sheath_inner_radius_mm) / s.depth_pixel_mm).astype(np.float32)
    return map_x, map_y


def polar_to_cartesian(
    polar: UInt8Array, settings: BScanSettings, size_px: int = 512
) -> UInt8Array:
    """The radial B-scan as the probe sees it: a square image with the probe axis at the centre.

    Seen along n (from the proximal side): x of R_c0_oct to the right, y down, the A-line angle
    phi increasing clockwise on screen. The disc inside the sheath (radius < r_in) is black.
    Scale: the last row (range_mm outside the sheath) touches the image border.
    """
    check(
        isinstance(polar, np.ndarray)
        and polar.dtype == np.uint8
        and polar.shape == (settings.depth_samples, settings.a_lines),
        f"polar: must be uint8 of shape ({settings.depth_samples}, {settings.a_lines})",
    )
    check(isinstance(size_px, int) and size_px >= 16, "size_px: must be an integer >= 16")
    map_x, map_y = _cartesian_maps(settings, size_px)
    # One wrapped column so that interpolation between the last and the first A-line works.
    padded = np.concatenate([polar, polar[:, :1]], axis=1)
    out = cv2.remap(
        padded, map_x, map_y, interpolation=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT
    )
    return np.asarray(out, dtype=np.uint8)


__all__ = ["polar_to_cartesian"]
