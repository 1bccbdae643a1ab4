"""Contact state from a radial OCT B-scan (Section VI-B, Fig. 5 (d)-(e)).

The polar B-scan has ``depth_samples`` rows and ``a_lines`` columns: row 0 is the inner wall of
the probe's sheath and rows grow outwards along each A-line; the sheath (h_s rows) and the
marker sleeve (h_m rows) are the bright band at the top. The paper's processing, as
:func:`detect_contact` implements it:

1. pixels closer than h_s + h_m rows to the top are discarded (``band_rows_px``: from the layout,
   :meth:`ContactDetectorSettings.from_layout`, or calibrated on empty B-scans,
   :func:`calibrate_band_rows`); the first kept row is ``ceil(h_s + h_m)``, or the first row
   after it that is not bright across the A-lines (a ghost line at the band's edge extends the
   band, :func:`bright_leading_rows`);
2. "white" pixels: grey >= ``threshold``, and above the background of their row by
   ``background_margin`` (a ghost line, an internal reflection drawn at a fixed depth across all
   A-lines, raises the background of its rows, so it is not white; tissue, seen by at most about
   half of the A-lines, does not move the row's lower quartile);
   A-lines white over more than ``streak_fraction`` of the kept rows are streaks (a glint or a
   lost synchronization lights a whole A-line; tissue attenuates with depth) and are cleared;
3. noise: a white pixel with fewer than ``min_neighbours`` white pixels among its 8 neighbours
   is dropped;
4. groups: 8-connected groups of fewer than ``min_group_px`` pixels are dropped;
5. h_i, the shortest vertical distance from the probe to what remains: the first remaining row
   gives the A-lines nearest to the tissue, and the grey profile averaged over those A-lines
   places the surface (:func:`surface_row_estimate`): at the first kept row when the profile
   does not rise from it (the reflection peaks inside the band: the tissue touches it), else
   at the reflection's peak, to a fraction of a row (the first white row alone lies ~1.5 rows
   above the surface: the log display widens the reflection's point-spread function).
   The paper's states: III CONTACT when h_i = h_s + h_m, read at the image's resolution as
   h_i <= first kept row + ``contact_tolerance_px`` (the band's edge is seen from row
   ceil(h_s + h_m) on); II NEAR when tissue remains farther; I NO_OBJECT when nothing remains.

Why ``cv2.connectedComponentsWithStats`` rather than ``findContours`` + ``contourArea`` for
step 4: the paper counts "the number of image pixels within a contour"; the stats give exactly
that count per group in one pass, whereas ``contourArea`` is the area of the contour polygon (0
for a one-pixel-thick line, short of the pixel count by about half the perimeter) and removing a
group afterwards would need a ``drawContours`` fill.

A-lines are periodic (the last column is next to the first); the image is rotated so that its
seam falls on an A-line without white pixels before the neighbour and group filters, so that a
surface across the seam stays one group.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt

from octscan.control.contact_state import ContactState
from octscan.types import FloatArray

UInt8Array = npt.NDArray[np.uint8]
"""An 8-bit grey image (the B-scan's ``mono8`` encoding)."""

BACKGROUND_QUANTILE = 0.25
"""Quantile of a row's grey levels (over its A-lines) taken as that row's background."""
_BACKGROUND_STRIDE = 4
"""Every this many A-lines enter the row background (128 of 512: the quantile stays robust)."""
_PEAK_WINDOW_ROWS = 3
"""Rows from the first white one in which the surface reflection peaks (the PSF spread above)."""


def _check(ok: bool, message: str) -> None:
    """Raise ValueError(message) unless ok (validation must survive ``python -O``)."""
    if not ok:
        raise ValueError(message)


def _is_int(value: object) -> bool:
    return isinstance(value, int | np.integer) and not isinstance(value, bool)


def _is_real(value: object) -> bool:
    return (
        isinstance(value, int | float | np.integer | np.floating)
        and not isinstance(value, bool)
        and math.isfinite(float(value))
    )


def first_kept_row(band_rows_px: float) -> int:
    """Index of the first row not discarded: ceil(h_s + h_m) (step 1)."""
    return int(math.ceil(band_rows_px - 1e-9))


@dataclass(frozen=True)
class ContactDetectorSettings:
    """Parameters of the Section VI-B processing; validated on construction (ValueError).

    Defaults are for the twin's display (10 log10 intensity, -48 dB grey 0 to 0 dB grey 255,
    noise floor near grey 30, epithelium near 200, surface reflections near 230): see each field.
    """

    band_rows_px: float
    """h_s + h_m: rows of sheath and marker at the top of the image [rows, may be fractional]."""
    depth_pixel_mm: float
    """Radial size of one row [mm] (the BScan message's ``depth_pixel_mm``), for ``gap_mm``."""
    threshold: int = 120
    """Grey level of a white pixel: -25 dB, 16 dB above the mean noise floor (a speckle pixel of
    the floor exceeds it with probability ~e^-40), 16 dB below the epithelium, so a tissue 12 dB
    weaker is still mostly white."""
    background_margin: int = 40
    """A white pixel must also exceed its row's background (lower quartile) by this much [grey].
    Rows of noise have a background near 25, so there the threshold decides; a ghost line at
    -20 dB (grey ~150) needs > 190, which its speckle rarely reaches, while tissue (> 200 at the
    surface) crossing the ghost's rows stays white."""
    min_neighbours: int = 3
    """A white pixel with fewer white pixels among its 8 neighbours is noise (step 3). 3 clears
    isolated speckle pairs and lines one pixel wide (a streak's remnants), and keeps the
    surface reflection (2-3 rows thick, so >= 4 neighbours) and the tissue body."""
    min_group_px: int = 20
    """Groups of fewer pixels are dropped (step 4). Surviving noise groups are a few pixels;
    tissue at the far end of the range is a surface arc of ~15 A-lines x 2 rows (the twin draws
    the surface at exactly range_mm on the last row with ~20 pixels)."""
    streak_fraction: float = 0.6
    """An A-line white over more than this fraction of the kept rows is a streak and is cleared;
    tissue is white only over its first ~0.5-1 mm (attenuation), < 35 % of a 3 mm range."""
    surface_rise_grey: float = 20.0
    """When the first kept row is white, the surface lies below it only if the mean profile of
    the nearest A-lines rises from it: its next two rows brighter on average by this [grey,
    ~3.8 dB]. Tissue touching the band gives a flat or falling profile (the surface reflection
    peaks inside the band; the first kept row has its tail and the tissue); a surface 1.5 rows
    or more below the band a rising one (the first kept row sees only the reflection's tail).
    On the twin the rise is < 10 in contact and > 35 at 1.5 rows for the default reflectivity,
    and the two overlap only for a surface reflection 8x weaker under a tissue 4 dB brighter."""
    contact_tolerance_px: float = 0.5
    """CONTACT when h_i <= first kept row + this [rows]. h_i is the first kept row exactly when
    the tissue touches the band; a surface seen below it peaks at >= 0.5 rows further (parabola
    between rows), so 0.5 separates the two. The ambiguity left is the image's: a gap under
    about one row (0.013 mm on the twin) looks like contact."""

    def __post_init__(self) -> None:
        _check(
            _is_real(self.band_rows_px) and self.band_rows_px >= 0,
            f"band_rows_px: must be a finite number >= 0, got {self.band_rows_px!r}",
        )
        _check(
            _is_real(self.depth_pixel_mm) and self.depth_pixel_mm > 0,
            f"depth_pixel_mm: must be a finite number > 0, got {self.depth_pixel_mm!r}",
        )
        _check(
            _is_int(self.threshold) and 1 <= self.threshold <= 255,
            f"threshold: must be an integer grey level in [1, 255], got {self.threshold!r}",
        )
        _check(
            _is_int(self.background_margin) and 0 <= self.background_margin <= 255,
            f"background_margin: must be an integer in [0, 255], got {self.background_margin!r}",
        )
        _check(
            _is_int(self.min_neighbours) and 0 <= self.min_neighbours <= 8,
            f"min_neighbours: must be an integer in [0, 8], got {self.min_neighbours!r}",
        )
        _check(
            _is_int(self.min_group_px) and self.min_group_px >= 1,
            f"min_group_px: must be an integer >= 1, got {self.min_group_px!r}",
        )
        _check(
            _is_real(self.streak_fraction) and 0 < self.streak_fraction <= 1,
            f"streak_fraction: must be in (0, 1], got {self.streak_fraction!r}",
        )
        _check(
            _is_real(self.surface_rise_grey) and self.surface_rise_grey >= 0,
            f"surface_rise_grey: must be a finite number >= 0, got {self.surface_rise_grey!r}",
        )
        _check(
            _is_real(self.contact_tolerance_px) and self.contact_tolerance_px >= 0,
            f"contact_tolerance_px: must be a finite number >= 0, got "
            f"{self.contact_tolerance_px!r}",
        )

    @property
    def first_kept_row(self) -> int:
        """Index of the first row not discarded: ceil(h_s + h_m)."""
        return first_kept_row(self.band_rows_px)

    @classmethod
    def from_layout(
        cls,
        start_radius_mm: float,
        depth_pixel_mm: float,
        sheath_outer_radius_mm: float,
        marker_thickness_mm: float,
        **overrides: Any,
    ) -> ContactDetectorSettings:
        """Settings whose band is the B-scan layout's: h_s + h_m = (r_out - r_0 + t_m) / px.

        Args:
            start_radius_mm: radius of row 0, the sheath's inner wall (BScan ``start_radius_mm``).
            depth_pixel_mm: radial size of a row (BScan ``depth_pixel_mm``).
            sheath_outer_radius_mm: outer radius of the sheath (config ``robot.sheath_radius_mm``).
            marker_thickness_mm: thickness of the marker sleeve crossed by the beam (calibration;
                0 without a marker).
            overrides: other fields of the settings (``threshold=...``).

        Raises:
            ValueError: non-finite or inconsistent layout values, or bad overrides.
        """
        for name, value in (
            ("start_radius_mm", start_radius_mm),
            ("depth_pixel_mm", depth_pixel_mm),
            ("sheath_outer_radius_mm", sheath_outer_radius_mm),
            ("marker_thickness_mm", marker_thickness_mm),
        ):
            _check(_is_real(value), f"{name}: must be a finite number, got {value!r}")
        _check(start_radius_mm >= 0, f"start_radius_mm: must be >= 0, got {start_radius_mm}")
        _check(depth_pixel_mm > 0, f"depth_pixel_mm: must be > 0, got {depth_pixel_mm}")
        _check(
            sheath_outer_radius_mm > start_radius_mm,
            f"sheath_outer_radius_mm: must be > start_radius_mm ({start_radius_mm}), "
            f"got {sheath_outer_radius_mm}",
        )
        _check(
            marker_thickness_mm >= 0,
            f"marker_thickness_mm: must be >= 0, got {marker_thickness_mm}",
        )
        _check("band_rows_px" not in overrides, "band_rows_px: set by the layout, not overridable")
        _check("depth_pixel_mm" not in overrides, "depth_pixel_mm: already given")
        h_s_px = (sheath_outer_radius_mm - start_radius_mm) / depth_pixel_mm
        h_m_px = marker_thickness_mm / depth_pixel_mm
        return cls(band_rows_px=h_s_px + h_m_px, depth_pixel_mm=depth_pixel_mm, **overrides)


@dataclass(frozen=True)
class ContactDetection:
    """What :func:`detect_contact` found in one B-scan."""

    state: ContactState
    """I NO_OBJECT, II NEAR or III CONTACT (Section VI-B)."""
    h_i_px: float
    """h_i: row of the nearest tissue surface from row 0 [rows, sub-row]; NaN when NO_OBJECT."""
    gap_mm: float
    """(h_i - (h_s + h_m)) * depth_pixel_mm when NEAR; 0 when CONTACT (the image cannot tell how
    far the sheath presses in); NaN when NO_OBJECT."""
    surface_row_px: FloatArray
    """(a_lines,) first remaining (white) row of each A-line [rows from row 0], NaN where none."""
    mask: UInt8Array
    """(depth_samples, a_lines) the processed image (Fig. 5 (e)): 255 on the remaining pixels."""


def _check_polar(polar: object, settings: ContactDetectorSettings) -> UInt8Array:
    if not isinstance(polar, np.ndarray):
        raise ValueError(f"polar: must be a numpy array, got {type(polar).__name__}")
    _check(polar.dtype == np.uint8, f"polar: must have dtype uint8, got {polar.dtype}")
    _check(polar.ndim == 2, f"polar: must be 2-D (depth_samples, a_lines), got ndim {polar.ndim}")
    _check(polar.size > 0, f"polar: must not be empty, got shape {polar.shape}")
    _check(polar.shape[1] >= 3, f"polar: needs >= 3 A-lines, got shape {polar.shape}")
    _check(
        polar.shape[0] > settings.first_kept_row,
        f"polar: {polar.shape[0]} rows leave none below the band of "
        f"band_rows_px = {settings.band_rows_px:.3f}",
    )
    return np.ascontiguousarray(polar)


def row_background(roi: UInt8Array) -> FloatArray:
    """(rows,) background grey of each row: its lower quartile over (a subset of) A-lines."""
    sub = np.ascontiguousarray(roi[:, ::_BACKGROUND_STRIDE])
    k = int(BACKGROUND_QUANTILE * (sub.shape[1] - 1))
    ordered = cv2.sort(sub, cv2.SORT_EVERY_ROW | cv2.SORT_ASCENDING)
    return ordered[:, k].astype(np.float64)


def white_pixels(
    roi: UInt8Array, background: FloatArray, settings: ContactDetectorSettings
) -> UInt8Array:
    """Step 2: (rows, a_lines) 1 where grey >= max(threshold, background + margin), else 0.

    A-lines white over more than ``streak_fraction`` of the rows are cleared (streaks).
    """
    level = np.maximum(background + settings.background_margin, settings.threshold)
    level_u8 = np.minimum(np.ceil(level), 256).astype(np.int16)[:, None]
    white = (roi >= level_u8).view(np.uint8)
    per_aline = cv2.reduce(white, 0, cv2.REDUCE_SUM, dtype=cv2.CV_32S)[0]
    streaks = per_aline > settings.streak_fraction * roi.shape[0]
    if streaks.any():
        white[:, streaks] = 0
    return white


def remove_noise(white: UInt8Array, min_neighbours: int) -> UInt8Array:
    """Step 3: keep white pixels with >= min_neighbours white pixels among their 8 neighbours."""
    if min_neighbours == 0:
        return white
    count = cv2.boxFilter(white, -1, (3, 3), normalize=False, borderType=cv2.BORDER_CONSTANT)
    # count includes the pixel itself (white = 1).
    return (white & (count > min_neighbours)).astype(np.uint8)


def remove_small_groups(kept: UInt8Array, min_group_px: int) -> UInt8Array:
    """Step 4: drop 8-connected groups of fewer than min_group_px pixels (0/1 image)."""
    rows, cols = kept.shape
    # 16-bit labels when they cannot overflow (8-connected groups are at most one per 2 x 2
    # block): OpenCV's sequential labeller, ~3x faster here than its threaded 32-bit one.
    fits_16 = ((rows + 1) // 2) * ((cols + 1) // 2) < 65535
    ltype = cv2.CV_16U if fits_16 else cv2.CV_32S
    n, labels_mat, stats, _ = cv2.connectedComponentsWithStats(kept, connectivity=8, ltype=ltype)
    labels = np.asarray(labels_mat)
    big = (np.asarray(stats)[:, cv2.CC_STAT_AREA] >= min_group_px).astype(np.uint8)
    big[0] = 0
    if n <= 1 or not big.any():
        return np.zeros_like(kept)
    if big[1:].all():
        return kept
    if n <= 256:
        lut = np.zeros(256, dtype=np.uint8)
        lut[:n] = big
        return np.asarray(cv2.LUT(labels.astype(np.uint8), lut), dtype=np.uint8)
    return np.take(big, labels.astype(np.intp, copy=False))


def first_rows(kept: UInt8Array) -> npt.NDArray[np.intp]:
    """(a_lines,) index of the first nonzero row of each column of a 0/1 image, -1 if none."""
    rows = kept.shape[0]
    if rows <= 255:
        # max over rows of (255 - r) on the kept pixels: one fast reduction, no argmax.
        ramp = (255 - np.arange(rows, dtype=np.int32)).astype(np.uint8)[:, None]
        top = (kept * ramp).max(axis=0).astype(np.intp)
        return np.where(top > 0, 255 - top, -1)
    found = kept.any(axis=0)
    return np.where(found, np.argmax(kept, axis=0), -1)


def surface_row_estimate(roi: UInt8Array, first: npt.NDArray[np.intp], rise_grey: float) -> float:
    """Step 5: sub-row position of the nearest tissue surface, in rows of roi.

    Args:
        roi: (rows, a_lines) the kept rows of the B-scan (grey).
        first: (a_lines,) first remaining row per A-line (-1 where none), at least one >= 0.
        rise_grey: see :attr:`ContactDetectorSettings.surface_rise_grey`.

    The profile is the grey level averaged over the A-lines whose first remaining row is within
    one row of the nearest (grey, not less the row background: in the log display a ghost's
    tail under tissue adds nearly nothing, and subtracting it would fake a rise). When the
    nearest is roi's first row, the surface lies below it only if the profile rises from it
    (the next two rows brighter by ``rise_grey`` on average); otherwise 0 is returned: the
    surface is at or above the first kept row. Else the surface is the profile's peak at or
    below the first remaining row (where the reflection is), refined by a parabola.
    """
    valid = first >= 0
    nearest = int(first[valid].min())
    cols = valid & (first <= nearest + 1)
    r0 = max(nearest - 1, 0)
    r1 = min(nearest + _PEAK_WINDOW_ROWS, roi.shape[0])
    profile = roi[r0:r1][:, cols].mean(axis=1)
    if nearest == 0 and (profile.shape[0] < 2 or profile[1:].mean() - profile[0] < rise_grey):
        return 0.0
    below = nearest - r0  # index of the first remaining row in the profile
    j = below + int(np.argmax(profile[below:]))
    row = float(r0 + j)
    if 0 < j < profile.shape[0] - 1:
        a, b, c = profile[j - 1], profile[j], profile[j + 1]
        curvature = a - 2.0 * b + c
        if curvature < 0:
            row += 0.5 * (a - c) / curvature
    return row


def bright_leading_rows(background: FloatArray, threshold: int) -> int:
    """Rows at the top of roi whose background reaches the threshold: they continue the band.

    A ghost line at the band's edge is bright across all A-lines; tissue, which covers well under
    three quarters of a row's A-lines while the probe axis is outside it, never lifts a row's
    lower quartile to the threshold. Without this, contact tissue under such a ghost would be
    cleared with it (step 2) and seen a few rows down, as NEAR.
    """
    dark = np.flatnonzero(background < threshold)
    return int(dark[0]) if dark.size else int(background.shape[0])


def _no_object(mask: UInt8Array) -> ContactDetection:
    return ContactDetection(
        state=ContactState.NO_OBJECT,
        h_i_px=math.nan,
        gap_mm=math.nan,
        surface_row_px=np.full(mask.shape[1], np.nan),
        mask=mask,
    )


def detect_contact(polar: UInt8Array, settings: ContactDetectorSettings) -> ContactDetection:
    """Contact state of one polar B-scan by the processing of Section VI-B (module docstring).

    Args:
        polar: (depth_samples, a_lines) uint8, row 0 on the sheath's inner wall.
        settings: the band h_s + h_m and the thresholds.

    Raises:
        ValueError: polar not a 2-D uint8 array, empty, or with no row below the band.
    """
    _check(
        isinstance(settings, ContactDetectorSettings),
        f"settings: must be a ContactDetectorSettings, got {type(settings).__name__}",
    )
    img = _check_polar(polar, settings)
    n_rows, n_al = img.shape
    mask = np.zeros((n_rows, n_al), dtype=np.uint8)
    start = settings.first_kept_row
    background = row_background(img[start:])
    lead = bright_leading_rows(background, settings.threshold)
    start += lead
    background = background[lead:]
    if start >= n_rows:
        return _no_object(mask)
    roi = img[start:]  # step 1: the band is discarded
    white = white_pixels(roi, background, settings)

    # Put the seam (A-line 0 next to the last) on the emptiest A-line so no group is cut by it.
    seam = int(np.argmin(cv2.reduce(white, 0, cv2.REDUCE_SUM, dtype=cv2.CV_32S)[0]))
    rolled = np.roll(white, -seam, axis=1) if seam else white
    kept = remove_noise(rolled, settings.min_neighbours)
    kept = remove_small_groups(kept, settings.min_group_px)
    if seam:
        kept = np.roll(kept, seam, axis=1)

    mask[start:] = kept * np.uint8(255)
    first = first_rows(kept)
    found = first >= 0
    if not found.any():
        return _no_object(mask)
    surface_row_px = np.where(found, first + start, np.nan).astype(np.float64)
    h_i_px = start + surface_row_estimate(roi, first, settings.surface_rise_grey)
    if h_i_px <= start + settings.contact_tolerance_px:
        state, gap_mm = ContactState.CONTACT, 0.0
    else:
        state = ContactState.NEAR
        gap_mm = (h_i_px - settings.band_rows_px) * settings.depth_pixel_mm
    return ContactDetection(
        state=state, h_i_px=h_i_px, gap_mm=gap_mm, surface_row_px=surface_row_px, mask=mask
    )


def calibrate_band_rows(
    empty_polars: Sequence[UInt8Array], threshold: int = 120, dark_run_rows: int = 3
) -> float:
    """h_s + h_m from B-scans without tissue: the rows the sheath and marker occupy (Sec. VI-B).

    The paper "first calibrates the values of h_s and h_m". Each row's level is its median over
    the A-lines (a streak does not move it) and over the frames; the band is the bright region
    from the top down to the first run of ``dark_run_rows`` rows below ``threshold`` (so a dark
    sheath interior between its two wall reflections does not end it). The result is the index
    of the first dark row, an integer: the number of rows to discard, never fewer than the band
    occupies (a fractional band h_s + h_m = 18.2 rows fills rows 0-18 and calibrates to 19).

    Args:
        empty_polars: one or more (depth_samples, a_lines) uint8 B-scans, all the same shape,
            with no tissue in range.
        threshold: grey level of the band (as :attr:`ContactDetectorSettings.threshold`).
        dark_run_rows: dark rows in a row that end the band.

    Raises:
        ValueError: no frame, frames of different shapes or not 2-D uint8, bad parameters, no
            bright band at the top, or no dark rows below it.
    """
    _check(
        _is_int(threshold) and 1 <= threshold <= 255,
        f"threshold: must be an integer grey level in [1, 255], got {threshold!r}",
    )
    _check(
        _is_int(dark_run_rows) and dark_run_rows >= 1,
        f"dark_run_rows: must be an integer >= 1, got {dark_run_rows!r}",
    )
    frames = list(empty_polars)
    _check(len(frames) > 0, "empty_polars: needs at least one B-scan")
    for k, frame in enumerate(frames):
        _check(
            isinstance(frame, np.ndarray) and frame.dtype == np.uint8 and frame.ndim == 2,
            f"empty_polars[{k}]: must be a 2-D uint8 array",
        )
        _check(frame.size > 0, f"empty_polars[{k}]: must not be empty")
        _check(
            frame.shape == frames[0].shape,
            f"empty_polars[{k}]: shape {frame.shape} differs from {frames[0].shape}",
        )
    stack = np.stack(frames)  # (frames, rows, a_lines)
    level = np.median(np.median(stack, axis=2), axis=0)  # (rows,)
    dark = level < threshold
    _check(not dark[0], "empty_polars: row 0 is dark, no sheath band at the top of the image")
    n = dark.shape[0]
    run = np.lib.stride_tricks.sliding_window_view(dark, min(dark_run_rows, n)).all(axis=1)
    ends = np.flatnonzero(run)
    _check(
        ends.size > 0,
        f"empty_polars: no {dark_run_rows} dark rows below the band (is the range empty?)",
    )
    return float(ends[0])


__all__ = [
    "BACKGROUND_QUANTILE",
    "ContactDetection",
    "ContactDetectorSettings",
    "UInt8Array",
    "bright_leading_rows",
    "calibrate_band_rows",
    "detect_contact",
    "first_kept_row",
    "first_rows",
    "remove_noise",
    "remove_small_groups",
    "row_background",
    "surface_row_estimate",
    "white_pixels",
]
