"""The scan report: what a clinician and an engineer read after a scan (Sections VI-B to VI-D).

In tracking mode "OCT images are recorded for medical analysis" (Section VI-C); this module
turns those recordings and the scan's timeline into a folder a browser opens:

1. the **along-path OCT image** (:func:`along_path_image`): one column per ``spacing_mm`` of arc
   length along the path. Each radial B-scan looks at the tissue over an arc of A-lines; the
   column is the tissue beneath the probe, the A-lines around the one nearest the tissue (the
   first tissue row is smallest there, :func:`~octscan.perception.oct_contact.detect_contact`),
   where the beam meets the surface at normal incidence, sees deepest and shows the layers at
   their true thickness. ``2 half_width_alines + 1`` neighbouring A-lines are averaged against
   speckle. The *flattened* image puts the tissue surface on row 0 (layers read as depths below
   the surface, whatever the gap); the *unflattened* one keeps the B-scan's rows (depth from the
   sheath's inner wall, so the gap shows). Every column is tagged (path index k, s, q, lens
   position, n, time, contact state) in a JSON sidecar;
2. the **coverage** of the path over the first endoscope image (:func:`coverage_image`);
3. the **error statistics** over the tracking steps (:func:`error_statistics`) and their plots;
4. ``report.html`` and ``report.json`` (:func:`write_report`). Images are separate PNGs referenced
   by relative names, so that the folder is self-contained, the HTML stays small and each image
   can be reused as it is (the raw along-path images are lossless 8-bit PNGs for analysis).

Resampling (docs: a choice, the paper is silent). A B-scan falls into the column whose
``spacing_mm`` bin holds its arc length s; B-scans of one bin are averaged. An empty column takes
the nearest B-scan's column when that B-scan lies within ``max_gap_mm / 2`` of the column's
centre (nearest, not a blend: a column always shows tissue that was imaged, and its tag names
the B-scan); farther than that it stays black and belongs to a reported gap. B-scans without
tissue (state I) carry no column.
"""

from __future__ import annotations

import html
import json
import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt

from octscan.control.contact_state import ContactState
from octscan.perception.oct_contact import ContactDetectorSettings, detect_contact
from octscan.scan.bscan_spacing import on_tissue_spacings_mm, spacing_stats
from octscan.types import FloatArray

UInt8Array = npt.NDArray[np.uint8]
BoolArray = npt.NDArray[np.bool_]

ERROR_COLUMNS: dict[str, str] = {
    "orientation_err": "|n.m|",
    "image_err_px": "px",
    "depth_err_mm": "mm",
    "err3d_mm": "mm",
}
"""Error columns of the timeline (``octscan.scan.result.TIMELINE_COLUMNS``) and their units."""
REQUIRED_COLUMNS = ("step", "mode", "k", "contact_state")
TRACKING = "tracking"
"""``Mode.TRACKING.value``: the steps whose B-scans are recorded (Section VI-C)."""
COVERED_BGR = (40, 200, 40)
UNCOVERED_BGR = (40, 40, 230)
VISIBILITY_BGR = (230, 200, 0)
_STATE_NAMES = {1: "I no object", 2: "II near", 3: "III contact"}


def _check(ok: bool, message: str) -> None:
    """Raise ValueError(message) unless ok (validation must survive ``python -O``)."""
    if not ok:
        raise ValueError(message)


def _is_real(value: object) -> bool:
    return (
        isinstance(value, int | float | np.integer | np.floating)
        and not isinstance(value, bool)
        and math.isfinite(float(value))
    )


def _vector(name: str, value: object, size: int) -> FloatArray:
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name}: must be {size} numbers") from exc
    _check(arr.shape == (size,), f"{name}: must have shape ({size},), got {arr.shape}")
    _check(bool(np.all(np.isfinite(arr))), f"{name}: must be finite")
    return arr


@dataclass(frozen=True)
class TrackedBScan:
    """One radial B-scan acquired in tracking mode and where along the path it was taken.

    ``polar`` has the layout of the BScan message: row r at radius
    ``start_radius_mm + r * depth_pixel_mm`` from the probe axis (row 0 the sheath's inner wall),
    column j A-line j over one turn. Validated on construction (ValueError).
    """

    polar: UInt8Array
    """(depth_samples, a_lines) uint8."""
    start_radius_mm: float
    depth_pixel_mm: float
    k: int
    """Index of the desired path point the tracking step aimed at."""
    s_mm: float
    """Arc length along the path where the B-scan was taken [mm]."""
    q: FloatArray
    """(5,) configuration (alpha_rad, beta_rad, d_mm, qx_mm, qy_mm)."""
    lens_c0_mm: FloatArray
    """(3,) lens position in F_c0 [mm]."""
    n: FloatArray
    """(3,) probe direction in F_c0 (unit)."""
    time_s: float
    contact_state: int
    """Recorded contact state, 1-3 (:class:`ContactState`)."""

    def __post_init__(self) -> None:
        p = self.polar
        _check(isinstance(p, np.ndarray), f"polar: must be a numpy array, got {type(p).__name__}")
        _check(p.dtype == np.uint8, f"polar: must have dtype uint8, got {p.dtype}")
        _check(p.ndim == 2 and p.shape[0] >= 2 and p.shape[1] >= 3, f"polar: bad shape {p.shape}")
        for name in ("start_radius_mm", "depth_pixel_mm", "s_mm", "time_s"):
            _check(_is_real(getattr(self, name)), f"{name}: must be a finite number")
        _check(self.depth_pixel_mm > 0, "depth_pixel_mm: must be > 0")
        _check(
            isinstance(self.k, int | np.integer) and not isinstance(self.k, bool) and self.k >= 0,
            f"k: must be an integer >= 0, got {self.k!r}",
        )
        _check(
            self.contact_state in (1, 2, 3) and not isinstance(self.contact_state, bool),
            f"contact_state: must be 1, 2 or 3, got {self.contact_state!r}",
        )
        object.__setattr__(self, "q", _vector("q", self.q, 5))
        object.__setattr__(self, "lens_c0_mm", _vector("lens_c0_mm", self.lens_c0_mm, 3))
        object.__setattr__(self, "n", _vector("n", self.n, 3))


@dataclass(frozen=True)
class AlongPathImage:
    """The B-scans stacked along the path; column j covers s in s_start + [j, j+1) spacing."""

    flattened: UInt8Array
    """(rows, columns): row i at i * depth_pixel_mm below the tissue surface; black = no data."""
    unflattened: UInt8Array
    """(rows, columns): row i at i * depth_pixel_mm from the sheath's inner wall."""
    s_start_mm: float
    spacing_mm: float
    depth_pixel_mm: float
    columns: list[dict[str, Any]]
    """One JSON-ready tag per column (``fill``: measured, nearest or gap; the source B-scan)."""
    gaps: list[dict[str, float | int]] = field(default_factory=list)
    """Runs of black columns: s_from_mm/s_to_mm (the stretch without a B-scan), column range."""
    skipped: list[dict[str, Any]] = field(default_factory=list)
    """B-scans that gave no column and why (no tissue seen, outside the s range)."""

    @property
    def s_end_mm(self) -> float:
        return self.s_start_mm + self.spacing_mm * self.flattened.shape[1]


@dataclass(frozen=True)
class _Column:
    flat: FloatArray
    flat_valid: BoolArray
    raw: FloatArray
    raw_valid: BoolArray
    a_line: int
    surface_row_px: float
    detected_state: int


def path_arc_length_mm(points_mm: FloatArray) -> FloatArray:
    """(K,) cumulative arc length of a polyline (K, 3) [mm], 0 at its first point."""
    pts = np.asarray(points_mm, dtype=np.float64)
    _check(pts.ndim == 2 and pts.shape[0] >= 1, f"points_mm: must be (K, D), got {pts.shape}")
    steps = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    return np.concatenate([[0.0], np.cumsum(steps)])


def _extract(
    b: TrackedBScan, detector: ContactDetectorSettings, half_width: int, px_out: float,
    n_flat: int, n_raw: int,
) -> _Column | None:  # fmt: skip
    """The averaged A-lines beneath the probe, resampled flattened and unflattened."""
    det = detect_contact(b.polar, detector)
    if det.state is ContactState.NO_OBJECT:
        return None
    rows, n_al = b.polar.shape
    first = det.surface_row_px
    valid = np.isfinite(first)
    # The A-lines within a row of the nearest surface: in contact the whole contact arc; its
    # circular mean is the direction of the tissue (the argmin alone sits at one end of the arc).
    near = np.flatnonzero(valid & (first <= np.nanmin(first) + 1.0))
    phi = 2.0 * math.pi * near / n_al
    centre = round(math.atan2(np.sin(phi).mean(), np.cos(phi).mean()) * n_al / (2.0 * math.pi))
    idx = (centre + np.arange(-half_width, half_width + 1)) % n_al
    profile = b.polar[:, idx].mean(axis=1)
    # In contact the surface is on the band's edge h_s + h_m (Section VI-B); h_i, read at the
    # image's resolution, is the first kept row.
    contact = det.state is ContactState.CONTACT
    surface = detector.band_rows_px if contact else det.h_i_px
    grid = np.arange(rows, dtype=np.float64)
    z = np.arange(n_flat) * (px_out / b.depth_pixel_mm)
    flat = np.interp(surface + z, grid, profile, right=0.0)
    r = np.arange(n_raw) * (px_out / b.depth_pixel_mm)
    raw = np.interp(r, grid, profile, right=0.0)
    return _Column(
        flat=flat, flat_valid=surface + z <= rows - 1, raw=raw, raw_valid=r <= rows - 1,
        a_line=int(centre % n_al), surface_row_px=float(surface), detected_state=int(det.state),
    )  # fmt: skip


def _tag(j: int, s_mm: float, fill: str, src: list[int], bscans: Sequence[TrackedBScan],
         cols: Mapping[int, _Column]) -> dict[str, Any]:  # fmt: skip
    tag: dict[str, Any] = {"column": j, "s_mm": round(s_mm, 6), "fill": fill, "bscans": src}
    if not src:
        return tag | dict.fromkeys(
            ("k", "bscan_s_mm", "q", "lens_c0_mm", "n", "time_s", "contact_state",
             "detected_state", "a_line", "surface_row_px"),
        )  # fmt: skip
    i = min(src, key=lambda i: abs(bscans[i].s_mm - s_mm))
    b, c = bscans[i], cols[i]
    return tag | {
        "k": int(b.k), "bscan_s_mm": float(b.s_mm), "q": b.q.tolist(),
        "lens_c0_mm": b.lens_c0_mm.tolist(), "n": b.n.tolist(), "time_s": float(b.time_s),
        "contact_state": int(b.contact_state), "detected_state": c.detected_state,
        "a_line": c.a_line, "surface_row_px": round(c.surface_row_px, 3),
    }  # fmt: skip


def along_path_image(
    bscans: Sequence[TrackedBScan],
    spacing_mm: float = 0.1,
    *,
    max_gap_mm: float = 0.5,
    half_width_alines: int = 3,
    s_range_mm: tuple[float, float] | None = None,
    sheath_outer_radius_mm: float = 0.5,
    marker_thickness_mm: float = 0.08,
    column_cache: dict[int, Any] | None = None,
) -> AlongPathImage:
    """Stack the tracking B-scans along the path by arc length (module docstring).

    Args:
        bscans: the tracking B-scans, any order.
        spacing_mm: width of a column along the path [mm].
        max_gap_mm: a column farther than half this from every B-scan stays black (a gap).
        half_width_alines: A-lines averaged on each side of the one beneath the probe (3: 7
            A-lines, 5 deg at 512 A-lines, where a flat surface moves by < 0.2 rows).
        s_range_mm: (s_start, s_end) of the image (e.g. (0, path length) to show a missed start
            or end as a gap); default: the B-scans' range.
        sheath_outer_radius_mm: outer radius of the sheath; with the marker thickness it gives
            the band h_s + h_m to discard (:meth:`ContactDetectorSettings.from_layout`).
        marker_thickness_mm: the marker sleeve crossed by the beam (calibration; 0 for none).
        column_cache: a dict kept by the caller between calls on a growing list of B-scans (the
            running scan's image, rebuilt every second or so): each B-scan's column is computed
            once, by its index, while the image's depth and detector stay the same, rather than
            every B-scan's contact detection again on each call. The caller keeps the list's
            order (appends only); a new dict for another list.

    Raises:
        ValueError: no B-scan, a non-TrackedBScan, or bad parameters.
    """
    _check(len(bscans) > 0, "bscans: no B-scan to stack (none recorded in tracking mode?)")
    for i, b in enumerate(bscans):
        _check(isinstance(b, TrackedBScan), f"bscans[{i}]: must be a TrackedBScan")
    for name, v in (("spacing_mm", spacing_mm), ("max_gap_mm", max_gap_mm)):
        _check(_is_real(v) and v > 0, f"{name}: must be a finite number > 0, got {v!r}")
    _check(
        isinstance(half_width_alines, int) and half_width_alines >= 0,
        f"half_width_alines: must be an integer >= 0, got {half_width_alines!r}",
    )
    s_all = np.array([b.s_mm for b in bscans])
    s0, s1 = (float(s_all.min()), float(s_all.max())) if s_range_mm is None else s_range_mm
    _check(_is_real(s0) and _is_real(s1) and s1 >= s0, f"s_range_mm: bad range {s_range_mm!r}")
    n_cols = max(1, math.ceil((s1 - s0) / spacing_mm - 1e-9))
    px = float(bscans[0].depth_pixel_mm)
    cols, skipped, n_flat, n_raw = _columns(
        bscans, (s0, s1), px, half_width_alines, sheath_outer_radius_mm, marker_thickness_mm,
        column_cache,
    )  # fmt: skip
    bin_of = {
        i: min(max(math.floor((bscans[i].s_mm - s0) / spacing_mm), 0), n_cols - 1) for i in cols
    }
    # Average the B-scans of each bin, each pixel over the B-scans that reach its depth.
    flat_sum, flat_w = np.zeros((n_flat, n_cols)), np.zeros((n_flat, n_cols))
    raw_sum, raw_w = np.zeros((n_raw, n_cols)), np.zeros((n_raw, n_cols))
    for i, c in cols.items():
        j = bin_of[i]
        flat_sum[:, j] += c.flat * c.flat_valid
        flat_w[:, j] += c.flat_valid
        raw_sum[:, j] += c.raw * c.raw_valid
        raw_w[:, j] += c.raw_valid
    used = sorted(cols, key=lambda i: bscans[i].s_mm)
    s_used = np.array([bscans[i].s_mm for i in used])
    centres = np.asarray(s0 + spacing_mm * (np.arange(n_cols) + 0.5), dtype=np.float64)
    measured = np.asarray(flat_w.any(axis=0), dtype=bool)
    bins_used = [bin_of[i] for i in used]
    source = _source_bins(centres, s_used, bins_used, measured, 0.5 * max_gap_mm)
    filled = source >= 0
    flat_sum[:, filled], flat_w[:, filled] = flat_sum[:, source[filled]], flat_w[:, source[filled]]
    raw_sum[:, filled], raw_w[:, filled] = raw_sum[:, source[filled]], raw_w[:, source[filled]]
    with np.errstate(invalid="ignore", divide="ignore"):
        flat = np.where(flat_w > 0, flat_sum / flat_w, 0.0)
        raw = np.where(raw_w > 0, raw_sum / raw_w, 0.0)
    members: list[list[int]] = [[] for _ in range(n_cols)]
    for i in sorted(cols):
        members[bin_of[i]].append(i)
    fills = [
        "gap" if src < 0 else "measured" if src == j else "nearest" for j, src in enumerate(source)
    ]
    tags = [
        _tag(j, float(centres[j]), fills[j], members[src] if src >= 0 else [], bscans, cols)
        for j, src in enumerate(source)
    ]
    return AlongPathImage(
        flattened=np.clip(np.rint(flat), 0, 255).astype(np.uint8),
        unflattened=np.clip(np.rint(raw), 0, 255).astype(np.uint8),
        s_start_mm=float(s0),
        spacing_mm=float(spacing_mm),
        depth_pixel_mm=px,
        columns=tags,
        gaps=_gaps(fills, s0, float(s1), spacing_mm, s_used),
        skipped=skipped,
    )


def _columns(
    bscans: Sequence[TrackedBScan], s_range_mm: tuple[float, float], px_out: float,
    half_width: int, sheath_outer_radius_mm: float, marker_thickness_mm: float,
    cache: dict[int, Any] | None = None,
) -> tuple[dict[int, _Column], list[dict[str, Any]], int, int]:  # fmt: skip
    """Each B-scan's column (by index), the skipped ones, and the rows (flattened, unflattened).

    One detector per layout (start radius, pixel size); the flattened image is as deep as the
    deepest tissue range below the band, the unflattened one as the deepest B-scan. ``cache``:
    index -> (the settings it was made with, its column or None), see :func:`along_path_image`.
    """
    detectors: dict[tuple[float, float], ContactDetectorSettings] = {}
    n_flat, n_raw = 0, 0
    for b in bscans:
        key = (float(b.start_radius_mm), float(b.depth_pixel_mm))
        if key not in detectors:
            detectors[key] = ContactDetectorSettings.from_layout(
                key[0], key[1], sheath_outer_radius_mm, marker_thickness_mm
            )
        last_row_mm = (b.polar.shape[0] - 1) * b.depth_pixel_mm
        n_raw = max(n_raw, int(last_row_mm / px_out + 1e-9) + 1)
        below_mm = last_row_mm - detectors[key].band_rows_px * b.depth_pixel_mm
        n_flat = max(n_flat, int(below_mm / px_out + 1e-9) + 1)
    cols: dict[int, _Column] = {}
    skipped: list[dict[str, Any]] = []
    s0, s1 = s_range_mm
    for i, b in enumerate(bscans):
        if not s0 - 1e-9 <= b.s_mm <= s1 + 1e-9:
            skipped.append({"bscan": i, "k": int(b.k), "reason": "outside s_range_mm"})
            continue
        det = detectors[(float(b.start_radius_mm), float(b.depth_pixel_mm))]
        made_with = (det, half_width, px_out, n_flat, n_raw)
        hit = None if cache is None else cache.get(i)
        if hit is not None and hit[0] == made_with:
            col = hit[1]
        else:
            col = _extract(b, det, half_width, px_out, n_flat, n_raw)
            if cache is not None:
                cache[i] = (made_with, col)
        if col is None:
            skipped.append({"bscan": i, "k": int(b.k), "reason": "no tissue seen (state I)"})
        else:
            cols[i] = col
    return cols, skipped, n_flat, n_raw


def _source_bins(
    centres_mm: FloatArray, s_used_mm: FloatArray, used_bins: Sequence[int],
    measured: BoolArray, reach_mm: float,
) -> npt.NDArray[np.intp]:  # fmt: skip
    """(columns,) the bin each column shows, -1 for a gap.

    A measured column shows its own bin; another the bin of the nearest B-scan (s_used_mm
    sorted) when that one lies within reach_mm of the column's centre.
    """
    out = np.where(measured, np.arange(centres_mm.size), -1)
    if s_used_mm.size == 0:
        return out
    pos = np.clip(np.searchsorted(s_used_mm, centres_mm), 1, max(s_used_mm.size - 1, 1))
    lo = np.maximum(pos - 1, 0)
    hi = np.minimum(pos, s_used_mm.size - 1)
    best = np.where(
        np.abs(s_used_mm[lo] - centres_mm) <= np.abs(s_used_mm[hi] - centres_mm), lo, hi
    )
    near = np.abs(s_used_mm[best] - centres_mm) <= reach_mm + 1e-9
    take = ~measured & near
    out[take] = np.asarray(used_bins)[best[take]]
    return out


def _gaps(
    fills: Sequence[str], s0: float, s1: float, spacing_mm: float, s_used: FloatArray
) -> list[dict[str, float | int]]:
    """Runs of gap columns and the stretch without a B-scan that holds each."""
    out: list[dict[str, float | int]] = []
    j = 0
    while j < len(fills):
        if fills[j] != "gap":
            j += 1
            continue
        j1 = j
        while j1 + 1 < len(fills) and fills[j1 + 1] == "gap":
            j1 += 1
        lo, hi = s0 + spacing_mm * j, s0 + spacing_mm * (j1 + 1)
        before, after = s_used[s_used <= lo], s_used[s_used >= hi]
        out.append({
            "s_from_mm": round(float(before.max()) if before.size else s0, 6),
            "s_to_mm": round(float(after.min()) if after.size else s1, 6),
            "column_from": j, "column_to": j1,
        })  # fmt: skip
        j = j1 + 1
    return out


# --------------------------------------------------------------------------------------------
# Coverage and statistics.


def _points_px(drawn_px: object) -> FloatArray:
    pts = np.asarray(drawn_px)
    _check(pts.dtype.kind in "iuf", f"drawn_px: must hold numbers, got dtype {pts.dtype}")
    _check(pts.ndim == 2 and pts.shape[1] == 2, f"drawn_px: must be (K, 2), got {pts.shape}")
    _check(bool(np.all(np.isfinite(pts))), "drawn_px: must be finite")
    return pts.astype(np.float64)


def _covered(covered: object, n_points: int) -> BoolArray:
    c = np.asarray(covered)
    _check(c.dtype == np.bool_, f"covered: must be booleans, got dtype {c.dtype}")
    _check(
        c.shape == (n_points,),
        f"covered: has shape {c.shape}, drawn_px has {n_points} points",
    )
    return c


def _frame(frame_bgr: object) -> UInt8Array:
    _check(isinstance(frame_bgr, np.ndarray), "frame_bgr: must be a numpy array")
    f = np.asarray(frame_bgr)
    _check(f.dtype == np.uint8, f"frame_bgr: must have dtype uint8, got {f.dtype}")
    _check(f.ndim == 3 and f.shape[2] == 3, f"frame_bgr: must be (H, W, 3), got {f.shape}")
    return f


def coverage_image(
    frame_bgr: UInt8Array,
    drawn_px: FloatArray,
    covered: BoolArray,
    visibility_rect_px: tuple[float, float, float, float] | None = None,
) -> UInt8Array:
    """The frame (H, W, 3) BGR with the drawn path (K, 2) [px] coloured by coverage.

    Segment i -> i+1 and point i take ``COVERED_BGR`` where covered[i], else ``UNCOVERED_BGR``
    (drawn without anti-aliasing, so that the colours are exact); the visibility rectangle
    (u_min, v_min, u_max, v_max) [px] in ``VISIBILITY_BGR``. The input frame is not modified.

    Raises:
        ValueError: wrong dtypes or shapes, or covered and drawn_px of different lengths.
    """
    img = _frame(frame_bgr).copy()
    pts = _points_px(drawn_px)
    cov = _covered(covered, pts.shape[0])
    if visibility_rect_px is not None:
        u0, v0, u1, v1 = _rect(visibility_rect_px)
        cv2.rectangle(img, (round(u0), round(v0)), (round(u1), round(v1)), VISIBILITY_BGR, 1)
    ipts = np.rint(pts).astype(np.int64)
    for i in range(len(ipts) - 1):
        colour = COVERED_BGR if cov[i] else UNCOVERED_BGR
        cv2.line(img, tuple(map(int, ipts[i])), tuple(map(int, ipts[i + 1])), colour, 2)
    for p, c in zip(ipts, cov, strict=True):
        cv2.circle(img, (int(p[0]), int(p[1])), 2, COVERED_BGR if c else UNCOVERED_BGR, -1)
    return img


def _rect(rect: object) -> tuple[float, float, float, float]:
    r = _vector("visibility_rect_px", rect, 4)
    _check(r[2] > r[0] and r[3] > r[1], "visibility_rect_px: needs u_min < u_max, v_min < v_max")
    return float(r[0]), float(r[1]), float(r[2]), float(r[3])


def _thresholds(thresholds: object) -> tuple[float, float]:
    t = _vector("thresholds", thresholds, 2)
    _check(bool(np.all(t > 0)), "thresholds: (e_o,t, e_i,t_px) must be > 0")
    return float(t[0]), float(t[1])


def _timeline(timeline: object) -> dict[str, Any]:
    """Validated columns: numbers as float arrays, ``mode`` as a list of str."""
    if not isinstance(timeline, Mapping):
        raise ValueError("timeline: must be a mapping of column -> list")
    for name, column in timeline.items():
        _check(
            isinstance(column, Sequence | np.ndarray) and not isinstance(column, str),
            f"timeline[{name!r}]: must be a list of values, got {type(column).__name__}",
        )
    missing = [c for c in REQUIRED_COLUMNS if c not in timeline]
    _check(not missing, f"timeline: missing columns {missing}")
    lengths = {name: len(timeline[name]) for name in timeline}
    _check(
        len(set(lengths.values())) <= 1,
        "timeline: columns of different lengths: "
        + ", ".join(f"{n}={v}" for n, v in lengths.items()),
    )
    modes = list(timeline["mode"])
    _check(all(isinstance(m, str) for m in modes), "timeline['mode']: must hold strings")
    out: dict[str, Any] = {"mode": modes}
    for name in ("step", "k", "contact_state", *ERROR_COLUMNS):
        if name not in timeline:
            continue
        try:
            out[name] = np.asarray(timeline[name], dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"timeline[{name!r}]: must hold numbers (NaN for unknown)") from exc
        _check(out[name].ndim == 1, f"timeline[{name!r}]: must be a flat list of numbers")
    return out


def _summary(values: FloatArray) -> dict[str, float | int | None]:
    x = values[np.isfinite(values)]
    if x.size == 0:
        return {"n": 0, "mean": None, "max": None, "p95": None}
    return {
        "n": int(x.size),
        "mean": float(x.mean()),
        "max": float(x.max()),
        "p95": float(np.percentile(x, 95)),  # linear interpolation between order statistics
    }


def _within(cols: Mapping[str, Any], e_o_t: float, e_i_t: float) -> BoolArray:
    """Steps that ended in contact with e_o < e_o,t and e_i < e_i,t (Algorithm 1, line 14)."""
    n = len(cols["mode"])
    e_o = cols.get("orientation_err", np.full(n, np.nan))
    e_i = cols.get("image_err_px", np.full(n, np.nan))
    with np.errstate(invalid="ignore"):  # NaN (unknown) is never within
        return np.asarray((e_o < e_o_t) & (e_i < e_i_t) & (cols["contact_state"] == 3))


def covered_points(
    timeline: Mapping[str, Sequence[Any]], n_points: int, thresholds: tuple[float, float]
) -> BoolArray:
    """(n_points,) whether a tracking step at point k ended in contact within the thresholds.

    With sub-points (``at_point`` in the timeline, :mod:`octscan.control.sub_points`) only the
    steps aimed at the point itself count.

    Unknown errors (NaN) do not count as within: the report never claims coverage it cannot
    show. Raises ValueError on a bad timeline or k outside [0, n_points).
    """
    cols = _timeline(timeline)
    e_o_t, e_i_t = _thresholds(thresholds)
    _check(isinstance(n_points, int) and n_points >= 1, "n_points: must be an integer >= 1")
    tracking = np.array([m == TRACKING for m in cols["mode"]], dtype=bool)
    k = cols["k"]
    _check(
        bool(np.all((k >= 0) & (k < n_points) & (k == np.rint(k)))),
        f"timeline['k']: must be integers in [0, {n_points})",
    )
    ok = tracking & _within(cols, e_o_t, e_i_t)
    if "at_point" in timeline:  # a step aimed at a sub-point short of k does not reach k
        ok &= np.asarray(timeline["at_point"], dtype=bool)
    out = np.zeros(n_points, dtype=bool)
    out[k[ok].astype(np.intp)] = True
    return out


def error_statistics(
    timeline: Mapping[str, Sequence[Any]], thresholds: tuple[float, float] = (0.1, 10.0)
) -> dict[str, Any]:
    """Mean, max and p95 of each error over the tracking steps, NaN (unknown) values ignored.

    thresholds: (e_o,t, e_i,t [px]) of Section VI-C. Also: step counts, the contact ratio
    (tracking steps in state III / tracking steps) and the ratio of tracking steps that ended
    within the thresholds and in contact; ratios are None without tracking steps. Errors absent
    from the timeline or all NaN have n = 0 and None values.

    Raises:
        ValueError: not a mapping, missing columns, columns of different lengths, non-numbers.
    """
    cols = _timeline(timeline)
    e_o_t, e_i_t = _thresholds(thresholds)
    n = len(cols["mode"])
    tracking = np.array([m == TRACKING for m in cols["mode"]], dtype=bool)
    n_t = int(tracking.sum())
    errors: dict[str, Any] = {}
    for name, unit in ERROR_COLUMNS.items():
        values = cols.get(name, np.full(n, np.nan))[tracking]
        errors[name] = _summary(values) | {"unit": unit}
    errors["orientation_err"]["threshold"] = e_o_t
    errors["image_err_px"]["threshold"] = e_i_t
    contact = cols["contact_state"][tracking] == 3
    within = _within(cols, e_o_t, e_i_t)[tracking]
    return {
        "steps": n,
        "tracking_steps": n_t,
        "thresholds": {"orientation": e_o_t, "image_px": e_i_t},
        "errors": errors,
        "contact_ratio": float(contact.mean()) if n_t else None,
        "within_thresholds_ratio": float(within.mean()) if n_t else None,
    }


# --------------------------------------------------------------------------------------------
# Figures (matplotlib is imported here only) and the report.


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def warm_figures() -> None:
    """Import matplotlib and draw one small figure to a PNG in memory: a report worker's warm-up.

    Its fonts, its Agg renderer and their caches are then loaded before the first report (seconds
    of CPU and ~100 MB), not during it: the worker starts near the size it keeps.
    """
    import io

    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(2, 1.5))
    ax.plot([0.0, 1.0], [0.0, 1.0])
    ax.set_title("warm-up")
    fig.savefig(io.BytesIO(), format="png", dpi=60)
    plt.close(fig)


def plot_along_path(image: AlongPathImage, path: Path, title: str = "") -> Path:
    """PNG of the flattened and unflattened images over s [mm], gaps hatched, states below."""
    plt = _pyplot()
    from matplotlib.colors import ListedColormap

    s0, s1, px = image.s_start_mm, image.s_end_mm, image.depth_pixel_mm
    fig, axes = plt.subplots(
        3, 1, figsize=(12, 7.5), sharex=True, gridspec_kw={"height_ratios": [1.0, 0.07, 1.15]}
    )
    panels = (
        (axes[0], image.flattened, "depth below tissue surface [mm]", "flattened"),
        (axes[2], image.unflattened, "depth from sheath inner wall [mm]", "unflattened"),
    )
    for ax, img, ylabel, name in panels:
        ax.imshow(img, cmap="gray", vmin=0, vmax=255, aspect="auto", interpolation="nearest",
                  extent=(s0, s1, img.shape[0] * px, 0.0))  # fmt: skip
        ax.set_ylabel(ylabel, fontsize=9)
        ax.set_title(f"{title} along-path OCT image, {name}".strip(), fontsize=10)
        for g in image.gaps:
            lo = s0 + image.spacing_mm * float(g["column_from"])
            hi = s0 + image.spacing_mm * (float(g["column_to"]) + 1)
            ax.axvspan(lo, hi, facecolor="none", edgecolor="tab:red", hatch="//", lw=0.8)
            ax.text(0.5 * (lo + hi), 0.06 * img.shape[0] * px, "gap\n(no B-scan)",
                    color="white", ha="center", va="top", fontsize=9, fontweight="bold",
                    bbox={"facecolor": "tab:red", "edgecolor": "none", "pad": 2})  # fmt: skip
    state = np.array([[c["contact_state"] or 0 for c in image.columns]])
    cmap = ListedColormap(["black", "0.6", "tab:orange", "tab:green"])
    axes[1].imshow(state, cmap=cmap, vmin=-0.5, vmax=3.5, aspect="auto",
                   interpolation="nearest", extent=(s0, s1, 1, 0))  # fmt: skip
    axes[1].set_yticks([])
    axes[1].set_ylabel("state", rotation=0, ha="right", va="center", fontsize=8)
    axes[1].set_title("contact state: green III contact, orange II near, black gap", fontsize=8)
    axes[2].set_xlabel(f"arc length s along the path [mm] (columns of {image.spacing_mm:g} mm)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _hex(bgr: tuple[int, int, int]) -> str:
    return "#{:02x}{:02x}{:02x}".format(*bgr[::-1])


def plot_coverage(img_bgr: UInt8Array, covered: BoolArray, path: Path, title: str = "") -> Path:
    """PNG of the coverage image with pixel axes and a legend."""
    plt = _pyplot()
    from matplotlib.patches import Patch

    fig, ax = plt.subplots(figsize=(8, 6.4))
    ax.imshow(img_bgr[:, :, ::-1], interpolation="nearest")
    ax.set_xlabel("u [px]")
    ax.set_ylabel("v [px]")
    n_c = int(covered.sum())
    ax.set_title(
        f"{title} coverage: {n_c}/{covered.size} path points ({100.0 * n_c / covered.size:.0f} %)"
        .strip(), fontsize=10,
    )  # fmt: skip
    cov_c, unc_c, vis_c = (_hex(c) for c in (COVERED_BGR, UNCOVERED_BGR, VISIBILITY_BGR))
    handles = [
        Patch(color=cov_c, label="covered (tracking step in contact, within thresholds)"),
        Patch(color=unc_c, label="not covered"),
        Patch(fill=False, ec=vis_c, label="visibility rectangle"),
    ]
    ax.legend(handles=handles, loc="lower right", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_errors(cols: Mapping[str, Any], thresholds: tuple[float, float], path: Path) -> Path:
    """PNG of each error vs step, thresholds dashed, non-tracking steps shaded."""
    plt = _pyplot()
    steps = cols["step"]
    tracking = np.array([m == TRACKING for m in cols["mode"]], dtype=bool)
    limits = {"orientation_err": thresholds[0], "image_err_px": thresholds[1]}
    fig, axes = plt.subplots(len(ERROR_COLUMNS), 1, figsize=(10, 8), sharex=True)
    for ax, (name, unit) in zip(axes, ERROR_COLUMNS.items(), strict=True):
        ax.fill_between(steps, 0, 1, where=~tracking, transform=ax.get_xaxis_transform(),
                        color="0.9", label="not tracking", step="mid")  # fmt: skip
        values = cols.get(name, np.full(steps.shape, np.nan))
        if np.isfinite(values).any():
            ax.plot(steps, values, lw=1.0, label=name)
        else:
            ax.text(0.5, 0.5, "unknown (NaN): no ground truth", transform=ax.transAxes,
                    ha="center", va="center", color="0.4")  # fmt: skip
        if name in limits:
            ax.axhline(limits[name], color="tab:red", ls="--", lw=1.0, label="threshold")
        ax.set_ylabel(f"{name} [{unit}]", fontsize=8)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="upper right")
    axes[-1].set_xlabel("step")
    axes[0].set_title("tracking errors (after each step's motion)", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_contact(cols: Mapping[str, Any], path: Path) -> Path:
    """PNG of the contact state and the path index k over the steps."""
    plt = _pyplot()
    steps = cols["step"]
    tracking = np.array([m == TRACKING for m in cols["mode"]], dtype=bool)
    fig, (ax_s, ax_k) = plt.subplots(2, 1, figsize=(10, 4.5), sharex=True)
    for ax in (ax_s, ax_k):
        ax.fill_between(steps, 0, 1, where=tracking, transform=ax.get_xaxis_transform(),
                        color="tab:green", alpha=0.12, label="tracking", step="mid")  # fmt: skip
        ax.grid(alpha=0.3)
    ax_s.step(steps, cols["contact_state"], where="mid", lw=1.0, color="k")
    ax_s.set_yticks([1, 2, 3], [_STATE_NAMES[s] for s in (1, 2, 3)], fontsize=8)
    ax_s.set_ylim(0.7, 3.3)
    ax_s.set_title("contact state (Section VI-B) and path index over the steps", fontsize=10)
    ax_s.legend(fontsize=7, loc="lower right")
    ax_k.plot(steps, cols["k"], lw=1.0)
    ax_k.set_ylabel("path index k", fontsize=8)
    ax_k.set_xlabel("step")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _json_ready(value: Any) -> Any:
    """NaN/inf -> None, numpy -> Python, recursively (strict JSON)."""
    if isinstance(value, Mapping):
        return {str(k): _json_ready(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_json_ready(v) for v in value]
    if isinstance(value, np.ndarray):
        return _json_ready(value.tolist())
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, Path):
        return value.name
    return value


def _write_json(path: Path, data: Any) -> Path:
    path.write_text(json.dumps(_json_ready(data), indent=1, allow_nan=False) + "\n")
    return path


def _html(title: str, meta: Mapping[str, Any], stats: Mapping[str, Any],
          files: Mapping[str, Path], notes: Sequence[str]) -> str:  # fmt: skip
    e = html.escape

    def fmt(v: Any) -> str:
        return "&ndash;" if v is None else e(f"{v:.4g}" if isinstance(v, float) else str(v))

    rows = "".join(
        f"<tr><td>{e(name)} [{e(s['unit'])}]</td><td>{s['n']}</td><td>{fmt(s['mean'])}</td>"
        f"<td>{fmt(s['max'])}</td><td>{fmt(s['p95'])}</td><td>{fmt(s.get('threshold'))}</td></tr>"
        for name, s in stats["errors"].items()
    )
    meta_rows = "".join(f"<tr><td>{e(str(k))}</td><td>{fmt(v)}</td></tr>" for k, v in meta.items())
    cov = stats["coverage"]
    summary = (
        f"<p>{stats['steps']} steps, {stats['tracking_steps']} in tracking mode; contact ratio "
        f"{fmt(stats['contact_ratio'])}, within thresholds {fmt(stats['within_thresholds_ratio'])}"
        f"; coverage {cov['covered']}/{cov['points']} path points ({fmt(cov['ratio'])}).</p>"
    )
    if "bscan_spacing" in stats:
        b, sp = stats["bscan_spacing"], stats["bscan_spacing"]["spacing_mm"]
        summary += (
            f"<p>B-scans {fmt(sp['median'])} mm apart on the tissue (median; p95 "
            f"{fmt(sp['p95'])}, max {fmt(sp['max'])}); along-path columns: "
            f"{b['columns_measured']} measured, {b['columns_filled']} filled from the nearest "
            f"B-scan, {b['columns_gap']} gap.</p>"
        )
    figures = [
        ("along_path_png", "Along-path OCT image: B-scans of the tracking steps by arc length."),
        ("coverage_png", "Coverage of the drawn path over the first endoscope image."),
        ("errors_png", "Tracking errors per step."),
        ("contact_png", "Contact state per step."),
    ]
    imgs = "".join(
        f'<figure><img src="{e(files[key].name)}" alt="{e(key)}"><figcaption>{e(cap)}'
        "</figcaption></figure>"
        for key, cap in figures
        if key in files
    )
    links = " &middot; ".join(
        f'<a href="{e(p.name)}">{e(p.name)}</a>' for key, p in files.items() if key != "html"
    )
    note_html = "".join(f'<p class="note">{e(n)}</p>' for n in notes)
    return (
        f'<!DOCTYPE html>\n<html><head><meta charset="utf-8"><title>{e(title)}</title><style>'
        "body{font-family:sans-serif;max-width:1200px;margin:auto}img{max-width:100%}"
        "td,th{padding:2px 8px;text-align:right}.note{color:#a00;font-weight:bold}"
        f"</style></head><body><h1>{e(title)}</h1>{note_html}<table>{meta_rows}</table>"
        f"{summary}<table><tr><th>error</th><th>n</th><th>mean</th><th>max</th><th>p95</th>"
        f"<th>threshold</th></tr>{rows}</table>{imgs}<p>Files: {links}</p></body></html>\n"
    )


def _bscan_spacing(
    bscans: Sequence[TrackedBScan], image: AlongPathImage, normal: FloatArray | None
) -> dict[str, Any]:
    """The B-scans' spacing on the tissue in acquisition order, and the columns by fill."""
    order = sorted(range(len(bscans)), key=lambda i: bscans[i].time_s)
    lens = np.array([bscans[i].lens_c0_mm for i in order]).reshape(-1, 3)
    fills = [c["fill"] for c in image.columns]
    return {
        "spacing_mm": spacing_stats(on_tissue_spacings_mm(lens, normal)),
        "on_tissue_plane": normal is not None,
        "columns_measured": fills.count("measured"),
        "columns_filled": fills.count("nearest"),
        "columns_gap": fills.count("gap"),
    }


def _gap_note(image: AlongPathImage) -> str:
    """One line on the gaps: how many, how much black, the largest few."""
    black_mm = image.spacing_mm * sum(
        int(g["column_to"]) - int(g["column_from"]) + 1 for g in image.gaps
    )
    largest = sorted(image.gaps, key=lambda g: float(g["s_from_mm"]) - float(g["s_to_mm"]))[:3]
    where = ", ".join(f"{g['s_from_mm']:.1f}-{g['s_to_mm']:.1f}" for g in largest)
    return (
        f"{len(image.gaps)} gap(s) along the path without a B-scan (black, "
        f"{black_mm:.1f} mm of {image.s_end_mm - image.s_start_mm:.1f} mm); largest at s = "
        f"{where} mm (along_path_columns.json lists them all)."
    )


def write_report(
    out_dir: Path,
    *,
    title: str,
    frame_bgr: UInt8Array,
    drawn_px: FloatArray,
    covered: BoolArray,
    timeline: Mapping[str, Sequence[Any]],
    bscans: Sequence[TrackedBScan],
    visibility_rect_px: tuple[float, float, float, float] | None = None,
    thresholds: tuple[float, float] = (0.1, 10.0),
    metadata: Mapping[str, Any] | None = None,
    spacing_mm: float = 0.1,
    max_gap_mm: float = 0.5,
    s_range_mm: tuple[float, float] | None = None,
    tissue_normal: FloatArray | None = None,
) -> dict[str, Path]:
    """Write the report folder; returns its files by role (``html``, ``json``, PNGs, sidecar).

    ``spacing_mm``, ``max_gap_mm`` and ``s_range_mm`` are those of :func:`along_path_image`:
    pass ``s_range_mm=(0, path length)`` so that an unscanned start or end shows as a gap.
    ``tissue_normal``: m, for the B-scans' spacing on the tissue (their lens positions'
    steps projected on its plane; None: the 3D steps).

    Without B-scans the report is written without the along-path image and says so (a note in
    the HTML and ``notes`` in the JSON). Everything is validated before anything is written.

    Raises:
        ValueError: bad inputs (the message names the argument), unserializable metadata.
    """
    t0 = time.perf_counter()
    _check(isinstance(title, str) and title.strip() != "", "title: must be a non-empty string")
    frame = _frame(frame_bgr)
    pts = _points_px(drawn_px)
    cov = _covered(covered, pts.shape[0])
    rect = None if visibility_rect_px is None else _rect(visibility_rect_px)
    th = _thresholds(thresholds)
    cols = _timeline(timeline)
    meta = dict(metadata or {})
    try:
        json.dumps(_json_ready(meta), allow_nan=False)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"metadata: must be JSON-serializable ({exc})") from exc
    stats = error_statistics(timeline, th)
    stats["coverage"] = {
        "points": int(cov.size), "covered": int(cov.sum()), "ratio": float(cov.mean()),
    }  # fmt: skip
    image = None
    notes: list[str] = []
    if len(bscans) == 0:
        notes.append("No B-scan was recorded in tracking mode: no along-path OCT image.")
    else:
        image = along_path_image(bscans, spacing_mm, max_gap_mm=max_gap_mm, s_range_mm=s_range_mm)
        stats["bscan_spacing"] = _bscan_spacing(bscans, image, tissue_normal)

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    files: dict[str, Path] = {}
    if image is not None:
        files["along_path_png"] = plot_along_path(image, out / "along_path.png", title)
        for key, name, img in (
            ("along_path_flattened_raw", "along_path_flattened.png", image.flattened),
            ("along_path_unflattened_raw", "along_path_unflattened.png", image.unflattened),
        ):
            _check(cv2.imwrite(str(out / name), img), f"could not write {out / name}")
            files[key] = out / name
        sidecar = {
            "s_start_mm": image.s_start_mm, "spacing_mm": image.spacing_mm,
            "depth_pixel_mm": image.depth_pixel_mm, "gaps": image.gaps,
            "skipped": image.skipped, "columns": image.columns,
        }  # fmt: skip
        files["along_path_columns"] = _write_json(out / "along_path_columns.json", sidecar)
        if image.gaps:
            notes.append(_gap_note(image))
    cov_img = coverage_image(frame, pts, cov, rect)
    files["coverage_png"] = plot_coverage(cov_img, cov, out / "coverage.png", title)
    files["errors_png"] = plot_errors(cols, th, out / "errors.png")
    files["contact_png"] = plot_contact(cols, out / "contact.png")
    files["json"] = out / "report.json"
    files["html"] = out / "report.html"
    report = {
        "title": title,
        "generated_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "metadata": meta,
        "statistics": stats,
        "along_path": None
        if image is None
        else {
            "columns": int(image.flattened.shape[1]),
            "rows_flattened": image.flattened.shape[0],
            "rows_unflattened": image.unflattened.shape[0],
            "bscans": len(bscans),
            "s_start_mm": image.s_start_mm,
            "s_end_mm": image.s_end_mm,
            "spacing_mm": image.spacing_mm,
            "depth_pixel_mm": image.depth_pixel_mm,
            "gaps": image.gaps,
            "skipped": len(image.skipped),
        },  # fmt: skip
        "notes": notes,
        "files": {key: p.name for key, p in files.items()},
        "build_s": round(time.perf_counter() - t0, 3),
    }
    _write_json(files["json"], report)
    files["html"].write_text(_html(title, meta, stats, files, notes))
    return files


__all__ = [
    "AlongPathImage",
    "TrackedBScan",
    "along_path_image",
    "coverage_image",
    "covered_points",
    "error_statistics",
    "path_arc_length_mm",
    "plot_along_path",
    "plot_contact",
    "plot_coverage",
    "plot_errors",
    "write_report",
]
